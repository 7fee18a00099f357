"""Controllers by name: `CONTROLLERS` and `make_controller(name, overrides)`.

Each controller class has a `name`, a frozen `params_type` dataclass whose defaults
are the calibrated gains (docs/parameters.md), and a constructor taking `params`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping

from ecu_sim.controllers.bangbang import BangBangController, BangBangParams
from ecu_sim.controllers.base import ControlOutput, Controller, Measurement
from ecu_sim.controllers.cascade import (PAPER_TABLE1_GAINS, CascadeController, CascadeParams, PositionController,
                                         PositionParams, RelayController, RelayParams)
from ecu_sim.controllers.nonlinear_p import NonlinearPController, NonlinearPParams
from ecu_sim.controllers.release import ReleaseController, ReleaseParams
from ecu_sim.controllers.smc import SmcController, SmcParams
from ecu_sim.controllers.speed import SpeedEstimator
from hil.errors import ProfileError

__all__ = [
    "CONTROLLERS", "make_controller", "register_controller", "controller_param_names",
    "Controller", "ControlOutput", "Measurement", "SpeedEstimator",
    "SmcController", "SmcParams", "BangBangController", "BangBangParams",
    "NonlinearPController", "NonlinearPParams", "ReleaseController", "ReleaseParams",
    "CascadeController", "CascadeParams", "PositionController", "PositionParams",
    "RelayController", "RelayParams", "PAPER_TABLE1_GAINS",
]

CONTROLLERS: dict[str, type[Controller]] = {}


def register_controller(cls: type[Controller]) -> type[Controller]:
    """Add a controller class under its `name`; a duplicate name raises ValueError."""
    name = getattr(cls, "name", "")
    if not name:
        raise ValueError(f"{cls.__name__} has no registry name")
    if not dataclasses.is_dataclass(getattr(cls, "params_type", None)):
        raise ValueError(f"{cls.__name__} has no params_type dataclass")
    if name in CONTROLLERS:
        raise ValueError(f"controller {name!r} is already registered ({CONTROLLERS[name].__name__})")
    CONTROLLERS[name] = cls
    return cls


def _controller_class(name: str) -> type[Controller]:
    cls = CONTROLLERS.get(name)
    if cls is None:
        raise ProfileError(f"unknown controller {name!r}", key="controller",
                           expected="one of " + ", ".join(sorted(CONTROLLERS)))
    return cls


def controller_param_names(name: str) -> tuple[str, ...]:
    """The parameter names controller `name` accepts (all plain numbers in SI units)."""
    return tuple(f.name for f in dataclasses.fields(_controller_class(name).params_type))  # type: ignore[attr-defined]


def make_controller(name: str, overrides: Mapping[str, object] | None = None) -> Controller:
    """A controller by registry name with its default gains plus `overrides`.

    Unknown names, unknown keys and values of the wrong type raise ProfileError.
    """
    cls = _controller_class(name)
    params_type = cls.params_type  # type: ignore[attr-defined]
    fields = {f.name: f for f in dataclasses.fields(params_type)}
    values = dict(overrides or {})
    for key, value in values.items():
        if key not in fields:
            raise ProfileError(f"unknown {name} controller parameter", key=str(key),
                               expected="one of " + ", ".join(fields))
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ProfileError(f"{name} controller parameter must be a number, got {value!r}",
                               key=key, expected="a number")
        values[key] = float(value)
    try:
        params = params_type(**values)
    except ValueError as exc:
        bad = next((k for k in values if str(exc).startswith(k)), None)
        raise ProfileError(f"invalid {name} controller parameter: {exc}", key=bad) from exc
    return cls(params)  # type: ignore[call-arg]


for _cls in (SmcController, BangBangController, NonlinearPController, ReleaseController,
             CascadeController, PositionController, RelayController):
    register_controller(_cls)
del _cls
