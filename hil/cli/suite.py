"""`hil suite SUITE.toml`: run every case of a suite (lockstep by default), N at a time, one MCAP
per case, one summary (JSON, CSV, a table) and optionally JUnit XML. The suite format is in
docs/suites.md and hil/bench/suite.py.

Exit codes: 0 every case passed, 1 a case failed a verdict (and none had an error), 3 a case
had an error (the bench failed, it was aborted or timed out), 130 interrupted (Ctrl-C;
the finished cases are kept), 2 bad input (nothing was run).
"""

from __future__ import annotations

import argparse
import os
import sys
from datetime import datetime
from pathlib import Path

from rich.console import Console
from rich.table import Table

from hil.bench.warm_launch import WarmLauncher  # (light: it starts the fork server, imports no bench)
from hil.errors import InputError


def register(subparsers: argparse._SubParsersAction) -> None:
    from hil.bench import dask_cases  # noqa: F401  (registers the "dask" executor; distributed only when used)
    from hil.bench.case_launch import LAUNCHERS
    from hil.can.bus import add_bus_arguments

    p = subparsers.add_parser("suite", help="run a suite of profiles and grids (lockstep by default)",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("suite", type=Path, help="suite file (TOML), e.g. suites/example.toml")
    p.add_argument("-j", "--jobs", type=int, default=None, metavar="N",
                   help="cases run at once, each on its own bus (default: 2 in lockstep on a machine with 2 or "
                        "more cores, 1 in real time or with a bus given)")
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="folder for the summary and the cases' logs (default: runs/<suite>-<date>-<time>/)")
    p.add_argument("--junit", type=Path, default=None, metavar="FILE", help="also write JUnit XML to FILE")
    p.add_argument("--realtime", action="store_true",
                   help="run the cases in real time (default: lockstep, deterministic and faster)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="overrides",
                   help="override a profile key in every case, after the suite's own (repeatable)")
    p.add_argument("--case-timeout", type=float, default=None, metavar="S",
                   help="stop a case still running after S seconds (default: 60 s + 5 x its profile's duration)")
    p.add_argument("--list", action="store_true", help="check the suite and list its cases; run nothing")
    p.add_argument("--overwrite", action="store_true", help="reuse an --out folder that holds a summary already")
    p.add_argument("--no-live", action="store_true", help="no progress bar (a line per finished case only)")
    p.add_argument("--engine", choices=("turns", "processes"), default=None,
                   help="lockstep engine of every case (hil run --engine; default: turns without a bus given)")
    p.add_argument("--rt", choices=("auto", "off"), default="auto",
                   help="real-time cases: their `hil run --rt` (auto: SCHED_FIFO where permitted; off: normal)")
    p.add_argument("--executor", choices=sorted(LAUNCHERS), default="local",
                   help="where the cases run: local (default): here, --jobs at a time, each forked from a process "
                        "that imported the bench once; cold: a new interpreter per case; dask: tasks on a Dask "
                        "cluster (--scheduler), every case in flight unless --jobs is given")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="a cluster executor's scheduler, e.g. tcp://127.0.0.1:8786")
    add_bus_arguments(p)
    p.set_defaults(func=run)


def default_jobs(lockstep: bool, bus_given: bool) -> int:
    """Lockstep cases are CPU-bound chains of processes: two at once use a 2-core machine; real-time
    cases need the CPU to keep their deadlines, so they run one at a time unless asked."""
    if bus_given or not lockstep:
        return 1
    return max(1, min(2, os.cpu_count() or 1))


def run(args: argparse.Namespace) -> int:
    # the fork server starts importing the bench now, beside this process's own imports and checks
    early = WarmLauncher() if args.executor == "local" and not args.list else None
    try:
        return _run(args, early)
    finally:
        if early is not None:
            early.close()  # (the suite closed it already, unless it stopped before running)


def _run(args: argparse.Namespace, launcher) -> int:
    from hil.bench.junit import write_junit
    from hil.bench.suite import SuiteOptions, SuiteRun, load_suite
    from hil.bench.suite_table import print_summary
    from hil.can.bus import bus_spec_from_args, default_bus_spec

    spec = bus_spec_from_args(args)
    lockstep = not args.realtime
    jobs = args.jobs if args.jobs is not None else default_jobs(lockstep, spec is not None)
    if jobs < 1:
        raise InputError(f"--jobs {jobs}", key="--jobs", expected="at least 1")
    if spec is not None and jobs > 1:
        raise InputError(f"--jobs {jobs} with a bus given ({spec}): the cases would share that one bus",
                         key="--jobs", expected="--jobs 1 with a bus, or no bus flags (each case then runs on "
                                                "its own embedded bus)")
    if args.realtime and args.engine == "turns":
        raise InputError("--engine turns with --realtime: the turns engine is lockstep's", key="--engine",
                         expected="no --engine in real time, or lockstep (no --realtime)")
    if args.case_timeout is not None and not args.case_timeout > 0:
        raise InputError(f"--case-timeout {args.case_timeout:g}", key="--case-timeout", expected="seconds > 0")
    suite = load_suite(args.suite, args.overrides)  # every case checked before anything runs
    if args.executor == "dask" and args.jobs is None:
        jobs = len(suite.cases)  # all in flight: the cluster's scheduler places them
    out_console = Console(width=None if sys.stdout.isatty() else 160)  # a log file gets the whole table
    if args.list:
        _list(out_console, suite)
        return 0
    out = args.out
    if out is None:
        stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
        out = Path("runs") / f"{suite.name}-{stamp}"
        n = 1
        while out.exists():
            n += 1
            out = Path("runs") / f"{suite.name}-{stamp}_{n}"
    elif (out / "summary.json").exists() and not args.overwrite:
        raise InputError("the folder holds a suite's results already", file=str(out), key="--out",
                         expected="another --out folder, or --overwrite")
    if args.junit is not None and args.junit.is_dir():
        raise InputError("is a folder", file=str(args.junit), key="--junit", expected="a file name, e.g. junit.xml")
    # where vcan0 is the default, cases running at once would share it: the suite hosts a bus per case
    # (a lockstep case on the turns engine has no bus: its parties are in its process)
    on_a_bus = args.realtime or args.engine == "processes"
    own_buses = (spec is None and jobs > 1 and on_a_bus and default_bus_spec() is not None
                 and args.executor != "dask")
    opts = SuiteOptions(out_dir=out, jobs=jobs, lockstep=lockstep, bus_argv=tuple(spec.to_argv()) if spec else (),
                        own_buses=own_buses, live=not args.no_live, console=Console(stderr=True),
                        case_timeout=args.case_timeout, executor=args.executor, scheduler=args.scheduler,
                        engine=args.engine, launcher=launcher, rt=args.rt)
    result = SuiteRun(suite, opts).run()
    if args.junit is not None:
        write_junit(args.junit, result.summary())
    print_summary(out_console, result)
    if args.junit is not None:
        out_console.print(f"junit: {args.junit}")
    return result.exit_code


def _list(console: Console, suite) -> None:
    table = Table(title=f"{suite.name}: {len(suite.cases)} cases", title_justify="left")
    table.add_column("case")
    table.add_column("profile")
    table.add_column("duration", justify="right")
    table.add_column("overrides")
    for c in suite.cases:
        table.add_row(c.name, c.profile_name, f"{c.duration:g} s", " ".join(c.overrides))
    console.print(table)
