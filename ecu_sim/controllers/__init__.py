"""Controllers by name: `CONTROLLERS` and `make_controller(name, overrides)`.

Each controller class has a `name` and a frozen `params_type` dataclass whose fields
are declared with `hil.params.param` (defaults: the calibrated gains, docs/parameters.md);
`Controller.__init__` takes an instance of it.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping

from ecu_sim.controllers.bangbang import BangBangController, BangBangParams
from ecu_sim.controllers.base import Controller, ControlOutput, Measurement
from ecu_sim.controllers.cascade import (
    PAPER_TABLE1_GAINS,
    CascadeController,
    CascadeParams,
    PositionController,
    PositionParams,
    RelayController,
    RelayParams,
)
from ecu_sim.controllers.nonlinear_p import NonlinearPController, NonlinearPParams
from ecu_sim.controllers.release import ReleaseController, ReleaseParams
from ecu_sim.controllers.smc import SmcController, SmcParams
from ecu_sim.controllers.speed import SpeedEstimator
from hil.params import build_params
from hil.registry import Registry

__all__ = [
    "CONTROLLERS", "make_controller", "register_controller", "controller_param_names",
    "Controller", "ControlOutput", "Measurement", "SpeedEstimator",
    "SmcController", "SmcParams", "BangBangController", "BangBangParams",
    "NonlinearPController", "NonlinearPParams", "ReleaseController", "ReleaseParams",
    "CascadeController", "CascadeParams", "PositionController", "PositionParams",
    "RelayController", "RelayParams", "PAPER_TABLE1_GAINS",
]

CONTROLLERS = Registry("controller")
#: add a controller class under its `name` (a taken name raises ValueError)
register_controller = CONTROLLERS.register


def _controller_class(name: str) -> type[Controller]:
    return CONTROLLERS.lookup(name)


def controller_param_names(name: str) -> tuple[str, ...]:
    """The parameter names controller `name` accepts (all plain numbers in SI units)."""
    return tuple(f.name for f in dataclasses.fields(_controller_class(name).params_type))


def make_controller(name: str, overrides: Mapping[str, object] | None = None) -> Controller:
    """A controller by registry name with its default gains plus `overrides`.

    Unknown names, unknown keys and values of the wrong type or out of their declared
    limits raise ProfileError naming the key.
    """
    cls = _controller_class(name)
    return cls(build_params(cls.params_type, overrides, what=f"{name} controller"))  # type: ignore[call-arg]


for _cls in (SmcController, BangBangController, NonlinearPController, ReleaseController,
             CascadeController, PositionController, RelayController):
    register_controller(_cls)
del _cls
