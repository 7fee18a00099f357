"""Plants by name: `PLANTS` and `make_plant(name, overrides)`.

A registered plant class has a `name`, a `params_type` (a frozen dataclass whose
defaults are the calibrated model) and a constructor taking `params`. Profiles give
overrides by field name; a misspelt key is an error that lists the valid ones,
never silently dropped.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping

from hil.params import build_params
from hil.plant.base import Plant
from hil.plant.fixewb import FixewbPlant
from hil.plant.fmu import FmuPlant
from hil.plant.iepb import IepbPlant
from hil.registry import Registry
from hil.units import UNITS

PLANTS = Registry("plant")
#: add a plant class under its `name` (a taken name raises ValueError)
register_plant = PLANTS.register


def _plant_class(name: str) -> type[Plant]:
    return PLANTS.lookup(name)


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


def make_plant(name: str, overrides: Mapping[str, object] | None = None, **options: object) -> Plant:
    """A plant by registry name with its default parameters plus `overrides`; options go to its
    constructor (the FIXEWB's wedge_model; the FMU plant's fmu section and frame_period)."""
    cls = _plant_class(name)
    params = build_params(cls.params_type, overrides, what=f"{name} plant")  # type: ignore[attr-defined]
    return cls(params, **options)  # type: ignore[call-arg]


register_plant(IepbPlant)
register_plant(FixewbPlant)
register_plant(FmuPlant)
