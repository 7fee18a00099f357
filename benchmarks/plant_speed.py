"""Plant model speed: simulated seconds per CPU second of the IEPB and FIXEWB plants, against scipy.

The plants are stepped as the plant process steps them: `make_plant(name)` with the
default parameters (so the production `max_substep`, 4 substeps per frame), one
`step(u, 1 ms)` per frame, the returned PlantState read. The peer is a reference
solution of the same equations by `scipy.integrate.solve_ivp`, written here from the
models' physics (the right-hand sides below), not by calling the plant: it reuses
only the pure force/torque functions of the plant modules (`DcMotor.friction`,
`ScrewNut.clamp_force` / `load_torque` / `holding_band`, `wedge.slider_force`).

The models are hybrid (stick/slip, screw self-locking, contact at the pad gap, duty
steps); the reference handles every nonsmooth point with solve_ivp events and a
restart, so each integration runs over a smooth piece:
- IEPB, full-duty apply from rest for 1 s: stuck at rest until the motor torque
  leaves the static band (event, ~1.3 us), gap travel, contact at 47 rad (event: the
  clamp damping makes the force jump by b_brake x speed there), clamping to ~18.5 kN.
  The shaft never stops: a speed zero would be an event too (it does not fire).
- FIXEWB, a drive profile of duty steps (+100 %, +30 %, short, -60 %, +50 %): breakaway,
  contact at the 5.86 rad gap, two reversals and a bridge short, each stop
  (speed -> 0: stick) and each breakaway (motor torque leaves the band the static
  friction and the wedge load hold) an event.
Accuracy is the max error of the plant's frame states against the reference at the
frame instants, beside the sensors' resolution (ShaftAngle 0.001 rad, ClampForce
0.1 N: the DBC scaling, hil/plant/sensors.py). The reference's own error is bounded
by solving it twice (Radau and DOP853, rtol 1e-10) and reported.

Speed: each side is timed several times in this process, side by side, and the fastest
round kept; the ratio of the real-time factors is what to trust on a loaded machine.
Times are the process's CPU time (time.process_time): every side is one thread, and
on a shared machine wall time would count other jobs' turns too.
Figures beside the brief's ratio (plant / the tight reference):
- `*_ivp_per_frame_ratio`: plant / solve_ivp LSODA at rtol 1e-6 restarted every 1 ms
  frame, which is how a plant built on solve_ivp would have to run in the closed loop
  (the command changes every frame); its errors are in the figure's note;
- `*_half_substeps_rtf`: the same plant with `max_substep` doubled (2 substeps per
  frame instead of 4) and its errors: what the numerical parameter costs and buys;
- in the notes: LSODA rtol 1e-6 free-running over the whole open-loop scenario.

FMU rows (`actuator = "fmu"`, hil/plant/fmu.py), on the IEPB scenario, side by side with the built-in
IEPB in the same rounds, each stepped through `FmuPlant` as the plant process steps it (inputs set,
doStep, outputs read) with a 1 ms communication step: the FMUs the tests build (tests/fmu_models.py,
into a temporary folder): `IepbC`, the IEPB's physics in our own C (FMI 3.0, RK4 at 1 us: its own
cost is most of its figure), `FirstOrder3`, a trivial C model (FMI 3.0: what FMPy and the bench's
FMU plant cost per step, the model nearly free), and `IepbWrapped`, the bench's own IEPB model inside
a pythonfmu FMU (FMI 2.0: its figure less the built-in's is what pythonfmu and FMPy add). The
errors of IepbC are against the same Radau reference as the built-in's.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from benchmarks.core import Result
from hil.plant import wedge
from hil.plant.base import PlantInput
from hil.plant.fixewb import DEG, FixewbParams
from hil.plant.iepb import IepbParams
from hil.plant.motor import DcMotor
from hil.plant.registry import make_plant
from hil.plant.screw_nut import ScrewNut
from hil.profile import load_profile

NAME = "plant_speed"
TITLE = "plant model speed: IEPB / FIXEWB simulated s per CPU s, vs scipy solve_ivp on the same equations"

FRAME = 1e-3  # the bench's frame period [s]
ANGLE_RESOLUTION = 0.001  # ShaftAngle, rad (DBC scaling)
FORCE_RESOLUTION = 0.1  # ClampForce, N (DBC scaling)

#: duty schedules (t_start [s], duty, enable); the plant steps them at frame boundaries
IEPB_SCHEDULE = ((0.0, 1.0, True),)
FIXEWB_SCHEDULE = ((0.0, 1.0, True), (0.30, 0.3, True), (0.55, 0.0, True), (0.65, -0.6, True), (0.85, 0.5, True))
SIZES = {"full": {"iepb": 1.0, "fixewb": 1.2, "rounds": 20, "ref_rounds": 3},
         "smoke": {"iepb": 0.03, "fixewb": 0.03, "rounds": 1, "ref_rounds": 1}}


# ---------------------------------------------------------------- the reference models

class _Motor:
    """The DC motor's linear part, from the parameters (eq. 1): La i' = U - Ra i - Ke w, J w' = Km i - b w - T."""

    def __init__(self, p, inertia: float, viscous: float) -> None:
        self.ra, self.la, self.ke, self.km = p.resistance, p.inductance, p.emf_constant, p.torque_constant
        self.j, self.b = inertia, viscous
        self.ts = p.motor_static
        # the Coulomb/Stribeck curve (eq. 2) is the plant module's pure function
        self.friction = DcMotor(resistance=p.resistance, inductance=p.inductance, emf_constant=p.emf_constant,
                                torque_constant=p.torque_constant, inertia=inertia, viscous=viscous,
                                coulomb=p.motor_coulomb, static=p.motor_static, stribeck_speed=p.stribeck_speed,
                                stribeck_exponent=p.stribeck_exponent).friction


class IepbReference:
    """IEPB as an ODE per mode; y = [i, w, th] (motor current, speed, angle)."""

    n = 3

    def __init__(self, p: IepbParams) -> None:
        self.screw = ScrewNut(gear_ratio=p.gear_ratio, pitch=p.screw_pitch, radius=p.screw_radius,
                              friction=p.screw_friction, nut_viscous=p.nut_viscous, nut_mass=p.nut_mass,
                              gap_angle=p.gap_angle, stiffness=p.brake_stiffness, damping=p.brake_damping)
        # reflected onto the motor, from the parameters (eq. 8, 24): nut mass by the axial kinematics,
        # thread drag by the sliding speed along the helix
        lead = math.atan(p.screw_pitch / (2.0 * math.pi * p.screw_radius))
        inertia = p.motor_inertia + p.nut_mass * (p.screw_pitch / (2.0 * math.pi * p.gear_ratio)) ** 2
        viscous = p.motor_viscous + p.nut_viscous * (p.screw_radius / (p.gear_ratio * math.cos(lead))) ** 2
        self.m = _Motor(p, inertia, viscous)
        self.gap = p.gap_angle
        self.supply = p.supply_voltage

    def y0(self) -> np.ndarray:
        return np.zeros(3)

    def move(self, t: float, y: np.ndarray, volts: float, d: int) -> list[float]:
        i, w, th = y
        m, s = self.m, self.screw
        load = s.load_torque(s.clamp_force(th, w), d)
        return [(volts - m.ra * i - m.ke * w) / m.la, (m.km * i - m.b * w - m.friction(w, d) - load) / m.j, w]

    def stuck(self, t: float, y: np.ndarray, volts: float) -> list[float]:
        return [(volts - self.m.ra * y[0]) / self.m.la, 0.0, 0.0]

    def band(self, y: np.ndarray) -> tuple[float, float]:
        lo, hi = self.screw.holding_band(self.screw.clamp_force(y[2], 0.0))
        return lo - self.m.ts, hi + self.m.ts

    def contact(self, y: np.ndarray) -> float:
        return y[2] - self.gap

    def angle(self, y: np.ndarray) -> np.ndarray:
        return y[2]

    def force(self, y: np.ndarray) -> np.ndarray:
        th, w = y[2], y[1]
        f = self.screw.force_per_rad * (th - self.gap) + self.screw.force_per_speed * w
        return np.where(th > self.gap, np.maximum(f, 0.0), 0.0)

    def atol(self) -> list[float]:
        return [1e-9, 1e-8, 1e-11]


class FixewbReference:
    """FIXEWB as an ODE per mode; y = [i, w, th, F, F'] (current, motor speed, drive-shaft angle, G(s) state)."""

    n = 5

    def __init__(self, p: FixewbParams) -> None:
        n = p.gear_ratio
        c = p.screw_lead / (2.0 * math.pi * n)  # slider travel per motor radian
        self.m = _Motor(p, p.motor_inertia + p.shaft_inertia / n ** 2 + p.slider_mass * c ** 2,
                        p.motor_viscous + p.shaft_viscous / n ** 2)
        self.ratio = n
        self.eta = p.drive_efficiency
        # wedge statics (eq. 8-9): the slider carries 2 Fc (tan a - mu); lead and gear bring it to the motor
        self.load_per_newton = wedge.slider_force(1.0, p.wedge_angle, p.pad_friction) * c
        self.gap = wedge.slider_travel_for_gap(p.pad_gap, p.wedge_angle) / (p.screw_lead / (2.0 * math.pi))
        self.b0, self.a1, self.a0 = p.tf_gain, p.tf_a1, p.tf_a0
        self.supply = p.supply_voltage

    def y0(self) -> np.ndarray:
        return np.zeros(5)

    def load(self, force: float, d: int) -> float:
        """The wedge load at the motor moving in d: divided by the efficiency when the motor drives it."""
        tl = (force if force > 0.0 else 0.0) * self.load_per_newton
        return tl / self.eta if tl * d > 0.0 else tl * self.eta

    def _g(self, th: float, f: float, fd: float) -> tuple[float, float]:
        """G(s) = b0 / (s^2 + a1 s + a0) from the angle past contact in degrees."""
        u = (th - self.gap) / DEG if th > self.gap else 0.0
        return fd, self.b0 * u - self.a1 * fd - self.a0 * f

    def move(self, t: float, y: np.ndarray, volts: float, d: int) -> list[float]:
        i, w, th, f, fd = y
        m = self.m
        return [(volts - m.ra * i - m.ke * w) / m.la,
                (m.km * i - m.b * w - m.friction(w, d) - self.load(f, d)) / m.j,
                w / self.ratio, *self._g(th, f, fd)]

    def stuck(self, t: float, y: np.ndarray, volts: float) -> list[float]:
        i, _w, th, f, fd = y
        return [(volts - self.m.ra * i) / self.m.la, 0.0, 0.0, *self._g(th, f, fd)]

    def band(self, y: np.ndarray) -> tuple[float, float]:
        return self.load(y[3], -1) - self.m.ts, self.load(y[3], 1) + self.m.ts

    def contact(self, y: np.ndarray) -> float:
        return y[2] - self.gap

    def angle(self, y: np.ndarray) -> np.ndarray:
        return y[2]

    def force(self, y: np.ndarray) -> np.ndarray:
        return np.maximum(y[3], 0.0)

    def atol(self) -> list[float]:
        return [1e-9, 1e-8, 1e-11, 1e-8, 1e-8]


@dataclass
class Solution:
    """Piecewise dense output of a hybrid solve; `events` counts the mode switches and restarts."""

    pieces: list[tuple[float, float, Callable[[np.ndarray], np.ndarray]]]
    events: list[tuple[float, str]]
    nfev: int

    def __call__(self, times: np.ndarray) -> np.ndarray:
        out = np.empty((self.pieces[0][2](np.array([self.pieces[0][0]])).shape[0], len(times)))
        starts = np.array([p[0] for p in self.pieces])
        idx = np.clip(np.searchsorted(starts, times, side="right") - 1, 0, len(self.pieces) - 1)
        for k in np.unique(idx):
            sel = idx == k
            out[:, sel] = self.pieces[k][2](times[sel])
        return out


def _event(fn: Callable, direction: float) -> Callable:
    fn.terminal = True
    fn.direction = direction
    return fn


def solve_reference(model, schedule: Sequence[tuple[float, float, bool]], t_end: float, *, method: str = "Radau",
                    rtol: float = 1e-10, atol_scale: float = 1.0) -> Solution:
    """The hybrid model over [0, t_end]: a solve_ivp per smooth piece, events at every mode switch."""
    from scipy.integrate import solve_ivp

    atol = [a * atol_scale for a in model.atol()]
    y = model.y0()
    t = 0.0
    stuck, d = True, 1
    side = 1 if model.contact(y) > 0.0 else -1  # which side of the contact point (its event's direction)
    pieces: list = []
    events: list[tuple[float, str]] = []
    nfev = 0
    ends = [s[0] for s in schedule[1:]] + [t_end]
    for (t_start, duty, enable), t_stop in zip(schedule, ends):
        t_stop = min(t_stop, t_end)
        if t_stop <= t_start:
            continue
        if not enable:
            raise ValueError("the reference covers a driven bridge only (enable=True)")
        volts = duty * model.supply
        while t < t_stop * (1.0 - 1e-15):
            if len(events) > 1000:
                raise RuntimeError("reference: more than 1000 events (chattering)")
            contact = _event(lambda t, y: model.contact(y), -1.0 if side > 0 else 1.0)
            if stuck:
                lo, hi = model.band(y)
                km_i = model.m.km * y[0]
                if km_i > hi or km_i < lo:  # already outside the band: slips now
                    stuck, d = False, (1 if km_i > hi else -1)
                    events.append((t, "slip +" if d > 0 else "slip -"))
                    continue
                fun = (lambda v: lambda t, y: model.stuck(t, y, v))(volts)
                evs = [_event(lambda t, y: model.m.km * y[0] - model.band(y)[1], 1.0),
                       _event(lambda t, y: model.m.km * y[0] - model.band(y)[0], -1.0), contact]
            else:
                fun = (lambda v, dd: lambda t, y: model.move(t, y, v, dd))(volts, d)
                evs = [_event((lambda dd: lambda t, y: y[1] * dd)(d), -1.0), contact]
            sol = solve_ivp(fun, (t, t_stop), y, method=method, rtol=rtol, atol=atol, events=evs,
                            dense_output=True)
            if not sol.success and sol.status != 1:
                raise RuntimeError(f"reference: solve_ivp failed at t={t:.6g} s: {sol.message}")
            nfev += sol.nfev
            pieces.append((t, float(sol.t[-1]), sol.sol))
            t, y = float(sol.t[-1]), sol.y[:, -1].copy()
            if sol.status != 1:
                continue
            which = next(k for k, te in enumerate(sol.t_events) if len(te))
            if which == len(evs) - 1:  # the contact point: restart on the other side
                side = -side
                events.append((t, "contact" if side > 0 else "separation"))
            elif stuck:  # left the band: breaks away at its edge
                lo, hi = model.band(y)
                d = 1 if which == 0 else -1
                y[0] = (hi if d > 0 else lo) / model.m.km
                stuck = False
                events.append((t, "slip +" if d > 0 else "slip -"))
            else:  # the speed crossed 0: sticks
                y[1] = 0.0
                stuck = True
                events.append((t, "stick"))
    return Solution(pieces, events, nfev)


# ---------------------------------------------------------------- the plant, as the bench steps it

def _inputs(schedule, frames: int) -> list[PlantInput]:
    """The command in force during each frame k (from t = k*FRAME to (k+1)*FRAME)."""
    out = []
    for k in range(frames):
        t = k * FRAME
        _, duty, enable = [s for s in schedule if s[0] <= t + 1e-12][-1]
        out.append(PlantInput(duty, enable))
    return out


def step_plant(name: str, inputs: list[PlantInput], overrides: dict | None = None
               ) -> tuple[float, np.ndarray, np.ndarray]:
    """(CPU s, angle per frame, force per frame): one step(u, 1 ms) per frame, its state read."""
    plant = make_plant(name, overrides)
    angle = [0.0] * len(inputs)
    force = [0.0] * len(inputs)
    step = plant.step
    t0 = time.process_time()
    for k, u in enumerate(inputs):
        s = step(u, FRAME)
        angle[k] = s.shaft_angle
        force[k] = s.clamp_force
    cpu = time.process_time() - t0
    return cpu, np.asarray(angle), np.asarray(force)


def best_of(rounds: int, fn: Callable[[], tuple]) -> tuple:
    """Run fn `rounds` times; the result of the fastest round (its first element is its CPU time)."""
    return best_interleaved(rounds, {0: fn})[0]


def best_interleaved(rounds: int, fns: dict) -> dict:
    """Each fn once per round, side by side; per key the result of its fastest round (element 0: CPU s)."""
    best: dict = {}
    for _ in range(max(1, rounds)):
        for key, fn in fns.items():
            r = fn()
            if key not in best or r[0] < best[key][0]:
                best[key] = r
    return best


def _timed_reference(model, schedule, t_end, times, **kw) -> tuple[float, np.ndarray, Solution]:
    t0 = time.process_time()
    sol = solve_reference(model, schedule, t_end, **kw)
    y = sol(times)
    return time.process_time() - t0, y, sol


def compare(name: str, model, schedule, t_sim: float, rounds: int, ref_rounds: int) -> dict[str, float]:
    """Every figure of one plant: speeds and errors of the plant and its peers on one scenario."""
    frames = max(1, round(t_sim / FRAME))
    t_sim = frames * FRAME
    times = FRAME * np.arange(1, frames + 1)
    inputs = _inputs(schedule, frames)
    per_frame = [(k * FRAME, u.duty, u.enable) for k, u in enumerate(inputs)]
    # side by side, each round: the plant, the plant with half the substeps, then the peers
    half = {"max_substep": 2.0 * _substep(name)}
    b = best_interleaved(rounds, {"plant": lambda: step_plant(name, inputs),
                                  "half": lambda: step_plant(name, inputs, half)})
    (cpu_plant, angle, force), (cpu_half, angle_h, force_h) = b["plant"], b["half"]
    cpu_ref, y, sol = best_of(ref_rounds, lambda: _timed_reference(model, schedule, t_sim, times))
    # the reference's own error: the same equations by another method
    y_check = solve_reference(model, schedule, t_sim, method="DOP853")(times)
    # a plant built on solve_ivp: restarted every frame, as a closed loop whose command changes each frame needs
    cpu_pf, y_pf, _ = best_of(1, lambda: _timed_reference(model, per_frame, t_sim, times, method="LSODA",
                                                           rtol=1e-6, atol_scale=1e3))
    # and free-running over the whole scenario at that tolerance (only possible open loop)
    cpu_free, y_free, _ = best_of(ref_rounds, lambda: _timed_reference(model, schedule, t_sim, times,
                                                                       method="LSODA", rtol=1e-6, atol_scale=1e3))
    a_ref, f_ref = model.angle(y), model.force(y)

    def err(a, f) -> tuple[float, float]:
        return float(np.max(np.abs(a - a_ref))), float(np.max(np.abs(f - f_ref)))

    out = {"sim_s": t_sim, "frames": frames,
           "plant_rtf": t_sim / cpu_plant, "plant_us": cpu_plant / frames * 1e6,
           "half_rtf": t_sim / cpu_half, "half_us": cpu_half / frames * 1e6,
           "ref_rtf": t_sim / cpu_ref, "pf_rtf": t_sim / cpu_pf, "free_rtf": t_sim / cpu_free,
           "events": float(len(sol.events)), "nfev": float(sol.nfev),
           "final_angle": float(a_ref[-1]), "final_force": float(f_ref[-1])}
    out["angle_err"], out["force_err"] = err(angle, force)
    out["half_angle_err"], out["half_force_err"] = err(angle_h, force_h)
    out["ref_angle_err"], out["ref_force_err"] = err(model.angle(y_check), model.force(y_check))
    out["pf_angle_err"], out["pf_force_err"] = err(model.angle(y_pf), model.force(y_pf))
    out["free_angle_err"], out["free_force_err"] = err(model.angle(y_free), model.force(y_free))
    out["event_kinds"] = ", ".join(sorted({k for _, k in sol.events}))  # type: ignore[assignment]
    return out


def _substep(name: str) -> float:
    return float(make_plant(name).params.max_substep)  # type: ignore[attr-defined]


def run(size: str) -> Result:
    if size not in SIZES:
        raise ValueError(f"size must be one of {sorted(SIZES)}, got {size!r}")
    cfg = SIZES[size]
    r = Result(NAME, TITLE, size)
    r.target("iepb_rtf", ">=", 200.0, "x")
    try:
        import scipy  # noqa: F401
    except ImportError:
        r.notes.append("scipy is not installed (pip install scipy): no reference, the plants' speed only")
        for name, schedule in (("iepb", IEPB_SCHEDULE), ("fixewb", FIXEWB_SCHEDULE)):
            inputs = _inputs(schedule, max(1, round(cfg[name] / FRAME)))
            cpu = best_of(cfg["rounds"], lambda: step_plant(name, inputs))[0]
            r.add(f"{name}_rtf", len(inputs) * FRAME / cpu, "x", "simulated s per CPU s")
        return r
    for name, model, schedule, what in (
            ("iepb", IepbReference(IepbParams()), IEPB_SCHEDULE, "full-duty apply from rest"),
            ("fixewb", FixewbReference(FixewbParams()), FIXEWB_SCHEDULE, "duty steps +100/+30/0/-60/+50 %")):
        c = compare(name, model, schedule, cfg[name], cfg["rounds"], cfg["ref_rounds"])
        span = f"{c['sim_s']:g} s, {c['frames']} frames"
        r.add(f"{name}_rtf", c["plant_rtf"], "x", f"simulated s per CPU s ({c['plant_us']:.2f} us per 1 ms frame)")
        r.add(f"{name}_angle_err", c["angle_err"], "rad", f"max |plant - reference| over {span}")
        r.add(f"{name}_force_err", c["force_err"], "N", f"max |plant - reference| over {span}")
        r.add(f"{name}_ref_rtf", c["ref_rtf"], "x", "solve_ivp Radau rtol 1e-10 with events, whole scenario")
        r.add(f"{name}_speed_ratio", c["plant_rtf"] / c["ref_rtf"], "x", "plant / reference real-time factor")
        r.add(f"{name}_ref_self_err", c["ref_angle_err"], "rad",
              f"Radau vs DOP853 at rtol 1e-10 (force: {c['ref_force_err']:.1g} N): the reference's own error")
        r.add(f"{name}_ivp_per_frame_ratio", c["plant_rtf"] / c["pf_rtf"], "x",
              f"plant / solve_ivp LSODA rtol 1e-6 restarted every frame as a closed loop needs "
              f"({c['pf_rtf']:.2g}x real time; errors {c['pf_angle_err']:.1g} rad, {c['pf_force_err']:.1g} N)")
        r.add(f"{name}_half_substeps_rtf", c["half_rtf"], "x",
              f"max_substep x2 ({c['half_us']:.1f} us/frame; errors {c['half_angle_err']:.1g} rad, "
              f"{c['half_force_err']:.1g} N)")
        r.notes.append(f"{name}: {what}, {span}, ends at {c['final_angle']:.1f} rad / {c['final_force']:.0f} N; "
                       f"reference: {int(c['events'])} events ({c['event_kinds']}), {int(c['nfev'])} rhs calls; "
                       f"LSODA rtol 1e-6 free-running over the whole open-loop scenario: {c['free_rtf']:.3g}x real "
                       f"time ({c['free_angle_err']:.1g} rad, {c['free_force_err']:.1g} N), "
                       f"plant / that = {c['plant_rtf'] / c['free_rtf']:.2g}")
        r.target(f"{name}_angle_err", "<", ANGLE_RESOLUTION, "rad")
        r.target(f"{name}_force_err", "<", FORCE_RESOLUTION, "N")
    fmu_rows(r, cfg)
    return r


# ---------------------------------------------------------------- FMU plants beside the built-in IEPB

FMU_TABLES = """[profile]
actuator = "fmu"
duration = "1 s"
[plant.fmu]
path = "{fmu}"
[plant.fmu.inputs]
duty = "u_pwm"
enable = "bridge_on"
[plant.fmu.outputs]
{outputs}
"""
IEPB_OUTPUTS = 'shaft_angle = "phi_m"\nspeed = "omega_m"\ncurrent = "i_m"\nclamp_force = "F_clamp"\nstage = "stage"'


def _fmu_plant(folder, fmu, outputs: str):
    """An FmuPlant from a profile of the FMU (the loader's checks included), as the plant process makes it."""
    from hil.plant.fmu import FmuPlant

    path = folder / f"{fmu.stem}.toml"
    path.write_text(FMU_TABLES.format(fmu=fmu.name, outputs=outputs))
    p = load_profile(path)
    return FmuPlant(fmu=p.plant.fmu, frame_period=p.plant.frame_period)


def step_fmu(folder, fmu, outputs: str, inputs: list[PlantInput]) -> tuple[float, np.ndarray, np.ndarray]:
    """(CPU s, angle, force) per frame of the FMU stepped like the built-in (instantiation not timed)."""
    plant = _fmu_plant(folder, fmu, outputs)
    angle, force = [0.0] * len(inputs), [0.0] * len(inputs)
    step = plant.step
    try:
        t0 = time.process_time()
        for k, u in enumerate(inputs):
            st = step(u, FRAME)
            angle[k] = st.shaft_angle
            force[k] = st.clamp_force
        cpu = time.process_time() - t0
    finally:
        plant.close()
    return cpu, np.asarray(angle), np.asarray(force)


def _build_fmus(folder) -> tuple[dict, list[str]]:
    """The test FMUs, built here; what could not be built, said why."""
    from tests.fmu_builders import build_c_fmu3, build_python_fmu
    from tests.fmu_models import FIRST_ORDER_C, IEPB_C, IEPB_WRAPPED

    out, notes = {}, []
    try:
        out["iepb_c"] = build_c_fmu3(IEPB_C, folder)
        out["first_order_c"] = build_c_fmu3(FIRST_ORDER_C, folder)
    except (RuntimeError, OSError) as exc:
        notes.append(f"FMU rows: the C FMUs need gcc ({exc})")
    try:
        out["iepb_wrapped"] = build_python_fmu(IEPB_WRAPPED, folder, "IepbWrapped")
    except Exception as exc:  # pythonfmu missing (the test extra) or its build failing
        notes.append(f"FMU rows: no pythonfmu FMU ({type(exc).__name__}: pip install pythonfmu)")
    return out, notes


def fmu_rows(r: Result, cfg: dict) -> None:
    """FMPy's cost per communication step beside the built-in IEPB, and the C IEPB's errors (module doc)."""
    import tempfile
    from pathlib import Path

    frames = max(1, round(cfg["iepb"] / FRAME))
    inputs = _inputs(IEPB_SCHEDULE, frames)
    with tempfile.TemporaryDirectory(prefix="hil-bench-fmu-") as tmp:
        folder = Path(tmp)
        fmus, notes = _build_fmus(folder)
        r.notes.extend(notes)
        if not fmus:
            return
        outs = {"iepb_c": IEPB_OUTPUTS, "iepb_wrapped": IEPB_OUTPUTS,
                "first_order_c": 'shaft_angle = "phi_m"\nspeed = "omega_m"'}
        fns = {"iepb": lambda: step_plant("iepb", inputs)}
        fns.update({k: (lambda k=k: step_fmu(folder, fmus[k], outs[k], inputs)) for k in fmus})
        b = best_interleaved(max(1, cfg["rounds"] // 4), fns)
    us = {k: v[0] / frames * 1e6 for k, v in b.items()}
    r.add("fmu_builtin_iepb_us", us["iepb"], "us", "the built-in IEPB per 1 ms frame, in the same rounds as the FMUs")
    if "first_order_c" in us:
        r.add("fmu_fmpy_us_per_step", us["first_order_c"], "us",
              "a trivial C FMU (FMI 3.0) per doStep with its inputs set and outputs read: FMPy's and FmuPlant's cost")
    if "iepb_c" in us:
        r.add("fmu_iepb_c_us_per_step", us["iepb_c"], "us", f"the IEPB in C (FMI 3.0, 1000 RK4 substeps) per 1 ms "
              f"step: {us['iepb_c'] / us['iepb']:.2f}x the built-in's frame")
        ref = solve_reference(IepbReference(IepbParams()), IEPB_SCHEDULE, frames * FRAME)(
            FRAME * np.arange(1, frames + 1))
        model = IepbReference(IepbParams())
        _, angle, force = b["iepb_c"]
        r.add("fmu_iepb_c_angle_err", float(np.max(np.abs(angle - model.angle(ref)))), "rad",
              "max |IepbC FMU - Radau reference|")
        r.add("fmu_iepb_c_force_err", float(np.max(np.abs(force - model.force(ref)))), "N",
              "max |IepbC FMU - Radau reference|")
    if "iepb_wrapped" in us:
        r.add("fmu_pythonfmu_iepb_us_per_step", us["iepb_wrapped"], "us",
              f"the built-in IEPB inside a pythonfmu FMU (FMI 2.0) per step: +{us['iepb_wrapped'] - us['iepb']:.1f} us "
              "over the built-in (pythonfmu + FMPy)")
