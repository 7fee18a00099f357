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

import math
from dataclasses import dataclass

from ecu_sim.controllers.base import Controller, ControlOutput, Measurement
from ecu_sim.controllers.speed import SpeedEstimator


@dataclass(frozen=True)
class SmcParams:
    """g: angle-surface slope [s]; h1_gap / h1_clamp: switching current gain H1_1 in I1 / I2 [A];
    h2_gap / h2_clamp: H2_1, the inverse linear gain of s1 in I1 / I2 [rad/A];
    h1_voltage: switching voltage gain H1_2 [V]; h2_voltage: H2_2 [A/V];
    supply_voltage: the bridge supply the duty scales [V]; contact_force: measured force
    above which the stage counts as I2 [N]; done_error: cut the power once e <= this [rad];
    speed_tau: speed-estimate filter [s]."""

    g: float = 0.03
    h1_gap: float = 3.0
    h1_clamp: float = 25.0
    h2_gap: float = 0.05
    h2_clamp: float = 0.05
    h1_voltage: float = 24.0
    h2_voltage: float = 0.1
    supply_voltage: float = 12.0
    contact_force: float = 50.0
    done_error: float = 0.02
    speed_tau: float = 1.0e-3

    def __post_init__(self) -> None:
        for label in ("g", "h1_gap", "h1_clamp", "h2_gap", "h2_clamp", "h1_voltage", "h2_voltage",
                      "supply_voltage", "contact_force"):
            value = getattr(self, label)
            if not (value > 0.0 and math.isfinite(value)):
                raise ValueError(f"{label} must be positive and finite, got {value!r}")
        for label in ("done_error", "speed_tau"):
            value = getattr(self, label)
            if not (value >= 0.0 and math.isfinite(value)):
                raise ValueError(f"{label} must be >= 0 and finite, got {value!r}")


def _sgn(x: float) -> float:
    return 1.0 if x > 0.0 else -1.0 if x < 0.0 else 0.0


class SmcController(Controller):
    """Two-surface SMC: angle surface -> desired current -> current surface -> duty."""

    name = "smc"
    params_type = SmcParams

    def __init__(self, params: SmcParams | None = None) -> None:
        self.params = params if params is not None else SmcParams()
        self._speed = SpeedEstimator(self.params.speed_tau)
        self.reset()

    def reset(self) -> None:
        self._done = False
        self._speed.reset()

    def step(self, meas: Measurement, target: float, dt: float) -> ControlOutput:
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
