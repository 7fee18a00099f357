"""The bench's brake requests in real time: every 10 ms on an absolute grid, and at once on a change.

`RequestLoop` keeps its deadlines on `hil.clock.PeriodicClock` (t0 + k * period), so the requests do
not drift however long each turn takes, and a stall is caught up with one request, not a burst
(the deadlines it slept through are skipped).
Between deadlines it polls every `poll` s: a request that changes is sent then, not at the next
deadline, and the runner's `watch` sees the run (faults, children, silence) at that rate. The
clock and the sleep are injectable: the tests drive it on a fake clock.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterable

from hil.clock import PeriodicClock
from hil.lockstep import OFF_STEP, REQUEST_PERIOD
from hil.sections import RequestStep

#: how often the loop looks at the run between two periodic requests
POLL = 0.002  # s


class _Ended(Exception):
    """Raised out of the clock's wait when the run must end (its reason in args[0], None at the end)."""


class RequestSchedule:
    """The profile's request steps in run time: OFF until the first, then each from its `at` on."""

    def __init__(self, steps: Iterable[RequestStep]):
        self._steps = list(steps)  # in the order of their `at`, as the profile loader keeps them
        self.current: RequestStep = OFF_STEP

    def advance(self, t: float) -> bool:
        """Take the steps due at run time t; True if the request in force changed."""
        changed = False
        while self._steps and self._steps[0].at <= t:
            self.current = self._steps.pop(0)
            changed = True
        return changed


class RequestLoop:
    """Sends the request in force through send(t, step, changed) until the run's end or watch's reason."""

    def __init__(self, steps: Iterable[RequestStep], duration: float,
                 send: Callable[[float, RequestStep, bool], None], *, period: float = REQUEST_PERIOD,
                 poll: float = POLL, clock: Callable[[], float] = time.time,
                 sleep: Callable[[float], None] = time.sleep):
        self.schedule = RequestSchedule(steps)
        self.duration = duration
        self._send = send
        self._poll = poll
        self._sleep = sleep
        self._clock = PeriodicClock(period, spin=0.0, clock=clock)
        #: run time 0 on the clock (the wall clock by default: the run's time base)
        self.t0 = self._clock.t0
        self._watch: Callable[[float], str | None] = lambda t: None
        self._last_sent = -math.inf  # run time of the latest request sent

    def now(self) -> float:
        """Run time: seconds since t0."""
        return self._clock.now() - self.t0

    def run(self, watch: Callable[[float], str | None]) -> str | None:
        """Until the duration has passed (None) or watch(t), called every poll, returns why the run must end."""
        self._watch = watch
        try:
            self._turn(periodic=True)
            while True:
                self._clock.wait(self._between)
                self._turn(periodic=True)
        except _Ended as end:
            return end.args[0]

    def _turn(self, periodic: bool) -> None:
        t = self.now()
        if t >= self.duration:
            raise _Ended(None)
        why = self._watch(t)
        if why is not None:
            raise _Ended(why)
        changed = self.schedule.advance(t)
        # a deadline that a late request already covered (the stall that made it late) sends none
        if changed or (periodic and self._last_sent < self._clock.deadline - self.t0):
            self._send(t, self.schedule.current, changed)
            self._last_sent = t

    def _between(self, timeout: float) -> None:
        """The clock's wait between deadlines: a look at the run every poll, a change sent at once."""
        self._sleep(min(timeout, self._poll))
        self._turn(periodic=False)


__all__ = ["POLL", "RequestLoop", "RequestSchedule"]
