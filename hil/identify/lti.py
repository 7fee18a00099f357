"""A continuous-time transfer function simulated exactly on the sample times a log has.

Output-error identification simulates the model on the logged input many times. The
log's stamps are not uniform (a rig's jitter, the microseconds of a candump, the
float rounding of a bench log's epoch seconds), so nothing here assumes a grid: each
interval h_k between two stamps is discretised exactly, `exp(M h_k)` of the
augmented system, for the input held over it (zero-order hold, as MATLAB's `tfest`
assumes by default) or moving linearly from one sample to the next (first-order hold,
the better reading of a sensor sampled from a smooth quantity). Nothing is resampled.

Cost: each distinct interval (a bench log has a handful of distinct nanosecond intervals, a
rig's log thousands) gets its matrix exponential, all of them at once (`_exp_many`). The
recursion x_{k+1} = Phi_k x_k + g_k then runs in blocks (`affine_scan`), vectorised
across blocks: a 61,000-sample log simulates in 64-96 ms here (a loaded 2-core machine), states
and free responses together.

States are the controllable canonical form of 1/A(s): x_1 = U/A, x_{i+1} = x_i', so one
simulation gives every numerator term s^i/A(s) u (what the fit's linear part needs), and
the first row of the state transition gives the free responses (the initial state).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import matrix_balance

#: the inter-sample behaviour of the input: held (zoh) or linear between samples (foh)
INTERSAMPLE = ("zoh", "foh")
#: |h| ||B||_1 (B: M balanced) up to which exp(B h) is its Taylor series of order _TAYLOR (beyond: squared
#: from h / 2^s): the first term left out is below 1 / 21! = 2e-20
_TAYLOR_RADIUS = 1.0
_TAYLOR = 20
#: samples per block of affine_scan (and the longest sequence it steps one by one)
_BLOCK = 32


def companion(den: np.ndarray) -> np.ndarray:
    """The controllable canonical A of 1/A(s), den monic, highest power first: x_1 = U/A, x_{i+1} = x_i'."""
    n = len(den) - 1
    a = np.zeros((n, n))
    a[np.arange(n - 1), np.arange(1, n)] = 1.0
    a[-1, :] = -np.asarray(den[1:], dtype=float)[::-1]
    return a


def _augmented(den: np.ndarray) -> np.ndarray:
    """[[A, b, 0], [0, 0, 1], [0, 0, 0]]: the states, the input and its slope (b = e_n)."""
    n = len(den) - 1
    m = np.zeros((n + 2, n + 2))
    m[:n, :n] = companion(den)
    m[n - 1, n] = 1.0
    m[n, n + 1] = 1.0
    return m


def _expm_stack(b: np.ndarray, hs: np.ndarray) -> np.ndarray:
    """exp(B h) for each h >= 0 of `hs`, by scaling and squaring (scipy's expm's method, vectorised): a
    Taylor series of exp(B h / 2^s), one matrix product for all the h of one s, squared s times."""
    k = len(b)
    coef = [np.eye(k)]
    for j in range(1, _TAYLOR + 1):
        coef.append(_mm(coef[-1], b) / j)
    coef_rows = np.array(coef).reshape(_TAYLOR + 1, k * k)
    reach = hs * float(np.abs(b).sum(axis=0).max())
    with np.errstate(divide="ignore"):
        need = np.maximum(0, np.ceil(np.log2(np.maximum(reach, 1e-300) / _TAYLOR_RADIUS))).astype(int)
    out = np.empty((len(hs), k, k))
    for squarings in np.unique(need).tolist():
        pick = need == squarings
        x = hs[pick] / 2.0 ** squarings
        powers = np.cumprod(np.concatenate([np.ones((len(x), 1)), np.repeat(x[:, None], _TAYLOR, axis=1)],
                                           axis=1), axis=1)
        e = (powers @ coef_rows).reshape(-1, k, k)
        for _ in range(squarings):
            e = _mm(e, e)
        out[pick] = e
    return out


def _exp_many(m: np.ndarray, hs: np.ndarray) -> np.ndarray:
    """exp(M h) for each h of `hs` (seconds), shape (len(hs), k, k).

    exp(M h) = exp(M h0) exp(M d) with h0 the shortest interval and d = h - h0 >= 0 (so exp(M d) of a
    stable M stays bounded: a d < 0 would grow as fast as exp(M h0) decays), both by `_expm_stack`.
    M is balanced first (a diagonal similarity, scipy's matrix_balance: the companion form's norm
    is its constant coefficient, the balanced one's near its fastest pole), which keeps the
    squarings few. Not scipy's expm: on a stack of 4x4 it goes through BLAS calls whose threads
    cost milliseconds each on a loaded machine, where this is a few vector operations.
    """
    bal, (scale, _perm) = matrix_balance(m, permute=False, separate=True)
    ref = float(hs.min())
    out = _mm(_expm_stack(bal, np.array([ref]))[0], _expm_stack(bal, hs - ref))
    return out * (scale[:, None] / scale[None, :])


def _mm(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Stacks of small matrices multiplied as a sum of n broadcast products (numpy's matmul and einsum
    are several times slower on stacks of 2x2 or 4x4)."""
    out = a[..., :, 0, None] * b[..., None, 0, :]
    for k in range(1, a.shape[-1]):
        out += a[..., :, k, None] * b[..., None, k, :]
    return out


def _mv(a: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Stacks of small matrices times stacks of vectors, as `_mm`."""
    out = a[..., :, 0] * v[..., None, 0]
    for k in range(1, a.shape[-1]):
        out += a[..., :, k] * v[..., None, k]
    return out


def affine_scan(phi: np.ndarray, g: np.ndarray, rows: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """x_{k+1} = phi_k x_k + g_k from x_0 = 0: (x, p) with x[k] the state at sample k (len(g) + 1 of them)
    and p[k] the first `rows` rows of phi_{k-1} ... phi_0 (the transition from sample 0; rows None: all).

    In blocks of _BLOCK samples: within each block the maps are composed for all blocks at once (a
    loop of _BLOCK vector steps), the blocks' own maps are chained by the same scan one level up, and
    each sample's state is its block's start state carried through the block's partial map.
    """
    k_len, n = g.shape
    r = n if rows is None else rows
    if k_len <= _BLOCK:
        return _sequential(phi, g, r)
    nb = -(-k_len // _BLOCK)
    pad = nb * _BLOCK - k_len
    if pad:
        phi = np.concatenate([phi, np.broadcast_to(np.eye(n), (pad, n, n))])
        g = np.concatenate([g, np.zeros((pad, n))])
    # position in the block first, so that each step of the loop reads contiguous stacks
    phi = np.ascontiguousarray(phi.reshape(nb, _BLOCK, n, n).transpose(1, 0, 2, 3))
    g = np.ascontiguousarray(g.reshape(nb, _BLOCK, n).transpose(1, 0, 2))
    lin = np.empty((_BLOCK, nb, n, n))
    aff = np.empty((_BLOCK, nb, n))
    lc = np.broadcast_to(np.eye(n), (nb, n, n))
    sc = np.zeros((nb, n))
    for j in range(_BLOCK):
        lc = lin[j] = _mm(phi[j], lc)
        sc = aff[j] = _mv(phi[j], sc) + g[j]
    starts, trans = affine_scan(lin[-1], aff[-1])  # each block's start state and transition, one level up
    xs = _mv(lin, starts[None, :-1]) + aff
    ps = _mm(lin[:, :, :r, :], trans[None, :-1])
    states = np.concatenate([np.zeros((1, n)), xs.transpose(1, 0, 2).reshape(-1, n)[:k_len]])
    out = np.concatenate([np.eye(n)[None, :r], ps.transpose(1, 0, 2, 3).reshape(-1, r, n)[:k_len]])
    return states, out


def _sequential(phi: np.ndarray, g: np.ndarray, r: int) -> tuple[np.ndarray, np.ndarray]:
    """affine_scan's short case, one sample at a time."""
    k_len, n = g.shape
    states = np.zeros((k_len + 1, n))
    trans = np.empty((k_len + 1, n, n))
    trans[0] = np.eye(n)
    for k in range(k_len):
        states[k + 1] = phi[k] @ states[k] + g[k]
        trans[k + 1] = phi[k] @ trans[k]
    return states, trans[:, :r]


@dataclass(frozen=True)
class Response:
    """What one simulation of 1/A(s) on the log gives.

    states: (N, n) the forced response from rest, column i = s^i/A(s) u
    free: (N, n) a basis of the free responses (initial states) of 1/A(s): the first row of exp(A (t - t_0))
    """

    states: np.ndarray
    free: np.ndarray


def simulate(den: np.ndarray, t: np.ndarray, u: np.ndarray, intersample: str = "zoh") -> Response:
    """1/A(s) driven by u at the times t (s, strictly increasing), exactly for the chosen inter-sample hold."""
    if intersample not in INTERSAMPLE:
        raise ValueError(f"intersample must be one of {INTERSAMPLE}, got {intersample!r}")
    den = np.asarray(den, dtype=float)
    n = len(den) - 1
    h = np.diff(t)
    ns = np.round(h * 1e9).astype(np.int64)  # the stamps are nanoseconds: their distinct intervals
    uniq, inv = np.unique(ns, return_inverse=True)
    e = _exp_many(_augmented(den), uniq / 1e9)
    phi = e[:, :n, :n][inv]
    g = e[:, :n, n][inv] * u[:-1, None]
    if intersample == "foh":
        g += e[:, :n, n + 1][inv] * (np.diff(u) / h)[:, None]
    states, trans = affine_scan(phi, g, rows=1)
    return Response(states=states, free=trans[:, 0, :])


__all__ = ["INTERSAMPLE", "companion", "affine_scan", "simulate", "Response"]
