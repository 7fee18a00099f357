"""DC motor of the IEPB actuator (paper eq. 1-3): armature circuit, torque, friction.

    La di/dt = U - Ra i - Kemf w                      (electrical)
    J  dw/dt = Km i - bv w - T_F(w) - T_ext           (mechanical)
    T_F(w)   = sgn(w) [T_C + (T_S - T_C) exp(-|w/w_s|^delta)]   (Coulomb + Stribeck, eq. 2)

The linear part (the armature circuit, the back-EMF coupling and every viscous
term) is discretised exactly over a step of length h with zero-order-hold inputs U
and T_ext (`Zoh`), so a 1 ms frame needs only a few substeps: the 0.2 ms electrical
time constant is no constraint. Coulomb/Stribeck friction and the load are the
nonlinear torque `T_ext`, held per substep and evaluated at its midpoint by the
caller. While the shaft stands still (stiction) the current is the scalar
exponential `current_at` with w held at 0, and `time_to_current` finds the instant
the motor torque leaves the static band.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class Zoh:
    """Exact step of x = [i, w] over h, plus the integrals of i and w over the step.

    i1 = ii*i0 + iw*w0 + iu*U + it*T        (same form for w1, the angle increment
    w1 = wi*i0 + ww*w0 + wu*U + wt*T         dth = integral of w, and the charge
    dth = ai*i0 + aw*w0 + au*U + at*T        dq = integral of i, in A*s)
    dq  = qi*i0 + qw*w0 + qu*U + qt*T
    """

    h: float
    ii: float
    iw: float
    iu: float
    it: float
    wi: float
    ww: float
    wu: float
    wt: float
    ai: float
    aw: float
    au: float
    at: float
    qi: float
    qw: float
    qu: float
    qt: float


def _expm2(a: float, b: float, c: float, d: float, h: float) -> tuple[float, float, float, float]:
    """exp([[a, b], [c, d]] * h) in closed form (Putzer); eigenvalue products avoid cancellation."""
    mu = 0.5 * (a + d)
    det = a * d - b * c
    disc = mu * mu - det
    if disc > 1e-12 * max(mu * mu, 1.0):
        s = math.sqrt(disc)
        # the larger-magnitude root first, the other from the product of roots
        l2 = mu - s if mu < 0.0 else mu + s
        l1 = det / l2 if l2 != 0.0 else mu + s
        e1, e2 = math.exp(l1 * h), math.exp(l2 * h)
        # exp(Ah) = [e1 (A - l2 I) - e2 (A - l1 I)] / (l1 - l2)
        k = 1.0 / (l1 - l2)
        p = (e1 - e2) * k                      # coefficient of A
        q = (e2 * l1 - e1 * l2) * k            # coefficient of I
    elif disc < -1e-12 * max(mu * mu, 1.0):
        w = math.sqrt(-disc)
        em = math.exp(mu * h)
        p = em * math.sin(w * h) / w
        q = em * math.cos(w * h) - mu * p
    else:  # repeated root
        em = math.exp(mu * h)
        p = em * h
        q = em - mu * p
    return (q + p * a, p * b, p * c, q + p * d)


def _solve2(a: float, b: float, c: float, d: float,
            m: tuple[float, float, float, float]) -> tuple[float, float, float, float]:
    """inv([[a, b], [c, d]]) @ M for a 2x2 matrix M given row-major."""
    det = a * d - b * c
    if det == 0.0:
        raise ValueError("motor model matrix is singular (need resistance, viscous friction > 0)")
    m11, m12, m21, m22 = m
    return ((d * m11 - b * m21) / det, (d * m12 - b * m22) / det,
            (-c * m11 + a * m21) / det, (-c * m12 + a * m22) / det)


class DcMotor:
    """A permanent-magnet DC motor with a rigid, viscously damped load reflected onto its shaft.

    inertia and viscous are the totals at the motor shaft (rotor plus whatever the
    gear and screw reflect onto it); the caller adds the nonlinear torques.
    """

    def __init__(self, *, resistance: float, inductance: float, emf_constant: float,
                 torque_constant: float, inertia: float, viscous: float, coulomb: float,
                 static: float, stribeck_speed: float, stribeck_exponent: float) -> None:
        for label, value in (("resistance", resistance), ("inductance", inductance),
                             ("emf_constant", emf_constant), ("torque_constant", torque_constant),
                             ("inertia", inertia), ("viscous", viscous),
                             ("stribeck_speed", stribeck_speed), ("stribeck_exponent", stribeck_exponent)):
            if not (value > 0.0 and math.isfinite(value)):
                raise ValueError(f"motor {label} must be positive and finite, got {value!r}")
        if not (0.0 <= coulomb <= static and math.isfinite(static)):
            raise ValueError(f"motor friction needs 0 <= coulomb <= static, got {coulomb!r}, {static!r}")
        self.resistance = resistance
        self.inductance = inductance
        self.emf_constant = emf_constant
        self.torque_constant = torque_constant
        self.inertia = inertia
        self.viscous = viscous
        self.coulomb = coulomb
        self.static = static
        self.stribeck_speed = stribeck_speed
        self.stribeck_exponent = stribeck_exponent
        #: electrical time constant La/Ra [s]
        self.tau_e = inductance / resistance
        self._cache: dict[float, Zoh] = {}

    def with_resistance(self, resistance: float) -> "DcMotor":
        """The same motor with another armature resistance (a winding that warmed or cooled)."""
        return DcMotor(resistance=resistance, inductance=self.inductance, emf_constant=self.emf_constant,
                       torque_constant=self.torque_constant, inertia=self.inertia, viscous=self.viscous,
                       coulomb=self.coulomb, static=self.static, stribeck_speed=self.stribeck_speed,
                       stribeck_exponent=self.stribeck_exponent)

    # -- friction ----------------------------------------------------------------------
    def friction(self, speed: float, direction: int) -> float:
        """Coulomb + Stribeck friction torque [N m] opposing motion in `direction` (+1/-1), eq. 2.

        At speed 0 it equals the static limit, so breaking away is continuous.
        """
        x = abs(speed) / self.stribeck_speed
        if self.stribeck_exponent == 2.0:
            decay = math.exp(-x * x)
        else:
            decay = math.exp(-(x ** self.stribeck_exponent))
        return direction * (self.coulomb + (self.static - self.coulomb) * decay)

    # -- electrical part with the shaft held -------------------------------------------
    def current_at(self, i0: float, voltage: float, speed: float, t: float) -> float:
        """Exact armature current after t seconds with the speed held (La di/dt = U - Ra i - Kemf w)."""
        i_inf = (voltage - self.emf_constant * speed) / self.resistance
        return i_inf + (i0 - i_inf) * math.exp(-t / self.tau_e)

    def time_to_current(self, i0: float, voltage: float, speed: float, i_target: float) -> float:
        """When the held-speed current first reaches i_target [s]; math.inf if it never does."""
        i_inf = (voltage - self.emf_constant * speed) / self.resistance
        if i0 == i_target:
            return 0.0
        num = i0 - i_inf
        den = i_target - i_inf
        if num == 0.0 or den == 0.0 or (num > 0.0) != (den > 0.0) or abs(den) > abs(num):
            return math.inf
        return self.tau_e * math.log(num / den)

    # -- the coupled linear part ---------------------------------------------------------
    def zoh(self, h: float, *, cache: bool = True) -> Zoh:
        """Exact zero-order-hold discretisation of [i, w] over h.

        cache: keep it for the next call with the same h (the regular substep);
        event segments of odd lengths pass False.
        """
        z = self._cache.get(h) if cache else None
        if z is None:
            z = self._zoh(h)
            if cache and len(self._cache) < 64:
                self._cache[h] = z
        return z

    def _zoh(self, h: float) -> Zoh:
        if not (h > 0.0 and math.isfinite(h)):
            raise ValueError(f"step must be positive, got {h!r}")
        la, j = self.inductance, self.inertia
        a, b = -self.resistance / la, -self.emf_constant / la
        c, d = self.torque_constant / j, -self.viscous / j
        phi = _expm2(a, b, c, d, h)
        # Psi = int_0^h exp(As) ds = A^-1 (Phi - I)
        psi = _solve2(a, b, c, d, (phi[0] - 1.0, phi[1], phi[2], phi[3] - 1.0))
        # Gamma = Psi B,  B = [[1/La, 0], [0, -1/J]] for inputs (U, T)
        gam = (psi[0] / la, -psi[1] / j, psi[2] / la, -psi[3] / j)
        # int_0^h Psi(s) ds = A^-1 (Psi - h I);  int Gamma = that @ B
        ipsi = _solve2(a, b, c, d, (psi[0] - h, psi[1], psi[2], psi[3] - h))
        igam = (ipsi[0] / la, -ipsi[1] / j, ipsi[2] / la, -ipsi[3] / j)
        return Zoh(h=h,
                   ii=phi[0], iw=phi[1], iu=gam[0], it=gam[1],
                   wi=phi[2], ww=phi[3], wu=gam[2], wt=gam[3],
                   ai=psi[2], aw=psi[3], au=igam[2], at=igam[3],
                   qi=psi[0], qw=psi[1], qu=igam[0], qt=igam[1])

    # -- steady states ---------------------------------------------------------------------
    def no_load_speed(self, voltage: float) -> float:
        """Steady speed at `voltage` with only the motor's own friction [rad/s] (for checks)."""
        km, ke, ra = self.torque_constant, self.emf_constant, self.resistance
        drive = km * voltage / ra
        if drive <= self.coulomb:
            return 0.0
        return (drive - self.coulomb) / (km * ke / ra + self.viscous)

    def stall_current(self, voltage: float) -> float:
        """U/Ra [A]."""
        return voltage / self.resistance
