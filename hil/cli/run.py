"""`hil run PROFILE`: run one bench profile (real time or lockstep), log it to MCAP, judge it."""

from __future__ import annotations

import argparse
from pathlib import Path

from rich.console import Console


def register(subparsers: argparse._SubParsersAction) -> None:
    from hil.bench.endpoints import INTERNAL, KINDS
    from hil.can.bus import add_bus_arguments

    p = subparsers.add_parser("run", help="run a bench profile", description=__doc__)
    p.add_argument("profile", type=Path, help="bench profile (TOML), e.g. bench_profiles/iepb_smc_492.toml")
    p.add_argument("--out", type=Path, default=Path("runs"), help="folder for the MCAP log (default: runs/)")
    p.add_argument("--ecu", choices=KINDS, default=INTERNAL,
                   help="internal: start the virtual ECU; external: a real ECU is on the bus")
    p.add_argument("--plant", choices=KINDS, default=INTERNAL,
                   help="internal: start the plant emulator; external: a real actuator rig is on the bus")
    p.add_argument("--e2e", choices=("on", "off"), default=None,
                   help="off: no alive counters or CRCs generated or checked (an ECU that has none); "
                        "default: as the profile's [station] e2e says")
    p.add_argument("--lockstep", action="store_true",
                   help="virtual ECU only: the plant advances one frame period when the ECU's command for the "
                        "last sensor frame has arrived; deterministic, faster than real time")
    p.add_argument("--engine", choices=("turns", "processes"), default=None,
                   help="lockstep only: turns (the default without a bus given) runs the virtual plant and ECU in "
                        "this process on an in-process bus, the same frames and log; processes starts them as "
                        "child processes on the bus (the default with a bus given)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="overrides",
                   help="override a profile key, e.g. --set request.target=450rad --set plant.screw_friction=0.4 "
                        "(repeatable; checked like the file)")
    p.add_argument("--chain-cpu", default="auto", metavar="auto|off|N",
                   help="the CPU the plant, the ECU and the embedded bus share, the bench's logger on the "
                        "others (a wake-up across CPUs costs more than a lockstep tick's work); default auto: "
                        "the last CPU this process may use where the bench runs both the plant and the ECU; "
                        "off: leave it to the OS")
    p.add_argument("--rt", choices=("auto", "off"), default="auto",
                   help="real-time runs: auto (the default) runs the embedded bus, the plant, the ECU and the bench "
                        "at SCHED_FIFO 81/80/79/70 where permitted (root, CAP_SYS_NICE or RLIMIT_RTPRIO), memory "
                        "locked, and says so where not; off: normal scheduling. Lockstep runs ignore it")
    p.add_argument("--log", type=Path, default=None, metavar="FILE",
                   help="write the MCAP log to FILE (default: OUT/<profile>_<date>-<time>.mcap)")
    p.add_argument("--overwrite", action="store_true", help="replace the --log FILE if it exists (default: refuse)")
    p.add_argument("--allow-outside-paths", action="store_true",
                   help="let file paths in the profile (its DBC) point outside the profile's folder")
    p.add_argument("--no-live", action="store_true", help="no progress bar or live line")
    add_bus_arguments(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from hil.affinity import parse_chain_cpu
    from hil.bench.runner import BenchRun, RunOptions, print_result
    from hil.can.bus import bus_spec_from_args
    from hil.profile import load_profile

    chain_cpu = parse_chain_cpu(args.chain_cpu)
    profile = load_profile(args.profile, args.overrides, allow_outside_paths=args.allow_outside_paths)
    console = Console(stderr=True)
    opts = RunOptions(out_dir=args.out, bus=bus_spec_from_args(args), ecu=args.ecu, plant=args.plant,
                      live=not args.no_live, console=console,
                      e2e=None if args.e2e is None else args.e2e == "on", lockstep=args.lockstep,
                      log_path=args.log, overwrite=args.overwrite, allow_outside_paths=args.allow_outside_paths, chain_cpu=chain_cpu,
                      engine=args.engine, rt=args.rt)
    result = BenchRun(profile, opts).run()
    print_result(Console(), profile, result)
    return result.exit_code
