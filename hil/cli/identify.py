"""`hil identify LOG`: a model fitted to a recorded run, as the FIXEWB paper built its G(s) from rig data.

Transfer function (--input MSG.SIGNAL --output MSG.SIGNAL --poles N [--zeros M]): a continuous-time
B(s)/A(s) fitted by output error on the logged samples as they were stamped (hil.identify.tf), the
initial state and an output offset estimated with it; prints the coefficients with their standard
errors, the fit (NRMSE %, as MATLAB's tfest reports it), the DC gain and the poles.
--actuator fixewb also gives G(s) as the FIXEWB's tf_gain, tf_a1, tf_a0 (--write: into a profile).

Physical (--actuator NAME --fit P1,P2,...): the named parameters of a built-in plant, by re-simulating
it on the log's own command frames and matching the logged angle, current and force
(hil.identify.physical); the other parameters are the model's defaults, or --profile's [plant] table
(with --set KEY=VALUE as hil run takes them). --write: the log's profile (or --profile) with them.

Both: --from/--to T (s after the log's first frame) the window fitted; --validate LOG2 the fit on
another log; --plot PNG measured against model and the residual; --json one JSON object on stdout.
Exit 0 with a fit, 2 bad input (a signal the log lacks, too few samples, an input that never moves),
1 a fit that did not converge.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.table import Table


def _count(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a whole number: {text!r}") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"{text} is negative")
    return v


def _seconds(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number of seconds: {text!r}") from None
    if not (v >= 0 and math.isfinite(v)):
        raise argparse.ArgumentTypeError(f"{text} is not a number of seconds >= 0")
    return v


def _number(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"{text} is not a finite number")
    return v


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("identify", help="fit a transfer function or a plant's parameters to a recorded run",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("log", type=Path, metavar="LOG.mcap", help="a run log (hil run, or hil import of a rig's log)")
    tf = p.add_argument_group("transfer function")
    tf.add_argument("--input", metavar="MSG.SIGNAL", help="the input signal, e.g. PLANT_Sensors.ShaftAngle")
    tf.add_argument("--output", metavar="MSG.SIGNAL", help="the output signal, e.g. PLANT_ClampForce.ClampForce")
    tf.add_argument("--poles", type=_count, default=None, metavar="N", help="poles of the model")
    tf.add_argument("--zeros", type=_count, default=0, metavar="M", help="zeros of the model (default 0; < poles)")
    tf.add_argument("--dead-zone", type=_number, default=None, metavar="U0",
                    help="the input counted from U0 (its unit), 0 below it: the FIXEWB's G(s) is of the angle past "
                         "contact, at 5.8623 rad (its gap_angle)")
    tf.add_argument("--intersample", choices=("zoh", "foh"), default="zoh",
                    help="the input between samples: held (zoh, default, as tfest) or linear (foh)")
    tf.add_argument("--initial", choices=("estimate", "zero"), default="estimate",
                    help="the initial state: estimated (default) or the system at rest at the window's start")
    tf.add_argument("--offset", choices=("estimate", "zero"), default="estimate",
                    help="a constant output offset: estimated (default) or none")
    ph = p.add_argument_group("physical parameters")
    ph.add_argument("--actuator", metavar="NAME", help="the plant: iepb, fixewb (with --fit), or fixewb for G(s)")
    ph.add_argument("--fit", metavar="P1,P2", help="the plant parameters to fit, by name (docs/parameters.md)")
    ph.add_argument("--profile", type=Path, metavar="P.toml",
                    help="the plant's other parameters from this profile's [plant] (and the base of --write)")
    ph.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                    help="with --profile: override a profile key, as hil run --set")
    p.add_argument("--from", dest="start", type=_seconds, default=None, metavar="T",
                   help="fit from T s after the log's first frame")
    p.add_argument("--to", dest="stop", type=_seconds, default=None, metavar="T",
                   help="fit up to T s after the log's first frame")
    p.add_argument("--validate", type=Path, action="append", default=[], metavar="LOG2.mcap",
                   help="also report the fit on this log (repeatable)")
    p.add_argument("--write", type=Path, metavar="OUT.toml", help="write a profile with the fitted parameters")
    p.add_argument("--plot", type=Path, metavar="FILE.png", help="measured against model and the residual")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of the tables")
    p.set_defaults(func=run)


def _check_args(args: argparse.Namespace) -> str:
    """The mode ("tf" or "physical"); InputError for flags that do not go together."""
    from hil.errors import InputError

    if args.stop is not None and args.start is not None and args.stop <= args.start:
        raise InputError(f"--to {args.stop:g} is not after --from {args.start:g}", key="--to")
    if args.overrides and args.profile is None:
        raise InputError("--set changes a profile", key="--set", expected="--profile P.toml with it")
    if args.fit is not None:
        if args.input or args.output or args.poles is not None:
            raise InputError("--fit fits a plant's parameters; --input/--output/--poles a transfer function",
                             key="--fit", expected="one of the two")
        if not args.actuator and args.profile is None:
            raise InputError("--fit needs the plant", key="--actuator", expected="--actuator NAME or --profile")
        return "physical"
    if not (args.input and args.output and args.poles is not None):
        raise InputError("nothing to identify", key="--input",
                         expected="--input MSG.SIGNAL --output MSG.SIGNAL --poles N, or --actuator NAME --fit P")
    if args.poles < 1 or args.zeros >= args.poles:
        raise InputError(f"{args.poles} poles and {args.zeros} zeros", key="--zeros",
                         expected="at least 1 pole and fewer zeros than poles")
    if args.write is not None and args.actuator != "fixewb":
        raise InputError("a transfer function goes into a profile as the FIXEWB's G(s)", key="--write",
                         expected="--actuator fixewb")
    if args.actuator not in (None, "fixewb"):
        raise InputError(f"no transfer function of the {args.actuator} plant", key="--actuator",
                         expected="fixewb (its G(s)), or --fit for a plant's parameters")
    return "tf"


def run(args: argparse.Namespace) -> int:
    mode = _check_args(args)
    t0 = time.perf_counter()
    out = _run_tf(args) if mode == "tf" else _run_physical(args)
    out["seconds"] = time.perf_counter() - t0
    if args.json:
        out.pop("seconds")
        print(json.dumps(_finite(out), indent=1))
    else:
        (_print_tf if mode == "tf" else _print_physical)(out, Console(highlight=False, soft_wrap=True))
    return 0


def _finite(obj: Any) -> Any:
    """NaN/inf as null: the JSON stays strict."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items() if not k.startswith("_")}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    return obj


# -- transfer function ---------------------------------------------------------------------------
def _run_tf(args: argparse.Namespace) -> dict[str, Any]:
    from hil.identify.logs import tf_data
    from hil.identify.tf import TfOptions, fit_tf

    opts = TfOptions(args.poles, args.zeros, args.intersample, args.initial == "estimate", args.offset == "estimate")
    t_read = time.perf_counter()
    u, y = tf_data(args.log, args.input, args.output, args.start, args.stop, args.intersample,
                   opts.poles + opts.linear_count, args.dead_zone)
    t_fit = time.perf_counter()
    fit = fit_tf(u.t, u.y, y.y, opts)
    done = time.perf_counter()
    tf = fit.tf
    out: dict[str, Any] = {
        "num": list(tf.num), "den": list(tf.den), "fit_percent": fit.fit_percent, "dc_gain": tf.dc_gain,
        "poles": [[float(p.real), float(p.imag)] for p in tf.poles],
        "zeros": [[float(z.real), float(z.imag)] for z in tf.zeros], "offset": fit.offset,
        "num_stderr": list(fit.num_stderr), "den_stderr": list(fit.den_stderr), "offset_stderr": fit.offset_stderr,
        "samples": len(y.t), "window": [float(y.t[0]), float(y.t[-1])], "intersample": args.intersample,
        "dead_zone": args.dead_zone, "initial": args.initial,
        "input": {"signal": u.name, "unit": u.unit}, "output": {"signal": y.name, "unit": y.unit},
        "_times": (t_fit - t_read, done - t_fit), "_evaluations": fit.evaluations,
    }
    if args.validate:
        out["validation"] = [_validate_tf(args, path, fit, opts) for path in args.validate]
    if args.actuator == "fixewb":
        out["fixewb"] = _fixewb(args, fit, u.unit, y.unit)
    if args.plot is not None:
        out["plot"] = str(_plot_tf(args, fit, u, y, out.get("validation")))
    return out


def _validate_tf(args: argparse.Namespace, path: Path, fit: Any, opts: Any) -> dict[str, Any]:
    from hil.identify.fitting import fit_percent
    from hil.identify.logs import tf_data
    from hil.identify.tf import simulate_tf

    u2, y2 = tf_data(path, args.input, args.output, args.start, args.stop, args.intersample,
                     opts.poles + opts.linear_count, args.dead_zone)
    yhat = simulate_tf(fit.tf, fit.offset, u2.t, u2.y, y2.y, opts)
    return {"log": str(path), "fit_percent": fit_percent(y2.y, yhat), "samples": len(y2.t),
            "window": [float(y2.t[0]), float(y2.t[-1])], "_data": (u2, y2, yhat)}


def _fixewb(args: argparse.Namespace, fit: Any, input_unit: str, output_unit: str) -> dict[str, Any]:
    from hil.identify.logs import log_profile
    from hil.identify.profile_out import fixewb_tf_params, profile_data, write_profile

    params = fixewb_tf_params(fit.tf, input_unit, output_unit)
    out: dict[str, Any] = dict(params)
    if args.write is not None:
        base = _base_text(args.profile) if args.profile is not None else log_profile(args.log)
        data = profile_data(base, "fixewb", params, args.log.name)
        write_profile(args.write, data, f"G(s) identified by `hil identify` from {args.log.name}: fit "
                                        f"{fit.fit_percent:.2f} % ({args.input} -> {args.output}).")
        out["written"] = str(args.write)
    return out


def _base_text(path: Path) -> tuple[str, Path]:
    from hil.profile import load_profile

    p = load_profile(path)
    return p.text, p.path


def _plot_tf(args: argparse.Namespace, fit: Any, u: Any, y: Any, vals: list[dict[str, Any]] | None) -> Path:
    from hil.report.identify import Trace, fit_figure

    title = f"hil identify {args.log.name}: G(s) = {_tf_text(fit.tf)}"
    fit_figure(args.plot, title, [Trace(y.name, y.unit, y.t, y.y, fit.yhat, fit.fit_percent)],
               input_trace=(u.name, u.unit, u.t, u.y))
    for i, val in enumerate(vals or []):
        u2, y2, yhat = val["_data"]
        fit_figure(_validation_path(args.plot, i), f"validation on {Path(val['log']).name}: G(s) = {_tf_text(fit.tf)}",
                   [Trace(y2.name, y2.unit, y2.t, y2.y, yhat, val["fit_percent"])],
                   input_trace=(u2.name, u2.unit, u2.t, u2.y))
    return args.plot


def _validation_path(plot: Path, i: int) -> Path:
    """FILE.png -> FILE_validation1.png for the first --validate log, and so on."""
    return plot.with_name(f"{plot.stem}_validation{i + 1}{plot.suffix or '.png'}")


def _poly_text(coef: list[float] | tuple[float, ...]) -> str:
    n = len(coef) - 1
    parts = []
    for i, c in enumerate(coef):
        power = n - i
        var = "" if power == 0 else ("s" if power == 1 else f"s^{power}")
        if power and c == 1.0:
            parts.append(var)
        else:
            parts.append(f"{c:.4g}" + (f" {var}" if var else ""))
    return " + ".join(parts).replace("+ -", "- ")


def _tf_text(tf: Any) -> str:
    num = _poly_text(tf.num)
    return f"{f'({num})' if len(tf.num) > 1 else num} / ({_poly_text(tf.den)})"


def _pole_text(re: float, im: float) -> str:
    if im == 0.0:
        return f"{re:.4g}"
    wn = math.hypot(re, im)
    return f"{re:.4g} ± {abs(im):.4g}j (wn {wn:.4g} rad/s, zeta {-re / wn:.3f})"


def _print_tf(out: dict[str, Any], con: Console) -> None:
    from hil.identify.tf import TransferFunction

    tf = TransferFunction(tuple(out["num"]), tuple(out["den"]))
    per = f" [{out['output']['unit']}/{out['input']['unit']}]" if out["input"]["unit"] else ""
    con.print(f"G(s) = {_tf_text(tf)}   {out['input']['signal']} -> {out['output']['signal']}", markup=False)
    con.print(f"fit {out['fit_percent']:.2f} % (NRMSE) over {out['samples']} samples, {out['window'][0]:.3f}-"
              f"{out['window'][1]:.3f} s; DC gain {out['dc_gain']:.5g}{per}; offset {out['offset']:.5g} "
              f"{out['output']['unit']}", markup=False)
    seen = set()
    for re, im in out["poles"]:
        if (re, -im) not in seen:
            con.print(f"pole {_pole_text(re, im)}", markup=False)
        seen.add((re, im))
    t = Table(title="coefficients (highest power first)", title_justify="left")
    for col in ("coefficient", "value", "stderr"):
        t.add_column(col, justify="right" if col != "coefficient" else "left")
    n, m = len(out["den"]) - 1, len(out["num"]) - 1
    for i, (v, s) in enumerate(zip(out["num"], out["num_stderr"])):
        t.add_row(f"num s^{m - i}", f"{v:.6g}", f"{s:.2g}")
    for i, (v, s) in enumerate(zip(out["den"][1:], out["den_stderr"][1:])):
        t.add_row(f"den s^{n - 1 - i}", f"{v:.6g}", f"{s:.2g}")
    con.print(t)
    _print_common(out, con)


def _print_common(out: dict[str, Any], con: Console) -> None:
    for val in out.get("validation", []):
        fits = val["fit_percent"]
        text = (f"{fits:.2f} %" if isinstance(fits, float) else
                ", ".join(f"{k} {v:.2f} %" for k, v in fits.items()))
        con.print(f"validation on {val['log']}: fit {text}", markup=False)
    fx = out.get("fixewb")
    if fx is not None:
        con.print(f"as the FIXEWB's G(s) (input in deg past contact): tf_gain = {fx['tf_gain']:.5g} N/(deg s^2), "
                  f"tf_a1 = {fx['tf_a1']:.5g} 1/s, tf_a0 = {fx['tf_a0']:.5g} 1/s^2", markup=False)
    written = out.get("written") or (fx or {}).get("written")
    if written:
        con.print(f"profile: {written}", markup=False)
    if out.get("plot"):
        con.print(f"figure: {out['plot']}", markup=False)
    read, fitted = out["_times"]
    con.print(f"took {out['seconds']:.2f} s: {read:.2f} s reading the log, {fitted:.2f} s fitting "
              f"({out['_evaluations']} simulations)", markup=False)


# -- physical parameters ---------------------------------------------------------------------------
def _section(args: argparse.Namespace) -> tuple[Any, tuple[str, Path] | None]:
    """The plant section the fit starts from, and the base profile for --write (None: the log's)."""
    from hil.errors import InputError
    from hil.profile import load_profile
    from hil.sections import PlantSection

    if args.profile is None:
        return PlantSection(actuator=args.actuator), None
    p = load_profile(args.profile, args.overrides)
    if args.actuator and args.actuator != p.actuator:
        raise InputError(f"the profile is of actuator {p.actuator!r}", file=str(args.profile), key="--actuator",
                         expected=f"a {args.actuator} profile, or no --actuator")
    return p.plant, (p.text, p.path)


def _run_physical(args: argparse.Namespace) -> dict[str, Any]:
    from hil.identify.logs import check_window, log_profile, run_data
    from hil.identify.physical import fit_physical, validate_physical
    from hil.identify.profile_out import profile_data, write_profile
    from hil.identify.targets import chosen, target_for

    section, base = _section(args)
    target = target_for(section)
    params = chosen(target, [n.strip() for n in args.fit.split(",") if n.strip()])
    t_read = time.perf_counter()
    run_ = run_data(args.log, section.command_timeout)
    check_window(run_, args.start, args.stop, len(params), args.log)
    t_fit = time.perf_counter()
    fit = fit_physical(target, params, run_, args.start, args.stop)
    done = time.perf_counter()
    names = {q: sig.name for q, sig in run_.sensors.items()}
    out: dict[str, Any] = {
        "params": {p.name: {"value": fit.values[p.name], "stderr": fit.stderr[p.name], "unit": p.unit,
                            "start": p.start} for p in params},
        "fit_percent": {names[q]: f for q, f in fit.fit_percent.items()},
        "solver": "scipy.optimize.least_squares (trust-region reflective, bounds from the declared limits)",
        "actuator": section.actuator, "at_bound": fit.at_bound, "evaluations": fit.evaluations,
        "_times": (t_fit - t_read, done - t_fit), "_evaluations": fit.evaluations,
    }
    vals = []
    for path in args.validate:
        run2 = run_data(path, section.command_timeout)
        fits2, sim2 = validate_physical(target, fit.values, run2, args.start, args.stop)
        vals.append((path, run2, fits2, sim2))
    if vals:
        out["validation"] = [{"log": str(path), "fit_percent": {r.sensors[q].name: f for q, f in fits2.items()}}
                             for path, r, fits2, _sim in vals]
    if args.write is not None:
        data = profile_data(base if base is not None else log_profile(args.log), section.actuator, fit.values,
                            args.log.name)
        write_profile(args.write, data, f"{', '.join(fit.values)} identified by `hil identify` from {args.log.name}.")
        out["written"] = str(args.write)
    if args.plot is not None:
        out["plot"] = str(_plot_physical(args, run_, fit.model, fit.fit_percent, vals))
    return out


def _plot_physical(args: argparse.Namespace, run_: Any, model: Any, fits: Any, vals: list[Any]) -> Path:
    from hil.report.identify import Trace, fit_figure

    def traces(r: Any, sim: Any, f: Any) -> list[Trace]:
        return [Trace(sig.name, sig.unit, sig.t, sig.y, sim[q], f[q]) for q, sig in r.sensors.items()]

    window = None
    if args.start is not None or args.stop is not None:
        window = (args.start or 0.0, args.stop if args.stop is not None else float(run_.grid[-1]))
    fit_figure(args.plot, f"hil identify {args.log.name}: {args.fit}", traces(run_, model, fits), window=window)
    for i, (path, run2, fits2, sim2) in enumerate(vals):
        fit_figure(_validation_path(args.plot, i), f"validation on {path.name}", traces(run2, sim2, fits2))
    return args.plot


def _print_physical(out: dict[str, Any], con: Console) -> None:
    t = Table(title=f"{out['actuator']} parameters fitted", title_justify="left")
    for col in ("parameter", "value", "stderr", "unit", "start"):
        t.add_column(col, justify="left" if col in ("parameter", "unit") else "right")
    for name, p in out["params"].items():
        t.add_row(name + (" (at its bound)" if name in out["at_bound"] else ""), f"{p['value']:.6g}",
                  f"{p['stderr']:.2g}", p["unit"], f"{p['start']:.6g}")
    con.print(t)
    con.print("fit " + ", ".join(f"{k} {v:.2f} %" for k, v in out["fit_percent"].items()), markup=False)
    con.print(f"solver: {out['solver']}", markup=False)
    _print_common(out, con)
