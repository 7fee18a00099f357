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

from hil.cli import argtypes


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("identify", help="fit a transfer function or a plant's parameters to a recorded run",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("log", type=Path, metavar="LOG.mcap", help="a run log (hil run, or hil import of a rig's log)")
    tf = p.add_argument_group("transfer function")
    tf.add_argument("--input", metavar="MSG.SIGNAL", help="the input signal, e.g. PLANT_Sensors.ShaftAngle")
    tf.add_argument("--output", metavar="MSG.SIGNAL", help="the output signal, e.g. PLANT_ClampForce.ClampForce")
    tf.add_argument("--poles", type=argtypes.count, default=None, metavar="N", help="poles of the model")
    tf.add_argument("--zeros", type=argtypes.count, default=0, metavar="M", help="zeros of the model (default 0; < poles)")
    tf.add_argument("--dead-zone", type=argtypes.number, default=None, metavar="U0",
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
    p.add_argument("--from", dest="start", type=argtypes.nonneg, default=None, metavar="T",
                   help="fit from T s after the log's first frame")
    p.add_argument("--to", dest="stop", type=argtypes.nonneg, default=None, metavar="T",
                   help="fit up to T s after the log's first frame")
    p.add_argument("--validate", type=Path, action="append", default=[], metavar="LOG2.mcap",
                   help="also report the fit on this log (repeatable)")
    p.add_argument("--write", type=Path, metavar="OUT.toml", help="write a profile with the fitted parameters")
    p.add_argument("--overwrite", action="store_true", help="replace the --write file if it exists (default: refuse)")
    p.add_argument("--plot", type=Path, metavar="FILE.png", help="measured against model and the residual")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of the tables")
    p.set_defaults(func=run)


def _check_args(args: argparse.Namespace) -> str:
    """The mode ("tf" or "physical"); InputError for flags that do not go together."""
    from hil.errors import InputError
    from hil.outputs import claim

    if args.write is not None:  # before the fit: a file that is there is refused at once
        claim(args.write, overwrite=args.overwrite, key="--write", source=args.log)
    if args.stop is not None and args.start is not None and args.stop <= args.start:
        raise InputError(f"--to {args.stop:g} is not after --from {args.start:g}", key="--to")
    if args.overrides and args.profile is None:
        raise InputError("--set changes a profile", key="--set", expected="--profile P.toml with it")
    if args.fit is not None:
        if not [n for n in args.fit.split(",") if n.strip()]:
            raise InputError("no parameter named", key="--fit", expected="P1,P2,...: parameters of the plant")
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
    from hil.identify.command import PhysicalRequest, TfRequest, identify_physical, identify_tf
    from hil.identify.tf import TfOptions

    mode = _check_args(args)
    common = {"log": args.log, "start": args.start, "stop": args.stop, "validate": tuple(args.validate),
              "write": args.write, "plot": args.plot, "profile": args.profile}
    t0 = time.perf_counter()
    if mode == "tf":
        opts = TfOptions(args.poles, args.zeros, args.intersample, args.initial == "estimate",
                         args.offset == "estimate")
        out = identify_tf(TfRequest(**common, input=args.input, output=args.output, options=opts,
                                    dead_zone=args.dead_zone, actuator=args.actuator))
    else:
        out = identify_physical(PhysicalRequest(**common, actuator=args.actuator, overrides=tuple(args.overrides),
                                                fit=tuple(n.strip() for n in args.fit.split(",") if n.strip())))
    if args.json:
        print(json.dumps(_finite(out), indent=1))
    else:
        (_print_tf if mode == "tf" else _print_physical)(out, Console(highlight=False, soft_wrap=True),
                                                          time.perf_counter() - t0)
    return 0


def _finite(obj: Any) -> Any:
    """NaN/inf as null (the JSON stays strict); the keys starting with "_" left out."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items() if not k.startswith("_")}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    return obj


def _pole_text(re: float, im: float) -> str:
    if im == 0.0:
        return f"{re:.4g}"
    wn = math.hypot(re, im)
    return f"{re:.4g} ± {abs(im):.4g}j (wn {wn:.4g} rad/s, zeta {-re / wn:.3f})"


def _print_tf(out: dict[str, Any], con: Console, seconds: float) -> None:
    from hil.identify.tf import TransferFunction, tf_text

    tf = TransferFunction(tuple(out["num"]), tuple(out["den"]))
    per = f" [{out['output']['unit']}/{out['input']['unit']}]" if out["input"]["unit"] else ""
    dz = f" past {out['dead_zone']:g}" if out.get("dead_zone") is not None else ""
    con.print(f"G(s) = {tf_text(tf)}   {out['input']['signal']}{dz} -> {out['output']['signal']}", markup=False)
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
    _print_common(out, con, seconds)


def _print_common(out: dict[str, Any], con: Console, seconds: float) -> None:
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
    con.print(f"took {seconds:.2f} s: {read:.2f} s reading the log, {fitted:.2f} s fitting "
              f"({out['_evaluations']} simulations)", markup=False)


def _print_physical(out: dict[str, Any], con: Console, seconds: float) -> None:
    t = Table(title=f"{out['actuator']} parameters fitted", title_justify="left")
    for col in ("parameter", "value", "stderr", "unit", "start"):
        t.add_column(col, justify="left" if col in ("parameter", "unit") else "right")
    for name, p in out["params"].items():
        t.add_row(name + (" (at its bound)" if name in out["at_bound"] else ""), f"{p['value']:.6g}",
                  f"{p['stderr']:.2g}", p["unit"], f"{p['start']:.6g}")
    con.print(t)
    con.print("fit " + ", ".join(f"{k} {v:.2f} %" for k, v in out["fit_percent"].items()), markup=False)
    con.print(f"solver: {out['solver']}", markup=False)
    _print_common(out, con, seconds)
