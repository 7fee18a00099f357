"""Bang-bang angle control (paper ref. [4]): full duty until the target, then cut the power.

"Cut" is duty 0 with the bridge enabled: the shorted motor brakes on its back-EMF
and the screw self-locks. That reading reproduces the paper's overshoots (+5 rad
at 492 rad, +13.6 at 300); an open bridge would coast much further.
"""

from __future__ import annotations

from dataclasses import dataclass

from ecu_sim.controllers.base import Controller, ControlOutput, Measurement
from ecu_sim.controllers.speed import SpeedEstimator
from hil.params import Params, param


@dataclass(frozen=True)
class BangBangParams(Params):
    """Bang-bang gains (docs/parameters.md)."""

    duty: float = param(1.0, "1", "paper", "full duty until the measured angle reaches the target, then duty 0 latched",
                        maximum=1.0)
    speed_tau: float = param(1.0e-3, "s", "assumed", "speed estimate for the log only", strict=False)


class BangBangController(Controller):
    """u = duty while angle < target; once reached: duty 0 (bridge braking), latched."""

    name = "bangbang"
    params_type = BangBangParams
    params: BangBangParams

    def _build(self) -> None:
        self._speed = SpeedEstimator(self.params.speed_tau)

    def _reset(self) -> None:
        self._done = False
        self._speed.reset()

    def _step(self, meas: Measurement, target: float, dt: float) -> ControlOutput:
        speed = self._speed.update(meas.shaft_angle, dt)
        error = target - meas.shaft_angle
        if not self._done and error <= 0.0:
            self._done = True
        duty = 0.0 if self._done else self.params.duty
        return ControlOutput(duty=duty, enable=True, done=self._done,
                             internals={"error": error, "speed": speed})
