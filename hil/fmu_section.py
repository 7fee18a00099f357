"""[plant.fmu]: which FMU an `actuator = "fmu"` profile runs and how its variables map onto the bench.

Declared like every section (hil/sections.py `key(...)`), read here beside the loader so that
hil/profile.py only calls `read_fmu_section`. Every name is checked against the FMU's own model
description when the profile loads: an unknown variable (with the nearest names), an input mapped
as an output or the other way round, a variable that is not a number, a start value of the wrong
kind, a step that does not divide the frame: each is a ProfileError naming the key (exit 2).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from hil.faults import GAP_PARAMETER, FaultSpec
from hil.plant.fmu_model import FLOAT_TYPES, INTEGER_TYPES, FmuFileError, FmuInfo, FmuVariable, read_fmu
from hil.sections import StationSection, key

#: bench input -> what it carries
INPUTS = {"duty": "signed duty, -1..1 (+ apply); required", "enable": "the bridge on (Boolean, or Real 1/0)"}
#: bench quantity -> what it is (SI, after `scale`)
OUTPUTS = {"shaft_angle": "the angle the controller tracks [rad]; required", "speed": "d(angle)/dt [rad/s] "
           "(default: the angle's difference over a frame)", "current": "motor current [A] (default 0)",
           "clamp_force": "clamp force [N] (unmapped: the force role is absent)",
           "stage": "the plant's stage for PLANT_Truth (default 0)", "voltage": "motor voltage [V], for the log"}
#: bench parameter -> the plant faults that change it (a plant fault needs its parameters mapped)
PARAMETERS = {"supply_voltage": "supply_sag", "torque_constant": "demagnetisation",
              "emf_constant": "demagnetisation", "screw_friction": "screw_friction", "gap_angle": "gap_change",
              "pad_friction": "pad_fade"}
#: the plant faults' parameters (hil.faults.PlantFault.names for an FMU)
FAULT_PARAMETERS = {"supply_sag": ("supply_voltage",), "demagnetisation": ("torque_constant", "emf_constant"),
                    "screw_friction": ("screw_friction",), "gap_change": (GAP_PARAMETER["fmu"][0],),
                    "pad_fade": ("pad_friction",)}
_READABLE = ("output", "local")
_SETTABLE = ("parameter", "structuralParameter", "input", "local", "output")


@dataclass(frozen=True)
class FmuSection:
    """[plant.fmu] (with its tables): the FMU, its step, and the bench's names for its variables."""

    path: Path = key(None, "path", "the FMU (FMI 2.0 or 3.0, co-simulation), relative to the profile's folder",
                     readers=("plant",), required=True)
    step: float | None = key(None, "time", "the FMU's communication step (default: the frame period); a frame "
                             "is whole steps", readers=("plant",), lo=1e-7, hi="plant.frame_period")
    log: tuple[str, ...] = key(None, "list", "more FMU variables, logged every truth period (topic /plant/fmu)",
                               readers=("plant",), factory=tuple)
    inputs: Mapping[str, str] = key(None, "table", "`[plant.fmu.inputs]` bench input = FMU input variable: "
                                    + "; ".join(f"`{k}` {v}" for k, v in INPUTS.items()), readers=("plant",),
                                    factory=dict)
    outputs: Mapping[str, str] = key(None, "table", "`[plant.fmu.outputs]` bench quantity = FMU variable: "
                                     + "; ".join(f"`{k}` {v}" for k, v in OUTPUTS.items()), readers=("plant",),
                                     factory=dict)
    scale: Mapping[str, float] = key(None, "table", "`[plant.fmu.scale]` bench quantity = factor from the FMU's "
                                     "value to the bench's SI unit (non-zero; default 1)", readers=("plant",),
                                     factory=dict)
    start: Mapping[str, float | bool] = key(None, "table", "`[plant.fmu.start]` FMU variable = its start value "
                                            "(parameters and states, in the FMU's unit); each is a `--set` and "
                                            "Monte Carlo key: `plant.fmu.start.J=3e-5`", readers=("plant",),
                                            factory=dict)
    parameters: Mapping[str, str] = key(None, "table", "`[plant.fmu.parameters]` bench parameter = tunable FMU "
                                        "parameter or input, for the plant faults: " + ", ".join(
                                            f"`{k}` ({v})" for k, v in PARAMETERS.items()), readers=("plant",),
                                        factory=dict)
    #: the FMU as read when the profile was loaded (not a key)
    info: FmuInfo | None = field(default=None, compare=False, repr=False)

    @property
    def step_s(self) -> float:
        return float(self.step)  # type: ignore[arg-type]  # set by the reader (default: the frame period)

    def mapped(self) -> dict[str, str]:
        """FMU variable -> what the profile maps it as (for `hil check`)."""
        out: dict[str, str] = {}
        for table, m in (("inputs", self.inputs), ("outputs", self.outputs), ("parameters", self.parameters)):
            for bench, var in m.items():
                out[var] = (out.get(var, "") + f", {table}.{bench}").lstrip(", ")
        for var in self.start:
            out[var] = (out.get(var, "") + f", start = {self.start[var]!r}").lstrip(", ")
        for var in self.log:
            out[var] = (out.get(var, "") + ", logged").lstrip(", ")
        return out


# ---------------------------------------------------------------- reading

def read_fmu_section(r: Any, profile: Path, allow_outside: bool, ctx: dict[str, Any]) -> FmuSection:
    """[plant.fmu] through the loader's table reader `r` (prefix plant.fmu); ctx has plant.frame_period."""
    r.known.update(k for k in ("path", "step", "log", "inputs", "outputs", "scale", "start", "parameters"))
    path = _fmu_path(r, profile, allow_outside)
    try:
        info = read_fmu(path)
    except FmuFileError as exc:
        raise r.err("path", str(exc).removesuffix(f" (expected {exc.expected})"), exc.expected) from None
    frame = float(ctx["plant.frame_period"])
    step = r.qty("step", "time", None, lo=1e-7, hi=frame)
    step = frame if step is None else step
    n = frame / step
    if abs(n - round(n)) > 1e-6 * n:
        raise r.err("step", f"{step:g} s does not divide the frame period {frame:g} s",
                    f"the frame period over a whole number, e.g. {frame / max(1, round(n)):g} s")
    inputs = _mapping(r, "inputs", info, INPUTS, ("duty",), _check_input)
    outputs = _mapping(r, "outputs", info, OUTPUTS, ("shaft_angle",), _check_output)
    scale = _scale(r.table_("scale"), outputs)
    start = _start(r.table_("start"), info)
    params = _mapping(r, "parameters", info, PARAMETERS, (), _check_parameter)
    log = _log(r, info)
    r.finish()
    return FmuSection(path=path, step=step, log=log, inputs=inputs, outputs=outputs, scale=scale, start=start,
                      parameters=params, info=info)


def _fmu_path(r: Any, profile: Path, allow_outside: bool) -> Path:
    """`path`: resolved against the profile's folder and confined to it (as [station] dbc is)."""
    raw = r.raw("path")
    if raw is None:
        raise r.err("path", "missing", "the FMU's path, relative to the profile (an FMU plant needs one)")
    if not isinstance(raw, str) or not raw.strip():
        raise r.err("path", f"got {type(raw).__name__} {raw!r}", "a path string")
    folder = profile.parent.resolve()
    path = (folder / raw).resolve()
    if not allow_outside and not path.is_relative_to(folder):
        raise r.err("path", f"{raw!r} resolves to {path}, outside the profile's folder {folder}",
                    "a path inside the profile's folder, or --allow-outside-paths")
    return path


def _mapping(r: Any, name: str, info: FmuInfo, known: Mapping[str, str], required: Sequence[str],
             check: Callable[[Any, str, FmuVariable, FmuInfo], None]) -> dict[str, str]:
    t = r.table_(name)
    t.known.update(known)
    out: dict[str, str] = {}
    for bench in list(t.table):
        if bench not in known:
            raise t.err(bench, f"not a bench {name[:-1]}", "one of " + ", ".join(known))
        var = t.str_(bench)
        check(t, bench, _variable(t, bench, var, info), info)
        out[bench] = var
    for bench in required:
        if bench not in out:
            raise t.err(bench, "missing", f"the FMU variable that is the bench's {bench} ({known[bench]})")
    t.finish()
    return out


def _variable(t: Any, k: str, name: str, info: FmuInfo) -> FmuVariable:
    v = info.variables.get(name)
    if v is None:
        raise t.err(k, f"{info.path.name} has no variable {name!r}", "one of its variables; nearest: "
                    + ", ".join(info.nearest(name)))
    if not v.numeric:
        raise t.err(k, f"{name} is a {v.type} variable, not a number", "a Real/Float, Integer or Boolean variable")
    return v


def _names(info: FmuInfo, causalities: Iterable[str]) -> str:
    names = [v.name for v in info.variables.values() if v.causality in causalities and v.numeric]
    return ", ".join(names[:12]) + (", ..." if len(names) > 12 else "") if names else "none"


def _check_input(t: Any, k: str, v: FmuVariable, info: FmuInfo) -> None:
    if v.causality != "input":
        raise t.err(k, f"{v.name} is an {v.causality} of the FMU, not an input",
                    "one of its inputs: " + _names(info, ("input",)))
    if k == "duty" and v.type not in FLOAT_TYPES:
        raise t.err(k, f"{v.name} is a {v.type} input", "a Real/Float input for the signed duty -1..1")


def _check_output(t: Any, k: str, v: FmuVariable, info: FmuInfo) -> None:
    if v.causality not in _READABLE:
        raise t.err(k, f"{v.name} is an {v.causality} of the FMU, not an output",
                    "one of its outputs: " + _names(info, ("output",)))


def _check_parameter(t: Any, k: str, v: FmuVariable, info: FmuInfo) -> None:
    tunable = v.causality == "input" or (v.causality == "parameter" and v.variability == "tunable")
    if not tunable or v.type not in FLOAT_TYPES:
        raise t.err(k, f"{v.name} is a {v.variability} {v.causality} ({v.type}): it cannot change mid-run",
                    "a tunable Real/Float parameter or a Real/Float input: " + ", ".join(
                        x.name for x in info.variables.values() if x.type in FLOAT_TYPES and (
                            x.causality == "input" or (x.causality == "parameter" and x.variability == "tunable")))
                    or "none")


def _scale(t: Any, outputs: Mapping[str, str]) -> dict[str, float]:
    out = {}
    for k in list(t.table):
        if k not in outputs:
            raise t.err(k, "no FMU output is mapped for this quantity", "one of " + ", ".join(outputs))
        v = t.number(k)
        if v == 0.0 or not math.isfinite(v):
            raise t.err(k, f"a scale of {v:g}", "a non-zero finite factor")
        out[k] = v
    t.finish()
    return out


def _start(t: Any, info: FmuInfo) -> dict[str, float | bool]:
    out: dict[str, float | bool] = {}
    for k in list(t.table):
        v = _variable(t, k, k, info)
        if v.causality not in _SETTABLE or v.variability == "constant" or (
                v.causality in ("output", "local") and v.initial not in ("exact", "approx")):
            raise t.err(k, f"{k} is a {v.variability} {v.causality} without a start value to set",
                        "a parameter, an input or a state with initial exact/approx")
        value = t.raw(k)
        if v.type == "Boolean":
            if not isinstance(value, bool):
                raise t.err(k, f"got {type(value).__name__} {value!r}", f"true or false ({k} is Boolean)")
        elif isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise t.err(k, f"got {type(value).__name__} {value!r}", f"a number in the FMU's unit "
                        f"({v.unit or 'no unit'}) for the {v.type} {k}")
        elif v.type in INTEGER_TYPES and float(value) != int(value):
            raise t.err(k, f"got {value!r}", f"a whole number ({k} is {v.type})")
        out[k] = value if isinstance(value, bool) else (int(value) if v.type in INTEGER_TYPES else float(value))
    t.finish()
    return out


def _log(r: Any, info: FmuInfo) -> tuple[str, ...]:
    raw = r.raw("log", [])
    if not isinstance(raw, list) or not all(isinstance(x, str) for x in raw):
        raise r.err("log", f"got {raw!r}", "a list of FMU variable names")
    for name in raw:
        _variable(r, "log", name, info)
    return tuple(dict.fromkeys(raw))


# ---------------------------------------------------------------- what the FMU section implies

def fmu_station(station: StationSection, fmu: FmuSection) -> StationSection:
    """A role with no mapped output is absent (as `[roles.force] present = false`): no clamp force, no force frame."""
    if "clamp_force" in fmu.outputs or not station.has("force"):
        return station
    roles = dict(station.roles)
    roles["force"] = replace(roles["force"], present=False)
    return replace(station, roles=roles)


def check_fmu_faults(faults: Sequence[FaultSpec], fmu: FmuSection,
                     fail: Callable[[str, str, str], Exception]) -> None:
    """A plant fault changes a parameter of the model: on an FMU, only one `[plant.fmu.parameters]` maps."""
    for f in faults:
        if f.klass != "plant":
            continue
        missing = [p for p in FAULT_PARAMETERS[f.kind] if p not in fmu.parameters]
        if missing:
            raise fail(f"faults[{f.index}].kind", f"a {f.kind} changes the plant's {' and '.join(missing)}, which "
                       "the FMU plant does not map", "[plant.fmu.parameters] " + " and ".join(
                           f"{p} = \"<a tunable FMU parameter>\"" for p in missing))


__all__ = ["FAULT_PARAMETERS", "INPUTS", "OUTPUTS", "PARAMETERS", "FmuSection", "check_fmu_faults", "fmu_station",
           "read_fmu_section"]
