"""The controller interface: plain, bus-free, one `step` per control period.

A controller sees only what the frames carry (measured angle, current, force)
plus the target; it never reads the wall clock (`dt` is given), so the same code
runs in real time, lockstep and unit tests.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field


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


class Controller(ABC):
    """Tracks a target with the plant's measured outputs."""

    #: registry name ("smc", "bangbang", "np", ...)
    name: str = ""

    @abstractmethod
    def reset(self) -> None:
        """Forget all state (estimators, integrators, the done latch)."""

    @abstractmethod
    def step(self, meas: Measurement, target: float, dt: float) -> ControlOutput:
        """Compute the command for this period from the measurement and target."""
