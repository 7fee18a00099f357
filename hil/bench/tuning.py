"""Relay auto-tuning (Astrom-Hagglund) and Ziegler-Nichols gains, as pure functions.

A relay of amplitude d in the loop makes a stable plant with enough phase lag
oscillate at its ultimate period Tu; the describing function of the relay,
4 d / (pi a), is then the ultimate gain Ku for an output amplitude a. The
Ziegler-Nichols rules turn (Ku, Tu) into PID gains:

    rule             Kp        Ti       Td
    classic          0.6 Ku    Tu / 2   Tu / 8      (quarter-amplitude decay)
    some-overshoot   0.33 Ku   Tu / 2   Tu / 3
    no-overshoot     0.2 Ku    Tu / 2   Tu / 3

and ki = Kp / Ti, kd = Kp Td (parallel form, as `Pid` takes them). Units: Ku has
the unit of the relay output per unit of the measured output (here rad of angle
reference per N m of brake torque), so do the gains.
"""

from __future__ import annotations

import math

import numpy as np

#: Kp / Ku, Ti / Tu, Td / Tu per rule
ZN_RULES: dict[str, tuple[float, float, float]] = {
    "classic": (0.6, 0.5, 0.125),
    "some-overshoot": (0.33, 0.5, 1.0 / 3.0),
    "no-overshoot": (0.2, 0.5, 1.0 / 3.0),
}


def ultimate_gain(d: float, a: float) -> float:
    """Ku = 4 d / (pi a) (describing function of an ideal relay of amplitude d)."""
    for label, value in (("relay amplitude d", d), ("oscillation amplitude a", a)):
        if not (value > 0.0 and math.isfinite(value)):
            raise ValueError(f"{label} must be positive and finite, got {value!r}")
    return 4.0 * d / (math.pi * a)


def zn_gains_from_relay(d: float, a: float, tu: float, rule: str = "classic") -> tuple[float, float, float]:
    """(kp, ki, kd) from a relay experiment: relay amplitude d, output amplitude a, period tu [s]."""
    if rule not in ZN_RULES:
        raise ValueError(f"unknown Ziegler-Nichols rule {rule!r}; expected one of {', '.join(ZN_RULES)}")
    if not (tu > 0.0 and math.isfinite(tu)):
        raise ValueError(f"oscillation period tu must be positive and finite, got {tu!r}")
    ku = ultimate_gain(d, a)
    fk, fi, fd = ZN_RULES[rule]
    kp = fk * ku
    return kp, kp / (fi * tu), kp * fd * tu


def relay_oscillation(t: np.ndarray | list[float], y: np.ndarray | list[float], *, cycles: int = 4,
                      start: float | None = None) -> tuple[float, float]:
    """(amplitude, period) of the sustained oscillation at the end of a sampled response.

    The mean over the analysed window is removed; upward zero crossings of y - mean
    are found with a hysteresis band (a crossing is a rise from below -band to above
    +band, band = 0.4 std, timed at the midpoint of its two band crossings), so
    noise near zero neither adds crossings nor moves them. The period is the mean spacing of the
    last `cycles` + 1 crossings; the amplitude is that of the first harmonic over
    exactly those whole cycles (the describing-function amplitude; a pure sine gives
    its amplitude, noise averages out instead of biasing peaks). `start` [s] drops
    the transient before it (default: the first half of the record).
    ValueError when fewer than 2 whole cycles are found.
    """
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    if t.ndim != 1 or t.shape != y.shape or t.size < 8:
        raise ValueError("t and y must be 1-D arrays of the same length (>= 8 samples)")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(y))) or np.any(np.diff(t) <= 0.0):
        raise ValueError("t must increase and t, y must be finite")
    if cycles < 2:
        raise ValueError(f"cycles must be >= 2, got {cycles}")
    t0 = t[0] + 0.5 * (t[-1] - t[0]) if start is None else float(start)
    sel = t >= t0
    tw, yw = t[sel], y[sel]
    mean = float(np.mean(yw))
    crossings = _up_crossings(tw, yw - mean)
    if len(crossings) < 3:
        raise ValueError(f"no sustained oscillation: {max(0, len(crossings) - 1)} whole cycle(s) after t = {t0:g} s")
    crossings = crossings[-(cycles + 1):]
    # refine the mean over whole cycles, then the crossings again
    win = (t >= crossings[0]) & (t <= crossings[-1])
    mean = float(np.mean(y[win]))
    refined = _up_crossings(tw, yw - mean)
    if len(refined) >= 3:
        crossings = refined[-(cycles + 1):]
    period = (crossings[-1] - crossings[0]) / (len(crossings) - 1)
    win = (t >= crossings[0]) & (t <= crossings[-1])
    tw2, yw2 = t[win], y[win] - mean
    w = 2.0 * math.pi / period
    # first-harmonic projection (trapezoidal over the whole cycles)
    span = tw2[-1] - tw2[0]
    c = np.trapezoid(yw2 * np.cos(w * tw2), tw2) * 2.0 / span
    s = np.trapezoid(yw2 * np.sin(w * tw2), tw2) * 2.0 / span
    return float(math.hypot(c, s)), float(period)


def _up_crossings(t: np.ndarray, x: np.ndarray) -> list[float]:
    """Upward zero crossings of x with a hysteresis band of 0.4 std: a crossing is the rise from
    -band to +band, timed at the midpoint of the two band crossings (interpolated), so noise
    around zero neither adds crossings nor moves them."""
    band = 0.4 * float(np.std(x))
    out: list[float] = []
    low = False
    t_exit = None
    for k in range(1, len(x)):
        x0, x1 = x[k - 1], x[k]
        if x1 < -band:
            low = True
            t_exit = None
        elif low:
            if x0 < -band <= x1:
                t_exit = t[k - 1] + (-band - x0) / (x1 - x0) * (t[k] - t[k - 1])
            if x1 >= band and t_exit is not None:
                t_entry = t[k - 1] + (band - x0) / (x1 - x0) * (t[k] - t[k - 1]) if x0 < band else t[k]
                out.append(float(0.5 * (t_exit + t_entry)))
                low = False
    return out
