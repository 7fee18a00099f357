"""Signals of a run log by DBC name, `MSG.SIGNAL`, with their logged times, for identification.

Read from the log's decoded channels `/can/<MSG>` (a bench log has them; `hil import` decodes
a candump/ASC/BLF/TRC with the DBC into the same channels), all wanted messages in one pass.
Times are the log times (ns) as logged, given in seconds from the log's first frame (what
`hil replay --from/--to` count from too). Nothing is resampled: equal stamps of one message
(none in a bench log) keep the later value.

Errors (InputError, exit 2) name the log, the flag and what there is instead: a message the
log does not have, a signal its message does not have, a window with too few samples.
"""

from __future__ import annotations

import re
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hil.errors import InputError
from hil.log.reader import RunLogReader

_UNIT = re.compile(r"unit: ([^;]*)")
_SKIP = ("Crc8", "AliveCounter")


@dataclass(frozen=True)
class Signal:
    """One logged signal: t [s from the log's first frame], y [its DBC unit]."""

    name: str
    t: np.ndarray
    y: np.ndarray
    unit: str

    def window(self, start: float | None, stop: float | None) -> Signal:
        keep = np.ones(len(self.t), dtype=bool)
        if start is not None:
            keep &= self.t >= start
        if stop is not None:
            keep &= self.t <= stop
        return Signal(self.name, self.t[keep], self.y[keep], self.unit)


def split_name(text: str, flag: str) -> tuple[str, str]:
    """'PLANT_Sensors.ShaftAngle' -> ('PLANT_Sensors', 'ShaftAngle'); InputError naming the flag otherwise."""
    msg, dot, sig = text.partition(".")
    if not (dot and msg and sig) or "." in sig:
        raise InputError(f"{text!r} is not a signal name", key=flag, expected="MSG.SIGNAL, e.g. PLANT_Sensors.ShaftAngle")
    return msg, sig


def _origin(reader: RunLogReader) -> int:
    """The log's first frame [ns] (the log's first message when it has no frames)."""
    for log_time, _obj in reader.iter_json("/can/frames"):
        return log_time
    return reader.time_range()[0]


def _signal_names(reader: RunLogReader, msg: str) -> list[str]:
    schema = reader.schema(f"/can/{msg}") or {}
    return [s for s in (schema.get("properties") or {}) if s not in _SKIP]


def _unit(reader: RunLogReader, msg: str, sig: str) -> str:
    schema = reader.schema(f"/can/{msg}") or {}
    desc = str(((schema.get("properties") or {}).get(sig) or {}).get("description", ""))
    m = _UNIT.search(desc)
    unit = m.group(1).strip() if m else ""
    return "" if unit in ("-", "1") else unit


def _check(reader: RunLogReader, path: Path, flag: str, text: str) -> tuple[str, str]:
    msg, sig = split_name(text, flag)
    topics = reader.topics()
    if not topics.get(f"/can/{msg}"):
        have = sorted(t[len("/can/"):] for t, n in topics.items() if t.startswith("/can/") and t != "/can/frames" and n)
        raise InputError(f"no message {msg} in the log", file=str(path), key=flag,
                         expected="one of its decoded messages: " + (", ".join(have) or "none (no DBC-decoded frames)"))
    names = _signal_names(reader, msg)
    if names and sig not in names:
        raise InputError(f"message {msg} has no signal {sig}", file=str(path), key=flag,
                         expected="one of " + ", ".join(names))
    return msg, sig


def read_signals(path: Path, wanted: Iterable[tuple[str, str]]) -> dict[str, Signal]:
    """(flag, 'MSG.SIGNAL') pairs -> {'MSG.SIGNAL': Signal}, read in one pass over the log."""
    path = Path(path)
    with RunLogReader(path) as reader:
        pairs = [(flag, text, *_check(reader, path, flag, text)) for flag, text in wanted]
        origin = _origin(reader)
        topics = {f"/can/{msg}" for _f, _t, msg, _s in pairs}
        values: dict[str, tuple[list[int], list[float]]] = {text: ([], []) for _f, text, _m, _s in pairs}
        by_topic: dict[str, list[tuple[str, str, str]]] = {}
        for flag, text, msg, sig in pairs:
            by_topic.setdefault(f"/can/{msg}", []).append((flag, text, sig))
        for topic, log_time, obj in reader.iter_json_topics(topics):
            for flag, text, sig in by_topic[topic]:
                v = obj.get(sig)
                if isinstance(v, (int, float)) and not isinstance(v, bool):
                    ts, ys = values[text]
                    ts.append(log_time)
                    ys.append(float(v))
        units = {text: _unit(reader, msg, sig) for _f, text, msg, sig in pairs}
    out = {}
    for flag, text, _msg, _sig in pairs:
        ts, ys = values[text]
        if not ts:
            raise InputError(f"the log has no value of {text}", file=str(path), key=flag,
                             expected="a signal the log's frames carry")
        t = np.asarray(ts, dtype=np.int64)
        last = np.r_[np.diff(t) > 0, True]  # of equal stamps, the later value
        out[text] = Signal(text, (t[last] - origin) / 1e9, np.asarray(ys)[last], units[text])
    return out


def need_samples(sig: Signal, count: int, path: Path, flag: str, what: str) -> None:
    """InputError unless `sig` has at least `count` samples (in its window)."""
    if len(sig.t) < count:
        raise InputError(f"{len(sig.t)} samples of {sig.name} in the window are too few for {what}",
                         file=str(path), key=flag, expected=f"at least {count}: a longer log or a wider --from/--to")


def need_motion(sig: Signal, path: Path, flag: str) -> None:
    """InputError if `sig` never moves in its window: a constant input excites nothing to identify."""
    if len(sig.y) and float(np.ptp(sig.y)) == 0.0:
        raise InputError(f"{sig.name} never moves in the window (always {sig.y[0]:g} {sig.unit}): nothing to identify",
                         file=str(path), key=flag, expected="an input that changes: a step, steps, a sine")


__all__ = ["Signal", "split_name", "read_signals", "need_samples", "need_motion"]
