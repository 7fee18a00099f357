"""What the figures mark on a run's time axis beside its data: the injected faults and the gaps in a series.

A figure must not draw a line straight across time without data (a sensor stream stopped by a
fault, a recovered log's lost chunk) as if the value had moved linearly: `gapped` breaks a
series with NaN where consecutive samples are further apart than a few of its typical
intervals. The faults a profile injected are in `/bench/events` (`fault` when one starts,
`fault_end` when it stops, both in run time); `fault_spans` turns them into intervals the
figures shade, so a fault run shows when its fault was active.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

#: a silence longer than this many typical sample intervals (the series' median) is a gap
GAP_INTERVALS = 5.0


@dataclass(frozen=True)
class FaultSpan:
    """One injected fault while it was active, in s from the run start."""

    label: str  # "stop of sensors"
    start: float
    end: float


def gapped(t: np.ndarray, y: np.ndarray, intervals: float = GAP_INTERVALS) -> tuple[np.ndarray, np.ndarray]:
    """(t, y) with a NaN sample in every gap (consecutive samples more than `intervals` typical intervals
    apart), so that a line stops at the last sample before it and starts again at the first after."""
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    if t.size < 3:
        return t, y
    dt = np.diff(t)
    typical = float(np.median(dt))
    if not typical > 0.0:
        return t, y
    gaps = np.flatnonzero(dt > intervals * typical)
    if gaps.size == 0:
        return t, y
    return (np.insert(t, gaps + 1, 0.5 * (t[gaps] + t[gaps + 1])), np.insert(y, gaps + 1, np.nan))


def fault_spans(events: Sequence[tuple[float, Mapping[str, Any]]], end_s: float) -> list[FaultSpan]:
    """The faults' active intervals from (run time, event) pairs: from its `fault` event to its `fault_end`
    (matched by index), else to its declared stop, else to end_s (a fault that lasts to the end)."""
    ends = {ev.get("index"): t for t, ev in events if ev.get("kind") == "fault_end"}
    out = []
    for t, ev in events:
        if ev.get("kind") != "fault":
            continue
        start = _number(ev.get("start"), t)
        end = ends.get(ev.get("index"))
        if end is None:
            end = _number(ev.get("stop"), end_s)
        what = str(ev.get("fault") or "fault")
        target = ev.get("target")
        out.append(FaultSpan(f"{what} of {target}" if target else what, start, max(start, min(end, end_s))))
    return out


def _number(v: Any, default: float) -> float:
    ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
    return float(v) if ok else float(default)


__all__ = ["FaultSpan", "GAP_INTERVALS", "fault_spans", "gapped"]
