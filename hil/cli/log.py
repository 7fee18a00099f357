"""`hil log recover LOG.mcap [-o OUT.mcap] [--keep-corrupt]`: a complete, indexed copy of a damaged log.

Reads everything readable of LOG (a log of a killed run, a truncated copy, a file with
damaged bytes: see hil.log.recover) and writes it to OUT (default LOG.recovered.mcap)
with a summary and indexes, readable by any MCAP reader; then says what it recovered
and, one line each, what was lost. LOG is never changed. Exit 0 when OUT was written
(whatever was lost), 2 when LOG is not MCAP or holds nothing readable.
"""

from __future__ import annotations

import argparse
import datetime as dt
from pathlib import Path

from rich.console import Console
from rich.table import Table


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("log", help="work on MCAP run logs (recover a damaged one)",
                                   description="Work on MCAP run logs.")
    actions = parser.add_subparsers(title="actions", dest="log_action", metavar="ACTION")
    actions.required = True
    rec = actions.add_parser("recover", help="write a complete, indexed copy of a damaged or unfinished log",
                             description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    rec.add_argument("log", type=Path, metavar="LOG.mcap", help="the log to recover (read only)")
    rec.add_argument("-o", "--output", type=Path, default=None, metavar="OUT.mcap",
                     help="the file to write (default: LOG.recovered.mcap beside LOG)")
    rec.add_argument("--overwrite", action="store_true", help="replace OUT if it exists (default: refuse)")
    rec.add_argument("--keep-corrupt", action="store_true",
                     help="also keep the messages of chunks that fail their CRC, as far as they parse "
                          "(their bytes may be wrong; default: skip those chunks)")
    rec.set_defaults(func=recover_command)


def recover_command(args: argparse.Namespace, console: Console | None = None) -> int:
    from hil.log.recover import recover_log

    console = console or Console(highlight=False)
    rec = recover_log(args.log, args.output, keep_corrupt=args.keep_corrupt, overwrite=args.overwrite)
    table = Table(title=f"recovered from {rec.source.name}", title_justify="left")
    table.add_column("topic")
    table.add_column("messages", justify="right")
    for topic in sorted(rec.topics):
        table.add_row(topic, str(rec.topics[topic]))
    console.print(table)
    head = Table.grid(padding=(0, 2))
    head.add_column(style="bold", no_wrap=True)
    head.add_column(overflow="fold")
    head.add_row("Source", f"{rec.source} ({'complete' if rec.source_complete else 'not finished'})")
    head.add_row("Recovered", f"{rec.messages} messages on {rec.channels} channels ({rec.schemas} schemas), "
                              f"{rec.metadata} metadata records, {rec.attachments} attachments")
    chunks = f"{rec.chunks} read whole"
    if rec.chunks_truncated:
        chunks += f", {rec.chunks_truncated} truncated (their complete messages kept)"
    if rec.chunks_skipped:
        chunks += f", {rec.chunks_skipped} skipped"
    head.add_row("Chunks", chunks)
    if rec.time_range != (0, 0):
        first, last = rec.time_range
        head.add_row("Log time", f"{_when(first)} .. {_when(last)} ({(last - first) / 1e9:.3f} s)")
    if rec.messages_dropped:
        head.add_row("Lost", f"{rec.messages_dropped} messages seen but not readable")
    head.add_row("Written", f"{rec.output} (summary and indexes; metadata record 'hil.log.recover')")
    console.print(head)
    if rec.problems:
        console.print("[bold yellow]What was damaged or lost[/bold yellow]")
        for problem in rec.problems:
            console.print(f"  - {problem}", markup=False)
    else:
        console.print("[green]nothing lost[/green]: the source was complete and every record read")
    return 0


def _when(ns: int) -> str:
    """UTC for epoch log times, seconds for others (lockstep logs from 0)."""
    seconds = ns / 1e9
    if seconds > 946684800:  # after 2000-01-01
        when = dt.datetime.fromtimestamp(seconds, dt.timezone.utc)
        return f"{when:%Y-%m-%d %H:%M:%S}.{when.microsecond // 1000:03d} UTC"
    return f"{seconds:.3f} s"


__all__ = ["register", "recover_command"]
