"""`hil identify`'s work, given its request: read the log, fit, validate, write, draw; a JSON-ready result.

The command line (hil/cli/identify.py) only parses flags into a request and prints the result. Keys of
the result that start with "_" are for the printout and the figures (timings, arrays), not the JSON.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hil.errors import InputError
from hil.identify.fitting import fit_percent
from hil.identify.logs import check_window, log_profile, run_data, tf_data
from hil.identify.physical import fit_physical, validate_physical
from hil.identify.profile_out import fixewb_tf_params, profile_data, write_profile
from hil.identify.targets import chosen, target_for
from hil.identify.tf import TfFit, TfOptions, fit_tf, simulate_tf, tf_text
from hil.profile import load_profile
from hil.report.identify import Trace, fit_figure
from hil.sections import PlantSection

SOLVER = "scipy.optimize.least_squares (trust-region reflective, bounds from the declared limits)"


@dataclass(frozen=True)
class Common:
    """What both kinds of fit take: the log, the window [s after its first frame], the extras."""

    log: Path
    start: float | None = None
    stop: float | None = None
    validate: tuple[Path, ...] = ()
    write: Path | None = None
    plot: Path | None = None
    profile: Path | None = None   # the base of --write (physical: also the held parameters)


@dataclass(frozen=True)
class TfRequest(Common):
    input: str = ""
    output: str = ""
    options: TfOptions = field(default_factory=lambda: TfOptions(poles=2))
    dead_zone: float | None = None
    actuator: str | None = None   # "fixewb": G(s) as its tf_gain, tf_a1, tf_a0


@dataclass(frozen=True)
class PhysicalRequest(Common):
    actuator: str | None = None
    fit: tuple[str, ...] = ()
    overrides: tuple[str, ...] = ()


def validation_path(plot: Path, i: int) -> Path:
    """FILE.png -> FILE_validation1.png for the first --validate log, and so on."""
    return plot.with_name(f"{plot.stem}_validation{i + 1}{plot.suffix or '.png'}")


# -- transfer function ---------------------------------------------------------------------------
def _tf_signals(req: TfRequest, path: Path) -> tuple[Any, Any]:
    return tf_data(path, req.input, req.output, req.start, req.stop, req.options.intersample,
                   req.options.poles + req.options.linear_count, req.dead_zone)


def identify_tf(req: TfRequest) -> dict[str, Any]:
    t_read = time.perf_counter()
    u, y = _tf_signals(req, req.log)
    t_fit = time.perf_counter()
    fit = fit_tf(u.t, u.y, y.y, req.options)
    done = time.perf_counter()
    tf = fit.tf
    out: dict[str, Any] = {
        "num": list(tf.num), "den": list(tf.den), "fit_percent": fit.fit_percent, "dc_gain": tf.dc_gain,
        "poles": [[float(p.real), float(p.imag)] for p in tf.poles],
        "zeros": [[float(z.real), float(z.imag)] for z in tf.zeros], "offset": fit.offset,
        "num_stderr": list(fit.num_stderr), "den_stderr": list(fit.den_stderr), "offset_stderr": fit.offset_stderr,
        "samples": len(y.t), "window": [float(y.t[0]), float(y.t[-1])], "intersample": req.options.intersample,
        "initial": "estimate" if req.options.initial else "zero", "dead_zone": req.dead_zone,
        "input": {"signal": u.name, "unit": u.unit}, "output": {"signal": y.name, "unit": y.unit},
        "_times": (t_fit - t_read, done - t_fit), "_evaluations": fit.evaluations,
    }
    vals = [_validate_tf(req, path, fit) for path in req.validate]
    if vals:
        out["validation"] = vals
    if req.actuator == "fixewb":
        out["fixewb"] = _fixewb(req, fit, u.unit, y.unit)
    if req.plot is not None:
        out["plot"] = str(_plot_tf(req, req.plot, fit, u, y, vals))
    return out


def _validate_tf(req: TfRequest, path: Path, fit: TfFit) -> dict[str, Any]:
    u2, y2 = _tf_signals(req, path)
    yhat = simulate_tf(fit.tf, fit.offset, u2.t, u2.y, y2.y, req.options)
    return {"log": str(path), "fit_percent": fit_percent(y2.y, yhat), "samples": len(y2.t),
            "window": [float(y2.t[0]), float(y2.t[-1])], "_data": (u2, y2, yhat)}


def _base(req: Common) -> tuple[str, Path | None] | None:
    """The profile --write starts from: --profile's, else the one the log carries (None: an imported log)."""
    if req.profile is not None:
        p = load_profile(req.profile)
        return p.text, p.path
    return log_profile(req.log)


def _fixewb(req: TfRequest, fit: TfFit, input_unit: str, output_unit: str) -> dict[str, Any]:
    params = fixewb_tf_params(fit.tf, input_unit, output_unit)
    out: dict[str, Any] = dict(params)
    if req.write is not None:
        data = profile_data(_base(req), "fixewb", params, req.log.name)
        write_profile(req.write, data, f"G(s) identified by `hil identify` from {req.log.name}: fit "
                                       f"{fit.fit_percent:.2f} % ({req.input} -> {req.output}).")
        out["written"] = str(req.write)
    return out


def _plot_tf(req: TfRequest, plot: Path, fit: TfFit, u: Any, y: Any, vals: list[dict[str, Any]]) -> Path:
    gs = tf_text(fit.tf)
    u_name = u.name if req.dead_zone is None else f"{u.name} past {req.dead_zone:g}"
    fit_figure(plot, f"hil identify {req.log.name}: G(s) = {gs}",
               [Trace(y.name, y.unit, y.t, y.y, fit.yhat, fit.fit_percent)], input_trace=(u_name, u.unit, u.t, u.y))
    for i, val in enumerate(vals):
        u2, y2, yhat = val["_data"]
        fit_figure(validation_path(plot, i), f"validation on {Path(val['log']).name}: G(s) = {gs}",
                   [Trace(y2.name, y2.unit, y2.t, y2.y, yhat, val["fit_percent"])],
                   input_trace=(u_name, u2.unit, u2.t, u2.y))
    return plot


# -- physical parameters ---------------------------------------------------------------------------
def _section(req: PhysicalRequest) -> tuple[PlantSection, tuple[str, Path | None] | None]:
    """The plant section the fit starts from, and the base profile of --write."""
    if req.profile is None:
        return PlantSection(actuator=str(req.actuator)), log_profile(req.log)
    p = load_profile(req.profile, req.overrides)
    if req.actuator and req.actuator != p.actuator:
        raise InputError(f"the profile is of actuator {p.actuator!r}", file=str(req.profile), key="--actuator",
                         expected=f"a {req.actuator} profile, or no --actuator")
    return p.plant, (p.text, p.path)


def identify_physical(req: PhysicalRequest) -> dict[str, Any]:
    section, base = _section(req)
    target = target_for(section)
    params = chosen(target, list(req.fit))
    t_read = time.perf_counter()
    run = run_data(req.log, section.command_timeout)
    check_window(run, req.start, req.stop, len(params), req.log)
    t_fit = time.perf_counter()
    fit = fit_physical(target, params, run, req.start, req.stop)
    done = time.perf_counter()
    out: dict[str, Any] = {
        "params": {p.name: {"value": fit.values[p.name], "stderr": fit.stderr[p.name], "unit": p.unit,
                            "start": p.start} for p in params},
        "fit_percent": {run.sensors[q].name: f for q, f in fit.fit_percent.items()},
        "solver": SOLVER, "actuator": section.actuator, "at_bound": fit.at_bound, "evaluations": fit.evaluations,
        "_times": (t_fit - t_read, done - t_fit), "_evaluations": fit.evaluations,
    }
    vals = []
    for path in req.validate:
        run2 = run_data(path, section.command_timeout)
        fits2, sim2 = validate_physical(target, fit.values, run2, req.start, req.stop)
        vals.append((path, run2, fits2, sim2))
    if vals:
        out["validation"] = [{"log": str(path), "fit_percent": {r.sensors[q].name: f for q, f in fits2.items()}}
                             for path, r, fits2, _sim in vals]
    if req.write is not None:
        data = profile_data(base, section.actuator, fit.values, req.log.name)
        write_profile(req.write, data, f"{', '.join(fit.values)} identified by `hil identify` from {req.log.name}.")
        out["written"] = str(req.write)
    if req.plot is not None:
        out["plot"] = str(_plot_physical(req, req.plot, run, fit.model, fit.fit_percent, vals))
    return out


def _plot_physical(req: PhysicalRequest, plot: Path, run: Any, model: Any, fits: Any, vals: list[Any]) -> Path:
    def traces(r: Any, sim: Any, f: Any) -> list[Trace]:
        return [Trace(sig.name, sig.unit, sig.t, sig.y, sim[q], f[q]) for q, sig in r.sensors.items()]

    window = None
    if req.start is not None or req.stop is not None:
        window = (req.start or 0.0, req.stop if req.stop is not None else float(run.grid[-1]))
    fit_figure(plot, f"hil identify {req.log.name}: {', '.join(req.fit)}", traces(run, model, fits), window=window)
    for i, (path, run2, fits2, sim2) in enumerate(vals):
        fit_figure(validation_path(plot, i), f"validation on {path.name}", traces(run2, sim2, fits2))
    return plot


__all__ = ["TfRequest", "PhysicalRequest", "identify_tf", "identify_physical", "validation_path", "SOLVER"]
