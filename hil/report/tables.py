"""The rich tables of a report: a run's verdicts and metrics, a suite's cases.

Both read only the records (`/bench/verdict` of a log, the cases of a summary), so they
need no plotting library and print whatever else fails.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

from rich.console import Group, RenderableType
from rich.table import Table
from rich.text import Text

from hil.report.series import RunData, controller_display
from hil.report.suite import BAR_METRICS, ERROR_METRICS, Plan, unit_text

OUTCOME_STYLE = {"PASS": "bold green", "FAIL": "bold red", "ERROR": "bold yellow", "ABORTED": "bold yellow",
                 "NOT_RUN": "dim"}
#: metrics shown for a suite besides the judged ones and the figures' ones, when the cases have them
SUITE_METRICS = ("final_force", "final_torque", "torque_rms_error")
#: figure metrics the suite table leaves out (so that it fits a terminal; --metric adds them back)
TABLE_SKIPS = ("torque_time_to_target",)
#: a run's metrics in this order first (the rest after them, by name)
RUN_METRICS = ("final_angle_error", "overshoot", "rise_time", "settling_time", "time_to_contact", "power_cut_time",
               "final_torque", "torque_overshoot", "torque_rise_time", "torque_time_to_target",
               "torque_settling_time", "torque_steady_state_error", "torque_rms_error", "torque_max_error",
               "peak_current", "peak_speed", "final_force", "force_hold_drift", "angle_hold_drift",
               "release_final_angle", "release_time")


def fmt(value: Any, unit: str = "") -> str:
    """A metric value for a table: 4 significant digits, its unit, '-' for none."""
    if value is None or isinstance(value, bool) or not isinstance(value, (int, float)):
        return "-" if value is None else str(value)
    if not math.isfinite(value):
        return "-"
    u = unit_text(unit)
    if unit == "s" and value != 0 and abs(value) < 0.01:
        return f"{value * 1e3:.3g} ms"
    text = f"{value:.0f}" if 1e4 <= abs(value) < 1e9 else f"{value:.4g}"
    return text + (f" {u}" if u else "")


def outcome_text(outcome: str) -> Text:
    return Text(outcome, style=OUTCOME_STYLE.get(outcome, "bold"))


def _limits(v: Mapping[str, Any]) -> str:
    lo, hi, unit = v.get("min"), v.get("max"), str(v.get("unit") or "")
    has_lo, has_hi = isinstance(lo, (int, float)), isinstance(hi, (int, float))
    if has_lo and has_hi:
        return f"{fmt(lo)} .. {fmt(hi, unit)}"
    if has_lo:
        return f">= {fmt(lo, unit)}"
    return f"<= {fmt(hi, unit)}" if has_hi else ""


def run_tables(run: RunData) -> RenderableType:
    """A run's head line, its verdicts (value, limits, PASS/FAIL) and its other metrics."""
    head = Table.grid(padding=(0, 2))
    head.add_column(style="bold", no_wrap=True)
    head.add_column(overflow="fold")
    head.add_row("Log", f"{run.path}" + ("" if run.complete else "  [yellow](recovered: not finished)[/yellow]"))
    head.add_row("Profile", f"{run.profile} ({run.actuator or 'actuator ?'}, {run.mode or 'mode ?'})")
    head.add_row("Controller", controller_display(run.controller))
    head.add_row("Outcome", outcome_text(run.outcome))
    parts: list[RenderableType] = [head]
    verdict = run.verdict or {}
    if verdict.get("error"):
        parts.append(Text(f"bench error: {verdict['error']}", style="red"))
    verdicts = [v for v in verdict.get("verdicts") or [] if isinstance(v, dict)]
    if verdicts:
        table = Table(title="verdicts", title_justify="left")
        table.add_column("metric", no_wrap=True)
        table.add_column("value", justify="right", no_wrap=True)
        table.add_column("limits", no_wrap=True)
        table.add_column("", justify="center")
        for v in verdicts:
            passed = v.get("passed")
            mark = Text("PASS", style="green") if passed is True else Text("FAIL", style="red") \
                if passed is False else Text("-")
            table.add_row(str(v.get("metric") or v.get("name") or "?"), fmt(v.get("value"), str(v.get("unit") or "")),
                          _limits(v), mark)
        parts.append(table)
    judged = {str(v.get("metric")) for v in verdicts}
    metrics = {str(m.get("name")): m for m in verdict.get("metrics") or [] if isinstance(m, dict)}
    order = [n for n in RUN_METRICS if n in metrics] + sorted(n for n in metrics if n not in RUN_METRICS)
    rows = [n for n in order if n not in judged]
    if rows:
        table = Table(title="metrics", title_justify="left")
        table.add_column("metric")
        table.add_column("value", justify="right")
        for n in rows:
            table.add_row(n, fmt(metrics[n].get("value"), str(metrics[n].get("unit") or "")))
        parts.append(table)
    elif not verdict and run.imported:  # nothing went wrong: a log from outside the bench has no verdict
        parts.append(Text(f"imported log ({run.metadata.get('source_format', '?')} from "
                          f"{run.metadata.get('source', '?')}): no verdict, no metrics"))
    elif not verdict:
        parts.append(Text("no verdict in the log (the run did not finish): no metrics", style="yellow"))
    return Group(*parts)


def header_lines(metric: str, unit: str = "", width: int = 9) -> str:
    """'final_angle_error', 'rad' -> 'final\nangle\nerror\n[rad]': a column header in lines of <= width."""
    lines: list[str] = []
    for word in metric.split("_"):
        if lines and len(lines[-1]) + 1 + len(word) <= width:
            lines[-1] += " " + word
        else:
            lines.append(word)
    if unit:
        lines.append(f"[{unit}]")
    return "\n".join(lines)


def suite_columns(plan: Plan, extra: Sequence[str] = ()) -> list[str]:
    """The metric columns of the suite table: the figures' metrics and the final force/torque the cases
    have, then `extra` (a failed verdict is named in the last column whatever its metric)."""
    have = {m for i in plan.infos for m, v in i.case.metrics.items() if v is not None}
    wanted = [m for m in (*ERROR_METRICS, *BAR_METRICS, *SUITE_METRICS) if m not in TABLE_SKIPS]
    cols = [m for m in wanted if m in have]
    if "final_torque" in cols and "final_force" in cols:
        cols.remove("final_force")  # the torque says it for a wedge brake
    cols += [m for m in extra if m not in cols]
    return cols


def suite_table(plan: Plan, title: str, extra: Sequence[str] = (), width: int | None = None,
                ) -> tuple[Table, list[str]]:
    """One row per case: condition, controller, outcome, the metric columns.

    width: the console's; metric columns that would not fit in it are left out, last first
    (never those asked for in `extra`). Returns the table and the metrics left out.
    """
    cols = suite_columns(plan, extra)
    texts = [[c.name for c in (i.case for i in plan.infos)], [plan.condition(i) or "-" for i in plan.infos],
             [controller_display(i.controller) if i.controller else "-" for i in plan.infos]]
    units = {m: unit_text(next((i.case.units.get(m, "") for i in plan.infos if m in i.case.units), "")) for m in cols}
    cells = {m: [fmt(i.case.metrics.get(m)) for i in plan.infos] for m in cols}
    dropped: list[str] = []
    if width is not None:
        fixed = sum(min(max((len(t) for t in col), default=1), cap) + 3 for col, cap in zip(texts, (16, 14, 11)))
        fixed += 7 + 3 + 1  # outcome, borders

        def need(m: str) -> int:
            return max(max(len(line) for line in header_lines(m, units[m]).split("\n")),
                       max((len(c) for c in cells[m]), default=1)) + 3

        while cols and fixed + sum(need(m) for m in cols) > width:
            removable = [m for m in cols if m not in extra]
            if not removable:
                break
            dropped.insert(0, removable[-1])
            cols.remove(removable[-1])
    table = Table(title=title, title_justify="left")
    table.add_column("case", overflow="fold", min_width=8)
    table.add_column("condition", overflow="fold", min_width=7)
    table.add_column("controller", overflow="fold", min_width=6)
    table.add_column("outcome", no_wrap=True)
    for m in cols:
        # the header in short lines, so that the numbers need not wrap (Text: "[rad]" is no markup)
        table.add_column(Text(header_lines(m, units[m])), justify="right", no_wrap=True)
    for n, i in enumerate(plan.infos):
        judged = {str(v.get("metric")): v.get("passed") for v in i.case.verdicts}
        row = []
        for m in cols:
            cell = Text(cells[m][n])
            if judged.get(m) is False:
                cell.stylize("red")
            row.append(cell)
        table.add_row(texts[0][n], texts[1][n], texts[2][n], outcome_text(i.case.outcome), *row)
    return table, dropped


def suite_failures(plan: Plan) -> list[Text]:
    """A line per case that did not pass: its outcome and its failed verdicts or its error."""
    lines = []
    for i in plan.infos:
        c = i.case
        if c.outcome == "PASS":
            continue
        failed = c.failed_verdicts()
        why = c.error or (f"failed verdicts: {', '.join(failed)}" if failed else "")
        line = Text(f"{c.name}: ")
        line.append_text(outcome_text(c.outcome))
        if why:
            line.append(f"  {why}")
        lines.append(line)
    return lines


def suite_counts(plan: Plan) -> str:
    counts: dict[str, int] = {}
    for i in plan.infos:
        counts[i.case.outcome] = counts.get(i.case.outcome, 0) + 1
    return ", ".join(f"{n} {o}" for o, n in counts.items())


__all__ = ["run_tables", "suite_table", "suite_failures", "suite_columns", "suite_counts", "fmt", "outcome_text"]
