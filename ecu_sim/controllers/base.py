"""The controller interface: plain, bus-free, one `step` per control period.

A controller sees only what the frames carry (measured angle, current, force)
plus the target; it never reads the wall clock (`dt` is given), so the same code
runs in real time, lockstep and unit tests.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Any

from hil.params import Params


@dataclass(frozen=True)
class Measurement:
    """Sensor values as received on the bus, in SI units."""

    shaft_angle: float  # rad
    motor_current: float  # A
    clamp_force: float  # N


@dataclass(frozen=True)
class ControlOutput:
    """One control period's command.

    duty: signed PWM duty fraction in [-1, 1]
    enable: False opens the H-bridge
    done: the controller has reached its target and cut the motor power
          (duty 0, the screw self-locks); it stays done until reset
    internals: controller state for the log (e.g. s1, s2, i_d, speed estimate)
    """

    duty: float
    enable: bool = True
    done: bool = False
    internals: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class NoParams(Params):
    """The parameters of a controller that has none."""


class Controller(ABC):
    """Tracks a target with the plant's measured outputs.

    Template methods, as `hil.plant.base.Plant`: `step` checks dt and the target and
    books time, `_step` is the control law; `reset` clears the time, `_reset` the
    law's state. Parameters are a frozen `params_type` dataclass (a `hil.params.Params`)
    whose fields are declared with `hil.params.param`, so one checker validates them.
    """

    #: registry name ("smc", "bangbang", "np", ...)
    name: str = ""
    #: the frozen parameter dataclass; its defaults are the calibrated gains
    params_type: type = NoParams
    #: True: the ECU keeps the controller across target changes and only updates the target
    tracking: bool = False

    def __init__(self, params: Any = None) -> None:
        p = self.params_type() if params is None else params
        if not isinstance(p, self.params_type):
            raise TypeError(f"params must be {self.params_type.__name__}, got {type(p).__name__}")
        self.params = p
        self._t = 0.0
        self._build()
        self.reset()

    @property
    def t(self) -> float:
        """Simulated time since reset [s] (the sum of the dt given to `step`)."""
        return self._t

    def reset(self) -> None:
        """Forget all state (estimators, integrators, the done latch)."""
        self._t = 0.0
        self._reset()

    def step(self, meas: Measurement, target: float, dt: float) -> ControlOutput:
        """Compute the command for this period from the measurement and target."""
        if not 0.0 < dt < math.inf:  # also rejects NaN
            raise ValueError(f"dt must be a positive finite number of seconds, got {dt!r}")
        if not -math.inf < target < math.inf:
            raise ValueError(f"target must be finite, got {target!r}")
        out = self._step(meas, target, dt)
        self._t += dt
        return out

    def _build(self) -> None:
        """Make what the control law derives from `self.params` (estimators, inner loops)."""

    @abstractmethod
    def _reset(self) -> None:
        """Forget the control law's state."""

    @abstractmethod
    def _step(self, meas: Measurement, target: float, dt: float) -> ControlOutput:
        """The control law for one period (dt > 0 and the target finite, checked by `step`)."""
