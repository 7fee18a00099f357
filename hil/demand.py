"""Demand signals a profile can send on the request frame: step, multi-step, sine, square, sawtooth.

Plain, clock-free functions of the time since the request started, in the SI unit of
the request's target type (rad, N or N·m). The periodic shapes are
`offset + amplitude · w(t)` with w in [-1, 1]:
- sine:     w = sin(2π t / period + phase)
- square:   w = +1 for the first half of each period, -1 for the second
- sawtooth: w = 2·frac(t / period) - 1 (rises from -1 to +1, then drops)
so a demand from 0 to A is `offset = A/2, amplitude = A/2` (and `phase = -90 deg` for a
sine that starts at 0). step is `offset + amplitude`; multistep holds each of `levels`
for `step_time`, then stays on the last. After `duration` (when given) the demand is
`end_value`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

SHAPES = ("step", "multistep", "sine", "square", "sawtooth")
PERIODIC = ("sine", "square", "sawtooth")


@dataclass(frozen=True)
class DemandSignal:
    shape: str
    amplitude: float = 0.0
    offset: float = 0.0
    period: float = 0.0
    phase: float = 0.0  # rad
    levels: tuple[float, ...] = ()
    step_time: float = 0.0
    duration: float | None = None
    end_value: float = 0.0

    def __post_init__(self) -> None:
        if self.shape not in SHAPES:
            raise ValueError(f"unknown shape {self.shape!r}; expected one of {', '.join(SHAPES)}")
        if self.shape in PERIODIC and not self.period > 0:
            raise ValueError(f"a {self.shape} needs a period > 0")
        if self.shape == "multistep" and (not self.levels or not self.step_time > 0):
            raise ValueError("a multistep needs levels and a step_time > 0")

    def value(self, t: float) -> float:
        """The demand t seconds after the request started."""
        if t < 0.0:
            t = 0.0
        if self.duration is not None and t >= self.duration:
            return self.end_value
        shape = self.shape
        if shape == "step":
            return self.offset + self.amplitude
        if shape == "multistep":
            k = min(int(t // self.step_time), len(self.levels) - 1)
            return self.levels[k]
        x = t / self.period
        if shape == "sine":
            w = math.sin(2.0 * math.pi * x + self.phase)
        elif shape == "square":
            w = 1.0 if (x - math.floor(x)) < 0.5 else -1.0
        else:  # sawtooth
            w = 2.0 * (x - math.floor(x)) - 1.0
        return self.offset + self.amplitude * w

    def peak(self) -> float:
        """The largest demand the signal asks for (for range checks)."""
        if self.shape == "multistep":
            return max(self.levels)
        if self.shape == "step":
            return self.offset + self.amplitude
        return self.offset + abs(self.amplitude)

    def trough(self) -> float:
        if self.shape == "multistep":
            return min(self.levels)
        if self.shape == "step":
            return self.offset + self.amplitude
        return self.offset - abs(self.amplitude)
