"""Time series out of a run log, on the run's time axis: seconds from the run start.

Everything is read from the log itself. Which DBC message and signal carries a
quantity comes from the role map: the bench's defaults (`hil.can.roles`) with the
`[roles.*]` tables of the profile attached to the log over them, so a foreign ECU's
log reads as well as the bench's own. Topics are `/can/<MessageName>`; units and enum
labels come from each channel's JSON schema, where the writer put the DBC's.

Time: t = 0 is the run start (the bench's `run_start`). It is found from the ECU state
events, which carry both the frame's log time and its run time (exact in real time and
in lockstep, where frames carry simulated time); else from the `run_start` event's
`t0`; else the first message of the log. Messages before the run start (the
processes starting up) are left out.

Quantities (`RunData.series`, each a `Series`): angle (the tracked shaft/motor angle,
PLANT_Sensors), current (PLANT_Sensors), duty (ECU_MotorCommand), force
(PLANT_ClampForce), speed (plant truth; else the ECU's speed estimate), torque (a
wedge brake: clamp force x the metadata value `torque_per_newton_m`, 2·mu·R_eff).
Targets (`RunData.targets`, by quantity angle / force / torque): the Target signal of
the brake requests while their Mode is APPLY or HOLD and their TargetType is of that
quantity, NaN otherwise. ECU states (`RunData.states`): spans from the `ecu_state`
events, else from the ECU_Status frames. Injected faults (`RunData.faults`): their active intervals
from the `fault` / `fault_end` events (hil.report.marks).
"""

from __future__ import annotations

import json
import math
import re
import tomllib
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hil.can.roles import DEFAULT_ROLES
from hil.log.reader import RunLogReader
from hil.plant.fixewb import FixewbParams
from hil.report.marks import FaultSpan, fault_spans
from hil.sections import CONTROLLER_LABELS
from hil.units import UnitError, parse_quantity

EVENTS_TOPIC = "/bench/events"
VERDICT_TOPIC = "/bench/verdict"
MESSAGE_TOPIC_PREFIX = "/can/"
#: alias topics the bench writes for these roles (the same payload as /can/<Message>)
ROLE_ALIASES = {"truth": "/plant/truth", "internals": "/ecu/internals"}

#: quantity -> (role, field) it is read from, in order of preference
QUANTITIES: dict[str, tuple[tuple[str, str], ...]] = {
    "angle": (("sensors", "angle"),),
    "current": (("sensors", "current"),),
    "duty": (("command", "duty"),),
    "force": (("force", "force"),),
    "speed": (("truth", "speed"), ("internals", "speed")),
}
#: request TargetType label -> the quantity the target is of
TARGET_QUANTITY = {"MOTOR_ANGLE": "angle", "SHAFT_ANGLE": "angle", "CLAMP_FORCE": "force",
                   "BRAKE_TORQUE": "torque"}
#: request Mode labels under which the Target is a set-point to track
TRACKING_MODES = ("APPLY", "HOLD")
#: the DBC's controller labels -> the profile's names (smc, bangbang, np, ...)
CONTROLLER_NAMES = {label: name for name, label in CONTROLLER_LABELS.items()}
#: how the figures name the controllers (the papers' legends)
CONTROLLER_DISPLAY = {"smc": "SMC", "bangbang": "Bang-bang", "np": "NP", "cascade": "Cascade PID",
                      "position": "Position PID", "relay": "Relay"}

_EPOCH_S = 1e8  # a "t" beyond this is an epoch time, not seconds into a run
_UNIT = re.compile(r"(?:^|;\s*)unit:\s*([^;]*)")
_LABELS = re.compile(r"(?:^|;\s*)labels:\s*([^;]*)")


@dataclass(frozen=True)
class Series:
    """One quantity over time: t in s from the run start, y in `unit`; same length, t ascending."""

    name: str
    label: str
    unit: str
    t: np.ndarray
    y: np.ndarray
    source: str = ""  # topic.signal it came from

    def __post_init__(self) -> None:
        if len(self.t) != len(self.y):
            raise ValueError(f"series {self.name}: {len(self.t)} times but {len(self.y)} values")

    def __len__(self) -> int:
        return len(self.t)

    def final(self) -> float:
        """The last finite value (NaN if there is none)."""
        finite = np.flatnonzero(np.isfinite(self.y))
        return float(self.y[finite[-1]]) if finite.size else math.nan


@dataclass(frozen=True)
class StateSpan:
    state: str
    start: float  # s from the run start
    end: float


@dataclass(frozen=True)
class Channel:
    """Where a role field is in the log: the topic, the signal, the factor into the bench's unit."""

    topic: str
    signal: str
    scale: float = 1.0


@dataclass
class RunData:
    """What a run log holds for a report."""

    path: Path
    complete: bool
    problems: list[str]
    metadata: dict[str, str]  # the `hil` record
    profile: str
    actuator: str
    mode: str  # realtime | lockstep | imported (`hil import`: a log from outside the bench) | ""
    controller: str | None  # the profile's name for it (smc, bangbang, ...), None if unknown
    verdict: dict[str, Any] | None
    t0_ns: int
    end_s: float  # last message, s from the run start
    series: dict[str, Series] = field(default_factory=dict)
    targets: dict[str, Series] = field(default_factory=dict)
    states: list[StateSpan] = field(default_factory=list)
    requests: list[dict[str, Any]] = field(default_factory=list)  # request events, "t" in run time
    faults: list[FaultSpan] = field(default_factory=list)  # the injected faults while active (hil.report.marks)
    torque_per_newton: float | None = None
    notes: list[str] = field(default_factory=list)  # what could not be drawn, and why

    @property
    def imported(self) -> bool:
        """A log `hil import` made of another tool's: no run of the bench, so no verdict by nature."""
        return self.mode == "imported"

    @property
    def outcome(self) -> str:
        if self.verdict:
            return str(self.verdict.get("outcome", "?"))
        return "imported log: no verdict" if self.imported else "no verdict"

    @property
    def tracked(self) -> str | None:
        """The quantity the run's requests set a target for (the first with any), or None."""
        for q in ("torque", "force", "angle"):
            if q in self.targets:
                return q
        return None

    def metric(self, name: str) -> tuple[float | None, str]:
        """(value, unit) of a metric in the verdict record, (None, "") if absent or not finite."""
        for m in (self.verdict or {}).get("metrics") or []:
            if isinstance(m, dict) and m.get("name") == name:
                v = m.get("value")
                return (float(v) if isinstance(v, (int, float)) and math.isfinite(v) else None), str(m.get("unit", ""))
        return None, ""


# -- schema helpers ---------------------------------------------------------------------
def signal_unit(schema: Mapping[str, Any] | None, signal: str) -> str:
    """The unit the schema's description gives a signal ("" for none or "-")."""
    m = _UNIT.search(_description(schema, signal))
    unit = m.group(1).strip() if m else ""
    return "" if unit == "-" else unit


def signal_labels(schema: Mapping[str, Any] | None, signal: str) -> dict[int, str]:
    """The enum labels of a signal from its schema description: {0: "OFF", 1: "APPLY", ...}."""
    m = _LABELS.search(_description(schema, signal))
    out: dict[int, str] = {}
    if m:
        for item in m.group(1).split(","):
            value, sep, label = item.strip().partition("=")
            if sep:
                try:
                    out[int(value)] = label.strip()
                except ValueError:
                    continue
    return out


def _description(schema: Mapping[str, Any] | None, signal: str) -> str:
    try:
        text = schema["properties"][signal]["description"]  # type: ignore[index]
    except (KeyError, TypeError):
        return ""
    return text if isinstance(text, str) else ""


# -- the role map of a log ------------------------------------------------------------------
def profile_text(attachments: Iterable[tuple[str, str, bytes]]) -> str | None:
    """The profile the run was made from (the log's TOML attachment), or None."""
    for name, media_type, data in attachments:
        if media_type == "application/toml" or name.endswith(".toml"):
            try:
                return data.decode("utf-8")
            except UnicodeDecodeError:
                return None
    return None


def role_channels(text: str | None, topics: Iterable[str]) -> dict[str, dict[str, Channel]]:
    """role -> field -> Channel, from the default role map with the profile's [roles.*] over it.

    A role whose message has no topic in the log is left out. The alias topic of a role
    (/plant/truth, /ecu/internals) is used where the log has it.
    """
    roles: dict[str, tuple[str, dict[str, str], dict[str, float]]] = {
        name: (r.message, dict(r.signals), dict(r.scale)) for name, r in DEFAULT_ROLES.items()}
    table: Any = {}
    if text:
        try:
            table = tomllib.loads(text).get("roles", {})
        except tomllib.TOMLDecodeError:
            table = {}
    for name, spec in (table.items() if isinstance(table, dict) else ()):
        if name not in roles or not isinstance(spec, dict):
            continue
        message, signals, _ = roles[name]
        new_message = spec.get("message", message)
        if not isinstance(new_message, str):
            continue
        sigs = dict(signals) if new_message == message else {}
        for f, s in (spec.get("signals") or {}).items():
            if isinstance(s, str):
                sigs[f] = s
        scale = {f: float(k) for f, k in (spec.get("scale") or {}).items()
                 if isinstance(k, (int, float)) and not isinstance(k, bool) and k}
        roles[name] = (new_message, sigs, scale)
    have = set(topics)
    out: dict[str, dict[str, Channel]] = {}
    for name, (message, signals, scale) in roles.items():
        topic = ROLE_ALIASES.get(name)
        if topic not in have:
            topic = MESSAGE_TOPIC_PREFIX + message
        if topic not in have:
            continue
        out[name] = {f: Channel(topic, s, scale.get(f, 1.0)) for f, s in signals.items()}
    return out


# -- reading -----------------------------------------------------------------------------
def read_signals(reader: RunLogReader, topic: str, signals: Sequence[str], t0_ns: int,
                 ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """(t, {signal: values}) of `topic`'s messages from t0_ns on, in one pass over the topic.

    t in s from t0_ns; a signal a message lacks (or that is not a number) is NaN there.
    """
    times: list[int] = []
    columns: dict[str, list[float]] = {s: [] for s in signals}
    for log_time, obj in reader.iter_json(topic):
        if log_time < t0_ns:
            continue
        times.append(log_time - t0_ns)
        for s, col in columns.items():
            v = obj.get(s)
            col.append(float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else math.nan)
    t = np.asarray(times, dtype=float) / 1e9
    return t, {s: np.asarray(col, dtype=float) for s, col in columns.items()}


def run_start_ns(events: Sequence[tuple[int, dict[str, Any]]], first_message_ns: int) -> int:
    """The log time (ns) of the run start; see the module docstring for how it is found."""
    for log_time, ev in events:
        t = ev.get("t")
        if ev.get("kind") == "ecu_state" and _run_time(t):
            return log_time - round(t * 1e9)
    for _, ev in events:
        t0 = ev.get("t0")
        if ev.get("kind") == "run_start" and isinstance(t0, (int, float)) and math.isfinite(t0) and t0 > 0:
            return round(t0 * 1e9)
    return first_message_ns


def _run_time(t: Any) -> bool:
    return isinstance(t, (int, float)) and not isinstance(t, bool) and math.isfinite(t) and abs(t) < _EPOCH_S


def event_time(log_time: int, event: Mapping[str, Any], t0_ns: int) -> float:
    """An event's time in s from the run start: its own run-time "t" if it has one, else its log time."""
    t = event.get("t")
    return float(t) if _run_time(t) else (log_time - t0_ns) / 1e9


def target_series(t: np.ndarray, mode: np.ndarray, target_type: np.ndarray, target: np.ndarray,
                  mode_labels: Mapping[int, str], type_labels: Mapping[int, str], *, source: str = "",
                  units: Mapping[str, str] | None = None) -> dict[str, Series]:
    """The request frames' set-points by quantity (angle / force / torque).

    A frame's Target counts for the quantity of its TargetType while its Mode is APPLY or
    HOLD; elsewhere the quantity's target is NaN (no set-point: off, release, another type).
    Only quantities with at least one set-point are returned.
    """
    units = {"angle": "rad", "force": "N", "torque": "Nm", **(units or {})}
    tracking = np.array([mode_labels.get(int(m), "") in TRACKING_MODES if math.isfinite(m) else False
                         for m in mode], dtype=bool)
    quantity = np.array([TARGET_QUANTITY.get(type_labels.get(int(v), ""), "") if math.isfinite(v) else ""
                         for v in target_type], dtype=object)
    out: dict[str, Series] = {}
    for q in ("angle", "force", "torque"):
        on = tracking & (quantity == q)
        if not on.any():
            continue
        y = np.where(on, target, np.nan)
        out[q] = Series(f"{q}_target", f"{q} target", units[q], t, y, source)
    return out


def torque_series(force: Series, torque_per_newton: float) -> Series:
    """Brake torque of a wedge brake from its clamp force: Tb = Fc x 2·mu·R_eff (N·m)."""
    return Series("torque", "brake torque", "Nm", force.t, force.y * torque_per_newton,
                  f"{force.source} x {torque_per_newton:g} m")


def held(series: Series, t: np.ndarray) -> np.ndarray:
    """The series' values at times t, each the latest sample at or before it (zero-order hold, as a
    set-point holds between request frames); NaN before the first sample."""
    idx = np.searchsorted(series.t, t, side="right") - 1
    out = np.full(len(t), np.nan)
    ok = idx >= 0
    out[ok] = series.y[idx[ok]]
    return out


def tracking_error(measured: Series, target: Series) -> Series:
    """measured - target at the measured samples (target held between its frames); NaN without a target.

    The sign is the paper's final-angle error: positive = beyond the target (overshoot).
    """
    y = measured.y - held(target, measured.t)
    return Series(f"{measured.name}_error", f"{measured.label} - target", measured.unit, measured.t, y,
                  f"{measured.source} - {target.source}")


def final_segment(target: Series) -> tuple[float, float, float] | None:
    """(value, start, end) of the target's last constant run of finite values, or None if it has none.

    A set-point step: the figures zoom on it as the paper's Fig. 6(b) does.
    """
    finite = np.flatnonzero(np.isfinite(target.y))
    if finite.size == 0:
        return None
    last = finite[-1]
    value = target.y[last]
    i = last
    while i > 0 and target.y[i - 1] == value:
        i -= 1
    return float(value), float(target.t[i]), float(target.t[last])


def state_spans(changes: Sequence[tuple[float, str]], end_s: float) -> list[StateSpan]:
    """Spans of the ECU's states from its (time, state) changes, each until the next, the last until end_s.

    Repeated states are merged; a change after end_s is dropped; spans before the run start are cut at 0.
    """
    spans: list[StateSpan] = []
    ordered = sorted(changes, key=lambda c: c[0])
    for i, (t, state) in enumerate(ordered):
        if t >= end_s:
            break
        nxt = ordered[i + 1][0] if i + 1 < len(ordered) else end_s
        start, stop = max(t, 0.0), min(nxt, end_s)
        if stop <= 0.0:
            continue
        if spans and spans[-1].state == state:
            spans[-1] = StateSpan(state, spans[-1].start, stop)
        else:
            spans.append(StateSpan(state, start, stop))
    return spans


def state_changes_from_frames(t: np.ndarray, state: np.ndarray, labels: Mapping[int, str]) -> list[tuple[float, str]]:
    """(time, state label) where the ECU_Status State signal changes (the first frame counts as a change)."""
    out: list[tuple[float, str]] = []
    last = None
    for ti, v in zip(t, state):
        if not math.isfinite(v):
            continue
        label = labels.get(int(v), str(int(v)))
        if label != last:
            out.append((float(ti), label))
            last = label
    return out


def controller_of(active: tuple[np.ndarray, np.ndarray] | None, active_labels: Mapping[int, str],
                  requests: Sequence[Mapping[str, Any]], overrides: Sequence[str], text: str | None) -> str | None:
    """Which controller ran, by the profile's name for it (smc, bangbang, np, ...).

    First what the ECU reported (ECU_Status ActiveController, the most frequent value other
    than NONE); else a controller named by the requests; else an `ecu.controller=` override;
    else the profile's [ecu] controller. None if none of these says.
    """
    if active is not None:
        values = active[1][np.isfinite(active[1])].astype(int)
        counts: dict[str, int] = {}
        for v in values:
            label = active_labels.get(int(v), "")
            if label and label != "NONE":
                counts[label] = counts.get(label, 0) + 1
        if counts:
            label = max(counts, key=lambda k: counts[k])
            return CONTROLLER_NAMES.get(label, label.lower())
    for r in requests:
        c = r.get("controller")
        if isinstance(c, str) and c:
            return c
    for item in overrides:
        key, sep, value = str(item).partition("=")
        if sep and key.strip() == "ecu.controller":
            return value.strip().strip("'\"")
    if text:
        try:
            ecu = tomllib.loads(text).get("ecu", {})
        except tomllib.TOMLDecodeError:
            ecu = {}
        if isinstance(ecu, dict):
            c = ecu.get("controller", "smc")  # the profile loader's default
            if isinstance(c, str) and c:
                return c
    return None


def controller_display(name: str | None) -> str:
    return CONTROLLER_DISPLAY.get(name or "", name or "controller ?")


# -- a whole run ---------------------------------------------------------------------------
def _labels_for(actuator: str) -> dict[str, str]:
    angle = "drive-shaft angle" if actuator == "fixewb" else "motor angle"
    return {"angle": angle, "current": "motor current", "duty": "duty cycle", "force": "clamp force",
            "speed": "motor speed"}


def load_run(path: str | Path, *, series: bool = True) -> RunData:
    """Read a run log for a report. series=False reads all but the measured series (the records,
    the states, the targets: what a suite's table and plan need), which is faster.

    A log that is not MCAP or not readable at all raises LogError (exit 2); a truncated
    one gives what could be read, its `problems` saying what was missing.
    """
    with RunLogReader(path) as reader:
        topics = reader.topics()
        meta = dict(reader.metadata.get("hil", {}))
        events = list(reader.iter_json(EVENTS_TOPIC))
        verdict = None
        for _, obj in reader.iter_json(VERDICT_TOPIC):
            verdict = obj  # the last one counts
        first, last = reader.time_range()
        t0 = run_start_ns(events, first)
        text = profile_text(reader.attachments)
        channels = role_channels(text, topics)
        overrides = _overrides(meta)
        actuator = meta.get("actuator", "")
        requests = [{**ev, "t": event_time(lt, ev, t0)} for lt, ev in events if ev.get("kind") == "request"]
        run = RunData(path=Path(path), complete=reader.complete, problems=[], metadata=meta,
                      profile=meta.get("profile") or reader.profile or Path(path).stem, actuator=actuator,
                      mode=meta.get("mode", ""), controller=None, verdict=verdict, t0_ns=t0,
                      end_s=max(0.0, (last - t0) / 1e9), requests=requests)
        tpn = meta.get("torque_per_newton_m")
        if tpn is not None:
            try:
                run.torque_per_newton = float(tpn)
            except ValueError:
                run.notes.append(f"metadata torque_per_newton_m {tpn!r} is not a number; no brake torque")

        status = channels.get("status", {})
        active = None
        active_labels: dict[int, str] = {}
        state_frames = None
        if "active_controller" in status or "state" in status:
            topic = (status.get("active_controller") or status["state"]).topic
            wanted = [c.signal for f, c in status.items() if f in ("active_controller", "state")]
            t, cols = read_signals(reader, topic, wanted, t0)
            schema = reader.schema(topic)
            if "active_controller" in status:
                sig = status["active_controller"].signal
                active, active_labels = (t, cols[sig]), signal_labels(schema, sig)
            if "state" in status:
                sig = status["state"].signal
                state_frames = (t, cols[sig], signal_labels(schema, sig))
        run.controller = controller_of(active, active_labels, requests, overrides, text)

        changes = [(event_time(lt, ev, t0), str(ev.get("state"))) for lt, ev in events
                   if ev.get("kind") == "ecu_state" and ev.get("state") is not None]
        if not changes and state_frames is not None:
            changes = state_changes_from_frames(*state_frames)
        run.states = state_spans(changes, run.end_s)
        run.faults = fault_spans([(event_time(lt, ev, t0), ev) for lt, ev in events], run.end_s)

        _read_targets(reader, run, channels)
        if series:
            _read_series(reader, run, channels)
        run.problems = list(reader.problems)
    return run


def _read_targets(reader: RunLogReader, run: RunData, channels: Mapping[str, Mapping[str, Channel]]) -> None:
    req = channels.get("request", {})
    if "mode" not in req or "target" not in req:
        return
    topic = req["target"].topic
    sigs = [req["mode"].signal, req["target"].signal]
    if "target_type" in req:
        sigs.append(req["target_type"].signal)
    t, cols = read_signals(reader, topic, sigs, run.t0_ns)
    schema = reader.schema(topic)
    ttype = cols[req["target_type"].signal] if "target_type" in req else np.zeros_like(t)
    type_labels = signal_labels(schema, req["target_type"].signal) if "target_type" in req else {0: "MOTOR_ANGLE"}
    run.targets = target_series(t, cols[req["mode"].signal], ttype, cols[req["target"].signal] * req["target"].scale,
                                signal_labels(schema, req["mode"].signal), type_labels,
                                source=f"{topic}.{req['target'].signal}")


def _read_series(reader: RunLogReader, run: RunData, channels: Mapping[str, Mapping[str, Channel]]) -> None:
    labels = _labels_for(run.actuator)
    by_topic: dict[str, list[tuple[str, Channel]]] = {}
    for q, options in QUANTITIES.items():
        for role, f in options:
            ch = channels.get(role, {}).get(f)
            if ch is not None:
                by_topic.setdefault(ch.topic, []).append((q, ch))
                break
    for topic, wanted in by_topic.items():
        t, cols = read_signals(reader, topic, [ch.signal for _, ch in wanted], run.t0_ns)
        schema = reader.schema(topic)
        for q, ch in wanted:
            y = cols[ch.signal] * ch.scale
            unit = "%" if q == "duty" and ch.scale != 1.0 else signal_unit(schema, ch.signal)
            label = labels[q] + (" (ECU estimate)" if q == "speed" and topic.endswith(("internals", "Internals"))
                                 else "")
            if len(t):
                run.series[q] = Series(q, label, unit, t, y, f"{topic}.{ch.signal}")
    missing = [q for q in QUANTITIES if q not in run.series]
    if missing:
        run.notes.append(f"not in the log: {', '.join(missing)}")

    if run.torque_per_newton is None and run.actuator == "fixewb":
        run.torque_per_newton = fallback_torque_per_newton(profile_text(reader.attachments),
                                                           _overrides(run.metadata))
        if run.torque_per_newton is not None:
            run.notes.append(f"the log predates the metadata value torque_per_newton_m: brake torque from the "
                             f"profile's 2·mu·R_eff = {run.torque_per_newton:g} m")
    if "force" in run.series and run.torque_per_newton is not None:
        run.series["torque"] = torque_series(run.series["force"], run.torque_per_newton)
    elif "torque" in run.targets:
        run.notes.append("no brake torque: the log's metadata has no torque_per_newton_m; only its target is shown")


def fallback_torque_per_newton(text: str | None, overrides: Sequence[str]) -> float | None:
    """2·mu·R_eff of a wedge brake for a log without `torque_per_newton_m` (written before it was).

    The profile's [plant] pad_friction / effective_radius and `plant.` overrides over the
    model's defaults; None if the profile does not read.
    """
    plant: Any = {}
    if text:
        try:
            plant = tomllib.loads(text).get("plant", {})
        except tomllib.TOMLDecodeError:
            return None
    values: dict[str, Any] = dict(plant) if isinstance(plant, dict) else {}
    for item in overrides:
        key, sep, value = str(item).partition("=")
        if sep and key.strip().startswith("plant."):
            values[key.strip()[len("plant."):]] = value.strip().strip("'\"")
    changes: dict[str, float] = {}
    try:
        if "pad_friction" in values:
            changes["pad_friction"] = float(values["pad_friction"])
        if "effective_radius" in values:
            v = values["effective_radius"]
            changes["effective_radius"] = parse_quantity(v, "length") if isinstance(v, str) else float(v)
        return FixewbParams(**changes).brake_torque_per_newton
    except (UnitError, ValueError, TypeError):
        return None


def _overrides(meta: Mapping[str, str]) -> list[str]:
    try:
        items = json.loads(meta.get("overrides", "[]"))
    except ValueError:
        return []
    return [str(i) for i in items] if isinstance(items, list) else []


__all__ = ["Series", "StateSpan", "RunData", "Channel", "load_run", "read_signals", "run_start_ns", "event_time",
           "target_series", "torque_series", "held", "tracking_error", "final_segment", "state_spans", "state_changes_from_frames", "controller_of",
           "controller_display", "role_channels", "profile_text", "signal_unit", "signal_labels"]
