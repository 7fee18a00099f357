"""The integrated electric parking brake plant: H-bridge + DC motor + gear + screw-nut + clamp.

Paper 000 (Wang et al., "Slide Mode Control for Integrated Electric Parking Brake
System"); the readings of its garbled equations and the calibration of what the
paper does not give are in docs/parameters.md.

Integration: each frame is cut into a few equal substeps (<= `max_substep`). In a
substep the shaft is either
- moving: the linear armature/back-EMF/viscous part is stepped exactly
  (`DcMotor.zoh`), the nonlinear torque (Coulomb/Stribeck + screw load) is held at
  its value at the substep's midpoint (predictor-corrector); a speed reversal ends
  the segment at the zero crossing and sticks the shaft;
- stuck (stiction / screw self-locking): the speed is 0, the current follows its
  exact exponential, and the segment ends at the instant the motor torque leaves
  the band the screw and the motor's static friction can hold (at the retracted end
  stop the band is open below: the stop takes any torque into it, and the current
  goes on to the stall current); a slip from rest that the drive, already pulling
  the current back into the band, would reverse at once stays standing instead;
- coasting on an open bridge with no current: mechanical exponential only.
So events inside a frame are resolved in time instead of being rounded to the frame.

H-bridge: enable=True applies U = duty * supply (duty 0 shorts the motor: braking);
enable=False opens it, the current freewheels through the body diodes against the
supply (U = -sgn(i) (supply + 2 diode drops)) to 0 and then stays 0. Back-EMF
above the supply cannot occur here (speed never exceeds the no-load speed and the
screw cannot be back-driven), so the generator path of an open bridge is not modelled.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from hil.params import Params, flat_ratio, param
from hil.plant.base import Plant, PlantInput, PlantState, lazy_state
from hil.plant.motor import DcMotor, Zoh
from hil.plant.screw_nut import ScrewNut, Stage
from hil.plant.thermal import MotorDrive, drive_report, papers_motor


@dataclass(frozen=True)
class IepbParams(Params):
    """Every parameter of the IEPB plant, SI units. Sources: docs/parameters.md and field metadata."""

    # supply and H-bridge
    supply_voltage: float = param(12.0, "V", "paper", "12 V vehicle supply; duty scales it")
    diode_drop: float = param(0.7, "V", "assumed", "H-bridge body diode; only shapes the open-bridge current decay",
                              strict=False)
    # DC motor (Table 1 where given)
    resistance: float = param(0.465, "ohm", "paper", "Table 1, Ra at 25-30 C")
    inductance: float = param(1.0e-4, "H", "assumed",
                              "La: tau_e = 0.22 ms; results hardly depend on it (notes)")
    emf_constant: float = param(9.947e-3, "V s/rad", "paper", "Table 1, Kemf 9.947 mV/(rad/s)")
    torque_constant: float = param(9.947e-3, "N m/A", "paper", "Table 1, Kmotor 9.947 mNm/A")
    motor_inertia: float = param(7.3e-6, "kg m^2", "calibrated",
                                 "Jm: bang-bang overshoot at 492/300 rad scales with it (+5 / +13.6 rad)")
    motor_viscous: float = param(3.0e-6, "N m s/rad", "calibrated",
                                 "bv, with nut_viscous: no-load plateau ~1180 rad/s, loaded peak ~1100 rad/s")
    motor_coulomb: float = param(1.0e-3, "N m", "assumed",
                                 "T_FC (eq. 2): 0.1 A worth, small for a brush motor; plateau stays in 1100-1200",
                                 strict=False)
    motor_static: float = param(1.5e-3, "N m", "assumed",
                                "T_Fmax (eq. 2): breakaway 1.5 x Coulomb, so the motor can stand still",
                                strict=False)
    stribeck_speed: float = param(10.0, "rad/s", "assumed",
                                  "omega_s (eq. 2): Stribeck region over by ~20 rad/s, < 2 % of top speed")
    stribeck_exponent: float = param(2.0, "1", "assumed", "delta_s (eq. 2): Gaussian Stribeck curve, the usual choice")
    # winding temperature (hil/plant/thermal.py) and the H-bridge's current limit
    winding_temperature: float = param(25.0, "degC", "assumed", "winding at the start of the run; Table 1's Ra "
                                       "is taken at 25 C", minimum=-40.0, strict=False, maximum=200.0)
    ambient_temperature: float = param(25.0, "degC", "assumed", "air around the motor, where the winding cools to",
                                       minimum=-40.0, strict=False, maximum=150.0)
    thermal_resistance: float = param(0.0, "K/W", "assumed", "winding to ambient; 0: no self-heating (the paper's "
                                      "fixed Ra); ~6 K/W for a 40 mm brushed motor", strict=False)
    thermal_time_constant: float = param(120.0, "s", "assumed", "winding to ambient, R_th C: ~20 J/K of winding "
                                         "at 6 K/W")
    current_limit: float = param(0.0, "A", "assumed", "the H-bridge's current limit, chopping the duty; 0: none "
                                 "(the paper's driver)", strict=False)
    # gear and screw-nut
    gear_ratio: float = param(150.0, "1", "paper", "Table 1, 150:1")
    screw_pitch: float = param(2.0e-3, "m", "paper", "Table 1 'Pitch / radius 2 mm / 5 mm'")
    screw_radius: float = param(5.0e-3, "m", "paper", "Table 1; lead angle atan(p / 2 pi r) = 3.64 deg")
    screw_friction: float = param(0.25, "1", "paper",
                                  "mu_s (eq. 10-11): 0.25 nominal, 0.4 in the robustness case (Fig. 13)", strict=False)
    nut_viscous: float = param(1.5e3, "N s/m", "calibrated",
                               "c_v (eq. 5, 8) on the thread sliding speed; with bv sets the no-load plateau",
                               strict=False)
    nut_mass: float = param(0.05, "kg", "assumed",
                            "m_nut (eq. 8, 11); reflected (p/2 pi N)^2 it is ~3e-8 of Jm: negligible", strict=False)
    gap_angle: float = param(47.0, "rad", "paper",
                             "theta_L (eq. 17): force 0 until 47 rad (Fig. 8c), = 0.1 mm of nut travel", strict=False)
    # clamp (eq. 15-19)
    brake_stiffness: float = param(1.45e7, "N/m", "calibrated",
                                   "k_brake: 13.7 kN at 492 rad, 7.8 kN at 300 rad (Fig. 8c, 11c); 30.8 N/rad")
    brake_damping: float = param(1.0e3, "N s/m", "calibrated", "b_brake: a few N at full speed, no visible effect",
                                 strict=False)
    # geometry limits and numerics
    end_stop_angle: float = param(-3.0, "rad", "assumed",
                                  "mechanical stop of the retracted nut, 3 rad (6 um of nut travel) below A0, "
                                  "so a release that overshoots 0 cannot run away", minimum=-math.inf)
    max_substep: float = param(2.5e-4, "s", "numerical",
                               "longest internal substep: 4 per 1 ms frame; 2e-5 rad from a 10 us reference")

    def _check(self) -> None:
        if self.motor_static < self.motor_coulomb:
            raise ValueError(f"motor_static must be >= motor_coulomb, got {self.motor_static} < {self.motor_coulomb}")
        if self.end_stop_angle >= self.gap_angle:
            raise ValueError(f"end_stop_angle must be below gap_angle, got {self.end_stop_angle} >= {self.gap_angle}")

    @property
    def brake_torque_per_newton(self) -> None:
        """None: the IEPB's log has no brake torque (a wedge brake's is 2 mu R_eff per newton)."""
        return None


_CLAMPING, _RELEASING, _GAP_TRAVEL, _RETURN = (int(Stage.CLAMPING), int(Stage.RELEASING), int(Stage.GAP_TRAVEL),
                                               int(Stage.RETURN))


def _extra(screw: ScrewNut, th: float, energy: float, stuck: bool) -> dict[str, float]:
    """PlantState.extra of the IEPB, from the values of one instant (built when read)."""
    return {"nut_travel": screw.nut_travel(th), "compression": screw.compression(th),
            "electrical_energy": energy, "standstill": 1.0 if stuck else 0.0}


class IepbPlant(MotorDrive, Plant):
    """The IEPB actuator: PWM duty in, motor angle / current / clamp force / stage out."""

    name = "iepb"
    params_type = IepbParams

    def __init__(self, params: IepbParams | None = None) -> None:
        super().__init__()
        p = params if params is not None else IepbParams()
        if not isinstance(p, IepbParams):
            raise TypeError(f"params must be IepbParams, got {type(p).__name__}")
        self.params = p
        self._derive()
        self.reset()

    def _derive(self) -> None:
        """Everything computed from the parameters (at start, and again when a fault changes one)."""
        p = self.params
        self.screw = ScrewNut(gear_ratio=p.gear_ratio, pitch=p.screw_pitch, radius=p.screw_radius,
                              friction=p.screw_friction, nut_viscous=p.nut_viscous, nut_mass=p.nut_mass,
                              gap_angle=p.gap_angle, stiffness=p.brake_stiffness, damping=p.brake_damping)
        # the winding keeps its temperature through a change of parameters (a fault mid-run)
        self.winding = self._carried_winding(p)
        self.motor = DcMotor(resistance=self.winding.resistance, inductance=p.inductance,
                             emf_constant=p.emf_constant,
                             torque_constant=p.torque_constant,
                             inertia=p.motor_inertia + self.screw.reflected_inertia,
                             viscous=p.motor_viscous + self.screw.reflected_viscous,
                             coulomb=p.motor_coulomb, static=p.motor_static,
                             stribeck_speed=p.stribeck_speed, stribeck_exponent=p.stribeck_exponent)
        # hot-loop constants
        self._gap = p.gap_angle
        self._kf = self.screw.force_per_rad
        self._bf = self.screw.force_per_speed
        self._cf = self.screw.torque_per_newton_fwd
        self._cb = self.screw.torque_per_newton_bwd
        self._tc = p.motor_coulomb
        self._ts = p.motor_static
        self._ws = p.stribeck_speed
        self._gauss = p.stribeck_exponent == 2.0
        self._dl = p.stribeck_exponent
        self._x_flat = flat_ratio(p.motor_coulomb, p.motor_static, p.stribeck_exponent)
        self._km = p.torque_constant
        self._ke = p.emf_constant
        self._stop = p.end_stop_angle
        self._vclamp = p.supply_voltage + 2.0 * p.diode_drop
        self._ilim = p.current_limit
        self._papers_motor = papers_motor(p)
        self._frame: tuple | None = None  # (dt, params, n, h, zoh) of the last frame length
        self._state = None

    # -- Plant interface -----------------------------------------------------------------
    def reset(self) -> None:
        self._t = 0.0
        self._i = 0.0
        self._w = 0.0
        self._th = 0.0
        self._stuck = True
        self._dir = 1
        self._stage = int(Stage.REST)
        self._voltage = 0.0
        self._energy = 0.0
        self._reset_drive()
        self._state: PlantState | None = None

    @property
    def state(self) -> PlantState:
        s = self._state
        if s is None:
            th, w = self._th, self._w
            excess = th - self._gap  # ScrewNut.clamp_force, inlined
            force = self._kf * excess + self._bf * w if excess > 0.0 else 0.0
            s = lazy_state(self._t, th, w, self._i, force if force > 0.0 else 0.0, self._stage, self._voltage,
                           _extra, (self.screw, th, self._energy, self._stuck))
            self._state = s
        return s

    #: False runs every frame through the general segment loop (the fast path's reference in the tests)
    fast_path = True

    def _advance(self, u: PlantInput, dt: float) -> None:
        i0, chopped = self._i, self.limited_time
        self._mechanics(u, dt)
        self._after_frame(i0, chopped, dt)

    def _mechanics(self, u: PlantInput, dt: float) -> None:
        """One frame of the electro-mechanics, the winding's resistance held."""
        p = self.params
        f = self._frame
        if f is None or f[0] != dt or f[1] is not p:
            n = max(1, math.ceil(dt / p.max_substep - 1e-9))
            h = dt / n
            f = self._frame = (dt, p, n, h, self.motor.zoh(h))
        _dt, _p, n, h, z = f
        driven = bool(u.enable)
        u_drive = u.duty * p.supply_voltage
        fast = driven and not self._stuck and self.fast_path and not self._ilim
        k = self._fast_substeps(n, z, u_drive) if fast else 0
        if k == n:  # all substeps moving: the stage follows from contact and direction
            self._voltage = u_drive
            if self._th > self._gap:
                self._stage = _CLAMPING if self._dir > 0 else _RELEASING
            else:
                self._stage = _GAP_TRAVEL if self._dir > 0 else _RETURN
            self._state = None
            return
        self._substeps(n - k, h, z, driven, u_drive)
        self._finish_step(driven, u_drive)

    def _fast_substeps(self, n: int, z: Zoh, volts: float) -> int:
        """The common case inlined: driven and moving, no stop or end stop in the substep.

        The same arithmetic as `_move_segment` with `_ext_torque` and `_apply`, in the
        same order (shared partial sums are computed once), so the results are
        bit-identical. Returns how many substeps were done; at the first one with an
        event it stops, and the general loop redoes that substep.
        """
        i, w, th, fwd, energy = self._i, self._w, self._th, self._dir > 0, self._energy
        gap, kf, bf, cf, cb, stop = self._gap, self._kf, self._bf, self._cf, self._cb, self._stop
        tc, dts, ws, gauss, dl, x_flat = self._tc, self._ts - self._tc, self._ws, self._gauss, self._dl, self._x_flat
        ii, iw, it, wi, ww, wt = z.ii, z.iw, z.it, z.wi, z.ww, z.wt
        ai, aw, at, qi, qw, qt = z.ai, z.aw, z.at, z.qi, z.qw, z.qt
        iuv, wuv, auv, quv = z.iu * volts, z.wu * volts, z.au * volts, z.qu * volts
        exp = math.exp
        k = 0
        while k < n:
            bw = wi * i + ww * w + wuv  # the parts of w1 and dth the torque does not change
            ba = ai * i + aw * w + auv
            # predictor: the torque at the start
            x = (w if w >= 0.0 else -w) / ws
            fr = tc if x >= x_flat else tc + dts * (exp(-x * x) if gauss else exp(-(x ** dl)))
            excess = th - gap
            if excess > 0.0 and (force := kf * excess + bf * w) > 0.0:
                tq = (fr + force * cf) if fwd else (force * cb - fr)
            else:
                tq = fr if fwd else -fr
            w1 = bw + wt * tq
            dth = ba + at * tq
            # corrector: the torque at the midpoint
            wm = 0.5 * (w + w1)
            x = (wm if wm >= 0.0 else -wm) / ws
            fr = tc if x >= x_flat else tc + dts * (exp(-x * x) if gauss else exp(-(x ** dl)))
            excess = (th + 0.5 * dth) - gap
            if excess > 0.0 and (force := kf * excess + bf * wm) > 0.0:
                tq = (fr + force * cf) if fwd else (force * cb - fr)
            else:
                tq = fr if fwd else -fr
            w1 = bw + wt * tq
            th1 = th + (ba + at * tq)
            if (w1 < 0.0) if fwd else (w1 > 0.0 or th1 < stop):  # stops here: the general loop does it
                break
            energy += volts * (qi * i + qw * w + quv + qt * tq)
            i = ii * i + iw * w + iuv + it * tq
            w, th = w1, th1
            k += 1
        self._i, self._w, self._th, self._energy = i, w, th, energy
        return k

    def _substeps(self, n: int, h: float, z: Zoh, driven: bool, u_drive: float) -> None:
        """The general loop: each substep cut into segments at the events (stick, breakaway, end stop)."""
        for _ in range(n):
            rem = h
            for _guard in range(16):
                if rem <= 0.0:
                    break
                if driven:
                    volts: float | None = self._chop(u_drive, rem) if self._ilim else u_drive
                elif self._i != 0.0:
                    volts = -self._vclamp if self._i > 0.0 else self._vclamp
                else:
                    volts = None
                if self._stuck:
                    rem = self._stuck_segment(rem, volts, not driven)
                elif volts is None:
                    rem = self._coast_segment(rem)
                else:
                    rem = self._move_segment(rem, volts, z, not driven)
            else:  # pathological chatter at a band edge: hold the rest of the substep
                if rem > 0.0 and self._stuck and volts is not None:
                    self._i = self.motor.current_at(self._i, volts, 0.0, rem)

    def _finish_step(self, driven: bool, u_drive: float) -> None:
        if driven:
            self._voltage = self._chop(u_drive, 0.0) if self._ilim else u_drive
        elif self._i != 0.0:
            self._voltage = -self._vclamp if self._i > 0.0 else self._vclamp
        else:
            self._voltage = self._ke * self._w
        self._stage = int(self.screw.stage(self._th, self._dir, self._stuck, self._stage))
        self._state = None

    def report(self) -> dict[str, object]:
        """What the model says about the run beyond its state: the winding's heating, the current limit."""
        return drive_report(self.winding, self._ilim, self.limited_time)

    # -- torques ---------------------------------------------------------------------------
    def _ext_torque(self, w: float, th: float, d: int) -> float:
        """Nonlinear torque opposing motion in direction d: Coulomb/Stribeck + screw load [N m]."""
        x = (w if w >= 0.0 else -w) / self._ws
        decay = math.exp(-x * x) if self._gauss else math.exp(-(x ** self._dl))
        fr = self._tc + (self._ts - self._tc) * decay
        excess = th - self._gap
        if excess > 0.0:
            force = self._kf * excess + self._bf * w
            if force > 0.0:
                return (fr + force * self._cf) if d > 0 else (force * self._cb - fr)
        return fr if d > 0 else -fr

    def _band(self) -> tuple[float, float]:
        """Motor current range that leaves the stuck shaft standing [A] (the torque band / km).

        Kept in current units: compared as torques, km * (edge / km) can round beyond the edge
        (6.9e-18 N m below it at the -4.94 A edge at 300 rad), and a current put on the edge
        counted as beyond it. At the retracted end stop the band is open below."""
        excess = self._th - self._gap
        force = self._kf * excess if excess > 0.0 else 0.0
        km = self._km
        lo = (force * self._cb - self._ts) / km
        hi = (force * self._cf + self._ts) / km
        if self._th <= self._stop + 1e-9:
            lo = -math.inf
        return lo, hi

    # -- segments ---------------------------------------------------------------------------
    def _stuck_segment(self, rem: float, volts: float | None, open_bridge: bool) -> float:
        """Standing: the current follows its exponential (speed 0) until it leaves the band
        `_band` gives, or the freewheeling current dies out. Returns the time left in the substep."""
        lo, hi = self._band()
        i0 = self._i
        if i0 > hi:
            self._stuck, self._dir = False, 1
            return rem
        if i0 < lo:
            self._stuck, self._dir = False, -1
            return rem
        if volts is None:  # open bridge, no current: nothing drives the shaft
            return 0.0
        m = self.motor
        i_inf = volts / m.resistance
        # the current heads for i_inf: find when it crosses a band edge (or 0 on an open bridge)
        t_f = m.time_to_current(i0, volts, 0.0, hi) if i_inf > hi else math.inf
        t_b = m.time_to_current(i0, volts, 0.0, lo) if i_inf < lo else math.inf
        t_z = m.time_to_current(i0, volts, 0.0, 0.0) if open_bridge else math.inf
        t = min(rem, t_f, t_b, t_z)
        decay = math.exp(-t / m.tau_e)
        self._i = i_inf + (i0 - i_inf) * decay
        self._energy += volts * (i_inf * t + (i0 - i_inf) * m.tau_e * (1.0 - decay))
        if t == t_f and t < rem:
            self._i = hi
            self._stuck, self._dir = False, 1
        elif t == t_b and t < rem:
            self._i = lo
            self._stuck, self._dir = False, -1
        elif t == t_z and t < rem:
            self._i = 0.0
        return rem - t

    def _pulled_back(self, rem: float, volts: float, d: int, open_bridge: bool) -> float:
        """A slip from rest that reverses within its segment: stay standing, the current following
        its exponential back to the band's edge (put on it: inside the band from there).

        The current is beyond the band on side d while the drive already pulls it back (a braking
        current as the shaft runs into the retracted stop, a weak reverse duty after a reverse pulse
        stopped the shaft in the clamp): the shaft would slip only for the microseconds until the
        current crosses the edge, a motion far below the sensors' resolution. The zero-crossing
        search, starting at rest, finds that reversal at 0 s, so the slip made no progress, in every
        segment. When the substep began standing, the 16-segment guard then stepped the current but
        booked no energy; when it began with a move (the shaft stopping or reaching the stop), the
        guard ended unstuck and the current stayed frozen for good (-6.31 A at 287 rad, the shaft
        standing even at full forward duty). Returns the time left in the substep."""
        m = self.motor
        lo, hi = self._band()
        edge = hi if d > 0 else lo
        i0 = self._i
        i_inf = volts / m.resistance
        t_z = m.time_to_current(i0, volts, 0.0, 0.0) if open_bridge else math.inf
        t = min(rem, m.time_to_current(i0, volts, 0.0, edge), t_z)
        decay = math.exp(-t / m.tau_e)
        self._energy += volts * (i_inf * t + (i0 - i_inf) * m.tau_e * (1.0 - decay))
        self._i = i_inf + (i0 - i_inf) * decay if t == rem else 0.0 if t == t_z else edge
        self._w, self._stuck = 0.0, True
        return rem - t

    def _apply(self, z: Zoh, i0: float, w0: float, volts: float, tq: float) -> tuple[float, float, float, float]:
        return (z.ii * i0 + z.iw * w0 + z.iu * volts + z.it * tq,
                z.wi * i0 + z.ww * w0 + z.wu * volts + z.wt * tq,
                z.ai * i0 + z.aw * w0 + z.au * volts + z.at * tq,
                z.qi * i0 + z.qw * w0 + z.qu * volts + z.qt * tq)

    def _move_segment(self, rem: float, volts: float, z: Zoh, open_bridge: bool) -> float:
        i0, w0, th0, d = self._i, self._w, self._th, self._dir
        seg = rem
        zero_current = False
        if open_bridge:
            t_z = self.motor.time_to_current(i0, volts, w0, 0.0)
            if t_z < seg:
                seg, zero_current = t_z, True
        zz = z if seg == z.h else self.motor.zoh(seg, cache=False) if seg > 0.0 else None
        if zz is None:
            self._i = 0.0
            return rem
        # predictor-corrector on the nonlinear torque
        tq = self._ext_torque(w0, th0, d)
        i1, w1, dth, dq = self._apply(zz, i0, w0, volts, tq)
        tq = self._ext_torque(0.5 * (w0 + w1), th0 + 0.5 * dth, d)
        i1, w1, dth, dq = self._apply(zz, i0, w0, volts, tq)
        th1 = th0 + dth
        if w1 * d < 0.0:  # the shaft stops inside the segment: stick at the zero crossing
            seg0 = self._zero_crossing(seg, i0, w0, w1, volts, tq, d)
            if seg0 > 1e-9:
                i1, _w, dth, dq = self._apply(self.motor.zoh(seg0, cache=False), i0, w0, volts, tq)
                self._th = th0 + dth
                self._i = i1
                self._energy += volts * dq
            elif w0 == 0.0:  # a slip from rest that reverses at once: no progress, stand instead
                return self._pulled_back(rem, volts, d, open_bridge)
            self._w = 0.0
            self._stuck = True
            return rem - seg0
        if d < 0 and th1 < self._stop:  # hits the end stop
            frac = (th0 - self._stop) / (th0 - th1)
            seg0 = frac * seg
            if seg0 > 1e-9:
                i1, _w, dth, dq = self._apply(self.motor.zoh(seg0, cache=False), i0, w0, volts, tq)
                self._i = i1
                self._energy += volts * dq
            self._th = self._stop
            self._w = 0.0
            self._stuck = True
            return rem - seg0
        self._i, self._w, self._th = (0.0 if zero_current else i1), w1, th1
        self._energy += volts * dq
        return rem - seg

    def _zero_crossing(self, seg: float, i0: float, w0: float, w1: float, volts: float, tq: float,
                       d: int) -> float:
        """When w(t) of the exact segment solution crosses 0 (Illinois regula falsi, < 0.1 us).

        The speed is far from linear across a reversal (the current swings within
        tau_e), so linear interpolation alone would misplace the instant it sticks.
        """
        t_lo, w_lo, t_hi, w_hi = 0.0, w0, seg, w1
        t = seg * w0 / (w0 - w1)
        side = 0
        for _ in range(12):
            if t_hi - t_lo < 1e-7 or t <= 0.0:
                break
            z = self.motor.zoh(t, cache=False)
            wt = z.wi * i0 + z.ww * w0 + z.wu * volts + z.wt * tq
            if wt * d > 0.0:          # still moving: the crossing is later
                t_lo, w_lo = t, wt
                if side == -1:
                    w_hi *= 0.5
                side = -1
            else:
                t_hi, w_hi = t, wt
                if side == 1:
                    w_lo *= 0.5
                side = 1
            t = t_lo + (t_hi - t_lo) * w_lo / (w_lo - w_hi)
        return t_hi if t_hi - t_lo < 1e-7 else t

    def _coast_segment(self, rem: float) -> float:
        """Open bridge, no current: J w' = -b w - T, T held at the segment midpoint."""
        m = self.motor
        w0, th0, d = self._w, self._th, self._dir
        tau = m.inertia / m.viscous
        decay = math.exp(-rem / tau)

        def run(tq: float, t: float, e: float) -> tuple[float, float]:
            w_inf = -tq / m.viscous
            return w_inf + (w0 - w_inf) * e, th0 + w_inf * t + (w0 - w_inf) * tau * (1.0 - e)

        tq = self._ext_torque(w0, th0, d)
        w1, th1 = run(tq, rem, decay)
        tq = self._ext_torque(0.5 * (w0 + w1), 0.5 * (th0 + th1), d)
        w1, th1 = run(tq, rem, decay)
        if w1 * d < 0.0:
            w_inf = -tq / m.viscous
            ratio = (w0 - w_inf) / (-w_inf)
            t_c = tau * math.log(ratio) if ratio > 1.0 else 0.0
            t_c = min(t_c, rem)
            _w, self._th = run(tq, t_c, math.exp(-t_c / tau))
            self._w, self._stuck = 0.0, True
            return rem - t_c
        if d < 0 and th1 < self._stop:
            self._th, self._w, self._stuck = self._stop, 0.0, True
            return 0.0
        self._w, self._th = w1, th1
        return 0.0

    # -- checks -----------------------------------------------------------------------------
    def stall_current(self) -> float:
        """U/Ra at full duty [A] (25.8 A at the defaults)."""
        return self.motor.stall_current(self.params.supply_voltage)
