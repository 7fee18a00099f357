"""What both identifications share: the fit figure of merit, the covariance of a least-squares fit,
and the error of a fit that does not converge."""

from __future__ import annotations

import numpy as np

from hil.errors import EXIT_FAIL, HilError


class FitError(HilError):
    """The solver did not converge, or converged to nothing usable (exit 1: it ran, the result failed)."""

    exit_code = EXIT_FAIL


def fit_percent(measured: np.ndarray, model: np.ndarray) -> float:
    """NRMSE fit as MATLAB's `tfest` and `compare` report it: 100 (1 - |y - yhat| / |y - mean(y)|).

    100 % is a perfect fit, 0 % no better than the mean, negative worse than it. A signal that
    never moves has no fit to speak of: NaN.
    """
    y = np.asarray(measured, dtype=float)
    spread = float(np.linalg.norm(y - y.mean()))
    if spread == 0.0:
        return float("nan")
    return 100.0 * (1.0 - float(np.linalg.norm(y - np.asarray(model, dtype=float))) / spread)


def stderr_from_jacobian(jac: np.ndarray, residual: np.ndarray) -> np.ndarray:
    """Standard errors of least-squares estimates: sqrt(diag(s^2 (J'J)^-1)), s^2 = |r|^2 / (N - p).

    This assumes white residuals; a model error that leaves them correlated makes these figures
    too small (they are the spread the data allow, not the model's bias). The columns are scaled
    to unit norm before the inversion (coefficients of very different size); a singular J'J
    (a parameter the data cannot see) gives inf for it.
    """
    n_obs, n_par = jac.shape
    dof = max(n_obs - n_par, 1)
    s2 = float(residual @ residual) / dof
    norms = np.linalg.norm(jac, axis=0)
    norms[norms == 0.0] = 1.0
    js = jac / norms
    _u, sv, vt = np.linalg.svd(js, full_matrices=False)
    ok = sv > (sv.max() * max(jac.shape) * np.finfo(float).eps if len(sv) else 0.0)
    var = ((vt[ok].T / sv[ok]) ** 2).sum(axis=1) * s2
    if not ok.all():  # directions the data do not see: the parameters along them are unknown
        var[(np.abs(vt[~ok]) > 1e-8).any(axis=0)] = np.inf
    return np.sqrt(var) / norms


__all__ = ["FitError", "fit_percent", "stderr_from_jacobian"]
