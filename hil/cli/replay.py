"""`hil replay LOG.mcap [bus flags] [--speed F] [--from T] [--to T] [--sender ecu|plant|bench ...]
[--loop] [--against-ecu internal [--set KEY=VALUE ...] [--profile P.toml] [--tolerance PCT]]`:
a run's frames back onto a bus with their logged timing (absolute schedule), or the ECU re-run
on the logged inputs.

Bus: as elsewhere (`--bus`, -i/-c, --bus-config); without one, socketcan:vcan0 where it
exists, else the embedded bus is started in its own process, its URL printed, and the
replay begins after --wait seconds (default 2) so a listener can join it.
`--against-ecu internal` needs no bus: the virtual ECU, built from the log's profile and its run's
overrides (plus --set: e.g. `--set ecu.smc.h1_clamp=5` for a changed gain), re-runs on the logged
inputs; exit 0 when its commands match the logged ones within --tolerance, 1 beyond it (or where
the bridge enable differs). A lockstep log is compared exactly; on a real-time log the re-run
finds which inputs each logged command answered (python -m ecu_sim.replay_check --help).
`--against-ecu external` (a real ECU on the bus) is not implemented.
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.table import Table

from hil.cli import argtypes


def register(subparsers: argparse._SubParsersAction) -> None:
    from hil.can.bus import add_bus_arguments
    from hil.log.replay import SENDERS

    p = subparsers.add_parser("replay", help="replay a run log onto a bus, or re-run the ECU on its inputs",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("log", type=Path, help="an MCAP run log")
    add_bus_arguments(p)
    p.add_argument("--speed", type=argtypes.positive, default=1.0, help="time factor (2 = twice as fast; default 1)")
    p.add_argument("--from", dest="start", type=argtypes.nonneg, default=None, metavar="T",
                   help="start at T s after the log's first frame")
    p.add_argument("--to", dest="stop", type=argtypes.nonneg, default=None, metavar="T",
                   help="stop at T s after the log's first frame")
    p.add_argument("--sender", action="append", choices=SENDERS, default=None,
                   help="replay only this sender's frames (repeatable; default: all frames)")
    p.add_argument("--loop", action="store_true", help="replay again and again until Ctrl-C")
    p.add_argument("--rt", choices=("auto", "off"), default="auto",
                   help="auto (default): the player at SCHED_FIFO where permitted (the plant's priority; an "
                        "embedded bus started here above it), memory locked, the collector in its slack; off: "
                        "normal scheduling")
    p.add_argument("--wait", type=argtypes.nonneg, default=2.0, metavar="S",
                   help="when the embedded bus is started here: seconds to wait for listeners (default 2)")
    p.add_argument("--against-ecu", choices=("internal",), default=None,
                   help="re-run the virtual ECU on the logged inputs and compare its commands")
    p.add_argument("--tolerance", type=argtypes.nonneg, default=1.0, metavar="PCT",
                   help="with --against-ecu: duty difference (percent points) allowed (default 1)")
    p.add_argument("--profile", type=Path, default=None,
                   help="with --against-ecu: re-run with this profile instead of the log's own")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="with --against-ecu: override a profile key for the re-run, as hil run --set "
                        "(after the run's own overrides; repeatable)")
    p.set_defaults(func=run)


def _fmt(v: float | None, unit: str = "") -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    return f"{v:.3f}{unit}" if isinstance(v, float) else f"{v}{unit}"


def run(args: argparse.Namespace) -> int:
    from hil.errors import InputError

    if args.overrides and not args.against_ecu:
        raise InputError("--set applies to the ECU re-run only", key="--set", expected="--against-ecu internal")
    if args.start is not None and args.stop is not None and args.stop < args.start:
        raise InputError(f"--to {args.stop:g} is before --from {args.start:g}", key="--to")
    con = Console()
    if args.against_ecu:
        return _against_ecu(args, con)
    return _onto_bus(args, con)


def _against_ecu(args: argparse.Namespace, con: Console) -> int:
    from hil.log.replay import replay_against_ecu

    d = replay_against_ecu(args.log, tolerance=args.tolerance, profile=args.profile, overrides=args.overrides)
    t = Table(title=f"ECU re-run on {args.log.name} vs the logged commands")
    t.add_column("figure")
    t.add_column("value", justify="right")
    t.add_row("commands compared", str(d.commands))
    t.add_row("first divergence (> tolerance)", _fmt(d.first_divergence_s, " s"))
    t.add_row("first difference (> 1 DBC step)", _fmt(d.first_difference_s, " s"))
    t.add_row("max duty difference", _fmt(d.max_duty_diff_pct, " %"))
    t.add_row("RMS duty difference", _fmt(d.rms_duty_diff_pct, " %"))
    t.add_row("enable mismatches", str(d.enable_mismatches))
    t.add_row("tolerance", _fmt(d.tolerance_pct, " %"))
    t.add_row("log mode", d.mode + (" (exact: one command per sensor frame)" if d.mode == "lockstep" else ""))
    if d.mode != "lockstep":
        t.add_row("commands placed by the mailbox search", str(d.reordered_commands))
        t.add_row("inputs answered later than logged", str(d.late_inputs))
    if d.overrides:
        t.add_row("overrides", " ".join(d.overrides))
    con.print(t)
    for problem in d.problems:
        con.print(f"[yellow]warning:[/] {problem}")
    if d.diverged:
        why = (f"max duty difference {d.max_duty_diff_pct:.3f} % > {d.tolerance_pct:g} %"
               if d.max_duty_diff_pct > d.tolerance_pct else f"the bridge enable differs on {d.enable_mismatches} commands")
        con.print(f"[red]DIVERGED[/] from {d.first_divergence_s:.3f} s: {why}" if d.first_divergence_s is not None
                  else f"[red]DIVERGED[/]: {why}")
        return 1
    con.print("[green]no divergence beyond the tolerance[/]")
    return 0


def _play(args: argparse.Namespace, bus: Any, hold_gc: bool) -> Any:
    """The log onto the bus; with real time, the collector kept to the player's slack (hil.rt.LoopGc)."""
    from hil import rt
    from hil.log.replay import replay_log

    with rt.gc_held(rt.LoopGc() if hold_gc else None):
        return replay_log(args.log, bus, speed=args.speed, start=args.start, stop=args.stop, senders=args.sender,
                          loop=args.loop)


def _onto_bus(args: argparse.Namespace, con: Console) -> int:
    from hil.can.bus import bus_spec_from_args, default_bus_spec, open_bus
    from hil.can.embedded_process import start_embedded_bus_process
    from hil import rt
    from hil.bench.rt_run import bench_scheduling
    from hil.log.reader import RunLogReader

    RunLogReader(args.log).close()  # a file that is not MCAP at all: exit 2 before any bus is opened
    spec = bus_spec_from_args(args) or default_bus_spec()
    plan = rt.plan(args.rt, lockstep=False)
    embedded = None
    try:
        if spec is None:
            embedded = start_embedded_bus_process(rt_priority=rt.priority(plan, "bus"))
            spec = embedded.spec
            con.print(f"embedded CAN bus on {spec} (python-can: -i remote -c {spec.channel}); "
                      f"replay starts in {args.wait:g} s", highlight=False)
            time.sleep(args.wait)
        with open_bus(spec) as bus, bench_scheduling(rt.priority(plan, "plant")) as got:
            stats = _play(args, bus, plan is not None)
    finally:
        if embedded is not None:
            embedded.close()
    t = Table(title=f"replay of {args.log.name} onto {spec}")
    t.add_column("figure")
    t.add_column("value", justify="right")
    t.add_row("frames sent", str(stats.frames))
    t.add_row("passes", str(stats.passes))
    t.add_row("duration", f"{stats.duration_s:.3f} s")
    t.add_row("timing error p50", _fmt(stats.error_p50_us, " µs"))
    t.add_row("timing error p99", _fmt(stats.error_p99_us, " µs"))
    t.add_row("timing error max", _fmt(stats.error_max_us, " µs"))
    t.add_row("scheduling", got)
    con.print(t)
    if stats.interrupted:
        con.print("interrupted: stopped after the frames above")
    for problem in stats.problems:
        con.print(f"[yellow]warning:[/] {problem}")
    return 0


__all__ = ["register", "run"]
