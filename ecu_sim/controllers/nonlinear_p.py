"""Nonlinear P angle control (paper Appendix 2, after Y. O. Lee's EPB work).

    u = clip(Kp * e^alpha, u_min, 1)   while e > 0,     alpha < 1

High gain for small errors, low for large. The power is cut (duty 0, latched) when
the target is reached (e <= 0) or when the motor stalls short of it: at low duty
the motor torque no longer beats the screw load, the speed dies and the screw
self-locks. Those stalls are the paper's negative NP errors (-2 rad at 492 rad).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ecu_sim.controllers.base import Controller, ControlOutput, Measurement
from ecu_sim.controllers.speed import SpeedEstimator


@dataclass(frozen=True)
class NonlinearPParams:
    """kp [1/rad^alpha]; alpha [1]; u_min minimum duty while e > 0 [fraction];
    stall_speed [rad/s] and stall_time [s]: below that speed for that long (after
    having moved) counts as a stall; speed_tau: speed-estimate filter [s]."""

    kp: float = 0.08
    alpha: float = 0.9
    u_min: float = 0.1
    stall_speed: float = 2.0
    stall_time: float = 0.02
    speed_tau: float = 1.0e-3

    def __post_init__(self) -> None:
        for label in ("kp", "alpha", "stall_speed", "stall_time"):
            value = getattr(self, label)
            if not (value > 0.0 and math.isfinite(value)):
                raise ValueError(f"{label} must be positive and finite, got {value!r}")
        if not (0.0 <= self.u_min <= 1.0):
            raise ValueError(f"u_min must be in [0, 1], got {self.u_min!r}")
        if not (self.speed_tau >= 0.0 and math.isfinite(self.speed_tau)):
            raise ValueError(f"speed_tau must be >= 0, got {self.speed_tau!r}")


class NonlinearPController(Controller):
    """Appendix 2's nonlinear P with power cut at the target or on stall."""

    name = "np"
    params_type = NonlinearPParams

    def __init__(self, params: NonlinearPParams | None = None) -> None:
        self.params = params if params is not None else NonlinearPParams()
        self._speed = SpeedEstimator(self.params.speed_tau)
        self.reset()

    def reset(self) -> None:
        self._done = False
        self._moved = False
        self._slow_for = 0.0
        self._speed.reset()

    def step(self, meas: Measurement, target: float, dt: float) -> ControlOutput:
        p = self.params
        speed = self._speed.update(meas.shaft_angle, dt)
        error = target - meas.shaft_angle
        if abs(speed) > p.stall_speed:
            self._moved = True
            self._slow_for = 0.0
        elif self._moved:
            self._slow_for += dt
        if not self._done and (error <= 0.0 or self._slow_for >= p.stall_time):
            self._done = True
        if self._done:
            duty = 0.0
        else:
            duty = min(1.0, max(p.u_min, p.kp * error ** p.alpha))
        return ControlOutput(duty=duty, enable=True, done=self._done,
                             internals={"error": error, "speed": speed})
