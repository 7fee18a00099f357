"""`python -m hil.profile_reference [--check]`: docs/profile-reference.md, written from the declarations.

Every key comes from where it is declared: the sections (hil/sections.py), the plants'
parameters (hil/plant/*.py `param(...)`), the roles (hil/can/roles.py), the metrics
(hil/measures.py) and the fault kinds (hil/faults.py). A test fails when the committed
file differs from what this writes, so the reference cannot drift from the loader.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from hil.can.codec import DEFAULT_DBC, bench_labels
from hil.can.roles import BENCH_ROLES, DEFAULT_ROLES, OPTIONAL_ROLES, REQUIRED_ROLES
from hil.faults import KINDS, SENSOR_DIMENSIONS
from hil.fmu_section import FmuSection
from hil.format import unit_text
from hil.measures import METRICS
from hil.overrides import OVERRIDE_ALIASES
from hil.plant.registry import PLANTS
from hil.sections import (
    SIGNAL_KEYS,
    TARGET_LIMITS,
    TARGET_TYPES,
    DiagSection,
    EcuSection,
    Key,
    PlantSection,
    ProfileHead,
    RequestStep,
    RestbusEntry,
    RoleSection,
    SensorSection,
    StationSection,
    VerdictSpec,
    declared,
)
from hil.units import SI_UNIT

REFERENCE = Path(__file__).resolve().parents[1] / "docs" / "profile-reference.md"
_HEADER = "| key | unit | default | limits | read by | what it is |\n| --- | --- | --- | --- | --- | --- |"
#: what a key of a kind that is not a dimension holds
_PLAIN = {"str": "text", "int": "integer", "bool": "true/false", "number": "number", "path": "path",
          "table": "table", "tables": "tables", "list": "list"}
_DIMENSION_OF = {"@sensor": "the sensor's", "@target_type": "the target type's", "@metric": "the metric's"}


def _value(v: Any) -> str:
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return f"{v:g}"
    if isinstance(v, Path):
        return f"`{v.relative_to(DEFAULT_DBC.parents[1])}`" if v == DEFAULT_DBC else f"`{v}`"
    if isinstance(v, dict):
        return "{}" if not v else ", ".join(v)
    return f"`{v}`" if isinstance(v, str) and v else str(v) if v != "" else "-"


def _unit(kind: str) -> str:
    if kind in _PLAIN:
        return _PLAIN[kind]
    if kind in _DIMENSION_OF:
        return _DIMENSION_OF[kind]
    return f"{kind} ({_spelt(SI_UNIT.get(kind, '?'))})"


def _spelt(unit: str) -> str:
    """A unit as the bench's tables write it (hil.format: N·m), a count's as "1"."""
    return unit_text(unit) or unit


def _limits(k: Key) -> str:
    parts = []
    if k.choices is not None:
        parts.append("one of " + ", ".join(k.choices))
    if k.lo is not None:
        parts.append(f">= {k.lo if isinstance(k.lo, str) else _value(float(k.lo))}")
    if k.hi is not None:
        parts.append(f"<= {k.hi if isinstance(k.hi, str) else _value(float(k.hi))}")
    if k.required:
        parts.append("required")
    return "; ".join(parts) or "-"


def _key_rows(keys: Iterable[Key], prefix: str = "") -> list[str]:
    return [f"| `{prefix}{k.name}` | {_unit(k.kind)} | {'-' if k.required else _value(k.default)} | {_limits(k)} | "
            f"{', '.join(k.readers)} | {k.doc} |" for k in keys]


def _table(title: str, why: str, keys: Iterable[Key], prefix: str = "") -> list[str]:
    return [f"## {title}", "", why, "", _HEADER, *_key_rows(keys, prefix), ""]


def _plant_params() -> list[str]:
    out = ["## [plant]: the model's parameters", "",
           "Any parameter of the actuator's model is a `[plant]` key (declared by the model, "
           "hil/plant/*.py `param(...)`): with its unit where it is a plain SI unit, else a plain number "
           "in the unit shown.", ""]
    for name in sorted(PLANTS):
        if not dataclasses.fields(PLANTS[name].params_type):
            continue  # the FMU plant: its parameters are the FMU's ([plant.fmu.start], below)
        out += [f"### actuator = \"{name}\"", "", "| key | unit | default | limits | source | what it is |",
                "| --- | --- | --- | --- | --- | --- |"]
        for f in dataclasses.fields(PLANTS[name].params_type):
            m = f.metadata
            lim = "-" if m.get("minimum") is None else f"{'>' if m.get('strict', True) else '>='} {m['minimum']:g}"
            out.append(f"| `{f.name}` | {m.get('unit', '')} | {_value(f.default)} | {lim} | {m.get('source', '')} "
                       f"| {m.get('note', '')} |")
        out.append("")
    return out


def _roles() -> list[str]:
    out = [*_table("[roles.&lt;role&gt;]", "Which DBC message and signals carry each role (hil/can/roles.py). "
                   f"Required: {', '.join(REQUIRED_ROLES)}; {', '.join(OPTIONAL_ROLES)} may be absent. A foreign "
                   f"DBC without the bench's own messages of {', '.join(BENCH_ROLES)} gets them from "
                   "dbc/brake_hil.dbc, on their IDs (an ID it uses already is refused); the log attaches the merged "
                   "DBC.", declared(RoleSection))[:-1],
           "", "| role | default message | fields (default signals) | labelled fields (the bench's labels, for "
           "`values`) |", "| --- | --- | --- | --- |"]
    for name, role in DEFAULT_ROLES.items():
        fields = ", ".join(f"`{f}` ({s})" for f, s in role.signals.items())
        labelled = "; ".join(f"`{f}`: {', '.join(bench_labels(name, f))}" for f in role.signals
                             if bench_labels(name, f)) or "-"
        out.append(f"| `{name}` | {role.message} | {fields} | {labelled} |")
    return [*out, ""]


def _sensors_and_ecu() -> list[str]:
    sensors = ", ".join(f"`{n}` ({d})" for n, d in SENSOR_DIMENSIONS.items())
    gains = declared(EcuSection)[1]
    return [
        *_table("[sensors.&lt;name&gt;]", f"One table per sensor: {sensors}; quantities in the sensor's "
                "dimension.", declared(SensorSection)),
        *_table("[ecu]", "The virtual ECU's settings (ecu_sim/core.py). `[ecu.<controller>]` tables "
                f"({', '.join(gains.choices or ())}) hold its gains as plain SI numbers, checked by the ECU "
                "program (docs/parameters.md).", [k for k in declared(EcuSection) if k.kind != "tables"]),
    ]


def _flow() -> list[str]:
    metrics = ["| metric | unit | needs (else not measured) | what it is |", "| --- | --- | --- | --- |",
               *(f"| `{m.name}` | {_spelt(m.unit)} | {', '.join(n.replace('|', ' or ') for n in m.needs) or '-'}"
                 f"{f' ({m.without})' if m.without else ''} | {m.description} |" for m in METRICS.values())]
    faults = ["| kind | class | targets | parameters | what it does |", "| --- | --- | --- | --- | --- |"]
    for kd in KINDS.values():
        params = ", ".join(f"`{p.name}`" for p in kd.params) or "-"
        faults.append(f"| `{kd.name}` | {kd.klass} | {', '.join(kd.targets)} | {params} | {kd.doc} |")
    return [
        *_table("[[requests]]", "The brake requests, in time order; each holds until the next. A target (and "
                "a signal's every value) stays within its type's limit (the ECU refuses angle and torque targets beyond it too): "
                + ", ".join(f"{t} {lim:g} {_spelt(SI_UNIT[TARGET_TYPES[t]])}" for t, lim in TARGET_LIMITS.items()) + ".",
                declared(RequestStep)),
        *_table("[requests.signal]", "A demand waveform (hil/demand.py) instead of a constant target.",
                SIGNAL_KEYS),
        *_table("[[verdicts]]", "The metric's limits (or the values it must equal); the run passes when every "
                "verdict holds.", declared(VerdictSpec)),
        "### metrics", "", *metrics, "",
        "## [[faults]]", "", "Keys: `kind`, `target`, `start`, `stop` or `duration`, `when` (apply/release: "
        "times after the first such request), and the kind's parameters (hil/faults.py).", "", *faults, "",
    ]


def reference() -> str:
    """The text of docs/profile-reference.md."""
    aliases = ", ".join(f"`{a}` = `{k}`" for a, k in OVERRIDE_ALIASES.items())
    lines = [
        "# Profile reference", "",
        "Generated by `python -m hil.profile_reference` from the declarations; do not edit by hand. "
        "Every key below can also be given as `hil run --set KEY=VALUE` and in a suite's `set` tables "
        f"(dotted: `plant.frame_period`, `requests[0].at`); short forms: {aliases}. A bare number given "
        "where a quantity is expected is read in the key's SI unit. An unknown key is an error (exit 2).", "",
        *_table("[profile]", "What the run is.", declared(ProfileHead)),
        *_table("[station]", "The bus and the frames, apart from the test flow.", declared(StationSection)),
        *_roles(),
        *_table("[restbus.&lt;Message&gt;]", "A message of the DBC that no role maps, sent by the bench on its "
                "cycle for the whole run (hil/bench/restbus.py), logged with sender `bench`. Beside these keys, "
                "every key is one of its signals: a physical number within the signal's range, or a label of its "
                "value table; the signals not given go out at their GenSigStartValue, or 0. A message with no "
                "GenMsgCycleTime needs `cycle`. `[[faults]]` frame faults take the message's name as `target`.",
                declared(RestbusEntry)),
        *_table("[plant]", "The plant process's settings; `actuator` is in `[profile]`.", declared(PlantSection)),
        *_plant_params(),
        *_table("[plant.fmu]", "`actuator = \"fmu\"`: a user's FMU (FMI 2.0 or 3.0 co-simulation) run by FMPy in "
                "the plant process (docs/bring-your-own-plant.md). Every name is checked against the FMU's model "
                "description when the profile loads. Its sensors default to the resolution (scale) and range "
                "(min/max) of the DBC signals that carry them; a quantity with no mapped output is absent "
                "(no `clamp_force`: the force role is absent). Plant faults need their parameters mapped in "
                "`[plant.fmu.parameters]`.", declared(FmuSection)),
        *_sensors_and_ecu(),
        *_table("[diag]", "UDS diagnostics (docs/diagnostics.md): at the end of a run the bench reads the ECU's "
                "DTCs (0x19 0x02, mask 0xFF) on these IDs, logs them on `/diag/dtcs` and judges the `dtcs` "
                "verdicts. Without [diag] the virtual ECU is asked on its own IDs (the defaults) and an "
                "external ECU is not asked.", declared(DiagSection)),
        *_flow(),
    ]
    return "\n".join(lines).rstrip() + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m hil.profile_reference", description=__doc__)
    parser.add_argument("--check", action="store_true", help="exit 1 if the committed file is stale")
    args = parser.parse_args(argv)
    text = reference()
    if args.check:
        stale = not REFERENCE.is_file() or REFERENCE.read_text(encoding="utf-8") != text
        if stale:
            print(f"{REFERENCE} is stale: run python -m hil.profile_reference", file=sys.stderr)
        return 1 if stale else 0
    REFERENCE.write_text(text, encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
