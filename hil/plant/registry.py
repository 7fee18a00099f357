"""Plants by name: `PLANTS` and `make_plant(name, overrides)`.

A registered plant class has a `name`, a `params_type` (a frozen dataclass whose
defaults are the calibrated model) and a constructor taking `params`. Profiles give
overrides by field name; a misspelt key is an error that lists the valid ones,
never silently dropped.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping

from hil.errors import ProfileError
from hil.units import UNITS
from hil.plant.base import Plant
from hil.plant.fixewb import FixewbPlant
from hil.plant.iepb import IepbPlant

PLANTS: dict[str, type[Plant]] = {}

#: parameter unit (field metadata) -> the profile's quantity dimension (hil.units);
#: compound units are given as plain numbers in SI


def register_plant(cls: type[Plant]) -> type[Plant]:
    """Add a plant class under its `name`; a second class under the same name raises ValueError."""
    name = getattr(cls, "name", "")
    if not name:
        raise ValueError(f"{cls.__name__} has no registry name")
    if not dataclasses.is_dataclass(getattr(cls, "params_type", None)):
        raise ValueError(f"{cls.__name__} has no params_type dataclass")
    if name in PLANTS:
        raise ValueError(f"plant {name!r} is already registered ({PLANTS[name].__name__})")
    PLANTS[name] = cls
    return cls


def build_params(params_type: type, overrides: Mapping[str, object] | None, *, what: str) -> object:
    """defaults + overrides -> params instance; ProfileError names the bad key and lists the valid ones."""
    valid = [f.name for f in dataclasses.fields(params_type)]
    overrides = dict(overrides or {})
    for key in overrides:
        if key not in valid:
            raise ProfileError(f"unknown {what} parameter", key=str(key),
                               expected="one of " + ", ".join(valid))
    try:
        return params_type(**overrides)
    except (TypeError, ValueError) as exc:
        bad = next((k for k in overrides if str(exc).startswith(k)), None)
        raise ProfileError(f"invalid {what} parameter: {exc}", key=bad) from exc


def _plant_class(name: str) -> type[Plant]:
    cls = PLANTS.get(name)
    if cls is None:
        raise ProfileError(f"unknown plant {name!r}", key="plant",
                           expected="one of " + ", ".join(sorted(PLANTS)))
    return cls


def parameter_dimensions(name: str) -> dict[str, str | None]:
    """Each parameter of plant `name` -> its quantity dimension, or None for a plain SI number."""
    cls = _plant_class(name)
    out: dict[str, str | None] = {}
    for f in dataclasses.fields(cls.params_type):  # type: ignore[attr-defined]
        # a plain SI unit a profile can spell ("V", "rad") must be given with it; "1" and
        # compound units (kg m^2, N s/m) are plain numbers in the SI unit of the table
        dim = UNITS.get(str(f.metadata.get("unit", "")))
        out[f.name] = dim[0] if dim is not None and dim[1] == 1.0 and dim[0] != "ratio" else None
    return out


def make_plant(name: str, overrides: Mapping[str, object] | None = None) -> Plant:
    """A plant by registry name with its default parameters plus `overrides`."""
    cls = _plant_class(name)
    params = build_params(cls.params_type, overrides, what=f"{name} plant")  # type: ignore[attr-defined]
    return cls(params)  # type: ignore[call-arg]


register_plant(IepbPlant)
register_plant(FixewbPlant)
