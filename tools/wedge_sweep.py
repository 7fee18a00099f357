"""Wedge-angle (and pad mu) sweep of the FIXEWB: the physical wedge against G(s), bus-free.

Run from the repository root: `python tools/wedge_sweep.py` (about a minute). For each wedge angle
it prints the wedge's statics (gap as shaft angle, static clamp force per degree, the actuator's share
tan(a) - mu, the motor torque per newton) and a 400 N m step of the bench-tuned cascade on both
clamp-force models: 1 ms frames, the sensors quantised as on the bus, one frame of command delay (as
tests/closed_loop.py). The tables in docs/fixewb.md are its output.
"""

from __future__ import annotations

import argparse
import math
from collections import deque

from ecu_sim.controllers.base import Measurement
from ecu_sim.controllers.cascade import CascadeController, CascadeParams
from hil.plant import wedge
from hil.plant.base import PlantInput
from hil.plant.fixewb import FixewbParams, FixewbPlant
from hil.plant.sensors import FIXEWB_DEFAULT_SENSORS, SensorSet

DT = 1e-3
DEG = math.pi / 180.0


def step_response(model: str, demand: float, duration: float, **params: float) -> dict[str, float]:
    """A torque step of the cascade from rest: final torque, overshoot, t90, settling (2 %), currents."""
    plant = FixewbPlant(FixewbParams(**params), wedge_model=model)
    ctrl = CascadeController(CascadeParams(pad_friction=params.get("pad_friction", 0.25)))
    sensors = SensorSet(FIXEWB_DEFAULT_SENSORS)
    pending = deque([PlantInput(0.0, False)])
    meas = sensors.measure(plant.state, DT)
    tb_per_n = plant.params.brake_torque_per_newton
    t90 = None
    last_out = 0.0
    peak_tb = peak_i = hold_i = 0.0
    n = round(duration / DT)
    for k in range(n):
        out = ctrl.step(Measurement(meas["shaft_angle"], meas["motor_current"], meas["clamp_force"]), demand, DT)
        pending.append(PlantInput(out.duty, out.enable))
        st = plant.step(pending.popleft(), DT)
        meas = sensors.measure(st, DT)
        tb = st.clamp_force * tb_per_n
        peak_tb, peak_i = max(peak_tb, tb), max(peak_i, abs(st.current))
        if t90 is None and tb >= 0.9 * demand:
            t90 = st.t
        if abs(tb - demand) > 0.02 * demand:
            last_out = st.t
        if k >= n - 1000:
            hold_i += st.current / 1000.0
    return {"final": tb, "overshoot": 100.0 * (peak_tb / demand - 1.0), "t90": math.nan if t90 is None else t90,
            "settle": last_out, "peak_current": peak_i, "hold_current": hold_i,
            "beyond": plant.report().get("model_range", {}).get("t", math.nan)}


def statics(alpha_deg: float, mu: float) -> dict[str, float]:
    p = FixewbParams(wedge_angle=alpha_deg * DEG, pad_friction=mu)
    clamp = wedge.WedgeClamp(p.pad_stiffness, p.calliper_stiffness, p.pad_damping, p.wedge_angle,
                             p.slider_travel_per_rad * DEG)
    return {"gap_deg": p.gap_angle / DEG, "n_per_deg": clamp.dc_gain, "factor": math.tan(p.wedge_angle) - mu,
            "motor_nm_per_kn": 1e3 * wedge.slider_force(1.0, p.wedge_angle, mu) * p.slider_travel_per_rad
            / p.gear_ratio}


def row(label: str, s: dict[str, float], gs: dict[str, float], ph: dict[str, float]) -> str:
    return (f"| {label} | {s['gap_deg']:.0f} | {s['n_per_deg']:.3f} | {s['factor']:+.4f} | "
            f"{s['motor_nm_per_kn']:+.4f} | {gs['t90']:.2f} | {gs['overshoot']:+.1f} | {ph['final']:.0f} | "
            f"{ph['t90']:.2f} | {ph['overshoot']:+.1f} | {ph['settle']:.2f} | {ph['peak_current']:.0f} | "
            f"{ph['hold_current']:+.1f} |")


HEAD = ("| {what} | gap [deg] | physical N/deg | tan(a) - mu | motor N m per kN | G(s) t90 [s] | "
        "G(s) overshoot [%] | physical final [N m] | physical t90 [s] | physical overshoot [%] | "
        "physical settling 2 % [s] | physical peak current [A] | physical holding current [A] |\n"
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--demand", type=float, default=400.0, help="brake torque step [N m]")
    ap.add_argument("--duration", type=float, default=12.0, help="seconds of each run")
    a = ap.parse_args(argv)
    print(f"Wedge angle at mu 0.25, {a.demand:g} N m step:\n")
    print(HEAD.format(what="wedge angle"))
    for alpha in (14.5, 15.0, 16.0, 18.0, 20.0, 24.0, 30.0):
        runs = [step_response(m, a.demand, a.duration, wedge_angle=alpha * DEG) for m in ("gs", "physical")]
        print(row(f"{alpha:g} deg", statics(alpha, 0.25), *runs))
    print(f"\nPad mu at 15 deg, {a.demand:g} N m step:\n")
    print(HEAD.format(what="pad mu"))
    for mu in (0.20, 0.25, 0.30, 0.35):
        runs = [step_response(m, a.demand, a.duration, pad_friction=mu) for m in ("gs", "physical")]
        print(row(f"{mu:g}", statics(15.0, mu), *runs))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
