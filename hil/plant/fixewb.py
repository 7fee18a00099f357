"""The fixed-calliper electronic wedge brake plant: H-bridge + DC motor + gear + ball screw + wedges + G(s).

Paper 001 (Ahmad et al., "Modelling and Control of a Fixed Calliper-Based
Electronic Wedge Brake"); readings of its garbled equations and the source of
every parameter: docs/fixewb.md.

Chain, from the bridge to the pads:
- DC motor (`hil.plant.motor.DcMotor`): armature circuit + rotor, the linear part
  stepped exactly (zero-order hold over each substep), Coulomb/Stribeck friction
  and the wedge load as the held nonlinear torque.
- Gear (motor : drive shaft = `gear_ratio`) and ball-screw drive shaft (`screw_lead`
  per revolution) moving the slider beam; the potentiometer measures the
  drive-shaft angle, which is `PlantState.shaft_angle` (0 = A0, retracted, full
  pad gap).
- The pad gap: the slider first travels `pad_gap / tan(wedge_angle)` (0.5 mm of
  pad travel = 1.87 mm of slider = 5.86 rad of shaft) with no force.
- Clamp force: the paper's identified model from shaft angle past contact [deg] to
  clamp force [N],

      G(s) = 1.508 / (s^2 + 0.571 s + 0.7492)      (DC gain 2.013 N/deg, wn 0.866 rad/s, zeta 0.33)

  as the state space x = [F, dF/dt], discretised exactly with a first-order hold
  on its input (the angle moves linearly within a substep, so the motor's
  motion is taken into account within the substep too; for a held angle it is the
  exact step response). The pads cannot pull: the force is max(0, F), and once the
  shaft is back in the gap and F has decayed to 0 the pads are off the disc and the
  state is cleared (the model's undershoot does not survive separation).
- Reaction on the motor from the wedge statics (`hil.plant.wedge`, eq. 8-9): the
  slider carries 2 Fc (tan(alpha_w) - mu), which the ball screw and gear reflect
  onto the motor with the drive efficiency (power flowing to the load: divided by
  it, back-driven: multiplied). For mu < tan(alpha_w) (0.268 at 15 deg) the load
  pushes the wedge back (the brake releases when unpowered); above it the disc's
  drag pulls the wedge in (self-reinforcement) and the motor must hold it back.

Stick/slip: the shaft stands still while the motor torque stays within the band
its static friction and the load can hold (the instant it leaves the band is
solved from the current's exponential); a speed reversal sticks it at the zero
crossing (interpolated within the substep, then stepped exactly to it). End stops
at `end_stop_angle` (retracted) and `stroke_angle` (full slider stroke), inelastic; standing
against one, the stop takes any torque into it (the current goes on to the stall current).
Each 1 ms frame is cut into `max_substep` pieces (4); the linear parts are exact,
so the remaining error is the held nonlinear torque and the interpolated events:
~0.003 rad and ~0.06 N against a 10 us reference over an apply/hold/reverse/open
sequence.

H-bridge as in the IEPB: enable=True applies U = duty * supply (duty 0 shorts the
motor); enable=False opens it: a flowing current freewheels through the body
diodes against supply + 2 diode drops until it reaches 0; a back-driven motor whose
back-EMF exceeds that clamp drives current through the diodes (braking).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hil.params import Params, flat_ratio, param
from hil.plant import wedge
from hil.plant.base import Plant, PlantInput, PlantState, lazy_state
from hil.plant.motor import DcMotor, Zoh
from hil.plant.screw_nut import Stage
from hil.plant.thermal import MotorDrive, Winding, drive_report, papers_motor

DEG = math.pi / 180.0
#: the clamp-force models a FIXEWB plant can run: the paper's identified G(s), or the wedge's statics
WEDGE_MODELS = ("gs", "physical")
#: the stage says releasing once the clamp force has fallen this fraction of its peak since it was last clamping
#: (and clamping again once it has risen as far above its low): past a step's overshoot (23 % of 1.23 is 19 %)
RELEASE_FRACTION = 0.2
RELEASE_BAND = 50.0  # N, the least fall (or rise) that changes the stage: ~4 N m of brake torque


@dataclass(frozen=True)
class FixewbParams(Params):
    """Every parameter of the FIXEWB plant, SI units (G(s) in the paper's deg). Sources: docs/fixewb.md."""

    # supply and H-bridge
    supply_voltage: float = param(12.0, "V", "paper", "12 V vehicle supply (introduction); duty scales it")
    diode_drop: float = param(0.7, "V", "assumed", "H-bridge body diode; shapes only the open-bridge current decay",
                              strict=False)
    # DC motor: a 12 V brushed permanent-magnet motor of the ~100 W class (docs/fixewb.md: why)
    resistance: float = param(0.25, "ohm", "assumed", "Ra: 48 A stall current at 12 V, typical of a ~100 W 12 V motor")
    inductance: float = param(1.5e-4, "H", "assumed", "La: tau_e = 0.6 ms; the 1 ms loops hardly see it")
    emf_constant: float = param(0.012, "V s/rad", "assumed",
                                "Ke: no-load ~9200 rpm at 12 V, drive shaft 241 rad/s after the gear")
    torque_constant: float = param(0.012, "N m/A", "assumed", "Km = Ke in SI units (ideal PM motor); stall 0.58 N m")
    motor_inertia: float = param(1.2e-5, "kg m^2", "assumed", "rotor; mechanical time constant ~22 ms with the load")
    motor_viscous: float = param(1.0e-5, "N m s/rad", "assumed",
                                 "bearing/brush drag; with Coulomb and shaft drag ~1.7 A no-load current",
                                 strict=False)
    motor_coulomb: float = param(5.0e-3, "N m", "assumed", "brush + bearing Coulomb friction, 0.4 A worth",
                                 strict=False)
    motor_static: float = param(7.0e-3, "N m", "assumed", "breakaway 1.4 x Coulomb (the shaft can stand still)",
                                strict=False)
    stribeck_speed: float = param(10.0, "rad/s", "assumed", "Stribeck region of the motor friction, < 1 % of top speed")
    stribeck_exponent: float = param(2.0, "1", "assumed", "Gaussian Stribeck curve, the usual choice")
    # winding temperature (hil/plant/thermal.py) and the H-bridge's current limit
    winding_temperature: float = param(25.0, "degC", "assumed", "winding at the start of the run; the resistance "
                                       "above is taken at 25 C", minimum=-40.0, strict=False, maximum=200.0)
    ambient_temperature: float = param(25.0, "degC", "assumed", "air around the motor, where the winding cools to",
                                       minimum=-40.0, strict=False, maximum=150.0)
    thermal_resistance: float = param(0.0, "K/W", "assumed", "winding to ambient; 0: no self-heating (the IEPB "
                                      "paper's fixed Ra); ~4 K/W for a 100 W brushed motor", strict=False)
    thermal_time_constant: float = param(120.0, "s", "assumed", "winding to ambient, R_th C: ~30 J/K of winding "
                                         "at 4 K/W")
    current_limit: float = param(0.0, "A", "assumed", "the H-bridge's current limit, chopping the duty; 0: none "
                                 "(the paper's H-bridge)", strict=False)
    # gear, ball-screw drive shaft, slider beam
    gear_ratio: float = param(4.0, "1", "assumed",
                              "motor : drive shaft; stall torque at the shaft (2 N m) holds 20 kN at mu 0.2..0.35")
    drive_efficiency: float = param(0.85, "1", "assumed", "gear (0.95) x ball screw (0.9), both power directions")
    screw_lead: float = param(2.0e-3, "m", "assumed", "ball-screw lead per drive-shaft revolution (8 x 2 class)")
    shaft_inertia: float = param(1.0e-5, "kg m^2", "assumed", "drive shaft + screw + output gear, at the shaft")
    shaft_viscous: float = param(1.0e-4, "N m s/rad", "assumed", "ball-screw and bearing drag at the drive shaft",
                                 strict=False)
    slider_mass: float = param(0.3, "kg", "assumed",
                               "slider beam + inner wedges; reflected (lead / 2 pi N)^2 it is ~1e-3 of the rotor",
                               strict=False)
    # wedges, pads, disc (paper)
    wedge_angle: float = param(15.0 * DEG, "rad", "paper", "alpha_w = 15 deg (section 1), above the 14.04 deg "
                               "critical angle at mu 0.25")
    pad_friction: float = param(0.25, "1", "paper", "mu of the pad (SAE code E: 0.25-0.35, Table A1); "
                                "self-reinforcement above tan(alpha_w) = 0.268", strict=False)
    effective_radius: float = param(0.15, "m", "paper", "R_eff = 150 mm (section 2.2); Tb = 2 mu Fc R_eff")
    pad_gap: float = param(0.5e-3, "m", "paper", "initial pad gap ~0.5 mm set with a feeler gauge (section 1.2); "
                           "= 5.86 rad (336 deg) of drive shaft", strict=False)
    # identified clamp-force model G(s) = tf_gain / (s^2 + tf_a1 s + tf_a0), angle past contact in deg
    tf_gain: float = param(1.508, "N/(deg s^2)", "paper", "numerator of G(s), eq. 10")
    tf_a1: float = param(0.571, "1/s", "paper", "s coefficient of G(s)'s denominator, eq. 10")
    tf_a0: float = param(0.7492, "1/s^2", "paper", "constant of G(s)'s denominator, eq. 10; DC gain 2.013 N/deg")
    # the physical wedge option (wedge_model = "physical", hil/plant/wedge.py WedgeClamp) and G(s)'s range
    pad_stiffness: float = param(1.39e6, "N/m", "calibrated", "pad (and force sensor) in series with the "
                                 "calliper: G(s)'s static 2.013 N/deg at 15 deg, 0.3 mm at 400 N")
    calliper_stiffness: float = param(5.0e7, "N/m", "assumed", "fixed calliper frame, 50 kN/mm: a passenger "
                                      "car's; the pad dominates the series")
    pad_damping: float = param(1.0e3, "N s/m", "assumed", "on the pad's approach speed: ~20 N at full shaft "
                               "speed, as the IEPB's b_brake", strict=False)
    tf_identified_force: float = param(600.0, "N", "assumed", "top of the clamp force G(s) was identified and "
                                       "validated at: the paper's 200 deg step (~400 N, Fig. 8-12), 537 N with "
                                       "G(s)'s overshoot, +10 %; beyond it the plant reports G(s) extrapolating")
    # travel limits and numerics
    end_stop_angle: float = param(-0.5, "rad", "assumed",
                                  "retracted stop of the slider, 0.16 mm of slider travel behind A0 (0.5 mm gap)",
                                  minimum=-math.inf)
    stroke_angle: float = param(300.0, "rad", "assumed",
                                "full slider stroke (95 mm): beyond the ~150 rad G(s) needs for 1200 N m; "
                                "stops a self-reinforcing wedge that runs away")
    max_substep: float = param(2.5e-4, "s", "numerical", "longest internal substep: 4 per 1 ms frame")

    def _check(self) -> None:
        if self.motor_static < self.motor_coulomb:
            raise ValueError(f"motor_static must be >= motor_coulomb, got {self.motor_static} < {self.motor_coulomb}")
        if not self.wedge_angle < 0.5 * math.pi:
            raise ValueError(f"wedge_angle must be below pi/2 rad, got {self.wedge_angle!r}")
        if not self.drive_efficiency <= 1.0:
            raise ValueError(f"drive_efficiency must be <= 1, got {self.drive_efficiency!r}")
        if not self.end_stop_angle < 0.0 < self.gap_angle < self.stroke_angle:
            raise ValueError("need end_stop_angle < 0 (A0) < gap angle < stroke_angle, got "
                             f"{self.end_stop_angle!r}, {self.gap_angle!r}, {self.stroke_angle!r}")

    # -- derived quantities -------------------------------------------------------------
    @property
    def slider_travel_per_rad(self) -> float:
        """Slider travel per radian of drive shaft, lead / 2 pi [m/rad]."""
        return self.screw_lead / (2.0 * math.pi)

    @property
    def gap_slider_travel(self) -> float:
        """Slider travel that closes the pad gap, gap / tan(alpha_w) [m] (1.87 mm)."""
        return wedge.slider_travel_for_gap(self.pad_gap, self.wedge_angle)

    @property
    def gap_angle(self) -> float:
        """The pad gap as drive-shaft angle from A0 to contact [rad] (5.86 rad = 336 deg)."""
        return self.gap_slider_travel / self.slider_travel_per_rad

    @property
    def force_per_degree(self) -> float:
        """Static gain of G(s), tf_gain / tf_a0 [N/deg] (2.013)."""
        return self.tf_gain / self.tf_a0

    @property
    def brake_torque_per_newton(self) -> float:
        """Brake torque per newton of clamp force, 2 mu R_eff [m], as the plant computes it."""
        return wedge.brake_torque(1.0, self.pad_friction, self.effective_radius)


def _expm(m: np.ndarray) -> np.ndarray:
    """Matrix exponential by scaling and squaring of a Taylor series (small matrices, init only)."""
    norm = float(np.max(np.sum(np.abs(m), axis=1)))
    s = max(0, int(math.ceil(math.log2(norm))) + 1) if norm > 0.5 else 0
    a = m / (2.0 ** s)
    term = np.eye(m.shape[0])
    out = term.copy()
    for k in range(1, 24):
        term = term @ a / k
        out = out + term
    for _ in range(s):
        out = out @ out
    return out


class ClampForceModel:
    """G(s) = b0 / (s^2 + a1 s + a0) from angle past contact [deg] to clamp force [N], exact per step.

    State x = [F, F']; over a step h the input goes linearly from u0 to u1 (first-order
    hold; u0 = u1 is the zero-order hold):

        x1 = Phi x0 + Gamma_a u0 + Gamma_b (u1 - u0)

    with Phi, Gamma_a, Gamma_b from the exponential of the augmented matrix
    [[A, B, 0], [0, 0, 1], [0, 0, 0]] h. Steps of one length are cached.
    """

    def __init__(self, b0: float, a1: float, a0: float) -> None:
        for label, value in (("b0", b0), ("a1", a1), ("a0", a0)):
            if not (value > 0.0 and math.isfinite(value)):
                raise ValueError(f"G(s) coefficient {label} must be positive and finite, got {value!r}")
        self.b0, self.a1, self.a0 = b0, a1, a0
        self._cache: dict[float, tuple[float, ...]] = {}
        self.reset()

    @property
    def dc_gain(self) -> float:
        """Static gain [N/deg]."""
        return self.b0 / self.a0

    @property
    def natural_frequency(self) -> float:
        """wn [rad/s]."""
        return math.sqrt(self.a0)

    @property
    def damping_ratio(self) -> float:
        """zeta."""
        return self.a1 / (2.0 * math.sqrt(self.a0))

    def reset(self) -> None:
        self.force = 0.0
        self.rate = 0.0

    def coefficients(self, h: float) -> tuple[float, ...]:
        """(p11, p12, p21, p22, ga1, ga2, gb1, gb2) of the step of length h."""
        c = self._cache.get(h)
        if c is None:
            if not (h > 0.0 and math.isfinite(h)):
                raise ValueError(f"step must be positive, got {h!r}")
            m = np.zeros((4, 4))
            m[0, 1] = 1.0
            m[1, 0], m[1, 1], m[1, 2] = -self.a0, -self.a1, self.b0
            m[2, 3] = 1.0
            e = _expm(m * h)
            # u' enters as (u1 - u0) / h
            c = (float(e[0, 0]), float(e[0, 1]), float(e[1, 0]), float(e[1, 1]),
                 float(e[0, 2]), float(e[1, 2]), float(e[0, 3]) / h, float(e[1, 3]) / h)
            if len(self._cache) < 64:
                self._cache[h] = c
        return c

    def step(self, u0: float, u1: float, h: float) -> float:
        """Advance by h with the input moving linearly from u0 to u1 [deg]; return F [N] (may be < 0)."""
        p11, p12, p21, p22, ga1, ga2, gb1, gb2 = self.coefficients(h)
        f, r = self.force, self.rate
        du = u1 - u0
        self.force = p11 * f + p12 * r + ga1 * u0 + gb1 * du
        self.rate = p21 * f + p22 * r + ga2 * u0 + gb2 * du
        return self.force

    def step_response(self, t: float, u: float) -> float:
        """Closed-form response to a step of u [deg] at t = 0 from rest [N] (underdamped case; for checks)."""
        wn, z = self.natural_frequency, self.damping_ratio
        if not z < 1.0:
            raise ValueError("closed form written for the underdamped case only")
        wd = wn * math.sqrt(1.0 - z * z)
        return self.dc_gain * u * (1.0 - math.exp(-z * wn * t) * (math.cos(wd * t)
                                                                   + z / math.sqrt(1.0 - z * z) * math.sin(wd * t)))


def _extra(consts: tuple[float, ...], force: float, w: float, th: float, rate: float,
           stuck: bool) -> dict[str, float]:
    """PlantState.extra of the FIXEWB, from the values of one instant (built when read)."""
    tb_per_newton, travel_per_rad, gap, tan_wedge, load_per_newton, c = consts
    return {"brake_torque": force * tb_per_newton,
            "motor_speed": w,
            "slider_travel": th * travel_per_rad,
            "pad_gap": max(0.0, gap - th) * travel_per_rad * tan_wedge,
            "slider_force": force * load_per_newton / c,
            "load_torque": force * load_per_newton,
            "force_rate": rate,
            "standstill": 1.0 if stuck else 0.0}


class FixewbPlant(MotorDrive, Plant):
    """The FIXEWB actuator: PWM duty in; drive-shaft angle, current, clamp force, stage out."""

    name = "fixewb"
    params_type = FixewbParams

    def __init__(self, params: FixewbParams | None = None, wedge_model: str = "gs") -> None:
        """wedge_model: "gs" (the paper's G(s), the default) or "physical" (`wedge.WedgeClamp`)."""
        super().__init__()
        p = params if params is not None else FixewbParams()
        if not isinstance(p, FixewbParams):
            raise TypeError(f"params must be FixewbParams, got {type(p).__name__}")
        if wedge_model not in WEDGE_MODELS:
            raise ValueError(f"wedge_model must be one of {', '.join(WEDGE_MODELS)}, got {wedge_model!r}")
        self.params = p
        self.wedge_model = wedge_model
        self.force_model: ClampForceModel | wedge.WedgeClamp | None = None
        self.winding: Winding | None = None
        self._derive()
        self.reset()

    def _derive(self) -> None:
        """Everything computed from the parameters (at start, and again when a fault changes one).

        The clamp-force model keeps its state (force and rate) through a change of G(s), the winding
        its temperature."""
        p = self.params
        n = p.gear_ratio
        #: slider travel per radian of MOTOR angle [m/rad]
        self._c = p.slider_travel_per_rad / n
        self._derive_motor(p)
        self._derive_force_model(p)
        # hot-loop constants
        self._n = n
        self._gap = p.gap_angle
        self._lo_stop = p.end_stop_angle
        self._hi_stop = p.stroke_angle
        self._eta = p.drive_efficiency
        #: motor torque per newton of clamp force (slider force 2 Fc (tan a - mu), lead, gear), no efficiency
        self._load_per_newton = wedge.slider_force(1.0, p.wedge_angle, p.pad_friction) * self._c
        self._tb_per_newton = p.brake_torque_per_newton
        self._km = p.torque_constant
        self._ke = p.emf_constant
        self._vs = p.supply_voltage
        self._vclamp = p.supply_voltage + 2.0 * p.diode_drop
        self._ilim = p.current_limit
        self._papers_motor = papers_motor(p)
        self._ts = p.motor_static
        self._tan_wedge = math.tan(p.wedge_angle)
        self._x_flat = flat_ratio(p.motor_coulomb, p.motor_static, p.stribeck_exponent)
        self._extra_consts = (self._tb_per_newton, p.slider_travel_per_rad, self._gap, self._tan_wedge,
                              self._load_per_newton, self._c)
        self._frame: tuple | None = None  # (dt, params, n, h, zoh, G(s) coefficients) of the last frame length
        self._state = None

    def _derive_motor(self, p: FixewbParams) -> None:
        n = p.gear_ratio
        inertia = p.motor_inertia + p.shaft_inertia / n ** 2 + p.slider_mass * self._c ** 2
        viscous = p.motor_viscous + p.shaft_viscous / n ** 2
        self.winding = self._carried_winding(p)
        self.motor = DcMotor(resistance=self.winding.resistance, inductance=p.inductance,
                             emf_constant=p.emf_constant,
                             torque_constant=p.torque_constant, inertia=inertia, viscous=viscous,
                             coulomb=p.motor_coulomb, static=p.motor_static,
                             stribeck_speed=p.stribeck_speed, stribeck_exponent=p.stribeck_exponent)

    def _derive_force_model(self, p: FixewbParams) -> None:
        #: the G(s) range: the clamp force beyond which G(s) extrapolates (inf: the physical wedge)
        self._tf_range = p.tf_identified_force if self.wedge_model == "gs" else math.inf
        old = self.force_model
        if self.wedge_model == "physical":
            new = wedge.WedgeClamp(p.pad_stiffness, p.calliper_stiffness, p.pad_damping, p.wedge_angle,
                                   p.slider_travel_per_rad * DEG)
        elif old is None or (old.b0, old.a1, old.a0) != (p.tf_gain, p.tf_a1, p.tf_a0):
            new = ClampForceModel(p.tf_gain, p.tf_a1, p.tf_a0)
        else:
            return
        if old is not None:
            new.force, new.rate = old.force, old.rate
        self.force_model = new

    # -- Plant interface -----------------------------------------------------------------
    def reset(self) -> None:
        self._t = 0.0
        self._i = 0.0
        self._w = 0.0          # motor speed [rad/s]
        self._th = 0.0         # drive-shaft angle [rad]
        self._stuck = True
        self._dir = 1
        self._stage = int(Stage.REST)
        self._f_peak = self._f_low = 0.0  # clamp force's peak while clamping, its low while releasing [N]
        self._voltage = 0.0
        self.force_model.reset()
        #: G(s) beyond its identified force: [first time, peak force, time beyond] (None: never)
        self.beyond_range: list[float] | None = None
        self._reset_drive()
        self._state: PlantState | None = None

    @property
    def clamp_force(self) -> float:
        """max(0, F) [N]."""
        f = self.force_model.force
        return f if f > 0.0 else 0.0

    @property
    def state(self) -> PlantState:
        s = self._state
        if s is None:
            f = self.force_model.force
            force = f if f > 0.0 else 0.0
            s = lazy_state(self._t, self._th, self._w / self._n, self._i, force, self._stage, self._voltage,
                           _extra, (self._extra_consts, force, self._w, self._th, self.force_model.rate, self._stuck))
            self._state = s
        return s

    #: False runs every frame through the general segment loop (the fast path's reference in the tests)
    fast_path = True

    def _advance(self, u: PlantInput, dt: float) -> None:
        i0, chopped = self._i, self.limited_time
        self._mechanics(u, dt)
        self._after_frame(i0, chopped, dt)
        f = self.force_model.force
        if f > self._tf_range:
            b = self.beyond_range
            if b is None:
                self.beyond_range = [self._t + dt, f, dt]
            else:
                b[1], b[2] = max(b[1], f), b[2] + dt

    def _mechanics(self, u: PlantInput, dt: float) -> None:
        """One frame of the electro-mechanics and the clamp force, the winding's resistance held."""
        p = self.params
        fr = self._frame
        gs = self.wedge_model == "gs"
        if fr is None or fr[0] != dt or fr[1] is not p:
            n = max(1, math.ceil(dt / p.max_substep - 1e-9))
            h = dt / n
            fr = self._frame = (dt, p, n, h, self.motor.zoh(h), self.force_model.coefficients(h) if gs else None)
        _dt, _p, n, h, z, g = fr
        enabled = bool(u.enable)
        u_drive = u.duty * self._vs
        fast = enabled and not self._stuck and self.fast_path and gs and not self._ilim
        k = self._fast_substeps(n, z, g, u_drive) if fast else 0
        if k < n:
            self._substeps(n - k, h, z, enabled, u_drive)
        self._stage = self._stage_now()
        self._state = None

    def _fast_substeps(self, n: int, z: Zoh, g: tuple[float, ...], volts: float) -> int:
        """The common case inlined: driven and moving, no stop or end stop in the substep.

        The same arithmetic as `_move_segment` (with `DcMotor.friction`, `_load`,
        `_apply`) and `ClampForceModel.step`, in the same order, so the results are
        bit-identical. Returns how many substeps were done; at the first one with an
        event it stops, and the general loop redoes that substep.
        """
        fm = self.force_model
        i, w, th, d, f, r = self._i, self._w, self._th, self._dir, fm.force, fm.rate
        m = self.motor
        tc, dts, ws, gauss, dl, x_flat = m.coulomb, m.static - m.coulomb, m.stribeck_speed, \
            m.stribeck_exponent == 2.0, m.stribeck_exponent, self._x_flat
        lpn, eta, nr, gap, lo_stop, hi_stop = self._load_per_newton, self._eta, self._n, self._gap, \
            self._lo_stop, self._hi_stop
        ii, iw, it, wi, ww, wt, ai, aw, at = z.ii, z.iw, z.it, z.wi, z.ww, z.wt, z.ai, z.aw, z.at
        iuv, wuv, auv = z.iu * volts, z.wu * volts, z.au * volts
        p11, p12, p21, p22, ga1, ga2, gb1, gb2 = g
        k_deg = 1.0 / DEG
        exp = math.exp
        k = 0
        while k < n:
            force = f if f > 0.0 else 0.0
            x = (w if w >= 0.0 else -w) / ws
            fric = tc if x >= x_flat else tc + dts * (exp(-x * x) if gauss else exp(-(x ** dl)))
            tl = force * lpn
            tq = d * fric + ((tl / eta) if tl * d > 0.0 else (tl * eta))
            w1 = wi * i + ww * w + wuv + wt * tq
            if w1 * d <= 0.0:
                break
            th1 = th + (ai * i + aw * w + auv + at * tq) / nr
            if th1 < lo_stop or th1 > hi_stop:
                break
            i = ii * i + iw * w + iuv + it * tq
            # the clamp-force model over the substep, the angle past contact linear within it
            ex0 = th - gap
            ex1 = th1 - gap
            if ex0 <= 0.0 and ex1 <= 0.0:
                u0 = u1 = 0.0
            else:
                u0 = ex0 * k_deg if ex0 > 0.0 else 0.0
                u1 = ex1 * k_deg if ex1 > 0.0 else 0.0
            du = u1 - u0
            f, r = p11 * f + p12 * r + ga1 * u0 + gb1 * du, p21 * f + p22 * r + ga2 * u0 + gb2 * du
            if ex0 <= 0.0 and ex1 <= 0.0 and f <= 0.0:  # pads off the disc: nothing left to relax
                f = r = 0.0
            w, th = w1, th1
            k += 1
        self._i, self._w, self._th, fm.force, fm.rate = i, w, th, f, r
        if k:
            self._voltage = volts
        return k

    def _substeps(self, n: int, h: float, z: Zoh, enabled: bool, u_drive: float) -> None:
        """The general loop: each substep cut into segments at the events (stick, breakaway, end stops)."""
        fm = self.force_model
        gap = self._gap
        k_deg = 1.0 / DEG
        for _ in range(n):
            th0 = self._th
            force = fm.force if fm.force > 0.0 else 0.0
            rem = h
            for _guard in range(8):      # segments: moving / standing, split at stick and slip events
                if rem <= 1e-12:
                    break
                if enabled:
                    volts: float | None = self._chop(u_drive, rem) if self._ilim else u_drive
                elif self._i != 0.0:     # freewheeling through the body diodes
                    volts = -self._vclamp if self._i > 0.0 else self._vclamp
                elif abs(self._ke * self._w) > self._vclamp:   # back-EMF above the clamp: diodes conduct
                    volts = self._vclamp if self._w > 0.0 else -self._vclamp
                else:
                    volts = None
                self._voltage = volts if volts is not None else self._ke * self._w
                if self._stuck:
                    rem = self._stuck_segment(rem, volts, force, open_bridge=not enabled)
                else:
                    rem = self._move_segment(rem, z, volts, force, open_bridge=not enabled)
            # the clamp-force model sees the angle past contact, linear within the substep
            ex0 = th0 - gap
            ex1 = self._th - gap
            if ex0 <= 0.0 and ex1 <= 0.0:
                fm.step(0.0, 0.0, h)
                if fm.force <= 0.0:   # pads off the disc: nothing left to relax
                    fm.force = 0.0
                    fm.rate = 0.0
            else:
                fm.step(ex0 * k_deg if ex0 > 0.0 else 0.0, ex1 * k_deg if ex1 > 0.0 else 0.0, h)

    def report(self) -> dict[str, object]:
        """What the model says about the run beyond its state: heating, the current limit, G(s)'s range."""
        out: dict[str, object] = {"wedge_model": self.wedge_model,
                                  **drive_report(self.winding, self._ilim, self.limited_time)}
        b = self.beyond_range
        if b is not None:
            out["model_range"] = {"t": b[0], "peak_force": b[1], "time_beyond": b[2],
                                  "identified_force": self._tf_range,
                                  "detail": f"G(s) driven beyond the {self._tf_range:g} N it was identified at "
                                            f"(peak {b[1]:.0f} N): the force is extrapolated"}
        return out

    # -- mechanics -------------------------------------------------------------------------
    def _load(self, force: float, direction: int) -> float:
        """Wedge load at the motor moving in `direction` [N m]; the efficiency loses power in either direction."""
        tl = force * self._load_per_newton
        if tl * direction > 0.0:      # the motor drives the load
            return tl / self._eta
        return tl * self._eta         # the load drives the motor

    def _apply(self, z: Zoh, i0: float, w0: float, volts: float, tq: float) -> tuple[float, float, float]:
        return (z.ii * i0 + z.iw * w0 + z.iu * volts + z.it * tq,
                z.wi * i0 + z.ww * w0 + z.wu * volts + z.wt * tq,
                z.ai * i0 + z.aw * w0 + z.au * volts + z.at * tq)

    def _zoh(self, z: Zoh, t: float) -> Zoh:
        return z if t == z.h else self.motor.zoh(t, cache=False)

    def _stuck_segment(self, rem: float, volts: float | None, force: float, open_bridge: bool) -> float:
        """Standing: the current follows its exponential (speed 0) until the motor torque leaves
        the band the load and the static friction hold, or the freewheeling current dies out.
        Returns the time left in the substep.

        The band is kept as currents [i_lo, i_hi] (edge torque / km), so a current on an edge is
        inside it: compared as torques, km * (lo / km) can round below lo, and a current on the edge
        counted as beyond it with 0 s to go, in every segment (the current froze for the rest of the
        substep; at the retracted stop after a short, for good). An end stop holds any torque into
        it: there the band is open on that side, and the current goes on following its exponential
        (to the stall current at full duty into the stop) instead of freezing where the shaft hit it."""
        m = self.motor
        hi = self._load(force, 1) + self._ts
        lo = self._load(force, -1) - self._ts
        if self._th <= self._lo_stop:
            lo = -math.inf
        if self._th >= self._hi_stop:
            hi = math.inf
        if volts is None:           # open bridge, no current: only the load can move the shaft
            if lo <= 0.0 <= hi:
                self._i, self._w = 0.0, 0.0
                return 0.0
            t, d = 0.0, (1 if 0.0 > hi else -1)
        else:
            km = self._km
            i0 = self._i
            i_hi, i_lo = hi / km, lo / km
            i_inf = volts / m.resistance
            if i0 > i_hi or i0 < i_lo:   # already beyond the band
                d = 1 if i0 > i_hi else -1
                edge = i_hi if d > 0 else i_lo
                back = m.time_to_current(i0, volts, 0.0, edge)
                if back < math.inf:
                    # The drive is already pulling the current back into the band (e.g. full forward
                    # voltage on a still-negative current): it slips only for the microseconds until
                    # the current crosses the edge, a motion far below the sensors' resolution. Stay
                    # standing and let the current get there; a slip now would reverse at once and the
                    # substep would make no progress (it froze the shaft at full duty for seconds).
                    t = min(rem, back)
                    i1 = i_inf + (i0 - i_inf) * math.exp(-t / m.tau_e)
                    self._w = 0.0
                    if t >= rem:
                        self._i = i1
                        return 0.0
                    if rem - t == rem or i1 == i0:
                        # Within rounding of the edge (the time to it rounds to nothing, or the
                        # exponential does not move the current): put it on the edge, inside the
                        # band from here. An ulp beyond it again, the segment made no progress, in
                        # every substep: the shaft at the retracted stop froze for good after a short.
                        i1 = edge
                    self._i = i1
                    return rem - t
                t = 0.0
            else:
                t_hi = m.time_to_current(i0, volts, 0.0, i_hi) if i_inf > i_hi else math.inf
                t_lo = m.time_to_current(i0, volts, 0.0, i_lo) if i_inf < i_lo else math.inf
                t_z = m.time_to_current(i0, volts, 0.0, 0.0) if open_bridge and i0 != 0.0 else math.inf
                t = min(rem, t_hi, t_lo, t_z)
                if t == t_z and t < rem:
                    self._i, self._w = 0.0, 0.0
                    return rem - t
                self._i, self._w = i_inf + (i0 - i_inf) * math.exp(-t / m.tau_e), 0.0
                if t >= rem:
                    return 0.0
                d = 1 if t == t_hi else -1
        self._stuck = False
        self._dir = d
        return rem - t

    def _move_segment(self, rem: float, z: Zoh, volts: float | None, force: float, open_bridge: bool) -> float:
        """Moving in direction self._dir: exact linear step with the friction and the wedge load held;
        a speed reversal sticks the shaft at its zero crossing, an open bridge's current stops at 0.
        Returns the time left in the substep."""
        m = self.motor
        i0, w0, th0, d = self._i, self._w, self._th, self._dir
        tq = m.friction(w0, d) + self._load(force, d)
        seg = rem
        zero_current = False
        if open_bridge and volts is not None and i0 != 0.0:
            t_z = m.time_to_current(i0, volts, w0, 0.0)
            if t_z < seg:
                seg, zero_current = t_z, True
        if volts is None:           # open bridge, no current: J w' = -b w - T
            tau = m.inertia / m.viscous
            w_inf = -tq / m.viscous
            e = math.exp(-seg / tau)
            w1 = w_inf + (w0 - w_inf) * e
            if w1 * d <= 0.0:
                ratio = (w0 - w_inf) / (-w_inf) if w_inf != 0.0 else 1.0
                seg = min(seg, tau * math.log(ratio)) if ratio > 1.0 else 0.0
                e = math.exp(-seg / tau)
                self._th = th0 + (w_inf * seg + (w0 - w_inf) * tau * (1.0 - e)) / self._n
                self._i, self._w, self._stuck = 0.0, 0.0, True
                self._end_stops()
                return rem - seg
            self._th = th0 + (w_inf * seg + (w0 - w_inf) * tau * (1.0 - e)) / self._n
            self._i, self._w = 0.0, w1
            self._end_stops()
            return rem - seg
        zz = self._zoh(z, seg)
        i1, w1, dth = self._apply(zz, i0, w0, volts, tq)
        if w1 * d <= 0.0:
            # the shaft stops inside the segment: stick at the (linearly interpolated) zero crossing
            seg0 = seg * w0 / (w0 - w1) if w0 != w1 else 0.0
            if seg0 > 1e-9:
                i1, _w, dth = self._apply(self.motor.zoh(seg0, cache=False), i0, w0, volts, tq)
                self._th = th0 + dth / self._n
                self._i = i1
            self._w, self._stuck = 0.0, True
            self._end_stops()
            return rem - seg0
        self._th = th0 + dth / self._n
        self._i, self._w = (0.0 if zero_current else i1), w1
        self._end_stops()
        return rem - seg

    def _end_stops(self) -> None:
        if self._th < self._lo_stop:
            self._th, self._w, self._stuck = self._lo_stop, 0.0, True
        elif self._th > self._hi_stop:
            self._th, self._w, self._stuck = self._hi_stop, 0.0, True

    def _stage_now(self) -> int:
        """Stages (IEPB numbering, docs/fixewb.md): out of contact from the shaft's motion, 0 REST (no force,
        standing), 1 gap travel (forward), 4 return (backward); in contact from what the clamp force does,
        2 clamping (built or held) and 3 releasing (fallen by RELEASE_FRACTION of its peak since it was
        last clamping, at least RELEASE_BAND; clamping again once it has risen as far above its low); and 3
        back in the gap while G(s)'s force still relaxes.

        Not the shaft's direction: under the cascade the shaft overshoots and runs back while G(s)'s force
        still rises (it lags the shaft by seconds), and a held brake's shaft creeps both ways; the brake is
        applying all that time, as the ECU is."""
        f = self.force_model.force
        if self._th <= self._gap:
            if f > 0.0:
                self._f_low = f
                return int(Stage.RELEASING)
            if self._stuck or self._w == 0.0:
                return int(Stage.REST)
            return int(Stage.GAP_TRAVEL) if self._w > 0.0 else int(Stage.RETURN)
        f = max(f, 0.0)
        if self._stage == Stage.CLAMPING:
            self._f_peak = max(self._f_peak, f)
            if f < self._f_peak - max(RELEASE_BAND, RELEASE_FRACTION * self._f_peak):
                self._f_low = f
                return int(Stage.RELEASING)
            return int(Stage.CLAMPING)
        if self._stage == Stage.RELEASING:
            self._f_low = min(self._f_low, f)
            if f <= self._f_low + max(RELEASE_BAND, RELEASE_FRACTION * self._f_low):
                return int(Stage.RELEASING)
        self._f_peak = f  # into contact (or clamping again): the peak counts from here
        return int(Stage.CLAMPING)

    # -- checks ----------------------------------------------------------------------------
    def brake_torque(self) -> float:
        """Tb = 2 mu Fc R_eff of the current state [N m]."""
        return self.clamp_force * self._tb_per_newton

    def no_load_shaft_speed(self) -> float:
        """Drive-shaft speed at full duty without load [rad/s]."""
        return self.motor.no_load_speed(self._vs) / self._n

    def stall_current(self) -> float:
        """U/Ra at full duty [A]."""
        return self.motor.stall_current(self._vs)
