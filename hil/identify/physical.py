"""Physical parameters of a plant fitted to a recorded run by re-simulating it on the logged commands.

The plant (a `FitTarget`, hil.identify.targets) is stepped from rest at the log's first sensor
frame, one step per logged sensor frame, each as long as the logged interval (rounded to the
microsecond: the resolution of the formats `hil import` reads; a bench log's nanoseconds carry
the float rounding of its epoch seconds, ~0.1 us, which would only defeat the plant's per-step
cache). Over the step ending at sensor frame k the plant gets the newest command logged before
that frame, as the plant process applies it (in lockstep the command answering frame k-1; in
real time the one that arrived during the period), and duty 0 with the bridge open when none came
for `command_timeout`. The model's angle, current and force are compared with the logged sensors
wherever the log has them, each residual divided by its signal's spread in the window so every
signal counts alike.

Solver: scipy.optimize.least_squares, trust-region reflective ('trf'): the cost is a sum of
squares (so a Gauss-Newton-type method, not a general minimiser), the parameters have bounds
(the declared limits: a mass > 0, a friction >= 0), which 'trf' keeps without a penalty, and its
Jacobian at the optimum gives the standard errors. The parameters are searched as multiples of
their start values (all of order 1 whatever their units); the Jacobian is by finite differences
of 0.1 % (the plants resolve stick-slip events in time, but a far finer step would see the
events' own rounding).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from hil.errors import InputError
from hil.identify.fitting import FitError, fit_percent, stderr_from_jacobian
from hil.identify.signals import Signal
from hil.identify.targets import FitParam, FitTarget
from hil.plant.base import PlantInput

_OFF = PlantInput(duty=0.0, enable=False)
_MAX_NFEV = 60


@dataclass(frozen=True)
class Commands:
    """The command frames as logged: t [s], duty [fraction, signed], enable."""

    t: np.ndarray
    duty: np.ndarray
    enable: np.ndarray


@dataclass(frozen=True)
class Run:
    """What the re-simulation needs of a log: the plant's step grid and inputs, the sensors to match."""

    grid: np.ndarray                 # the sensor frames' times [s]: one plant step ends at each
    steps: list[tuple[PlantInput, float]]  # (input, dt) of each step after the first frame
    sensors: dict[str, Signal]       # quantity (angle, current, force) -> the logged signal


def plant_steps(grid: np.ndarray, cmd: Commands, timeout: float) -> list[tuple[PlantInput, float]]:
    """(input, dt) of the step ending at each grid time after the first, as the plant process applies them."""
    j = np.searchsorted(cmd.t, grid[1:], side="left") - 1  # the newest command strictly before the frame
    dts = np.round(np.diff(grid) * 1e6) / 1e6
    out = []
    for k, (jj, dt) in enumerate(zip(j.tolist(), dts.tolist())):
        if jj < 0 or grid[k + 1] - cmd.t[jj] > timeout + 1e-9 or dt <= 0.0:
            out.append((_OFF, dt))
        else:
            out.append((PlantInput(duty=float(cmd.duty[jj]), enable=bool(cmd.enable[jj])), dt))
    return out


def replay(target: FitTarget, values: Mapping[str, float], run: Run) -> dict[str, np.ndarray]:
    """The plant's angle, current and force at each grid time, from rest, on the logged commands.

    The plant is closed afterwards where it has a close() (a plant holding resources, as an FMU's does)."""
    plant = target.build(values)
    try:
        s = plant.state
        rows = [(s.shaft_angle, s.current, s.clamp_force)]
        for u, dt in run.steps:
            if dt > 0.0:
                s = plant.step(u, dt)
            rows.append((s.shaft_angle, s.current, s.clamp_force))
    finally:
        close = getattr(plant, "close", None)
        if close is not None:
            close()
    arr = np.asarray(rows)
    return {"angle": arr[:, 0], "current": arr[:, 1], "force": arr[:, 2]}


def model_at(run: Run, sim: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The simulated quantities at each logged sensor's own stamps (the grid's where they coincide)."""
    return {q: np.interp(sig.t, run.grid, sim[q]) for q, sig in run.sensors.items()}


@dataclass(frozen=True)
class PhysicalFit:
    params: list[FitParam]
    values: dict[str, float]
    stderr: dict[str, float]
    fit_percent: dict[str, float]  # quantity -> NRMSE fit in the window
    at_bound: list[str]
    model: dict[str, np.ndarray]   # quantity -> the fitted model at the sensor's stamps (whole log)
    evaluations: int
    status: int


def _window_masks(run: Run, start: float | None, stop: float | None) -> dict[str, np.ndarray]:
    out = {}
    for q, sig in run.sensors.items():
        keep = np.ones(len(sig.t), dtype=bool)
        if start is not None:
            keep &= sig.t >= start
        if stop is not None:
            keep &= sig.t <= stop
        out[q] = keep
    return out


class _Residual:
    """x (values as multiples of the start values) -> the scaled residuals of the compared signals."""

    def __init__(self, target: FitTarget, params: Sequence[FitParam], run: Run,
                 masks: Mapping[str, np.ndarray]) -> None:
        self.target, self.params, self.run, self.masks = target, list(params), run, dict(masks)
        self.scale = {p.name: abs(p.start) if p.start != 0.0 else 1.0 for p in self.params}
        self.spread = {q: float(np.std(run.sensors[q].y[m])) for q, m in self.masks.items()}
        self.compared = [q for q in self.masks if self.spread[q] > 0.0]
        self.evaluations = 0

    def values(self, x: np.ndarray) -> dict[str, float]:
        return {p.name: float(xi) * self.scale[p.name] for p, xi in zip(self.params, x)}

    def __call__(self, x: np.ndarray) -> np.ndarray:
        self.evaluations += 1
        try:
            sim = model_at(self.run, replay(self.target, self.values(x), self.run))
        except InputError as exc:  # a combination the model's own checks refuse (e.g. static < Coulomb)
            raise FitError(f"the solver tried values the {self.target.actuator} model refuses: {exc}") from None
        parts = [(sim[q][self.masks[q]] - self.run.sensors[q].y[self.masks[q]]) / self.spread[q]
                 for q in self.compared]
        return np.concatenate(parts)


def fit_physical(target: FitTarget, params: Sequence[FitParam], run: Run, start: float | None = None,
                 stop: float | None = None) -> PhysicalFit:
    """Fit `params` of `target` so its re-simulation on the run's commands matches the run's sensors."""
    masks = _window_masks(run, start, stop)
    res = _Residual(target, params, run, masks)
    if not res.compared:
        raise InputError("no logged sensor signal moves in the window: nothing to match the model to",
                         key="--from", expected="a window in which the angle, current or force changes")
    x0 = np.array([p.start / res.scale[p.name] for p in params])
    lower = np.array([p.lower / res.scale[p.name] for p in params])
    upper = np.array([p.upper / res.scale[p.name] for p in params])
    sol = least_squares(res, np.clip(x0, lower, upper), bounds=(lower, upper), method="trf", diff_step=1e-3,
                        x_scale=1.0, max_nfev=_MAX_NFEV)
    if sol.status <= 0:
        raise FitError(f"the fit of {', '.join(p.name for p in params)} did not converge in {_MAX_NFEV} "
                       f"simulations (scipy least_squares status {sol.status}): fit fewer parameters, or a "
                       "log that moves them more")
    values = res.values(sol.x)
    se = stderr_from_jacobian(sol.jac, sol.fun)
    sim = model_at(run, replay(target, values, run))
    fits = {q: fit_percent(run.sensors[q].y[m], sim[q][m]) for q, m in masks.items()}
    at_bound = [p.name for p, a in zip(params, sol.active_mask) if a != 0]
    return PhysicalFit(params=list(params), values=values,
                       stderr={p.name: float(s) * res.scale[p.name] for p, s in zip(params, se)},
                       fit_percent=fits, at_bound=at_bound, model=sim, evaluations=res.evaluations,
                       status=int(sol.status))


def validate_physical(target: FitTarget, values: Mapping[str, float], run: Run, start: float | None = None,
                      stop: float | None = None) -> tuple[dict[str, float], dict[str, np.ndarray]]:
    """Per quantity, the fit of the model with `values` on another run (its own commands), and the model."""
    sim = model_at(run, replay(target, values, run))
    masks = _window_masks(run, start, stop)
    return {q: fit_percent(run.sensors[q].y[m], sim[q][m]) for q, m in masks.items()}, sim


__all__ = ["Commands", "Run", "plant_steps", "replay", "model_at", "PhysicalFit", "fit_physical",
           "validate_physical"]
