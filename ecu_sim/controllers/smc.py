"""Sliding-mode angle control with two sliding surfaces (paper section 3, eq. 33-38, 54).

Readings of the garbled equations (docs/parameters.md):

    e   = theta_d - theta                                   angle error [rad]
    s1  = e - g w                                           angle surface (eq. 33)
    i_d = H1_1 sgn(s1) + s1 / H2_1                          desired current (eq. 34)
    s2  = i_d - i                                           current surface (eq. 33)
    U   = H1_2 sgn(s2) + s2 / H2_2                          voltage (eq. 35)
    duty = clip(U / supply, 0, 1)

On s1 = 0 the angle slides to the target as e' = -e/g. The switching gain of the
angle surface must exceed the current the stage's load needs (Theorem 1, eq. 37/38):
a few A in the gap (I1), most of the stall current while clamping (I2) -- so the
stage is judged from the measured clamp force. The voltage gain must exceed
Ra i + Kemf w (Theorem 2, eq. 54), i.e. more than the supply. Once at the target
the power is cut (duty 0, the bridge brakes, the screw self-locks), latched.
"""

from __future__ import annotations

from dataclasses import dataclass

from ecu_sim.controllers.base import Controller, ControlOutput, Measurement
from ecu_sim.controllers.speed import SpeedEstimator
from hil.params import Params, param


@dataclass(frozen=True)
class SmcParams(Params):
    """Two-surface SMC gains (docs/parameters.md: the eq. 37/38/54 bounds they meet)."""

    g: float = param(0.03, "s", "calibrated", "angle-surface slope: on s1 = 0 the angle slides as e' = -e/g")
    h1_gap: float = param(3.0, "A", "derived", "switching current gain H1_1 in I1: above the gap-travel load current, "
                          "eq. 37")
    h1_clamp: float = param(25.0, "A", "derived", "H1_1 in I2: above the load current near 500 rad, below the stall, "
                            "eq. 38")
    h2_gap: float = param(0.05, "rad/A", "calibrated", "H2_1 in I1, the inverse linear gain of s1")
    h2_clamp: float = param(0.05, "rad/A", "calibrated", "H2_1 in I2")
    h1_voltage: float = param(24.0, "V", "derived", "switching voltage gain H1_2 > Ra i + Kemf w, eq. 54")
    h2_voltage: float = param(0.1, "A/V", "calibrated", "H2_2: 10 V per A of s2")
    supply_voltage: float = param(12.0, "V", "paper", "the bridge supply the duty scales: duty = U / supply")
    contact_force: float = param(50.0, "N", "assumed", "measured force above which the stage counts as I2")
    done_error: float = param(0.02, "rad", "calibrated", "cut the power once e <= this", strict=False)
    speed_tau: float = param(1.0e-3, "s", "assumed", "speed-estimate filter", strict=False)


def _sgn(x: float) -> float:
    return 1.0 if x > 0.0 else -1.0 if x < 0.0 else 0.0


class SmcController(Controller):
    """Two-surface SMC: angle surface -> desired current -> current surface -> duty."""

    name = "smc"
    params_type = SmcParams
    params: SmcParams

    def _build(self) -> None:
        self._speed = SpeedEstimator(self.params.speed_tau)

    def _reset(self) -> None:
        self._done = False
        self._speed.reset()

    def _step(self, meas: Measurement, target: float, dt: float) -> ControlOutput:
        p = self.params
        speed = self._speed.update(meas.shaft_angle, dt)
        error = target - meas.shaft_angle
        clamping = meas.clamp_force >= p.contact_force
        h1, h2 = (p.h1_clamp, p.h2_clamp) if clamping else (p.h1_gap, p.h2_gap)
        s1 = error - p.g * speed
        i_d = h1 * _sgn(s1) + s1 / h2
        s2 = i_d - meas.motor_current
        volts = p.h1_voltage * _sgn(s2) + s2 / p.h2_voltage
        if not self._done and error <= p.done_error:
            self._done = True
        duty = 0.0 if self._done else min(1.0, max(0.0, volts / p.supply_voltage))
        return ControlOutput(duty=duty, enable=True, done=self._done,
                             internals={"s1": s1, "s2": s2, "i_desired": i_d, "speed": speed,
                                        "error": error, "stage": 2.0 if clamping else 1.0})
