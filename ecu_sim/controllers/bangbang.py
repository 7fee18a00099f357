"""Bang-bang angle control (paper ref. [4]): full duty until the target, then cut the power.

"Cut" is duty 0 with the bridge enabled: the shorted motor brakes on its back-EMF
and the screw self-locks. That reading reproduces the paper's overshoots (+5 rad
at 492 rad, +13.6 at 300); an open bridge would coast much further.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ecu_sim.controllers.base import Controller, ControlOutput, Measurement
from ecu_sim.controllers.speed import SpeedEstimator


@dataclass(frozen=True)
class BangBangParams:
    """duty: apply duty before the target [fraction, 0..1]; speed_tau: speed-estimate filter [s] (log only)."""

    duty: float = 1.0
    speed_tau: float = 1.0e-3

    def __post_init__(self) -> None:
        if not (0.0 < self.duty <= 1.0):
            raise ValueError(f"duty must be in (0, 1], got {self.duty!r}")
        if not (self.speed_tau >= 0.0 and math.isfinite(self.speed_tau)):
            raise ValueError(f"speed_tau must be >= 0, got {self.speed_tau!r}")


class BangBangController(Controller):
    """u = duty while angle < target; once reached: duty 0 (bridge braking), latched."""

    name = "bangbang"
    params_type = BangBangParams

    def __init__(self, params: BangBangParams | None = None) -> None:
        self.params = params if params is not None else BangBangParams()
        self._speed = SpeedEstimator(self.params.speed_tau)
        self.reset()

    def reset(self) -> None:
        self._done = False
        self._speed.reset()

    def step(self, meas: Measurement, target: float, dt: float) -> ControlOutput:
        speed = self._speed.update(meas.shaft_angle, dt)
        error = target - meas.shaft_angle
        if not self._done and error <= 0.0:
            self._done = True
        duty = 0.0 if self._done else self.params.duty
        return ControlOutput(duty=duty, enable=True, done=self._done,
                             internals={"error": error, "speed": speed})
