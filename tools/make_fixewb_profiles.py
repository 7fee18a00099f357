"""Writes the FIXEWB torque-tracking profiles (bench_profiles/fixewb_*.toml) from one table.

Run from the repository root: `python tools/make_fixewb_profiles.py`. The profiles are
committed; this script is how they were made, so the twelve stay consistent.
"""

from __future__ import annotations

from pathlib import Path

from hil.toml_out import dumps

OUT = Path(__file__).resolve().parents[1] / "bench_profiles"
LEVELS = (400, 800, 1200)

# shape -> (run duration s, signal table builder, verdicts builder, paper figure, what the paper reports)
PAPER = {
    "step": ("Fig. 14", "overshoot 5 % (simulation; rig 1.38/7.5/6.3 %), settling 4.8 s (800, 1200 Nm)"),
    "sine": ("Fig. 15", "tracks the sine closely (no figure given)"),
    "sawtooth": ("Fig. 16", "cannot follow the peaks closely; poor at negative torque"),
    "square": ("Fig. 17", "-A <-> +A; overshoot 12.37/22.5/23.34 %, settling ~4.58 s, rise to 100 % ~0.36 s"),
}


#: the wedge brake's ECU settings: its motor's stall current is ~48 A at 12 V (peaks reach ~60 A
#: when the bridge reverses a spinning motor), and its force dynamics are slow (G(s) poles at
#: 0.87 rad/s), so the monitors are set for it rather than for the IEPB's 25 A motor
ECU = {"controller": "cascade", "overcurrent": "80 A", "sensor_timeout": "50 ms"}


def signal(shape: str, level: int) -> dict:
    half = f"{level / 2:g} Nm"
    if shape == "step":
        return {"shape": "step", "amplitude": f"{level} Nm"}
    if shape == "sine":
        return {"shape": "sine", "offset": half, "amplitude": half, "period": "10 s", "phase": "-90 deg"}
    if shape == "sawtooth":
        return {"shape": "sawtooth", "offset": half, "amplitude": half, "period": "10 s"}
    # the paper's square swings -A <-> +A like its sawtooth (docs/fixewb.md, 'The square demand'); the bench's
    # pads cannot pull, so the ECU holds the gap through the negative half
    return {"shape": "square", "amplitude": f"{level} Nm", "period": "12 s"}


def verdicts(shape: str, level: int, limits: dict) -> list[dict]:
    out = [{"metric": "ecu_faults", "max": 0}, {"metric": "e2e_rejected_bench", "max": 0}]
    for metric, (lo, hi) in limits.get(shape, {}).items():
        v = {"metric": metric}
        unit = "%" if metric.endswith("overshoot") else ("s" if metric.endswith("time") else "Nm")
        scale = level if unit == "Nm" and isinstance(hi, float) and hi < 1.0 else 1.0
        if lo is not None:
            v["min"] = f"{lo * scale:g} {unit}"
        if hi is not None:
            v["max"] = f"{hi * scale:g} {unit}"
        out.append(v)
    return out


#: verdict limits per shape; Nm limits below 1.0 are fractions of the demand level
LIMITS = {
    "step": {"torque_overshoot": (None, 10.0), "torque_settling_time": (None, 6.0),
             "torque_steady_state_error": (-0.02, 0.02)},
    "square": {"torque_overshoot": (None, 30.0), "torque_rise_time": (None, 2.5), "torque_settling_time": (None, 6.0)},
    "sine": {"torque_rms_error": (None, 0.4)},
    "sawtooth": {"torque_rms_error": (None, 0.45)},
}
DURATION = {"step": "10 s", "sine": "20.5 s", "sawtooth": "20.5 s", "square": "24.5 s"}


#: drive-shaft angle at pad contact [rad]: the pad gap (0.5 mm) through the wedges (tan 15 deg)
#: and the ball screw (FixewbParams; docs/fixewb.md). G(s) acts on the angle past it.
CONTACT_DEG = 335.87

VALIDATION = {
    # name: (paper figure, signal of shaft angle past contact [deg], duration, verdicts)
    "step": ("Fig. 10", {"shape": "step", "amplitude": 200.0}, "30 s",
             [{"metric": "final_force", "min": "382 N", "max": "423 N"},
              {"metric": "final_torque", "min": "28.7 Nm", "max": "31.7 Nm"}]),
    "multistep": ("Fig. 11", {"shape": "multistep", "levels": [100.0, 200.0, 300.0, 150.0], "step_time": "15 s"},
                  "61 s", [{"metric": "final_force", "min": "287 N", "max": "317 N"}]),
    "sine": ("Fig. 12", {"shape": "sine", "offset": 150.0, "amplitude": 100.0, "period": "20 s"}, "60.5 s", []),
}


def validation_profiles() -> None:
    """The model-validation inputs of Figs. 10-12: shaft-angle demands, position loop only (open loop in force)."""
    for shape, (fig, sig, duration, extra) in VALIDATION.items():
        name = f"fixewb_validation_{shape}"
        s = dict(sig)
        for k in ("amplitude", "offset"):
            if k in s:
                s[k] = f"{s[k] + (CONTACT_DEG if k == 'offset' or 'offset' not in s else 0.0):g} deg"
        if "levels" in s:
            s["levels"] = [f"{CONTACT_DEG + v:g} deg" for v in s["levels"]]
        data = {
            "profile": {"name": name, "description": f"FIXEWB model validation (paper {fig}): {shape} of drive-shaft "
                                                     "angle past pad contact, force observed (no force feedback)",
                        "actuator": "fixewb", "duration": duration, "seed": 1},
            "ecu": {**ECU, "controller": "position"},
            "requests": [{"at": "0.5 s", "mode": "apply", "target_type": "shaft_angle", "controller": "position",
                          "signal": s}],
            "verdicts": [{"metric": "ecu_faults", "max": 0}, *extra],
        }
        text = dumps(data, comment=f"FIXEWB model validation, paper {fig}: {shape} input of drive-shaft angle.\n"
                                   f"Angles are absolute: pad contact is at {CONTACT_DEG:g} deg of shaft angle.\n"
                                   "Generated by tools/make_fixewb_profiles.py.")
        (OUT / f"{name}.toml").write_text(text)


def paper_gains_profile() -> None:
    """Table 1's gains on the bench's plant: what they do (docs/fixewb.md explains why)."""
    from ecu_sim.controllers.cascade import PAPER_TABLE1_GAINS

    data = {
        "profile": {"name": "fixewb_step_400_paper_gains",
                    "description": "FIXEWB 400 Nm step with the paper's Table 1 gains read in its units (deg, deg/s, "
                                   "V): lightly damped, ~50 % overshoot, oscillating for tens of seconds",
                    "actuator": "fixewb", "duration": "40 s", "seed": 1},
        "ecu": {**ECU, "cascade": {k: float(f"{v:.6g}") for k, v in PAPER_TABLE1_GAINS.items()}},
        "requests": [{"at": "0.5 s", "mode": "apply", "target_type": "brake_torque", "controller": "cascade",
                      "signal": signal("step", 400)}],
        "verdicts": [{"metric": "ecu_faults", "max": 0},
                     {"metric": "torque_overshoot", "min": "30 %",
                      "description": "characterises Table 1: the paper's ~5 % is not what its gains give on G(s)"}],
    }
    text = dumps(data, comment="FIXEWB 400 Nm step with the paper's Table 1 gains (torque PID 0.5411/3.809/0.02623,\n"
                               "position 30/2/1, speed 0.01), read in the paper's units. Its verdict asserts the known\n"
                               "problem (shared/notes/paper-calibration.md): a large overshoot, not the paper's 5 %.\n"
                               "Generated by tools/make_fixewb_profiles.py.")
    (OUT / "fixewb_step_400_paper_gains.toml").write_text(text)


def main() -> None:
    for shape, (fig, claim) in PAPER.items():
        for level in LEVELS:
            name = f"fixewb_{shape}_{level}"
            data = {
                "profile": {"name": name, "description": f"FIXEWB cascaded PID, {shape} brake-torque demand up to "
                                                         f"{level} Nm (paper {fig}: {claim})",
                            "actuator": "fixewb", "duration": DURATION[shape], "seed": 1},
                "ecu": ECU,
                "requests": [{"at": "0.5 s", "mode": "apply", "target_type": "brake_torque", "controller": "cascade",
                              "signal": signal(shape, level)}],
                "verdicts": verdicts(shape, level, LIMITS),
            }
            text = dumps(data, comment=f"FIXEWB, {shape} torque demand to {level} Nm: paper {fig}.\n"
                                       f"Generated by tools/make_fixewb_profiles.py (bench-tuned cascade gains).")
            (OUT / f"{name}.toml").write_text(text)
    validation_profiles()
    paper_gains_profile()


if __name__ == "__main__":
    main()
