"""The real-time clock of the process loops: absolute deadlines, sleep then spin.

`PeriodicClock` keeps deadlines on an absolute grid (t0 + k*period) so errors do
not accumulate; after a stall it catches up at most `max_catch_up` periods (the rest
are dropped and counted); `wait(poll)` sleeps in `poll(timeout)` (a bus receive, so frames
are handled while waiting) until `spin` seconds before the deadline and then
polls with timeout 0 until it passes (a spin of at most `spin`, 0.2 ms by default: a SCHED_FIFO loop
sleeps the rest of its period). Before it waits, the loop's slack goes to the garbage collector where a
real-time loop holds it (hil.rt.in_slack). Lateness statistics are kept per cycle.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from hil import rt


class PeriodicClock:
    def __init__(self, period: float, spin: float = 200e-6, clock: Callable[[], float] = time.perf_counter,
                 max_catch_up: int = 1_000_000):
        self.period = period
        self.spin = spin
        self._clock = clock
        self.t0 = clock()
        self.k = 0
        self.deadline = self.t0
        self.late: list[float] = []  # seconds past each deadline at wake-up
        self.missed = 0  # periods skipped because a wake-up came more than a period late
        self.worst_wake = 0.0  # the latest wake-up past its deadline [s], skipped periods included
        #: a late wake-up advances at most this many periods; the rest are dropped (simulated time
        #: falls behind the wall clock rather than the model running open loop through a stall)
        self.max_catch_up = max(1, int(max_catch_up))
        self.dropped = 0

    def reset_stats(self) -> None:
        """Start the lateness statistics afresh (e.g. once the loop is closed, after start-up)."""
        self.late = []
        self.missed = 0
        self.worst_wake = 0.0
        self.dropped = 0
        self._k_stats = self.k

    def now(self) -> float:
        return self._clock()

    def wait(self, poll: Callable[[float], None]) -> int:
        """Wait for the next deadline, calling poll(timeout) meanwhile; return periods elapsed (>= 1)."""
        self.k += 1
        self.deadline = self.t0 + self.k * self.period
        clock = self._clock
        rt.in_slack(self.deadline - clock())
        while True:
            remaining = self.deadline - clock()
            if remaining <= 0:
                break
            if remaining > self.spin:
                poll(remaining - self.spin)
            else:
                poll(0.0)
        now = clock()
        late = now - self.deadline
        if late > self.worst_wake:
            self.worst_wake = late
        steps = 1
        if late >= self.period:
            extra = int(late // self.period)
            self.missed += extra
            self.k += extra
            self.deadline = self.t0 + self.k * self.period
            late = now - self.deadline
            caught = min(extra, self.max_catch_up - 1)
            self.dropped += extra - caught
            steps += caught
        self.late.append(late)
        return steps

    def stats(self) -> dict[str, float]:
        a = np.asarray(self.late) if self.late else np.zeros(1)
        return {"cycles": float(self.k - getattr(self, "_k_stats", 0)), "late_p50_s": float(np.percentile(a, 50)),
                "late_p99_s": float(np.percentile(a, 99)), "late_p999_s": float(np.percentile(a, 99.9)),
                "late_max_s": float(a.max()), "missed_cycles": float(self.missed),
                "worst_wake_s": self.worst_wake, "dropped_periods": float(self.dropped)}
