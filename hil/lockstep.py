"""Lockstep mode: one frame period per exchange of frames, the same frames as in real time.

The bus is the only thing the bench, the plant and the ECU share, so the lockstep
protocol is an order of frames, not a clock. Tick k (simulated time k * frame_period):

    bench  BENCH_BrakeRequest          (only at the ticks `request_ticks` gives)
    plant  PLANT_Truth                 (every truth_period), PLANT_ClampForce, PLANT_Sensors
    ecu    ECU_Status, ECU_Internals   (every status_period), ECU_MotorCommand

- The plant steps its model one period with the command of tick k-1, waits for the
  request of tick k where one is due, then sends its frames; the sensor frame is its last.
- The ECU runs one control period per sensor frame, its clock is the count of sensor
  frames; it answers every sensor frame with exactly one command, its last frame.
- The bench sends the request of tick k once it has the command of tick k-1.
- After `ticks(profile)` ticks the plant stops sending: the bus goes quiet and the run is over.

Each sender waits for the frame before its turn, so the order is the same on every run
on any bus that delivers frames to every node in one order, as CAN does (SocketCAN,
python-can's virtual bus, the embedded bus). The bench sends an OFF request from tick 0
until the profile's first request so that the plant has a request to start on; the rest
is the real-time schedule: every 10 ms and on change.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

from hil.sections import RequestStep, Schedule

REQUEST_PERIOD = 0.01  # s, BENCH_BrakeRequest's cycle time
_EPS = 1e-9

OFF_STEP = RequestStep(at=0.0, mode="off")


def ticks(profile: Schedule) -> int:
    """Sensor frames (control periods) in a lockstep run of the profile."""
    return max(1, round(profile.duration / profile.frame_period))


@dataclass(frozen=True)
class RequestTick:
    tick: int
    step: RequestStep
    target: float
    changed: bool  # the first tick of a request step (a profile step, not the leading OFF)


def request_ticks(profile: Schedule) -> Iterator[RequestTick]:
    """The bench's requests of a lockstep run, in tick order: 10 ms and on change."""
    dt = profile.frame_period
    steps = list(profile.requests)
    current: RequestStep = OFF_STEP
    next_send = 0.0
    first = True
    for k in range(ticks(profile)):
        t = k * dt
        changed = False
        while steps and steps[0].at <= t + _EPS:
            current = steps.pop(0)
            changed = True
        if first or changed or t >= next_send - _EPS:
            yield RequestTick(k, current, current.target_at(t), changed)
            next_send = t + REQUEST_PERIOD
            first = False


__all__ = ["REQUEST_PERIOD", "RequestTick", "request_ticks", "ticks"]
