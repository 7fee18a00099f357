"""The plant's real-time clock with an injected clock: absolute deadlines, catch-up and its cap."""

from __future__ import annotations

import pytest

from hil.clock import PeriodicClock


class FakeTime:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def test_deadlines_are_absolute_and_a_stall_is_caught_up_to_the_cap():
    now = FakeTime()
    clock = PeriodicClock(1e-3, clock=now, max_catch_up=5)
    polls = []

    def poll(timeout):  # waiting moves time on by what was asked (a bus receive that times out)
        polls.append(timeout)
        now.t += max(timeout, 1e-6)

    assert clock.wait(poll) == 1
    assert now.t == pytest.approx(1e-3, abs=2e-6)
    now.t += 3.5e-3  # woken 2.5 ms past the next deadline: 2 periods missed, all caught up
    assert clock.wait(poll) == 3
    assert clock.deadline == pytest.approx(4e-3)
    now.t += 20e-3  # woken 19.5 ms late: 19 missed, capped at 5 steps, 15 dropped from simulated time
    assert clock.wait(poll) == 5
    st = clock.stats()
    assert st["missed_cycles"] == 2 + 19 and st["dropped_periods"] == 15
    assert st["worst_wake_s"] == pytest.approx(19.5e-3, abs=1e-5)
    assert clock.wait(poll) == 1  # back on the grid, no drift
    assert now.t == pytest.approx(clock.deadline, abs=2e-6)
