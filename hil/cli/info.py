"""`hil info LOG.mcap`: what a run log holds (status, metadata, attachments, topics, verdict)."""

from __future__ import annotations

import argparse
import datetime as dt
import json
from typing import Any

from rich.console import Console
from rich.table import Table

from hil.log.reader import RunLogReader

VERDICT_TOPIC = "/bench/verdict"
# The `hil` metadata keys shown first, in this order; versions next, any others after them.
_HIL_KEYS = ("profile", "mode", "bus", "seed")


def _key_order(key: str) -> tuple[int, str]:
    if key in _HIL_KEYS:
        return (0, f"{_HIL_KEYS.index(key):02d}")
    return (1 if "version" in key else 2, key)


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser(
        "info", help="show what an MCAP run log holds",
        description="Show a run log's status (complete or recovered), duration, metadata, attachments, "
                    "topics with message counts and rates, and the verdict.")
    parser.add_argument("log", metavar="LOG.mcap", help="the MCAP log of a run")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace, console: Console | None = None) -> int:
    console = console or Console(highlight=False)
    with RunLogReader(args.log) as log:
        start, end = log.time_range()
        duration_s = (end - start) / 1e9
        topics = log.topics()
        verdict = None
        for _, obj in log.iter_json(VERDICT_TOPIC):
            verdict = obj  # the last one counts
        console.print(_head(log, topics, start, end))
        _print_metadata(console, log.metadata)
        _print_attachments(console, log.attachments)
        console.print(_topics(topics, duration_s))
        if verdict is not None:
            _print_verdict(console, verdict)
        elif VERDICT_TOPIC in topics:
            console.print("[bold]Verdict[/bold]: none readable")
        else:
            console.print("[bold]Verdict[/bold]: none logged")
        if log.problems:
            console.print("[bold yellow]Problems[/bold yellow]")
            for problem in log.problems:
                console.print(f"  - {problem}", markup=False)
    return 0


def _head(log: RunLogReader, topics: dict[str, int], start: int, end: int) -> Table:
    """File, status, duration, writer and frame counts."""
    head = Table.grid(padding=(0, 2))
    head.add_column(style="bold", no_wrap=True)
    head.add_column(overflow="fold")
    head.add_row("File", f"{log.path} ({_size(log.path.stat().st_size)})")
    if log.complete:
        head.add_row("Status", "[green]complete[/green] (summary and index present)")
    else:
        head.add_row("Status", "[yellow]recovered[/yellow]: not finished, read by scanning")
    if sum(topics.values()):
        head.add_row("Duration", f"{(end - start) / 1e9:.3f} s")
        head.add_row("Start", _when(start))
        head.add_row("End", _when(end))
    else:
        head.add_row("Duration", "- (no messages)")
    if log.profile:
        head.add_row("MCAP profile", log.profile)
    head.add_row("Writer", log.library or "-")
    hil = log.metadata.get("hil", {})
    if hil.get("fmu.name"):  # an FMU plant's run: which FMU, and whether the log holds it
        kept = "attached" if hil.get("fmu.attached") == "true" else f"not attached (SHA-256 {hil.get('fmu.sha256')})"
        head.add_row("FMU", f"{hil['fmu.name']} (FMI {hil.get('fmu.fmi_version', '?')}, by "
                            f"{hil.get('fmu.generator', '?')}, GUID {hil.get('fmu.guid', '?')}), "
                            f"{hil.get('fmu.path', '?')}: {kept}")
    stats = log.metadata.get("hil.log.stats")
    if stats:
        head.add_row("Frames", f"{stats.get('frames', '?')} logged, "
                               f"{stats.get('undecodable', '?')} not decodable with the DBC" + _raw_frames(stats))
    return head


def _raw_frames(stats: dict[str, str]) -> str:
    """", 2 the bench's diagnostics (UDS request 1, UDS response 1)" from the stats' raw frames, if any."""
    try:
        raw = json.loads(stats.get("raw_frames") or "{}")
    except ValueError:
        return ""
    if not isinstance(raw, dict) or not raw:
        return ""
    parts = ", ".join(f"{k} {v}" for k, v in raw.items())
    return f", {sum(v for v in raw.values() if isinstance(v, int))} the bench's diagnostics ({parts})"


def _print_metadata(console: Console, metadata: dict[str, dict[str, str]]) -> None:
    """The `hil` metadata record key by key, and the names of the others."""
    hil = metadata.get("hil")
    console.print()
    if hil is None:
        console.print("[bold]Metadata 'hil'[/bold]: none")
    else:
        console.print("[bold]Metadata 'hil'[/bold]")
        table = Table.grid(padding=(0, 2))
        table.add_column(style="bold", no_wrap=True)
        table.add_column(overflow="fold")
        for key in sorted(hil, key=_key_order):
            table.add_row(f"  {key}", hil[key])
        console.print(table)
    rt = metadata.get("rt")  # a real-time run: the scheduling each process got (hil.rt)
    if rt:
        console.print("[bold]Metadata 'rt'[/bold] (scheduling)")
        grid = Table.grid(padding=(0, 2))
        grid.add_column(style="bold", no_wrap=True)
        grid.add_column(overflow="fold")
        for key in ("plant", "ecu", "bus", "bench"):
            if key in rt:
                grid.add_row(f"  {key}", rt[key])
        console.print(grid)
    others = sorted(k for k in metadata if k not in ("hil", "hil.log", "hil.log.stats", "rt"))
    if others:
        console.print(f"[bold]Other metadata records[/bold]: {', '.join(others)}", markup=True)
    console.print()


def _print_attachments(console: Console, attachments: list[tuple[str, str, bytes]]) -> None:
    if not attachments:
        console.print("[bold]Attachments[/bold]: none")
        return
    table = Table(title="attachments", title_justify="left")
    table.add_column("name")
    table.add_column("type")
    table.add_column("size", justify="right")
    for name, media_type, data in attachments:
        table.add_row(name, media_type, _size(len(data)))
    console.print(table)


def _topics(topics: dict[str, int], duration_s: float) -> Table:
    table = Table(title="topics", title_justify="left")
    table.add_column("topic")
    table.add_column("messages", justify="right")
    table.add_column("rate", justify="right")
    for topic in sorted(topics):
        count = topics[topic]
        rate = f"{count / duration_s:.1f} Hz" if duration_s > 0 and count > 1 else "-"
        table.add_row(topic, str(count), rate)
    return table


def _print_verdict(console: Console, verdict: dict[str, Any]) -> None:
    """The outcome, and the verdicts and metrics as `hil run` and `hil report` show them (hil.run_table)."""
    from hil.run_table import run_table

    outcome = str(verdict.get("outcome", "?"))
    style = {"PASS": "green", "FAIL": "red"}.get(outcome.upper(), "yellow")
    console.print(f"[bold]Verdict[/bold]: [{style}]{outcome}[/{style}]")
    if verdict.get("verdicts") or verdict.get("metrics"):
        console.print(run_table(verdict, "verdicts and metrics"))


def _size(n: int) -> str:
    if n < 1024:
        return f"{n} B"
    if n < 1024 * 1024:
        return f"{n / 1024:.1f} KiB"
    return f"{n / (1024 * 1024):.1f} MiB"


def _when(ns: int) -> str:
    """Wall-clock (UTC) for epoch log times, seconds for bench-relative ones."""
    seconds = ns / 1e9
    if seconds > 946684800:  # after 2000-01-01: an epoch timestamp
        when = dt.datetime.fromtimestamp(seconds, dt.timezone.utc)
        return f"{when:%Y-%m-%d %H:%M:%S}.{when.microsecond // 1000:03d} UTC  ({seconds:.6f} s)"
    return f"{seconds:.3f} s"
