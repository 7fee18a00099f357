"""Nonlinear P angle control (paper Appendix 2, after Y. O. Lee's EPB work).

    u = clip(Kp * e^alpha, u_min, 1)   while e > 0,     alpha < 1

High gain for small errors, low for large. The power is cut (duty 0, latched) when
the target is reached (e <= 0) or when the motor stalls short of it: at low duty
the motor torque no longer beats the screw load, the speed dies and the screw
self-locks. Those stalls are the paper's negative NP errors (-2 rad at 492 rad).
"""

from __future__ import annotations

from dataclasses import dataclass

from ecu_sim.controllers.base import Controller, ControlOutput, Measurement
from ecu_sim.controllers.speed import SpeedEstimator
from hil.params import Params, param


@dataclass(frozen=True)
class NonlinearPParams(Params):
    """Nonlinear P gains (docs/parameters.md)."""

    kp: float = param(0.08, "1/rad^alpha", "calibrated", "gain of u = Kp e^alpha")
    alpha: float = param(0.9, "1", "calibrated", "exponent < 1: high gain for small errors (Appendix 2)")
    u_min: float = param(0.1, "1", "calibrated", "minimum duty while e > 0; small: the stall then cuts the power",
                         strict=False, maximum=1.0)
    stall_speed: float = param(2.0, "rad/s", "calibrated",
                               "below this speed (after having moved) counts toward a stall")
    stall_time: float = param(0.02, "s", "calibrated", "that long below stall_speed is a stall")
    speed_tau: float = param(1.0e-3, "s", "assumed", "speed-estimate filter", strict=False)


class NonlinearPController(Controller):
    """Appendix 2's nonlinear P with power cut at the target or on stall."""

    name = "np"
    params_type = NonlinearPParams
    params: NonlinearPParams

    def _build(self) -> None:
        self._speed = SpeedEstimator(self.params.speed_tau)

    def _reset(self) -> None:
        self._done = False
        self._moved = False
        self._slow_for = 0.0
        self._speed.reset()

    def _step(self, meas: Measurement, target: float, dt: float) -> ControlOutput:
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
