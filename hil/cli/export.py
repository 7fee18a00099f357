"""`hil export LOG.mcap --format asc|blf|csv|log|trc|mf4 [-o FILE]`: a run's frames through python-can's writers."""

from __future__ import annotations

import argparse
from pathlib import Path

from rich.console import Console


def register(subparsers: argparse._SubParsersAction) -> None:
    from hil.log.interop import EXPORT_FORMATS

    p = subparsers.add_parser("export", help="write a run's CAN frames as ASC, BLF, CSV, candump, TRC or MF4",
                              description=__doc__)
    p.add_argument("log", type=Path, help="an MCAP run log")
    p.add_argument("--format", "-f", required=True, choices=sorted(EXPORT_FORMATS))
    p.add_argument("-o", "--output", type=Path, help="output file (default: the log's name with the format's suffix)")
    p.add_argument("--overwrite", action="store_true", help="replace the output file if it exists (default: refuse)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from hil.log.interop import export_log

    out, stats = export_log(args.log, args.format, args.output, overwrite=args.overwrite)
    con = Console()
    con.print(f"{stats.frames} frames -> {out}")
    for problem in stats.problems:
        con.print(f"[yellow]warning:[/] {problem}")
    return 0
