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

from dataclasses import dataclass

from ecu_sim.controllers.base import Controller, ControlOutput, Measurement
from ecu_sim.controllers.speed import SpeedEstimator
from hil.params import Params, param


@dataclass(frozen=True)
class ReleaseParams(Params):
    """Release gains (docs/parameters.md)."""

    speed_max: float = param(1100.0, "rad/s", "assumed", "reverse speed commanded while driving far from the target")
    k_pos: float = param(25.0, "1/s", "calibrated", "near the target the speed reference is -k_pos * remaining")
    k_speed: float = param(0.01, "1/(rad/s)", "calibrated", "speed feedback on top of the feed-forward "
                           "w_ref / no_load_speed")
    no_load_speed: float = param(1180.0, "rad/s", "derived", "feed-forward: speed at full duty without load")
    coast_time: float = param(0.035, "s", "calibrated", "predicted coasting distance per rad/s when shorted, "
                              "with the frame latency", strict=False)
    tolerance: float = param(0.5, "rad", "calibrated", "aim this far above the target", strict=False)
    stop_speed: float = param(1.0, "rad/s", "assumed", "standing still below this")
    retry_error: float = param(2.0, "rad", "assumed", "stopped farther than this above the target drives again")
    speed_tau: float = param(1.0e-3, "s", "assumed", "speed-estimate filter", strict=False)


class ReleaseController(Controller):
    """Reverse drive back to the release target angle (0 rad in the ECU), brake, stop."""

    name = "release"
    params_type = ReleaseParams
    params: ReleaseParams

    def _build(self) -> None:
        self._speed = SpeedEstimator(self.params.speed_tau)

    def _reset(self) -> None:
        self._done = False
        self._braking = False
        self._speed.reset()

    def _step(self, meas: Measurement, target: float, dt: float) -> ControlOutput:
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
