"""What a physical identification fits: a plant built from values of its declared parameters.

`FitTarget` is the seam: it lists the parameters that can be fitted (start value, bounds, unit)
and builds a `Plant` (hil/plant/base.py: duty and enable in, angle, current and force out) from
values for some of them, the others held. A built-in plant is one (`BuiltinTarget`: the fields of
its declared params dataclass, `make_plant`). Another kind of plant plugs in by adding a factory to
`TARGETS` under its actuator name: an FMU plant's would list the FMU's parameters with their
`start`, `min` and `max` from its modelDescription and build the plant with the values given as
start values (`[plant.fmu.start]`); nothing else in hil.identify knows which kind it fits.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Protocol

from hil.errors import InputError
from hil.plant.base import Plant
from hil.plant.registry import PLANTS, make_plant
from hil.sections import PlantSection


@dataclass(frozen=True)
class FitParam:
    """A parameter that can be fitted: its start value and bounds, in its SI unit."""

    name: str
    start: float
    lower: float
    upper: float
    unit: str


class FitTarget(Protocol):
    """A plant to fit: its fittable parameters and how to build it from values for some of them."""

    actuator: str

    def parameters(self) -> Mapping[str, FitParam]: ...

    def build(self, values: Mapping[str, float]) -> Plant: ...


def _bounds(meta: Mapping[str, object], start: float) -> tuple[float, float]:
    """The declared limits as closed bounds (a strict limit moved inside by a hair of the start value)."""
    lo = float(meta.get("minimum", -math.inf))  # type: ignore[arg-type]
    hi = float(meta.get("maximum", math.inf))   # type: ignore[arg-type]
    hair = 1e-9 * max(abs(start), 1e-30)
    if meta.get("strict", True) and math.isfinite(lo):
        lo += hair
    if meta.get("strict_max", False) and math.isfinite(hi):
        hi -= hair
    return lo, hi


@dataclass(frozen=True)
class BuiltinTarget:
    """A registered plant (hil.plant.registry): fixed = the overrides held, options its constructor's."""

    actuator: str
    fixed: Mapping[str, object] = field(default_factory=dict)
    options: Mapping[str, object] = field(default_factory=dict)

    def parameters(self) -> dict[str, FitParam]:
        params_type = PLANTS.lookup(self.actuator).params_type  # type: ignore[attr-defined]
        base = make_plant(self.actuator, self.fixed, **self.options).params
        out = {}
        for f in dataclasses.fields(params_type):
            if isinstance(f.default, float):  # numbers only: an int or a flag is not fitted
                start = float(getattr(base, f.name))
                lo, hi = _bounds(f.metadata, start)
                out[f.name] = FitParam(f.name, start, lo, hi, str(f.metadata.get("unit", "")))
        return out

    def build(self, values: Mapping[str, float]) -> Plant:
        return make_plant(self.actuator, {**self.fixed, **values}, **self.options)


def builtin_target(section: PlantSection) -> BuiltinTarget:
    options = {"wedge_model": section.wedge_model} if section.wedge_model != "gs" else {}
    return BuiltinTarget(section.actuator, dict(section.params), options)


#: actuator name -> the factory of its FitTarget from the [plant] section (an FMU plant adds its own here)
TARGETS: dict[str, Callable[[PlantSection], FitTarget]] = {"iepb": builtin_target, "fixewb": builtin_target}


def target_for(section: PlantSection) -> FitTarget:
    make = TARGETS.get(section.actuator)
    if make is None:
        raise InputError(f"no physical model to fit for actuator {section.actuator!r}", key="--actuator",
                         expected="one of " + ", ".join(sorted(TARGETS)))
    return make(section)


def chosen(target: FitTarget, names: list[str]) -> list[FitParam]:
    """The named parameters of the target; InputError for one it does not have (listing those it has)."""
    params = target.parameters()
    unknown = [n for n in names if n not in params]
    if unknown:
        raise InputError(f"the {target.actuator} plant has no parameter {unknown[0]!r} to fit", key="--fit",
                         expected="one of " + ", ".join(params))
    if len(set(names)) != len(names):
        raise InputError("a parameter is named twice", key="--fit", expected="each parameter once")
    return [params[n] for n in names]


__all__ = ["FitParam", "FitTarget", "BuiltinTarget", "builtin_target", "TARGETS", "target_for", "chosen"]
