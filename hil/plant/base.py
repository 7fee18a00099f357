"""The plant interface every actuator model implements (IEPB now, FIXEWB later).

Template method: `Plant.step()` validates the input and books time; `_advance()`
is the model's physics. Plants are plain, bus-free code: they never read the
wall clock, `dt` is always given.
"""

from __future__ import annotations

import dataclasses
import math
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Any


@dataclass(frozen=True)
class PlantInput:
    """What the H-bridge gets from the ECU's command frame.

    duty: signed PWM duty as a fraction in [-1, 1] (+ apply, - release); 0 with
          enable=True shorts the motor (bridge braking).
    enable: False opens the bridge (no voltage applied, current decays to 0).
    """

    duty: float = 0.0
    enable: bool = False


@dataclass(frozen=True)
class PlantState:
    """True physical state, in SI units (the sensors measure from it).

    shaft_angle: the angle the controller tracks [rad] (IEPB: motor angle; FIXEWB: drive shaft)
    speed: d(shaft_angle)/dt [rad/s]
    current: motor current [A]
    clamp_force: [N], >= 0
    stage: 0 REST, 1 I1 gap travel, 2 I2 clamping, 3 I3 releasing, 4 I4 return
    voltage: motor terminal voltage [V]
    extra: model-specific quantities for the log (e.g. nut travel), name -> float
    """

    t: float
    shaft_angle: float
    speed: float
    current: float
    clamp_force: float
    stage: int
    voltage: float = 0.0
    extra: dict[str, float] = field(default_factory=dict)


_new = object.__new__
_set = object.__setattr__


class LazyExtraState(PlantState):
    """A PlantState whose `extra` dict is built on first read.

    The plant process reads only the physical fields every frame; building `extra`
    there cost a fifth of a frame. Made by `lazy_state`; compares equal to a
    PlantState with the same fields, and is frozen like one.
    """

    def __init__(self, t: float, shaft_angle: float, speed: float, current: float, clamp_force: float,
                 stage: int, voltage: float = 0.0, extra: dict[str, float] | None = None) -> None:
        # PlantState's signature, so dataclasses.replace works on it too
        _set(self, "__dict__", {"t": t, "shaft_angle": shaft_angle, "speed": speed, "current": current,
                                "clamp_force": clamp_force, "stage": stage, "voltage": voltage,
                                "_extra": {} if extra is None else extra})

    @property
    def extra(self) -> dict[str, float]:  # type: ignore[override]
        d = self.__dict__
        e = d["_extra"]
        if type(e) is not dict:
            fn, args = e
            e = d["_extra"] = fn(*args)
        return e

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, PlantState):
            return NotImplemented
        return _fields(self) == _fields(other)

    __hash__ = None  # type: ignore[assignment]  # as PlantState's: extra is a dict


def _fields(s: PlantState) -> tuple:
    return (s.t, s.shaft_angle, s.speed, s.current, s.clamp_force, s.stage, s.voltage, s.extra)


def lazy_state(t: float, shaft_angle: float, speed: float, current: float, clamp_force: float, stage: int,
               voltage: float, make_extra: Any, args: tuple) -> PlantState:
    """A PlantState whose extra is `make_extra(*args)`, called on first read (pass values, not the plant)."""
    s = _new(LazyExtraState)
    _set(s, "__dict__", {"t": t, "shaft_angle": shaft_angle, "speed": speed, "current": current,
                         "clamp_force": clamp_force, "stage": stage, "voltage": voltage,
                         "_extra": (make_extra, args)})
    return s


class Plant(ABC):
    """A brake actuator model advanced in explicit time steps."""

    #: registry name ("iepb", "fixewb")
    name: str = ""

    def __init__(self) -> None:
        self._t = 0.0

    @property
    def t(self) -> float:
        """Simulated time since reset [s]."""
        return self._t

    def step(self, u: PlantInput, dt: float) -> PlantState:
        """Advance the model by dt seconds with input u held constant; return the new state."""
        if not 0.0 < dt < math.inf:  # also rejects NaN
            raise ValueError(f"dt must be a positive finite number of seconds, got {dt!r}")
        duty = u.duty
        if not -1.0 <= duty <= 1.0:  # the common case skips the clip
            if not math.isfinite(duty):
                raise ValueError(f"duty must be finite, got {duty!r}")
            u = PlantInput(duty=min(1.0, max(-1.0, duty)), enable=u.enable)
        self._advance(u, dt)
        self._t += dt
        return self.state

    @abstractmethod
    def _advance(self, u: PlantInput, dt: float) -> None:
        """Integrate the physics over dt (substeps or exact discretisation inside)."""

    @property
    @abstractmethod
    def state(self) -> PlantState:
        """The current true state."""

    @abstractmethod
    def reset(self) -> None:
        """Back to the initial point A0: angle 0, at rest, no force."""

    def drive_truth(self) -> tuple[float, float, bool] | None:
        """(winding temperature [C], Ra [ohm], current limit chopping) for PLANT_Thermal; None: the papers'
        motor (fixed Ra, no limit), nothing to send."""
        return None

    def report(self) -> dict[str, object]:
        """What the model says about the run beyond its state (the plant process's report carries it)."""
        return {}

    def logged(self) -> dict[str, float]:
        """Model quantities the log keeps every truth period beyond PLANT_Truth ({}: none; an FMU's `log`)."""
        return {}

    def close(self) -> None:
        """Release what the model holds outside Python (an FMU's instance); the built-in models hold nothing."""

    # -- parameters changed mid-run (faults: wear, supply sag, demagnetisation, ...) ------
    params: Any

    def set_params(self, **changes: float) -> None:
        """Change model parameters mid-run, keeping the state (angle, speed, current, force).

        The new parameter set is validated as at construction (a ValueError names the
        field), then everything the model derives from it is recomputed (`_derive`).
        """
        if not changes:
            return
        self.params = dataclasses.replace(self.params, **changes)
        self._derive()

    def _derive(self) -> None:
        """Recompute what the model derives from `self.params` (the models that support set_params)."""
        raise NotImplementedError(f"{type(self).__name__} cannot change its parameters mid-run")
