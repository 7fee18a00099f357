"""What the bench keeps of a run in memory to judge it: time series per role.

The logger thread feeds every frame it sees to `RunRecord.add()`; the metrics
are computed from it once the run has stopped. Times are bus timestamps in
seconds relative to the run's start (t0).
"""

from __future__ import annotations

from collections import Counter, defaultdict
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from hil.can.busload import frame_bits
from hil.can.codec import DecodedFrame
from hil.can.e2e import E2EReceiver


@dataclass
class Series:
    t: list[float] = field(default_factory=list)
    values: dict[str, list[float]] = field(default_factory=lambda: defaultdict(list))

    def append(self, t: float, vals: dict[str, float]) -> None:
        self.t.append(t)
        for k, v in vals.items():
            self.values[k].append(v)

    def arrays(self, *names: str) -> tuple[np.ndarray, ...]:
        t = np.asarray(self.t, dtype=float)
        return (t,) + tuple(np.asarray(self.values.get(n, []), dtype=float) for n in names)

    def __len__(self) -> int:
        return len(self.t)


class RunRecord:
    """Frames of one run, by role, plus counts, bits on the wire and the bench's own E2E checks."""

    def __init__(self, e2e_timeouts: dict[str, float] | None = None,
                 diag_frames: Mapping[tuple[int, bool], str] | None = None):
        """diag_frames: the (ID, 29-bit) of the run's UDS frames (DiagSection.frames): counted as diagnostics."""
        self.t0: float | None = None
        self.series: dict[str, Series] = defaultdict(Series)
        self.frame_counts: Counter[str] = Counter()
        # (relative time, frame) of every frame, for the load over a window; the bits on the wire are
        # counted when asked, not on the logger's path (exact stuffing costs ~50 us a frame)
        self._wire_t: list[float] = []
        self._wire: list[tuple[int, bytes, bool]] = []
        self.unknown_frames = 0
        self.undecodable_frames = 0
        self._diag_ids = frozenset(diag_frames or ())
        self.diag_frames = 0  # the bench's own UDS exchange (the DTC read), no DBC message and not unknown
        self.first_time: float | None = None
        self.last_time: float | None = None
        self._e2e: dict[str, E2EReceiver] = {}
        self._e2e_timeouts = e2e_timeouts or {}
        self.requests: list[tuple[float, dict]] = []  # (t_rel, request fields) as sent
        self.events: list[tuple[float, str, dict]] = []

    def rel(self, timestamp: float) -> float:
        return timestamp - (self.t0 if self.t0 is not None else 0.0)

    def add(self, timestamp: float, arbitration_id: int, data: bytes, is_extended: bool,
            name: str | None, decoded: DecodedFrame | None) -> None:
        if self.first_time is None:
            self.first_time = timestamp
        self.last_time = timestamp
        self._wire_t.append(self.rel(timestamp))
        self._wire.append((arbitration_id, data, is_extended))
        if name is None:
            if (arbitration_id, bool(is_extended)) in self._diag_ids:
                self.diag_frames += 1
            else:
                self.unknown_frames += 1
            return
        self.frame_counts[name] += 1
        if decoded is None:
            self.undecodable_frames += 1
            return
        if decoded.counter is not None:
            rx = self._e2e.get(decoded.role)
            if rx is None:
                rx = self._e2e[decoded.role] = E2EReceiver(decoded.role, self._e2e_timeouts.get(decoded.role, 1.0))
            if not rx.check(decoded.counter, decoded.crc_ok, timestamp).accepted:
                return
        self.series[decoded.role].append(self.rel(timestamp), decoded.values)

    @property
    def bits(self) -> int:
        return sum(frame_bits(*f) for f in self._wire)

    def bits_between(self, start: float, end: float) -> int:
        cache: dict[tuple[int, bytes, bool], int] = {}
        total = 0
        for t, f in zip(self._wire_t, self._wire):
            if start <= t <= end:
                n = cache.get(f)
                if n is None:
                    n = cache[f] = frame_bits(*f)
                total += n
        return total

    def e2e_counters(self) -> dict[str, dict[str, int]]:
        return {role: vars(rx.counters).copy() for role, rx in self._e2e.items()}

    @property
    def e2e_rejected(self) -> int:
        return sum(rx.counters.rejected for rx in self._e2e.values())
