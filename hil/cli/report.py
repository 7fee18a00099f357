"""`hil report LOG.mcap|SUMMARY.json [--out DIR]`: a run or a suite as figures (PNG) and a metrics table.

A run log (MCAP written by `hil run`): its verdicts and metrics as a table, and the
time series (angle, speed, duty, current, force; brake torque for a wedge brake) with
their targets and the ECU's states, as PNG figures in the papers' style. A suite
summary (summary.json written by `hil suite`): every case's outcome and metrics as a
table, and the figures that apply to its parameters: error vs set-point (or any swept
parameter) per controller, step metrics as bars, the cases' time series overlaid.

The figures need matplotlib (`pip install 'brake-hil[plot]'`); without it the table
is still printed, then the command says how to install it and exits 2. Exit 0 when
the report was made, whatever the run's outcome; 2 for input that is not a run log
or a summary.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.table import Table

from hil.bench.montecarlo import yield_text
from hil.errors import InputError
from hil.log.reader import MAGIC
from hil.report.series import RunData, load_run
from hil.report.suite import CaseInfo, plan
from hil.report.summary import load_summary
from hil.report.tables import run_tables, suite_counts, suite_failures, suite_table


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "report", help="figures (PNG) and the metrics table of a run log or a suite summary",
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("input", metavar="LOG.mcap|SUMMARY.json", help="a run log (hil run) or a suite summary (hil suite)")
    p.add_argument("--out", type=Path, metavar="DIR",
                   help="folder for the PNGs (default: <input stem>_report/ next to the input)")
    p.add_argument("--metric", action="append", default=[], metavar="NAME",
                   help="suite table: also show this metric (repeatable)")
    p.add_argument("--no-figures", action="store_true", help="print the table only (no matplotlib needed)")
    p.set_defaults(func=run)


def input_kind(path: Path) -> str:
    """"log" or "summary", from the file's first bytes (and its suffix); InputError for anything else."""
    try:
        with open(path, "rb") as f:
            head = f.read(len(MAGIC))
    except FileNotFoundError:
        raise InputError("file not found", file=str(path), expected="a run log .mcap or a suite summary.json") from None
    except OSError as exc:
        raise InputError(f"cannot read: {exc.strerror or exc}", file=str(path)) from None
    suffix = path.suffix.lower()
    if head and MAGIC.startswith(head[: len(MAGIC)]) or suffix == ".mcap":
        return "log"  # the reader says what is wrong with it, if anything
    if head.lstrip()[:1] in (b"{", b"[") or suffix == ".json":
        return "summary"
    raise InputError("neither an MCAP run log nor a suite summary", file=str(path),
                     expected="a .mcap written by hil run or a summary.json written by hil suite")


def run(args: argparse.Namespace, console: Console | None = None) -> int:
    console = console or Console(highlight=False)
    path = Path(args.input)
    out = args.out if args.out is not None else path.parent / f"{path.stem}_report"
    if input_kind(path) == "log":
        return _report_log(path, out, args, console)
    return _report_summary(path, out, args, console)


def _report_log(path: Path, out: Path, args: argparse.Namespace, console: Console) -> int:
    run_data = load_run(path, series=not args.no_figures)
    console.print(run_tables(run_data))
    _print_problems(console, run_data.problems, run_data.notes)
    if args.no_figures:
        return 0
    from hil.report.figures import run_figures

    written = run_figures(run_data, out)
    _print_written(console, written)
    return 0


def _report_summary(path: Path, out: Path, args: argparse.Namespace, console: Console) -> int:
    summary = load_summary(path)
    the_plan = plan(summary, lambda case: load_run(case.log, series=False))
    head = Table.grid(padding=(0, 2))
    head.add_column(style="bold", no_wrap=True)
    head.add_column(overflow="fold")
    head.add_row("Suite", f"{summary.suite} ({summary.suite_path})" if summary.suite_path else summary.suite)
    head.add_row("Summary", str(path))
    head.add_row("Mode", summary.mode)
    head.add_row("Started", f"{summary.started}, {summary.wall_s:.1f} s of wall time")
    head.add_row("Cases", suite_counts(the_plan) or "none")
    if summary.interrupted:
        head.add_row("Interrupted", "[yellow]yes[/yellow]: the suite was stopped; the cases it did not run are NOT_RUN")
    console.print(head)
    table, same, dropped = suite_table(the_plan, f"{summary.suite or path.stem}: cases", extra=args.metric,
                                       width=console.width)
    console.print(table)
    if same:
        console.print(f"in every case: {', '.join(same)}", highlight=False)
    if dropped:
        console.print(f"[dim]left out for the terminal's width: {', '.join(dropped)} (a wider terminal, or "
                      f"--metric NAME, shows them)[/dim]")
    for line in suite_failures(the_plan):
        console.print(line)
    for name, block in summary.montecarlo.items():
        console.print(yield_text(name, block), highlight=False)
    _print_problems(console, [], the_plan.notes)
    if args.no_figures:
        return 0
    shown = len(the_plan.notes)
    from hil.report.figures import require_matplotlib, suite_figures
    from hil.report.montecarlo import montecarlo_figures

    require_matplotlib()
    cache: dict[str, RunData | None] = {}

    def load_series(info: CaseInfo) -> RunData | None:
        name = info.case.name
        if name not in cache:
            try:
                cache[name] = load_run(info.case.log) if info.case.log is not None else None
            except InputError as exc:
                the_plan.notes.append(f"case {name}: {exc}")
                cache[name] = None
        return cache[name]

    written = suite_figures(the_plan, summary.suite or path.stem, out, load_series)
    written += montecarlo_figures(summary, out)
    _print_problems(console, [], the_plan.notes[shown:])
    _print_written(console, written)
    return 0


def _print_problems(console: Console, problems: list[str], notes: list[str]) -> None:
    if problems:
        console.print("[bold yellow]Log problems[/bold yellow] (the report shows what could be read)")
        for p in problems:
            console.print(f"  - {p}", markup=False)
    for n in notes:
        console.print(f"[yellow]note:[/yellow] {n}", highlight=False)


def _print_written(console: Console, written: list[Path]) -> None:
    if not written:
        console.print("[yellow]no figures: nothing in the input to plot[/yellow]")
        return
    console.print(f"[bold]figures[/bold] ({len(written)}):")
    for p in written:
        console.print(f"  {p}", markup=False, highlight=False, soft_wrap=True)  # whole, to copy
