"""Transfer-function identification by output error (hil.identify.tf) on synthetic data with a known answer."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import signal

import hil.identify.tf as tfmod
from hil.identify.fitting import FitError, fit_percent
from hil.identify.tf import TfOptions, TransferFunction, fit_tf, simulate_tf

EQ10 = ([1.508], [1.0, 0.571, 0.7492])


def _stamps(seconds: float, h: float, seed: int) -> np.ndarray:
    """Jittered stamps (+-20 % of h), as a rig logs them."""
    rng = np.random.default_rng(seed)
    n = int(seconds / h)
    return np.concatenate([[0.0], np.cumsum(h * (1.0 + rng.uniform(-0.2, 0.2, n)))])


def _respond(num, den, t, u):
    """The true output on the stamps: lsim of the zero-order-held input on a grid 20x finer."""
    fine = np.linspace(t[0], t[-1], 20 * len(t))
    held = u[np.searchsorted(t, fine, side="right") - 1]
    _, y, _ = signal.lsim((num, den), held, fine, interp=False)
    return np.interp(t, fine, y)


def _multistep(t):
    return np.select([t < 0.5, t < 8.0, t < 16.0, t < 24.0], [0.0, 100.0, 200.0, 300.0], 150.0)


def test_recovers_eq10_from_noisy_jittered_samples():
    t = _stamps(32.0, 10e-3, seed=1)
    rng = np.random.default_rng(2)
    u_true = _multistep(t)
    y_true = _respond(*EQ10, t, u_true)
    y = y_true + rng.normal(0.0, 5.0, len(t))   # the force sensor's noise
    u = u_true + rng.normal(0.0, 0.1, len(t))   # and the angle's
    fit = fit_tf(t, u, y, TfOptions(poles=2, zeros=0))
    assert fit.tf.num == pytest.approx(EQ10[0], rel=0.01)
    assert fit.tf.den == pytest.approx(EQ10[1], rel=0.01)
    assert fit.tf.den[0] == 1.0 and fit.offset == pytest.approx(0.0, abs=2.0)
    assert fit.tf.dc_gain == pytest.approx(1.508 / 0.7492, rel=0.01)
    # the fit is what the noise leaves (the noise-free truth's fit), and the stderr covers the error
    assert fit.fit_percent == pytest.approx(fit_percent(y, y_true), abs=0.2)
    for est, true, se in zip(fit.tf.den[1:] + fit.tf.num, EQ10[1][1:] + EQ10[0], fit.den_stderr[1:] + fit.num_stderr):
        assert 0.0 < se and abs(est - true) < 5.0 * se


def test_three_poles_and_a_zero():
    num, den = [2.0, 3.0], list(np.polymul([1.0, 0.4, 1.0], [1.0, 2.0]))
    t = _stamps(60.0, 20e-3, seed=3)
    u = np.sign(np.sin(0.37 * t)) + 0.5 * np.sign(np.sin(1.3 * t + 1.0))
    y = _respond(num, den, t, u) + np.random.default_rng(4).normal(0.0, 0.02, len(t))
    fit = fit_tf(t, u, y, TfOptions(poles=3, zeros=1))
    assert fit.tf.num == pytest.approx(num, rel=0.02)
    assert fit.tf.den == pytest.approx(den, rel=0.02)
    assert sorted(np.round(fit.tf.poles.real, 1)) == [-2.0, -0.2, -0.2]


def test_a_window_starting_mid_transient_needs_the_initial_state():
    t = _stamps(32.0, 10e-3, seed=5)
    y = _respond(*EQ10, t, _multistep(t))
    keep = t >= 9.0  # 1 s after a step: the force still swinging
    est = fit_tf(t[keep], _multistep(t[keep]), y[keep], TfOptions(2, 0, initial=True))
    rest = fit_tf(t[keep], _multistep(t[keep]), y[keep], TfOptions(2, 0, initial=False))
    assert est.tf.den == pytest.approx(EQ10[1], rel=1e-3) and est.fit_percent > 99.9
    assert rest.fit_percent < est.fit_percent - 1.0


def test_an_input_offset_shows_as_the_output_offset():
    """The FIXEWB's force is G(s) of the angle past contact: fitted on the absolute angle, the offset is
    -DC gain x contact angle and G(s) is unchanged."""
    t = _stamps(32.0, 10e-3, seed=6)
    past = _multistep(t)
    contact = 335.87
    y = _respond(*EQ10, t, past)
    keep = t >= 1.0
    fit = fit_tf(t[keep], past[keep] + contact, y[keep], TfOptions(2, 0))
    assert fit.tf.den == pytest.approx(EQ10[1], rel=1e-3)
    assert fit.offset == pytest.approx(-1.508 / 0.7492 * contact, rel=1e-3)
    fixed = fit_tf(t[keep], past[keep] + contact, y[keep], TfOptions(2, 0, offset=False))
    assert fixed.offset == 0.0 and fixed.fit_percent < fit.fit_percent - 1.0


def test_validation_on_another_run_keeps_the_model_and_fits_its_initial_state():
    t = _stamps(30.0, 10e-3, seed=7)
    u2 = 150.0 + 100.0 * np.sin(2 * np.pi * t / 20.0)
    y2 = _respond(*EQ10, t, u2)
    right = simulate_tf(TransferFunction(tuple(EQ10[0]), tuple(EQ10[1])), 0.0, t, u2, y2, TfOptions(2, 0))
    wrong = simulate_tf(TransferFunction((1.508,), (1.0, 1.5, 0.7492)), 0.0, t, u2, y2, TfOptions(2, 0))
    assert fit_percent(y2, right) > 99.9
    assert fit_percent(y2, wrong) < 95.0


def test_fit_percent_is_the_nrmse_fit():
    y = np.array([0.0, 1.0, 2.0, 3.0])
    assert fit_percent(y, y) == 100.0
    assert fit_percent(y, np.full(4, y.mean())) == 0.0
    assert fit_percent(y, y + 1.0) == pytest.approx(100.0 * (1.0 - 2.0 / np.sqrt(5.0)))
    assert np.isnan(fit_percent(np.ones(4), np.zeros(4)))


def test_a_fit_that_does_not_converge_is_a_fit_error(monkeypatch):
    monkeypatch.setattr(tfmod, "_MAX_NFEV", 2)
    t = _stamps(32.0, 10e-3, seed=8)
    with pytest.raises(FitError, match="did not converge") as exc:
        fit_tf(t, _multistep(t), _respond(*EQ10, t, _multistep(t)), TfOptions(2, 0))
    assert exc.value.exit_code == 1


@pytest.mark.parametrize("poles, zeros", [(0, 0), (2, 2), (2, -1)])
def test_a_structure_that_is_not_strictly_proper_is_refused(poles, zeros):
    with pytest.raises(ValueError):
        TfOptions(poles, zeros)


def test_every_model_tried_is_stable():
    for theta in (np.array([-30.0, 20.0, 3.0]), np.array([5.0, -5.0, -40.0])):
        assert (tfmod.den_of(theta, 3) > 0).all()
        assert (np.roots(tfmod.den_of(theta, 3)).real < 0).all()
