"""The bench's real-time request loop on a fake clock: an absolute 10 ms grid, changes at once, no drift."""

from __future__ import annotations

import pytest

from hil.bench.requests import RequestLoop, RequestSchedule
from hil.profile import RequestStep

APPLY = RequestStep(at=0.105, mode="apply", target=492.0)
RELEASE = RequestStep(at=0.3, mode="release")


class FakeTime:
    """A clock that moves only when the loop sleeps (or a test moves it)."""

    def __init__(self, t: float = 1000.0):
        self.t = t
        self.sleeps: list[float] = []

    def __call__(self) -> float:
        return self.t

    def sleep(self, s: float) -> None:
        self.sleeps.append(s)
        self.t += max(s, 1e-6)


def make_loop(now: FakeTime, steps=(APPLY, RELEASE), duration=0.5, cost=0.0):
    sent: list[tuple[float, str, bool]] = []

    def send(t, step, changed):
        sent.append((t, step.mode, changed))
        now.t += cost  # the time sending takes: it must not push the grid on

    return RequestLoop(steps, duration, send, clock=now, sleep=now.sleep), sent


def test_the_schedule_is_off_until_the_first_step_and_changes_once_per_step():
    s = RequestSchedule([APPLY, RELEASE])
    assert s.current.mode == "off" and not s.advance(0.1)
    assert s.advance(0.105) and s.current is APPLY
    assert not s.advance(0.2)
    assert s.advance(1.0) and s.current is RELEASE


def test_requests_are_sent_on_the_10_ms_grid_and_at_once_on_a_change():
    now = FakeTime()
    loop, sent = make_loop(now)
    assert loop.run(lambda t: None) is None
    periodic = [t for t, _mode, changed in sent if not changed]
    assert periodic[0] == pytest.approx(0.0)
    for k, t in enumerate(periodic):  # every deadline k * 10 ms, each sent on (or just after) it
        assert t == pytest.approx(0.01 * k if t < 0.105 else t, abs=1e-6)
    grid = [round(t / 0.01) for t in periodic]
    assert grid == sorted(set(grid)) and grid[-1] == 49  # one per period up to the end, none twice
    changes = [(t, mode) for t, mode, changed in sent if changed]
    assert [m for _t, m in changes] == ["apply", "release"]
    # a change is sent within one poll (2 ms) of its time, not at the next 10 ms deadline
    assert 0.105 <= changes[0][0] < 0.105 + 0.0021
    assert 0.3 <= changes[1][0] < 0.3 + 0.0021
    assert max(now.sleeps) <= 0.002 + 1e-12


def test_the_grid_does_not_drift_when_each_send_takes_time():
    now = FakeTime()
    loop, sent = make_loop(now, steps=(), duration=3.0, cost=0.0013)
    loop.run(lambda t: None)
    times = [t for t, *_ in sent]
    assert len(times) == 300  # 3 s at 10 ms: a relative "next = now + period" would lose ~35 of them
    assert times[-1] == pytest.approx(2.99, abs=1e-5)


def test_a_stall_is_caught_up_with_one_request_then_back_on_the_grid():
    now = FakeTime()
    stalled = []

    def watch(t):
        if 0.05 <= t and not stalled:  # the machine stalls the bench for 35 ms once
            stalled.append(t)
            now.t += 0.035
        return None

    loop, sent = make_loop(now, steps=(), duration=0.2)
    loop.run(watch)
    times = [round(t, 4) for t, *_ in sent]  # the fake sleep moves on by at least 1 us
    # the 50 ms request went out 35 ms late; the deadlines slept through send nothing; 90 ms is on time
    assert times[:9] == [0.0, 0.01, 0.02, 0.03, 0.04, 0.085, 0.09, 0.1, 0.11]
    assert times[-1] == 0.19 and len(times) == len(set(times))


def test_watch_ends_the_run_with_its_reason():
    now = FakeTime()
    loop, sent = make_loop(now)
    why = loop.run(lambda t: "the ECU died" if t >= 0.05 else None)
    assert why == "the ECU died"
    assert sent and sent[-1][0] < 0.05 and loop.now() == pytest.approx(0.05, abs=0.0021)
