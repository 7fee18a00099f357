"""`hil tune PROFILE`: relay auto-tuning of the torque loop over the bus; prints and writes the gains."""

from __future__ import annotations

import argparse
from pathlib import Path

from rich.console import Console
from rich.table import Table

RULES = ("auto", "no-overshoot", "some-overshoot", "classic")
#: the units of the relay experiment's figures: the relay's output d is the torque PID's output (rad of
#: drive-shaft angle reference), the oscillation a brake torque; the gains' are the ECU's CascadeParams'
UNITS = {"relay": "rad", "amplitude": "N m", "period": "s", "ku": "rad/(N m)",
         "torque_kp": "rad/(N m)", "torque_ki": "rad/(N m·s)", "torque_kd": "rad·s/(N m)"}


def register(subparsers: argparse._SubParsersAction) -> None:
    from hil.can.bus import add_bus_arguments

    p = subparsers.add_parser("tune", help="relay auto-tuning of a wedge brake's torque PID",
                              description=__doc__)
    p.add_argument("profile", type=Path, help="a FIXEWB profile, e.g. bench_profiles/fixewb_step_400.toml")
    p.add_argument("--write", type=Path, metavar="OUT.toml",
                   help="write the profile with the tuned torque-PID gains here")
    p.add_argument("--overwrite", action="store_true", help="replace the --write file if it exists (default: refuse)")
    p.add_argument("--rule", choices=RULES, default="auto",
                   help="Ziegler-Nichols rule for the gains; each is checked by a run of the tuned profile against "
                        "its verdicts and written only if it passes. auto (default): no-overshoot, some-overshoot, "
                        "classic in turn, the first that passes")
    p.add_argument("--level", type=float, default=400.0, metavar="NM",
                   help="brake torque the relay oscillates around [N·m] (default 400)")
    p.add_argument("--relay", type=float, default=None, metavar="D",
                   help="relay amplitude d in the torque PID's output unit (default: the ECU's relay default)")
    p.add_argument("--hysteresis", type=float, default=None, metavar="NM",
                   help="relay hysteresis [N·m] (default: the ECU's relay default)")
    p.add_argument("--duration", type=float, default=30.0, metavar="S", help="length of the relay run [s] (default 30)")
    p.add_argument("--out", type=Path, default=Path("runs"),
                   help="folder for the logs of the relay run and of the tuned profile's passing check")
    p.add_argument("--lockstep", action="store_true",
                   help="run the relay experiment in lockstep (virtual ECU and plant only): deterministic, "
                        "not bound to the wall clock")
    p.add_argument("--no-live", action="store_true", help="no progress bar or live line")
    add_bus_arguments(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from hil.bench.runner import RunOptions
    from hil.bench.tune import RELAY_DEFAULTS, run_tuning
    from hil.can.bus import bus_spec_from_args

    console = Console(stderr=True)
    opts = RunOptions(out_dir=args.out, bus=bus_spec_from_args(args), live=not args.no_live, console=console,
                      lockstep=args.lockstep)
    res = run_tuning(args.profile, opts, level=args.level,
                     relay=args.relay if args.relay is not None else RELAY_DEFAULTS["amplitude"],
                     hysteresis=args.hysteresis if args.hysteresis is not None else RELAY_DEFAULTS["hysteresis"],
                     duration=args.duration, rule=args.rule, write=args.write,
                     overwrite=args.overwrite)
    out = Console()
    t = Table(title=f"relay tuning of {args.profile.name}")
    t.add_column("quantity")
    t.add_column("value", justify="right")
    for name, value in _rows(res):
        t.add_row(name, value)
    out.print(t)
    out.print(f"relay run log: {res.run.log_path}")
    for c in res.checks:
        verdict = (f"passes its {len(c.result.verdicts)} verdicts (log: {c.result.log_path})" if c.passed
                   else f"fails: {c.failures()}")
        out.print(f"rule {c.rule}: the tuned profile {verdict}", highlight=False, soft_wrap=True)
    if res.written:
        out.print(f"tuned profile: {res.written} (name {res.name}, rule {res.rule})", highlight=False, soft_wrap=True)
        return 0
    if res.passed:
        return 0
    tried = ", ".join(c.rule for c in res.checks)
    hint = "" if args.rule == "auto" else "; --rule auto tries the other rules"
    out.print(f"[red]no tuned profile passes its verdicts[/red] (rule {tried})"
              + (f": {args.write} not written" if args.write else "") + hint, highlight=False, soft_wrap=True)
    return 1


def _rows(res) -> list[tuple[str, str]]:
    """The table's rows, each value with its unit (hil.format)."""
    from hil.format import quantity

    kp, ki, kd = res.gains
    return [("relay amplitude d", quantity(res.relay, UNITS["relay"])),
            ("oscillation amplitude a", quantity(res.amplitude, UNITS["amplitude"])),
            ("ultimate period Tu", quantity(res.period, UNITS["period"])),
            ("ultimate gain Ku = 4d/(pi a)", quantity(res.ku, UNITS["ku"])), ("rule", res.rule),
            ("torque_kp", quantity(kp, UNITS["torque_kp"])), ("torque_ki", quantity(ki, UNITS["torque_ki"])),
            ("torque_kd", quantity(kd, UNITS["torque_kd"]))]
