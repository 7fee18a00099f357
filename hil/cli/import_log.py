"""`hil import FILE.(asc|blf|csv|log|trc|mf4) [-o OUT.mcap] [--dbc FILE]`: a python-can log into an MCAP run log."""

from __future__ import annotations

import argparse
from pathlib import Path

from rich.console import Console


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("import", help="turn a candump / Vector / python-can log into an MCAP run log",
                              description=__doc__)
    p.add_argument("file", type=Path, help="the log to import")
    p.add_argument("-o", "--output", type=Path, help="the MCAP to write (default: FILE with .mcap)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace the MCAP if it exists (default: refuse; FILE.mcap is often the run log FILE was "
                        "exported from)")
    p.add_argument("--dbc", type=Path, default=None, help="DBC to decode with (default: the bench's)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from hil.can.codec import DEFAULT_DBC
    from hil.log.interop import import_log

    out, stats = import_log(args.file, args.output, args.dbc or DEFAULT_DBC, overwrite=args.overwrite)
    con = Console()
    con.print(f"{stats.frames} frames -> {out}")
    for problem in stats.problems:
        con.print(f"[yellow]warning:[/] {problem}")
    return 0
