"""Wedge statics and brake torque of the FIXEWB (paper 001, eq. 1-9 and 11-13), as plain functions.

Free body of one wedge set (paper Fig. 1): the slider pushes the inner wedge
along the disc (y) with the motor force Fm, the outer wedge presses the pad onto
the disc (x) with the normal force Fn = Fc, the wedge faces carry the reaction Fr
at the wedge angle alpha_w, and the rotating disc drags the pad along y with the
friction force Fb = mu Fc (eq. 12). Equilibrium (eq. 2, 5):

    Fm + Fr sin(alpha_w) + Fb = 0,        -Fr cos(alpha_w) - Fn = 0
 => Fc tan(alpha_w) = Fm + mu Fc                                       (eq. 8)
 => Fc = Fm / (tan(alpha_w) - mu)                                      (eq. 9)

so the disc's drag acts with the actuator: the wedge is drawn in
(self-reinforcement). The actuator force needed for a clamp force is
Fm = Fc (tan(alpha_w) - mu): positive (push) while mu < tan(alpha_w), zero at
mu = tan(alpha_w) (0.268 at 15 deg: the paper's 0.267) and negative (the actuator
must hold the wedge back, "retraction control") above it. For a given mu the
critical wedge angle is alpha_w = atan(mu) (14.04 deg at 0.25, the paper's 14.03).
With the disc turning the other way the drag opposes the actuator:
Fc = Fm / (tan(alpha_w) + mu) (`rotation=-1`).

Brake torque: eq. 11 (Tb = R_eff Fc) and eq. 13 (Tb = 2 mu Fc) are garbled halves
of one formula; the friction force of each of the two pads, mu Fc, acts at the
effective radius:

    Tb = 2 mu Fc R_eff

which is what gives the paper's 400 N -> 30 N m at mu 0.25, R_eff 150 mm.

Fm here is the force on ONE wedge set: the paper splits the motor force equally
over the two sides (one wedge set per pad of the fixed calliper), so the slider
carries 2 Fm in total (`slider_force`).
"""

from __future__ import annotations

import math

#: pads (= wedge sets) of the fixed calliper
PADS = 2


def _check_angle(alpha_w: float) -> None:
    if not (0.0 < alpha_w < 0.5 * math.pi):
        raise ValueError(f"wedge angle must be in (0, pi/2) rad, got {alpha_w!r}")


def _check_mu(mu: float) -> None:
    if not (mu >= 0.0 and math.isfinite(mu)):
        raise ValueError(f"friction coefficient must be >= 0 and finite, got {mu!r}")


def _check_rotation(rotation: int) -> None:
    if rotation not in (1, -1):
        raise ValueError(f"rotation must be +1 (drag draws the wedge in) or -1, got {rotation!r}")


def critical_angle(mu: float) -> float:
    """Wedge angle at which tan(alpha_w) = mu [rad]: below it the wedge self-locks into the disc."""
    _check_mu(mu)
    return math.atan(mu)


def self_reinforcement_friction(alpha_w: float) -> float:
    """The pad friction coefficient mu = tan(alpha_w) at which no actuator force is needed (0.268 at 15 deg)."""
    _check_angle(alpha_w)
    return math.tan(alpha_w)


def wedge_factor(alpha_w: float, mu: float, rotation: int = 1) -> float:
    """Fm / Fc = tan(alpha_w) - rotation * mu (eq. 8): actuator force per newton of clamp force, per wedge set."""
    _check_angle(alpha_w)
    _check_mu(mu)
    _check_rotation(rotation)
    return math.tan(alpha_w) - rotation * mu


def self_reinforcing(alpha_w: float, mu: float, rotation: int = 1) -> bool:
    """True when the disc's drag alone more than holds the clamp force (Fm < 0: the actuator must pull back)."""
    return wedge_factor(alpha_w, mu, rotation) < 0.0


def actuator_force(fc: float, alpha_w: float, mu: float, rotation: int = 1) -> float:
    """Motor force on one wedge set that holds clamp force fc [N] (eq. 8): Fc (tan(alpha_w) - mu)."""
    return fc * wedge_factor(alpha_w, mu, rotation)


def clamp_force(fm: float, alpha_w: float, mu: float, rotation: int = 1) -> float:
    """Clamp force from the motor force on one wedge set [N] (eq. 9): Fm / (tan(alpha_w) - mu).

    At the critical point (tan(alpha_w) = mu) the clamp force is not determined by
    Fm (any force is held with Fm = 0): ValueError. Above it the result is negative
    for a pushing Fm, i.e. a pushing actuator cannot be in equilibrium there.
    """
    k = wedge_factor(alpha_w, mu, rotation)
    if abs(k) < 1e-12:
        raise ValueError(f"tan(alpha_w) = mu ({mu!r}): the critical wedge, clamp force not set by Fm")
    return fm / k


def slider_force(fc: float, alpha_w: float, mu: float, rotation: int = 1) -> float:
    """Axial force the slider beam must exert to hold clamp force fc on both pads [N] (2 Fm)."""
    return PADS * actuator_force(fc, alpha_w, mu, rotation)


def pad_friction_force(fc: float, mu: float) -> float:
    """Friction force at one pad, Fb = mu Fn with Fn = Fc [N] (eq. 12)."""
    _check_mu(mu)
    return mu * fc


def brake_torque(fc: float, mu: float, r_eff: float) -> float:
    """Brake torque of the two pads, Tb = 2 mu Fc R_eff [N m] (eq. 11-13 read together)."""
    _check_mu(mu)
    if not (r_eff > 0.0 and math.isfinite(r_eff)):
        raise ValueError(f"effective radius must be > 0 and finite, got {r_eff!r}")
    return PADS * mu * fc * r_eff


def clamp_force_for_torque(tb: float, mu: float, r_eff: float) -> float:
    """The clamp force a brake torque needs, Fc = Tb / (2 mu R_eff) [N]."""
    per_newton = brake_torque(1.0, mu, r_eff)
    if per_newton == 0.0:
        raise ValueError("mu = 0: no clamp force gives a brake torque")
    return tb / per_newton


def slider_travel_for_gap(gap: float, alpha_w: float) -> float:
    """Slider travel that moves the pad `gap` towards the disc [m]: the wedge lifts tan(alpha_w) per unit travel."""
    _check_angle(alpha_w)
    if not (gap >= 0.0 and math.isfinite(gap)):
        raise ValueError(f"gap must be >= 0 and finite, got {gap!r}")
    return gap / math.tan(alpha_w)


def series_stiffness(*stiffnesses: float) -> float:
    """Springs in series, 1 / sum(1 / k_i) [N/m]."""
    for k in stiffnesses:
        if not (k > 0.0 and math.isfinite(k)):
            raise ValueError(f"stiffness must be > 0 and finite, got {k!r}")
    return 1.0 / sum(1.0 / k for k in stiffnesses)


class WedgeClamp:
    """The clamp force from the wedge's geometry (the "physical" option beside G(s)).

    The slider's travel past contact lifts the pad tan(alpha_w) per unit (the wedge face), into the
    pad and the calliper in series; the pad's damping acts on the pad's approach speed:

        y = x_slider tan(alpha_w),   Fc = k y + c dy/dt,   k = 1 / (1/k_pad + 1/k_calliper)

    mu does not enter the force: the wedge is driven by position, and eq. 8 sets what it costs the
    motor (`slider_force`). The same interface as fixewb.ClampForceModel (input: drive-shaft degrees
    past contact, moving linearly over a step), so the plant steps either; the force follows the
    angle at once, where G(s) lags it by seconds.
    """

    def __init__(self, pad_stiffness: float, calliper_stiffness: float, damping: float, alpha_w: float,
                 slider_per_degree: float) -> None:
        _check_angle(alpha_w)
        if not (damping >= 0.0 and math.isfinite(damping)):
            raise ValueError(f"pad damping must be >= 0 and finite, got {damping!r}")
        self.stiffness = series_stiffness(pad_stiffness, calliper_stiffness)
        self.damping = damping
        #: pad approach per degree of drive shaft past contact [m/deg]
        self.pad_per_degree = slider_per_degree * math.tan(alpha_w)
        self.reset()

    @property
    def dc_gain(self) -> float:
        """Static clamp force per degree of drive shaft past contact [N/deg] (G(s)'s: 2.013)."""
        return self.stiffness * self.pad_per_degree

    def reset(self) -> None:
        self.force = 0.0
        self.rate = 0.0

    def step(self, u0: float, u1: float, h: float) -> float:
        """The force at the end of a step of h in which the angle past contact went from u0 to u1 [deg]."""
        y1 = u1 * self.pad_per_degree
        v = (u1 - u0) * self.pad_per_degree / h
        self.force = self.stiffness * y1 + self.damping * v
        self.rate = self.stiffness * v
        return self.force
