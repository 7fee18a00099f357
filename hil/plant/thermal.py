"""Winding temperature of a DC motor: the copper's resistance and one thermal mass to ambient.

    Ra(T)  = Ra_25 (1 + alpha_cu (T - 25 C)),     alpha_cu = 0.00393 /K (annealed copper)
    tau dT/dt = R_th P - (T - T_amb),             P = Ra(T) i^2   (I^2 R heating)

One lumped mass C = tau / R_th between the winding and the ambient air. The plants step it
once per frame, the power held at the mean of i^2 at the frame's ends (the thermal time
constant is seconds, the frame a millisecond), and hand the motor the new resistance.

R_th = 0 is a winding tied to the ambient (no self-heating): with the ambient at 25 C that is
the papers' fixed Ra, and nothing is stepped. A winding started away from the ambient still
relaxes to it with tau.
"""

from __future__ import annotations

import math
from typing import Any

#: temperature coefficient of copper's resistance near 20-25 C [1/K]
ALPHA_CU = 0.00393
#: the temperature the motor's `resistance` parameter is given at [C]
T_REF = 25.0
#: the resistance moves the motor's model on when it changed by this fraction (0.025 K)
REDERIVE = 1e-4


def copper_resistance(ra_ref: float, temperature: float) -> float:
    """Ra at `temperature` [C] of a copper winding with resistance ra_ref at 25 C [ohm]."""
    return ra_ref * (1.0 + ALPHA_CU * (temperature - T_REF))


class Winding:
    """The winding temperature state of one motor; `advance` says when the motor needs a new Ra."""

    def __init__(self, ra_ref: float, r_th: float, tau: float, ambient: float, temperature: float) -> None:
        if not (r_th >= 0.0 and math.isfinite(r_th)):
            raise ValueError(f"thermal resistance must be >= 0 and finite, got {r_th!r}")
        if not (tau > 0.0 and math.isfinite(tau)):
            raise ValueError(f"thermal time constant must be > 0 and finite, got {tau!r}")
        self.ra_ref, self.r_th, self.tau, self.ambient = ra_ref, r_th, tau, ambient
        self.temperature = temperature
        #: the resistance the motor model was last built with [ohm]
        self.motor_resistance = self.resistance
        #: highest temperature reached since reset [C]
        self.peak = temperature

    @property
    def resistance(self) -> float:
        """Ra at the present temperature [ohm]."""
        return copper_resistance(self.ra_ref, self.temperature)

    @property
    def idle(self) -> bool:
        """Nothing to step: no self-heating and the winding at the ambient."""
        return self.r_th == 0.0 and self.temperature == self.ambient

    def advance(self, i0: float, i1: float, dt: float) -> bool:
        """Step dt with the current going from i0 to i1 [A]; True when the motor's Ra should follow."""
        power = self.resistance * 0.5 * (i0 * i0 + i1 * i1)
        target = self.ambient + self.r_th * power
        self.temperature = target + (self.temperature - target) * math.exp(-dt / self.tau)
        if self.temperature > self.peak:
            self.peak = self.temperature
        ra = self.resistance
        if abs(ra - self.motor_resistance) > REDERIVE * self.ra_ref:
            self.motor_resistance = ra
            return True
        return False



def papers_motor(p: object) -> bool:
    """Whether a plant's parameters `p` leave the motor as the papers have it: Ra fixed at its 25 C value
    (no self-heating, winding and ambient at 25 C) and no current limit."""
    return (p.thermal_resistance == 0.0 and p.winding_temperature == T_REF  # type: ignore[attr-defined]
            and p.ambient_temperature == T_REF and p.current_limit == 0.0)  # type: ignore[attr-defined]


def limited_voltage(volts: float, emf: float, resistance: float, current_limit: float, supply: float) -> float:
    """The H-bridge's current limit averaged over its PWM: the terminal voltage that holds |i| at the limit at
    this speed (U clipped to emf +- Ra I_lim, so motoring and braking current alike), within the supply."""
    band = resistance * current_limit
    v = min(max(volts, emf - band), emf + band)
    return min(max(v, -supply), supply)


class MotorDrive:
    """What both plants do with their motor's winding and H-bridge, written once (a mixin of IepbPlant and
    FixewbPlant). The plant has `params` (winding_temperature, thermal_*, ambient_temperature, resistance,
    supply_voltage, current_limit), `motor` (a DcMotor), `_frame` (its cached frame constants, None: rebuild),
    `_ke`, `_w`, `_i`, `_ilim`, `_papers_motor`."""

    winding: Winding
    limited_time: float  # s the H-bridge's current limit chopped the duty
    _chopped: bool  # it chopped in the last frame

    def _carried_winding(self, p: Any) -> Winding:
        """The winding for parameters p, keeping the temperature it has through a change of them (a fault)."""
        old = getattr(self, "winding", None)
        w = Winding(p.resistance, p.thermal_resistance, p.thermal_time_constant, p.ambient_temperature,
                    p.winding_temperature if old is None else old.temperature)
        if old is not None:
            w.peak = old.peak
        return w

    def _reset_drive(self) -> None:
        """A new run: no chopping yet, the winding at the profile's starting temperature."""
        self.limited_time = 0.0
        self._chopped = False
        p, w = self.params, self.winding  # type: ignore[attr-defined]
        if w.temperature != p.winding_temperature or w.peak != p.winding_temperature:
            w.temperature = w.peak = p.winding_temperature
            w.motor_resistance = w.resistance
            self.motor = self.motor.with_resistance(w.resistance)  # type: ignore[attr-defined]
            self._frame = None

    def _after_frame(self, i0: float, limited_before: float, dt: float) -> None:
        """After a frame's mechanics: whether it chopped, and the winding heated by the frame's current."""
        self._chopped = self.limited_time > limited_before
        w = self.winding
        if not (w.r_th == 0.0 and w.temperature == w.ambient) and w.advance(i0, self._i, dt):  # type: ignore
            self.motor = self.motor.with_resistance(w.motor_resistance)  # type: ignore[attr-defined]
            self._frame = None

    def _chop(self, volts: float, seg: float) -> float:
        """The voltage the current limit leaves (limited_voltage); seg counts as limited time."""
        v = limited_voltage(volts, self._ke * self._w, self.motor.resistance, self._ilim,  # type: ignore
                            self.params.supply_voltage)  # type: ignore[attr-defined]
        if v != volts:
            self.limited_time += seg
        return v

    def drive_truth(self) -> tuple[float, float, bool] | None:
        """(winding temperature, Ra, chopping in the last frame), or None for the papers' motor."""
        if self._papers_motor:  # type: ignore[attr-defined]
            return None
        return self.winding.temperature, self.motor.resistance, self._chopped  # type: ignore[attr-defined]


def drive_report(winding: Winding, current_limit: float, limited_time: float) -> dict[str, float]:
    """The motor's part of a plant's report: the winding's temperatures, the time the current limit chopped."""
    out: dict[str, float] = {}
    if not (winding.r_th == 0.0 and winding.peak == winding.ambient == winding.temperature):
        out.update(winding_temperature=winding.temperature, winding_temperature_peak=winding.peak)
    if current_limit:
        out.update(current_limit=current_limit, current_limited_s=limited_time)
    return out
