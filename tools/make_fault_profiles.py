"""Writes the fault profiles of the controllers beyond the SMC (bench_profiles/fault_<class>_<controller>.toml).

Run from the repository root: `python tools/make_fault_profiles.py`. The shipped fault classes
(hil/faults.py: frames, sensor, plant, process) were profiled for the IEPB's SMC only; these are
one fault of each class for bang-bang, NP (IEPB) and the FIXEWB cascade, so that each
controller's reaction is on record. The ECU's monitors are the same whatever controls the motor,
so the deadlines are the SMC profiles' (sensor timeout + one period + margin, then one status
period); what differs is how the controller drives into the fault and where the apply ends.
The reactions measured are in docs/design-notes.md ("The same fault classes under the other controllers").
"""

from __future__ import annotations

from pathlib import Path

from hil.toml_out import dumps

OUT = Path(__file__).resolve().parents[1] / "bench_profiles"

#: per controller: actuator, duration, ECU table, the apply request, the fault's start after it, the
#: sensor timeout (ms) the deadlines follow from, the verdicts of a run that must end as without the fault
SETUPS = {
    "bangbang": ("iepb", "1.0 s", {"controller": "bangbang", "sensor_timeout": "20 ms"},
                 {"at": "0.1 s", "mode": "apply", "target": "300 rad"}, "0.1 s", 20),
    "np": ("iepb", "1.0 s", {"controller": "np", "sensor_timeout": "20 ms"},
           {"at": "0.1 s", "mode": "apply", "target": "300 rad"}, "0.1 s", 20),
    "cascade": ("fixewb", "8 s", {"controller": "cascade", "overcurrent": "80 A", "sensor_timeout": "50 ms"},
                {"at": "0.5 s", "mode": "apply", "target_type": "brake_torque", "controller": "cascade",
                 "signal": {"shape": "step", "amplitude": "400 Nm"}}, "1.0 s", 50),
}

#: the end of a run the plant fault must not spoil, per controller: the figure and its limits (measured
#: in lockstep with the fault, docs/design-notes.md; without it: bang-bang +13.2, NP +6.6 rad, cascade
#: 400 Nm within 2 % by 2.8 s)
SAG_END = {
    "bangbang": {"metric": "final_angle_error", "min": "5 rad", "max": "9 rad",
                 "description": "bang-bang overshoots 300 rad by 7 rad instead of 13: the lower speed at the cut"},
    "np": {"metric": "final_angle_error", "min": "-2 rad", "max": "2 rad",
           "description": "NP ends within 0.1 rad of 300 rad instead of +6.6: it comes in slower at 9 V"},
    "cascade": {"metric": "torque_steady_state_error", "min": "-8 Nm", "max": "8 Nm",
                "description": "the torque loop still reaches 400 Nm within 2 %"},
}


def _deadlines(timeout_ms: int, code: str | list[str], dtc: str | list[str]) -> list[dict]:
    codes = {"equals": code}
    dtcs = {"includes_any": dtc} if isinstance(dtc, list) else {"includes": dtc}
    return [{"metric": "ecu_fault_code", **codes},
            {"metric": "motor_off_time", "max": f"{timeout_ms + 5} ms",
             "description": f"duty 0, bridge open: the {timeout_ms} ms deadline + one period + margin"},
            {"metric": "fault_reaction_time", "max": f"{timeout_ms + 15} ms",
             "description": "FAULT in ECU_Status: the motor-off deadline + one status period (10 ms)"},
            {"metric": "dtcs", **dtcs, "description": "the ECU stored the DTC of its FaultCode"}]


def profiles() -> dict[str, tuple[str, dict]]:
    """name -> (header comment, profile table)."""
    out: dict[str, tuple[str, dict]] = {}
    for ctl, (actuator, duration, ecu, request, start, timeout) in SETUPS.items():
        window = {"window": "50 ms", "code": "IMPLAUSIBLE_SENSORS", "dtc": "C1111-64"}
        classes = {
            "frames": ("PLANT_Sensors stops for 100 ms mid-apply: FAULT SENSOR_TIMEOUT",
                       {"kind": "stop", "target": "sensors", "duration": "100 ms"},
                       _deadlines(timeout, "SENSOR_TIMEOUT", "C1100-87"), {}),
            "sensor": ("the shaft angle sticks mid-apply: FAULT IMPLAUSIBLE_SENSORS within one plausibility window",
                       {"kind": "stuck", "target": "shaft_angle"}, _deadlines(50, window["code"], window["dtc"]),
                       {"plausibility_window": window["window"]}),
            "plant": ("the supply sags 12 -> 9 V mid-apply: no fault, the apply still ends as it should",
                      {"kind": "supply_sag", "voltage": "9 V", "ramp": "20 ms"},
                      [{"metric": "ecu_faults", "max": 0}, SAG_END[ctl]], {}),
            "process": ("the plant SIGKILLed mid-apply (real time only): FAULT SENSOR_TIMEOUT or FORCE_TIMEOUT",
                        {"kind": "kill", "target": "plant"},
                        _deadlines(timeout, ["SENSOR_TIMEOUT", "FORCE_TIMEOUT"], ["C1100-87", "C1101-87"]), {}),
        }
        if ctl == "np":  # measured: NP's stall cut answers first (docs/design-notes.md)
            classes["sensor"] = (
                "the shaft angle sticks mid-apply: NP's stall cut takes the motor off, no FAULT reported",
                {"kind": "stuck", "target": "shaft_angle"},
                [{"metric": "motor_off_time", "max": "35 ms",
                  "description": "NP reads the stuck angle as a stall (20 ms below 2 rad/s) and cuts the power"},
                 {"metric": "ecu_faults", "max": 0,
                  "description": "characterises NP: the cut comes before the plausibility window (50 ms) ends, so "
                                 "the stuck sensor goes unreported (no FAULT, no DTC)"}],
                {"plausibility_window": window["window"]})
        for klass, (what, fault, verdicts, ecu_extra) in classes.items():
            name = f"fault_{klass}_{ctl}"
            data = {"profile": {"name": name, "description": f"{ctl}: {what}", "actuator": actuator,
                                "duration": duration, "seed": 1},
                    "ecu": {**ecu, **ecu_extra}, "requests": [request],
                    "faults": [{**fault, "when": "apply", "start": start}], "verdicts": verdicts}
            comment = (f"Fault class {klass} under the {ctl} controller ({actuator}): {what}.\n"
                       "Generated by tools/make_fault_profiles.py; reactions measured in docs/design-notes.md.")
            out[name] = (comment, data)
    return out


def main() -> None:
    for name, (comment, data) in profiles().items():
        (OUT / f"{name}.toml").write_text(dumps(data, comment=comment))


if __name__ == "__main__":
    main()
