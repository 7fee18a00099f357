"""A plain PID, simple-pid style: `pid(setpoint, measurement, dt) -> output`.

    u = kp (b r - y) + I + D        r setpoint, y measurement, e = r - y
    I += ki e dt                    conditional integration (anti-windup)
    tau D' + D = -kd y'             derivative on the measurement, first-order filter

- Setpoint weight b (`setpoint_weight`, the 2-DOF PID of Astrom-Hagglund): b < 1
  takes part of the proportional kick off a setpoint step without changing how
  disturbances are rejected (b = 1: plain P on the error).
- Derivative on measurement: a setpoint step gives no derivative kick. The filter
  is discretised exactly for the given dt (tau = 0: the raw backward difference).
- Anti-windup by conditional integration (clamping): while the output is
  saturated the integral does not grow further into the saturation, and
  integration never takes it past the output limits (shifted by the setpoint
  weight's offset kp (b - 1) r when b != 1), so the output comes off the limit as
  soon as the error reverses instead of unwinding a large integral first.
  `integrate=False` lets a cascade freeze it while an inner loop is saturated.
- Bumpless transfer: `reset(output=u0)` (or `set_auto(True, output=u0)`) makes the
  next call's output u0 exactly: the integral is chosen then, from that call's P
  and D terms. `reset(output=u0, measurement=y, setpoint=r)` starts as if it had
  been holding u0 at r and y: the mode switch itself is bumpless, a setpoint that
  changes at the same instant still acts (through kp b). In manual mode
  (`set_auto(False)`) the controller returns the manual output and only tracks the
  measurement.

dt is always given: the controller never reads a clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from hil.params import ANY_SIGN, Params, param


@dataclass(frozen=True)
class PidGains(Params):
    """A Pid's gains, declared so the one parameter checker validates them (any sign but tau)."""

    kp: float = param(1.0, "1", "assumed", "proportional gain (the caller always gives it)", minimum=ANY_SIGN)
    ki: float = param(0.0, "1/s", "assumed", "integral gain, per second of error", minimum=ANY_SIGN)
    kd: float = param(0.0, "s", "assumed", "derivative gain on the measurement", minimum=ANY_SIGN)
    tau: float = param(0.0, "s", "assumed", "derivative filter time constant; 0 = raw backward difference",
                       strict=False)
    setpoint_weight: float = param(1.0, "1", "assumed", "b of the 2-DOF P term kp (b r - y)", minimum=ANY_SIGN)


class Pid:
    """PID with output limits, conditional-integration anti-windup, filtered derivative on measurement."""

    def __init__(self, kp: float, ki: float = 0.0, kd: float = 0.0, *, tau: float = 0.0,
                 output_limits: tuple[float | None, float | None] = (None, None),
                 setpoint_weight: float = 1.0) -> None:
        g = PidGains(kp, ki, kd, tau, setpoint_weight)
        self.kp, self.ki, self.kd, self.tau, self.setpoint_weight = g.kp, g.ki, g.kd, g.tau, g.setpoint_weight
        self.output_limits = output_limits
        self._auto = True
        self.reset()

    # -- configuration ---------------------------------------------------------------------
    @property
    def output_limits(self) -> tuple[float, float]:
        """(lower, upper); None on either side means unlimited."""
        return (self._lo, self._hi)

    @output_limits.setter
    def output_limits(self, limits: tuple[float | None, float | None]) -> None:
        lo, hi = limits
        lo = -math.inf if lo is None else float(lo)
        hi = math.inf if hi is None else float(hi)
        if math.isnan(lo) or math.isnan(hi) or not lo < hi:
            raise ValueError(f"output limits need lower < upper, got {limits!r}")
        self._lo, self._hi = lo, hi
        if hasattr(self, "_out"):
            self._out = self._clip(self._out)

    @property
    def auto_mode(self) -> bool:
        return self._auto

    def set_auto(self, enabled: bool, *, output: float | None = None) -> None:
        """Switch between automatic and manual mode.

        Going to automatic: the next output starts where `output` says (default: the
        last output), so the switch is bumpless. Going to manual: `output`, if given,
        is the manual output.
        """
        if enabled and not self._auto:
            self._pending = self._out if output is None else float(output)
        elif not enabled and output is not None:
            self._out = self._clip(float(output))
        self._auto = bool(enabled)

    def reset(self, output: float | None = None, measurement: float | None = None,
              setpoint: float | None = None) -> None:
        """Forget the state; with `output`, start bumplessly from it.

        output only: the next call returns exactly `output` whatever its error (the
        integral is chosen then). output + setpoint + measurement: the integral is set
        now as if the controller had been holding `output` at that setpoint and
        measurement, so the next call moves the output only by what changed since
        (a new setpoint acts through kp * b, a new measurement through kp and kd).
        measurement alone: the derivative continues from it instead of starting at 0.
        """
        self._d = 0.0
        self._p = 0.0
        self._last: float | None = measurement
        self._out = 0.0 if output is None else self._clip(float(output))
        self._pending: float | None = None
        self._i = 0.0
        if output is not None:
            if setpoint is not None:
                if measurement is None:
                    raise ValueError("a bumpless start at a setpoint needs the measurement too")
                self._i = float(output) - self.kp * (self.setpoint_weight * setpoint - measurement)
            else:
                self._pending = float(output)

    # -- state ---------------------------------------------------------------------------------
    @property
    def integral(self) -> float:
        return self._i

    @property
    def output(self) -> float:
        """The last output."""
        return self._out

    @property
    def components(self) -> tuple[float, float, float]:
        """(P, I, D) terms of the last output."""
        return (self._p, self._i, self._d)

    @property
    def saturated(self) -> int:
        """+1 / -1 when the last output sat on the upper / lower limit, else 0."""
        return 1 if self._out >= self._hi else -1 if self._out <= self._lo else 0

    def _clip(self, x: float) -> float:
        return self._lo if x < self._lo else self._hi if x > self._hi else x

    # -- the update ------------------------------------------------------------------------------
    def __call__(self, setpoint: float, measurement: float, dt: float, *, integrate: bool = True) -> float:
        """One update after dt seconds; returns the output."""
        if not (dt > 0.0 and math.isfinite(dt)):
            raise ValueError(f"dt must be a positive finite number of seconds, got {dt!r}")
        last = self._last
        self._last = measurement
        if not self._auto:
            return self._out
        dy = 0.0 if last is None else measurement - last
        if self.tau > 0.0:
            a = math.exp(-dt / self.tau)
            self._d = a * self._d - self.kd * (1.0 - a) * dy / dt
        else:
            self._d = -self.kd * dy / dt
        error = setpoint - measurement
        p = self.kp * (self.setpoint_weight * setpoint - measurement)
        self._p = p
        if self._pending is not None:
            self._i = self._pending - p - self._d
            self._pending = None
        elif integrate and self.ki != 0.0:
            step = self.ki * error * dt
            i = self._i
            trial = p + i + step + self._d
            # conditional integration: not further into a saturated output ...
            if not ((trial > self._hi and step > 0.0) or (trial < self._lo and step < 0.0)):
                # ... and never past the integral's band: the output limits, shifted by the
                # setpoint weight's offset kp (b - 1) r so that the output at zero error,
                # I + kp (b - 1) r, stays within them (outside it, I is only let back in)
                shift = self.kp * (self.setpoint_weight - 1.0) * setpoint
                lo, hi = self._lo - shift, self._hi - shift
                i += step
                if step > 0.0 and i > hi:
                    i = max(self._i, hi)
                elif step < 0.0 and i < lo:
                    i = min(self._i, lo)
                self._i = i
        self._out = self._clip(p + self._i + self._d)
        return self._out
