"""Motor speed estimated from the quantised 1 ms angle samples (the bus carries no speed).

Backward difference of consecutive samples, then a first-order low-pass: the
difference of a 0.001 rad grid at 1 ms is a +-1 rad/s staircase, and the SMC's
angle surface s1 = e - g w multiplies that noise by g only, so a short time
constant is enough. The filter is discretised exactly for the given dt.
"""

from __future__ import annotations

import math


class SpeedEstimator:
    """w_hat from angle samples; `tau` [s] is the low-pass time constant (0 = raw difference)."""

    def __init__(self, tau: float = 1.0e-3) -> None:
        if not (tau >= 0.0 and math.isfinite(tau)):
            raise ValueError(f"speed filter tau must be >= 0 and finite, got {tau!r}")
        self.tau = tau
        self.reset()

    def reset(self) -> None:
        self._last: float | None = None
        self._speed = 0.0

    @property
    def speed(self) -> float:
        """The latest estimate [rad/s]."""
        return self._speed

    def update(self, angle: float, dt: float) -> float:
        """Feed the angle sampled dt seconds after the previous one [rad]; return the estimate [rad/s]."""
        if not (dt > 0.0 and math.isfinite(dt)):
            raise ValueError(f"dt must be a positive finite number of seconds, got {dt!r}")
        if self._last is None:
            self._last = angle
            return self._speed
        raw = (angle - self._last) / dt
        self._last = angle
        if self.tau > 0.0:
            self._speed += (raw - self._speed) * (1.0 - math.exp(-dt / self.tau))
        else:
            self._speed = raw
        return self._speed
