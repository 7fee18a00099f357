"""The table `hil suite` prints at the end: a row per case, the parameters that vary, the judged metrics.

Its columns follow `hil.suite_columns` (as `hil report SUMMARY.json`'s table): a parameter only where
it varies (a Monte Carlo's drawn keys, a grid's axes; never a `verdicts[i]...` limit), rounded, with
its unit; one column per judged metric with its unit in the header, the ones equal in every case said
once under the table; case names broken only at their separators; fitted to the console's width.
"""

from __future__ import annotations

from collections.abc import Sequence

from rich.console import Console
from rich.table import Table
from rich.text import Text

from hil.bench.montecarlo import summary_block, yield_text
from hil.bench.suite import ABORTED, ERROR, FAIL, NOT_RUN, PASS, CaseResult, SuiteResult, _short_keys
from hil.format import unit_text
from hil.suite_columns import (
    MetricColumn,
    fit_to_width,
    header_lines,
    judged_metrics,
    name_lines,
    param_text,
    split_constant,
    varying_params,
)

STYLE = {PASS: "green", FAIL: "red", ERROR: "red", ABORTED: "yellow", NOT_RUN: "dim"}
WHY_WIDTH = 120


def _judged_columns(rs: Sequence[CaseResult]) -> list[MetricColumn]:
    judged = judged_metrics([r.verdicts for r in rs], [r.case.params for r in rs])
    cols = []
    for m in judged:
        unit = next((r.units.get(m) for r in rs if r.units.get(m)), "")
        failed = [r.outcome in (PASS, FAIL) and any(v.get("metric") == m and v.get("passed") is False
                                                     for v in r.verdicts) for r in rs]
        cols.append(MetricColumn(m, [r.metrics.get(m) for r in rs], unit, failed))
    return cols


def _why(r: CaseResult) -> str:
    if r.outcome == FAIL:
        return ", ".join(str(v.get("metric")) for v in r.verdicts if v.get("passed") is False) or (r.error or "")
    why = "" if r.outcome == PASS else (r.error or "")
    return why if len(why) <= WHY_WIDTH else why[:WHY_WIDTH - 3] + "..."


def summary_table(result: SuiteResult, width: int | None) -> tuple[Table, list[str], list[str]]:
    """The table, the metrics said once ("in every case"), and those left out for the width."""
    rs = result.results
    counts = {o: sum(r.outcome == o for r in rs) for o in (PASS, FAIL, ERROR, ABORTED, NOT_RUN)}
    title = f"{result.suite.name} ({result.mode}): " + ", ".join(f"{n} {o}" for o, n in counts.items() if n)
    params = varying_params([r.case.params for r in rs])
    units = {k: d.unit for mc in result.suite.montecarlo for k, d in mc.vary.items()}
    columns, same = split_constant(_judged_columns(rs))
    by_name = {c.metric: c for c in columns}
    whys = [_why(r) for r in rs]

    def build(metrics: list[str]) -> Table:
        table = Table(title=title, title_style="bold green" if counts[PASS] == len(rs) else "bold red")
        table.add_column("case", no_wrap=True)
        table.add_column("outcome", no_wrap=True)
        for k, short in _short_keys(dict.fromkeys(params)).items():
            table.add_column(Text(header_lines(short, unit_text(units.get(k, "")), width=10)), justify="right",
                             no_wrap=True)
        for m in metrics:  # (Text: "[rad]" is no markup)
            table.add_column(Text(by_name[m].header), justify="right", no_wrap=True)
        table.add_column("wall", justify="right", no_wrap=True)
        if any(whys):
            table.add_column("why")
        for n, r in enumerate(rs):
            cells = [Text(by_name[m].cells[n], style="red" if by_name[m].failed[n] else "") for m in metrics]
            table.add_row(name_lines(r.case.name), Text(r.outcome, style=STYLE[r.outcome]),
                          *(param_text(r.case.params.get(k)) for k in params), *cells,
                          "" if r.wall_s is None else f"{r.wall_s:.1f} s", *([whys[n]] if any(whys) else []))
        return table

    table, dropped = fit_to_width(build, [c.metric for c in columns], width,
                                  keep=[c.metric for c in columns if any(c.failed)])
    return table, same, dropped


def print_summary(console: Console, result: SuiteResult) -> None:
    table, same, dropped = summary_table(result, console.width)
    console.print(table)
    if same:
        console.print(f"in every case: {', '.join(same)}", highlight=False)
    if dropped:
        console.print(f"[dim]left out for the width: {', '.join(dropped)} (in summary.json and .csv)[/dim]")
    if result.suite.montecarlo:
        cases = [{"group": r.case.group, "outcome": r.outcome, "metrics": r.metrics} for r in result.results]
        for name, block in summary_block(result.suite.montecarlo, cases).items():
            console.print(yield_text(name, block), highlight=False)
    console.print(f"summary: {result.summary_path} and {result.csv_path.name}; logs in {result.out_dir / 'cases'}; "
                  f"wall {result.wall_s:.1f} s")


__all__ = ["print_summary", "summary_table"]
