"""The exact simulation on logged stamps (hil.identify.lti) against independent solutions."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import signal
from scipy.integrate import solve_ivp
from scipy.linalg import expm

from hil.identify.lti import affine_scan, companion, simulate

DEN2 = np.array([1.0, 0.571, 0.7492])        # the FIXEWB paper's eq. 10
DEN3 = np.polymul([1.0, 0.4, 1.0], [1.0, 2.0])


def _input(t):
    return np.where(t > 0.3, 100.0, 0.0) + 20.0 * np.sin(1.7 * t) + 5.0 * np.sign(np.sin(0.61 * t))


@pytest.mark.parametrize("den", [DEN2, DEN3], ids=["2 poles", "3 poles"])
@pytest.mark.parametrize("hold", ["zoh", "foh"])
def test_uniform_stamps_match_lsim(den, hold):
    t = np.arange(0.0, 20.0, 1e-3)
    u = _input(t)
    r = simulate(den, t, u, hold)
    for i in range(len(den) - 1):  # every state is s^i / A(s) u
        num = [1.0] + [0.0] * i
        _, y, _ = signal.lsim((num, den), u, t, interp=hold == "foh")
        assert np.abs(r.states[:, i] - y).max() <= 1e-9 * max(1.0, np.abs(y).max())


def test_jittered_stamps_match_a_fine_reference():
    """Intervals of 0.8-1.2 ms, every one different: the same as lsim on a 20 us grid of the linear input."""
    rng = np.random.default_rng(4)
    t = np.concatenate([[0.0], np.cumsum(1e-3 + rng.uniform(-2e-4, 2e-4, 3000))])
    u = _input(t)
    r = simulate(DEN2, t, u, "foh")
    tf = np.arange(0.0, t[-1], 2e-5)
    _, yf, _ = signal.lsim(([1.0], DEN2), np.interp(tf, t, u), tf, interp=True)
    ref = np.interp(t, tf, yf)
    # the reference's own error, from the grid missing the stamps, is ~3e-6 (1.7e-6 on a 10 us grid); the
    # same samples taken as 1 ms apart are 1e-3 off
    assert np.abs(r.states[:, 0] - ref).max() < 1e-5 * np.abs(ref).max()
    uniform = simulate(DEN2, np.arange(len(t)) * 1e-3, u, "foh")
    assert np.abs(uniform.states[:, 0] - ref).max() > 1e-4 * np.abs(ref).max()


def test_zoh_holds_each_sample_over_its_own_interval():
    """A piecewise-constant input on uneven stamps, against an ODE solver stopping at every stamp."""
    rng = np.random.default_rng(5)
    t = np.concatenate([[0.0], np.cumsum(rng.uniform(0.5e-3, 30e-3, 300))])
    u = rng.normal(0.0, 1.0, len(t))
    r = simulate(DEN3, t, u, "zoh")
    a = companion(DEN3)
    x = np.zeros(3)
    for k in range(len(t) - 1):
        sol = solve_ivp(lambda _s, z, uk=u[k]: a @ z + np.array([0.0, 0.0, uk]), (t[k], t[k + 1]), x,
                        rtol=1e-11, atol=1e-13)
        x = sol.y[:, -1]
        assert np.allclose(r.states[k + 1], x, rtol=1e-7, atol=1e-8), k


def test_the_free_responses_are_the_first_row_of_the_transition():
    t = np.linspace(0.0, 30.0, 4001)
    r = simulate(DEN3, t, np.zeros_like(t))
    a = companion(DEN3)
    for k in (0, 1, 31, 32, 33, 1000, 4000):
        assert np.allclose(r.free[k], expm(a * t[k])[0], rtol=1e-9, atol=1e-12), k
    assert not r.states.any()


@pytest.mark.parametrize("length", [1, 7, 32, 33, 64, 65, 1025, 5000])
def test_affine_scan_is_the_sequential_recursion(length):
    rng = np.random.default_rng(length)
    phi = rng.normal(0.0, 0.5, (length, 3, 3))
    g = rng.normal(0.0, 1.0, (length, 3))
    x, p = affine_scan(phi, g)
    xs, ps = np.zeros(3), np.eye(3)
    assert np.allclose(x[0], 0.0) and np.allclose(p[0], np.eye(3))
    for k in range(length):
        xs = phi[k] @ xs + g[k]
        ps = phi[k] @ ps
        assert np.allclose(x[k + 1], xs, rtol=1e-9, atol=1e-9), k
        assert np.allclose(p[k + 1], ps, rtol=1e-9, atol=1e-12), k


def test_companion_is_the_controllable_form():
    a = companion(DEN3)
    assert np.allclose(np.poly(a), DEN3)
    assert np.allclose(a[:-1], np.eye(3)[1:])
