"""Release (Mode RELEASE): drive the nut back through I3 and I4 to the release angle, then stop.

A self-locking screw does not spring back by itself: the motor has to drive it
backwards against the screw friction (I3), then through the clearance (I4). It
arrives there at ~-1100 rad/s, and a shorted motor only brakes exponentially
(back-EMF torque ~ speed, tau = J Ra / (Kemf Km) ~ 34 ms): it coasts about
|w| * tau further. So the release drives at full speed until the remaining angle
equals that predicted coasting distance (`coast_time` * |w_hat|, calibrated, it
includes the one-frame command latency), then shorts the motor (duty 0, bridge
enabled) and reports done only once the shaft has stopped -- the ECU opens the
bridge when the release is done, and an open bridge would let a moving motor
coast on. If it stops short by more than `retry_error`, it drives again, slowly
(w_ref = -k_pos * remaining) as it does near the target anyway.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ecu_sim.controllers.base import Controller, ControlOutput, Measurement
from ecu_sim.controllers.speed import SpeedEstimator


@dataclass(frozen=True)
class ReleaseParams:
    """speed_max: reverse speed commanded while driving [rad/s], reduced to k_pos * remaining
    [1/s] close to the target; k_speed: speed feedback
    [duty per rad/s] on top of the feed-forward w_ref / no_load_speed [rad/s];
    coast_time: predicted coasting distance per rad/s when shorted [s]; tolerance: aim
    this far above the target [rad]; stop_speed: standing still below this [rad/s];
    retry_error: stopped farther than this above the target drives again [rad];
    speed_tau: speed-estimate filter [s]."""

    speed_max: float = 1100.0
    k_pos: float = 25.0
    k_speed: float = 0.01
    no_load_speed: float = 1180.0
    coast_time: float = 0.035
    tolerance: float = 0.5
    stop_speed: float = 1.0
    retry_error: float = 2.0
    speed_tau: float = 1.0e-3

    def __post_init__(self) -> None:
        for label in ("speed_max", "k_pos", "k_speed", "no_load_speed", "stop_speed", "retry_error"):
            value = getattr(self, label)
            if not (value > 0.0 and math.isfinite(value)):
                raise ValueError(f"{label} must be positive and finite, got {value!r}")
        for label in ("coast_time", "tolerance", "speed_tau"):
            value = getattr(self, label)
            if not (value >= 0.0 and math.isfinite(value)):
                raise ValueError(f"{label} must be >= 0 and finite, got {value!r}")


class ReleaseController(Controller):
    """Reverse drive back to the release target angle (0 rad in the ECU), brake, stop."""

    name = "release"
    params_type = ReleaseParams

    def __init__(self, params: ReleaseParams | None = None) -> None:
        self.params = params if params is not None else ReleaseParams()
        self._speed = SpeedEstimator(self.params.speed_tau)
        self.reset()

    def reset(self) -> None:
        self._done = False
        self._braking = False
        self._speed.reset()

    def step(self, meas: Measurement, target: float, dt: float) -> ControlOutput:
        p = self.params
        speed = self._speed.update(meas.shaft_angle, dt)
        remaining = meas.shaft_angle - target
        if not self._done:
            if not self._braking and remaining <= p.tolerance + p.coast_time * abs(speed):
                self._braking = True
            elif self._braking and abs(speed) <= p.stop_speed:
                if remaining <= p.retry_error:
                    self._done = True
                else:
                    self._braking = False
        if self._done or self._braking:
            return ControlOutput(duty=0.0, enable=True, done=self._done,
                                 internals={"error": -remaining, "speed": speed, "speed_ref": 0.0})
        w_ref = -min(p.speed_max, p.k_pos * remaining)
        duty = w_ref / p.no_load_speed + p.k_speed * (w_ref - speed)
        duty = min(0.0, max(-1.0, duty))
        return ControlOutput(duty=duty, enable=True, done=False,
                             internals={"error": -remaining, "speed": speed, "speed_ref": w_ref})
