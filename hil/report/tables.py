"""The rich tables of a report: a run's verdicts and metrics, a suite's cases.

Both read only the records (`/bench/verdict` of a log, the cases of a summary), so they
need no plotting library and print whatever else fails.
"""

from __future__ import annotations

from collections.abc import Sequence

from rich.console import Group, RenderableType
from rich.table import Table
from rich.text import Text

from hil.report.series import RunData, controller_display
from hil.report.suite import BAR_METRICS, ERROR_METRICS, Plan
from hil.run_table import JUDGED_OUTCOMES, outcome_text, run_table
from hil.suite_columns import MetricColumn, fit_to_width, judged_metrics, name_lines, split_constant

#: metrics shown for a suite besides the judged ones and the figures' ones, when the cases have them
SUITE_METRICS = ("final_force", "final_torque", "torque_rms_error")
#: figure metrics the suite table leaves out (so that it fits a terminal; --metric adds them back)
TABLE_SKIPS = ("torque_time_to_target",)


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
    if verdict.get("verdicts") or verdict.get("metrics"):
        parts.append(run_table(verdict, "verdicts and metrics"))
    elif not verdict and run.imported:  # nothing went wrong: a log from outside the bench has no verdict
        parts.append(Text(f"imported log ({run.metadata.get('source_format', '?')} from "
                          f"{run.metadata.get('source', '?')}): no verdict, no metrics"))
    elif not verdict:
        parts.append(Text("no verdict in the log (the run did not finish): no metrics", style="yellow"))
    return Group(*parts)


def suite_columns(plan: Plan, extra: Sequence[str] = ()) -> list[str]:
    """The metric columns of the suite table: the judged metrics (in their verdicts' order), the figures'
    metrics and the final force/torque the cases have, then `extra`."""
    have = {m for i in plan.infos for m, v in i.case.metrics.items() if v is not None}
    judged = judged_metrics([i.case.verdicts for i in plan.infos], [i.case.params for i in plan.infos])
    wanted = [m for m in (*ERROR_METRICS, *BAR_METRICS, *SUITE_METRICS) if m not in TABLE_SKIPS]
    cols = list(dict.fromkeys(m for m in (*judged, *wanted) if m in have))
    if "final_torque" in cols and "final_force" in cols and "final_force" not in judged:
        cols.remove("final_force")  # the torque says it for a wedge brake
    cols += [m for m in extra if m not in cols]
    return cols


def _metric_columns(plan: Plan, metrics: Sequence[str]) -> list[MetricColumn]:
    out = []
    for m in metrics:
        unit = next((i.case.units.get(m, "") for i in plan.infos if m in i.case.units), "")
        failed = [i.case.outcome in JUDGED_OUTCOMES and any(str(v.get("metric")) == m and v.get("passed") is False
                                                           for v in i.case.verdicts) for i in plan.infos]
        out.append(MetricColumn(m, [i.case.metrics.get(m) for i in plan.infos], unit, failed))
    return out


def suite_table(plan: Plan, title: str, extra: Sequence[str] = (), width: int | None = None,
                ) -> tuple[Table, list[str], list[str]]:
    """One row per case: condition, controller, outcome, the metric columns (hil.suite_columns).

    width: the console's; metric columns that would not fit in it are left out, last first (never
    those asked for in `extra`). Returns the table, the metrics the same in every case (said once, not
    columns) and the metrics left out for the width.
    """
    columns = _metric_columns(plan, suite_columns(plan, extra))
    varying, same = split_constant(c for c in columns if c.metric not in extra)
    by_name = {c.metric: c for c in columns}
    keep = [c.metric for c in varying] + [m for m in extra if m in by_name]
    cols = [c.metric for c in columns if c.metric in keep]
    conditions = [plan.condition(i) or "-" for i in plan.infos]

    def build(metrics: list[str]) -> Table:
        table = Table(title=title, title_justify="left")
        table.add_column("case", no_wrap=True)
        table.add_column("condition")
        table.add_column("controller", no_wrap=True)  # (one column that wraps: rich shares the width out well)
        table.add_column("outcome", no_wrap=True)
        for m in metrics:  # the header in short lines, so that the numbers need not wrap (Text: "[rad]" is no markup)
            table.add_column(Text(by_name[m].header), justify="right", no_wrap=True)
        for n, i in enumerate(plan.infos):
            row = [Text(by_name[m].cells[n], style="red" if by_name[m].failed[n] else "") for m in metrics]
            table.add_row(name_lines(i.case.name), conditions[n],
                          controller_display(i.controller) if i.controller else "-", outcome_text(i.case.outcome), *row)
        return table

    failed = [c.metric for c in varying if any(c.failed)]
    table, dropped = fit_to_width(build, cols, width, keep=[*extra, *failed])
    return table, same, dropped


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


__all__ = ["run_tables", "suite_table", "suite_failures", "suite_columns", "suite_counts", "outcome_text"]
