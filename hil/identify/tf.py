"""A continuous-time transfer function fitted to a logged input and output by output error.

The model is y = B(s)/A(s) u + (the free response of an initial state) + d, with A monic of
degree `poles`, B of degree `zeros` < poles, the initial state estimated (as `tfest`'s
'InitialCondition' 'estimate': a window may start mid-transient) and d a constant offset
(a sensor's zero, or an input offset through the DC gain: the FIXEWB's force is G(s) of the
angle *past contact*, a constant away from the absolute angle the log has). The cost is
output error: the simulated output against the measured one, |y - yhat|^2, as `tfest` and
the paper's identification minimise it, simulated exactly on the logged stamps (hil.identify.lti).

How it is solved (variable projection): given A, the output is linear in B, the initial
state and d, so those come from a linear least-squares solve inside the residual, and the
nonlinear search (scipy.optimize.least_squares, trust-region reflective) runs over A alone:
n numbers, not 2n + m + 2, which converges from farther away and needs fewer simulations.
A is parametrised as second-order factors s^2 + a s + b (and one s + c for odd n) with
a, b, c = exp(theta) > 0, so every model tried is stable and every stable A (real or complex
poles) can be reached. Starting points: a grid of pole frequencies from the record's length
to its sample rate, each scored on a decimated copy of the log; the best few are refined
there and the best of them on the whole log. The coefficients' standard errors come from the
Jacobian at the optimum (hil.identify.fitting).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from hil.identify.fitting import FitError, fit_percent, stderr_from_jacobian
from hil.identify.lti import INTERSAMPLE, simulate

#: pole frequencies tried as starting points, and how many of the best are refined
_GRID = 12
_REFINE = 3
#: samples of the decimated copy the starting points are scored and refined on
_COARSE = 4000
_MAX_NFEV = 100


@dataclass(frozen=True)
class TransferFunction:
    """num / den, coefficients highest power first, den monic."""

    num: tuple[float, ...]
    den: tuple[float, ...]

    @property
    def dc_gain(self) -> float:
        return self.num[-1] / self.den[-1] if self.den[-1] != 0.0 else math.inf

    @property
    def poles(self) -> np.ndarray:
        return np.roots(self.den)

    @property
    def zeros(self) -> np.ndarray:
        return np.roots(self.num) if len(self.num) > 1 else np.array([])


@dataclass(frozen=True)
class TfOptions:
    """The model structure and what is estimated besides B/A."""

    poles: int
    zeros: int = 0
    intersample: str = "zoh"
    initial: bool = True   # estimate the initial state (else: the system at rest at the first sample)
    offset: bool = True    # estimate a constant output offset

    def __post_init__(self) -> None:
        if self.poles < 1:
            raise ValueError(f"poles must be >= 1, got {self.poles}")
        if not 0 <= self.zeros < self.poles:
            raise ValueError(f"zeros must be in 0..poles-1 (a strictly proper model), got {self.zeros}")
        if self.intersample not in INTERSAMPLE:
            raise ValueError(f"intersample must be one of {INTERSAMPLE}, got {self.intersample!r}")

    @property
    def linear_count(self) -> int:
        """Coefficients solved linearly: B's, the initial state's, the offset."""
        return self.zeros + 1 + self.poles * self.initial + self.offset


@dataclass(frozen=True)
class TfFit:
    """A fitted model with its figures; t, y, yhat are the window it was fitted on (for the figure)."""

    tf: TransferFunction
    offset: float
    fit_percent: float
    num_stderr: tuple[float, ...]
    den_stderr: tuple[float, ...]
    offset_stderr: float
    options: TfOptions
    t: np.ndarray
    y: np.ndarray
    yhat: np.ndarray
    evaluations: int


def den_of(theta: np.ndarray, n: int) -> np.ndarray:
    """A(s) from the log-parameters: prod (s^2 + e^theta s + e^theta) [* (s + e^theta)], monic."""
    c = np.exp(np.asarray(theta, dtype=float))
    den = np.array([1.0])
    for i in range(n // 2):
        den = np.polymul(den, [1.0, c[2 * i], c[2 * i + 1]])
    if n % 2:
        den = np.polymul(den, [1.0, c[-1]])
    return den


def theta_at(omega: float, n: int, zeta: float = 0.7) -> np.ndarray:
    """Log-parameters with every pole near omega [rad/s] (pairs damped zeta)."""
    theta = [math.log(2.0 * zeta * omega), 2.0 * math.log(omega)] * (n // 2)
    return np.array(theta + [math.log(omega)] * (n % 2))


def basis(den: np.ndarray, t: np.ndarray, u: np.ndarray, opts: TfOptions) -> np.ndarray:
    """The columns the output is linear in, given A: s^m/A u ... 1/A u, the free responses, a constant."""
    r = simulate(den, t, u, opts.intersample)
    cols = [r.states[:, i] for i in range(opts.zeros, -1, -1)]
    if opts.initial:
        cols += [r.free[:, i] for i in range(opts.poles)]
    if opts.offset:
        cols.append(np.ones(len(t)))
    return np.column_stack(cols)


def solve_linear(design: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Least-squares coefficients of y on the columns, each column scaled to unit norm first."""
    norms = np.linalg.norm(design, axis=0)
    norms[norms == 0.0] = 1.0
    coef, *_ = np.linalg.lstsq(design / norms, y, rcond=None)
    return coef / norms


class _Projected:
    """The variable-projection residual on one (t, u, y): theta -> (y - yhat) / |y - mean y|."""

    def __init__(self, t: np.ndarray, u: np.ndarray, y: np.ndarray, opts: TfOptions) -> None:
        self.t, self.u, self.y, self.opts = t, u, y, opts
        self.scale = float(np.linalg.norm(y - y.mean())) or 1.0
        self.evaluations = 0

    def __call__(self, theta: np.ndarray) -> np.ndarray:
        self.evaluations += 1
        with np.errstate(over="ignore", invalid="ignore"):
            design = basis(den_of(theta, self.opts.poles), self.t, self.u, self.opts)
        if not np.isfinite(design).all():  # poles so fast or slow the simulation overflows: a bad point
            return np.full(len(self.y), 1e3)
        return (self.y - design @ solve_linear(design, self.y)) / self.scale

    def cost(self, theta: np.ndarray) -> float:
        r = self(theta)
        return float(r @ r)


def _frequencies(t: np.ndarray) -> tuple[float, float]:
    """(1 / the record's length, the Nyquist frequency of its median interval) [rad/s]."""
    return 1.0 / float(t[-1] - t[0]), math.pi / float(np.median(np.diff(t)))


def _starts(t: np.ndarray, n: int) -> list[np.ndarray]:
    """Pole frequencies from 0.3 / record to 0.3 x the Nyquist frequency, log-spaced."""
    lo, hi = _frequencies(t)
    return [theta_at(w, n) for w in np.geomspace(0.3 * lo, 0.3 * hi, _GRID)]


def _bounds(t: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Where the poles are searched: from 1/100 of 1/record to 100x the Nyquist frequency (a model the
    data cannot see is not searched for; far past Nyquist each interval would need its own expm)."""
    lo, hi = _frequencies(t)
    w_lo, w_hi = 0.01 * lo, 100.0 * hi
    lower = [math.log(2e-4 * w_lo), 2.0 * math.log(w_lo)] * (n // 2) + [math.log(w_lo)] * (n % 2)
    upper = [math.log(2.0 * w_hi), 2.0 * math.log(w_hi)] * (n // 2) + [math.log(w_hi)] * (n % 2)
    return np.array(lower), np.array(upper)


def _refine(res: _Projected, theta0: np.ndarray, bounds: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, float, int]:
    sol = least_squares(res, np.clip(theta0, *bounds), bounds=bounds, method="trf", max_nfev=_MAX_NFEV,
                        x_scale=1.0)
    return sol.x, 2.0 * float(sol.cost), int(sol.status)


def _search(t: np.ndarray, u: np.ndarray, y: np.ndarray, opts: TfOptions) -> tuple[np.ndarray, int]:
    """The best theta: the grid scored on a decimated copy, its best refined there, the winner on all samples."""
    stride = max(1, len(t) // _COARSE)
    coarse = _Projected(t[::stride], u[::stride], y[::stride], opts)
    full = _Projected(t, u, y, opts)
    bounds = _bounds(t, opts.poles)
    starts = sorted(_starts(t, opts.poles), key=coarse.cost)[:_REFINE]
    if stride > 1:
        starts = [min((_refine(coarse, th, bounds) for th in starts), key=lambda got: got[1])[0]]
    theta, _cost, status = min((_refine(full, th, bounds) for th in starts), key=lambda got: got[1])
    if status <= 0:
        raise FitError(f"the output-error fit did not converge in {_MAX_NFEV} evaluations "
                       f"(scipy least_squares status {status}): try fewer poles or another window")
    return theta, coarse.evaluations + full.evaluations


def _stderr(den: np.ndarray, coef: np.ndarray, t: np.ndarray, u: np.ndarray, y: np.ndarray,
            opts: TfOptions) -> np.ndarray:
    """Standard errors of [den[1:], coef]: the Jacobian by central differences in den, exact in coef."""
    design = basis(den, t, u, opts)
    cols = []
    for i in range(1, len(den)):
        step = 1e-6 * max(abs(den[i]), 1e-6)
        hi, lo = den.copy(), den.copy()
        hi[i] += step
        lo[i] -= step
        cols.append((basis(hi, t, u, opts) @ coef - basis(lo, t, u, opts) @ coef) / (2.0 * step))
    jac = np.column_stack([*cols, design])
    return stderr_from_jacobian(jac, y - design @ coef)


def fit_tf(t: np.ndarray, u: np.ndarray, y: np.ndarray, opts: TfOptions) -> TfFit:
    """Fit B/A (with the initial state and offset opts asks for) to y from u at times t [s]."""
    t, u, y = (np.asarray(a, dtype=float) for a in (t, u, y))
    if len(t) < 2 * (opts.poles + opts.linear_count) + 2:
        raise ValueError(f"{len(t)} samples are too few for {opts.poles + opts.linear_count} coefficients")
    theta, evaluations = _search(t - t[0], u, y, opts)
    den = den_of(theta, opts.poles)
    tt = t - t[0]
    design = basis(den, tt, u, opts)
    coef = solve_linear(design, y)
    yhat = design @ coef
    se = _stderr(den, coef, tt, u, y, opts)
    n, m = opts.poles, opts.zeros
    tf = TransferFunction(num=tuple(float(c) for c in coef[: m + 1]), den=tuple(float(c) for c in den))
    return TfFit(tf=tf, offset=float(coef[-1]) if opts.offset else 0.0, fit_percent=fit_percent(y, yhat),
                 num_stderr=tuple(float(s) for s in se[n:n + m + 1]), den_stderr=(0.0, *map(float, se[:n])),
                 offset_stderr=float(se[-1]) if opts.offset else 0.0, options=opts, t=t, y=y, yhat=yhat,
                 evaluations=evaluations)


def simulate_tf(tf: TransferFunction, offset: float, t: np.ndarray, u: np.ndarray, y: np.ndarray,
                opts: TfOptions) -> np.ndarray:
    """The model's output on another log (validation): B/A u + offset, with the initial state (if opts
    estimates one) fitted to this log's y, as MATLAB's `compare` does; B, A and the offset stay fixed."""
    t, u, y = (np.asarray(a, dtype=float) for a in (t, u, y))
    tt = t - t[0]
    r = simulate(np.asarray(tf.den), tt, u, opts.intersample)
    forced = r.states[:, : len(tf.num)][:, ::-1] @ np.asarray(tf.num) + offset
    if not opts.initial:
        return forced
    free = r.free
    return forced + free @ solve_linear(free, y - forced)


def poly_text(coef: tuple[float, ...] | list[float]) -> str:
    """(1, 0.571, 0.7492) -> 's^2 + 0.571 s + 0.7492'."""
    n = len(coef) - 1
    parts = []
    for i, c in enumerate(coef):
        power = n - i
        var = "" if power == 0 else ("s" if power == 1 else f"s^{power}")
        parts.append(var if power and c == 1.0 else f"{c:.4g}" + (f" {var}" if var else ""))
    return " + ".join(parts).replace("+ -", "- ")


def tf_text(tf: TransferFunction) -> str:
    """'1.508 / (s^2 + 0.571 s + 0.7492)'."""
    num = poly_text(tf.num)
    return f"{f'({num})' if len(tf.num) > 1 else num} / ({poly_text(tf.den)})"


__all__ = ["poly_text", "tf_text", "TransferFunction", "TfOptions", "TfFit", "fit_tf", "simulate_tf", "den_of", "theta_at", "basis",
           "solve_linear"]
