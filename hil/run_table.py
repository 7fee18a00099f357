"""The table of a run's verdict record, the same in `hil run`, `hil report LOG` and `hil info LOG`.

Three blocks, one table: the judged verdicts first (value, limits, outcome), then the device's
other metrics, then, dimmed, the bench's own figures (its timing on the bus, the children's loop
lateness and CPU, the frames it saw: `hil.measures.is_bench_figure`), which say whether the bench
kept up, not how the brake did. A run that ended ABORTED or ERROR judged nothing: its verdicts
show "not judged", whatever the record says they would have given.
Everything is written by `hil.format`; this module only lays it out.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from rich.table import Table
from rich.text import Text

from hil.format import metric_value, verdict_limits, verdict_value
from hil.measures import is_bench_figure

JUDGED_OUTCOMES = ("PASS", "FAIL")
OUTCOME_STYLE = {"PASS": "bold green", "FAIL": "bold red", "ERROR": "bold yellow", "ABORTED": "bold yellow",
                 "NOT_RUN": "dim"}
NOT_JUDGED = "not judged"
#: a run's metrics in this order first (the rest after them, by name)
RUN_METRICS = ("final_angle_error", "overshoot", "settling_time", "time_to_contact", "power_cut_time",
               "final_torque", "torque_overshoot", "torque_rise_time", "torque_time_to_target",
               "torque_settling_time", "torque_steady_state_error", "torque_rms_error", "torque_max_error",
               "peak_current", "peak_speed", "final_force", "force_hold_drift", "angle_hold_drift",
               "release_final_angle", "release_time")
BENCH_CAPTION = "dimmed: the bench's own figures, not judged"


def outcome_text(outcome: str) -> Text:
    return Text(outcome, style=OUTCOME_STYLE.get(outcome, "bold"))


def verdict_mark(v: Mapping[str, Any], run_outcome: str | None) -> Text:
    """PASS / FAIL of a verdict of a run that was judged; "not judged" for an ABORTED or ERROR run."""
    if run_outcome is not None and run_outcome not in JUDGED_OUTCOMES:
        return Text(NOT_JUDGED, style="dim")
    passed = v.get("passed")
    if passed is True:
        return Text("PASS", style="green")
    return Text("FAIL", style="red") if passed is False else Text("-")


def run_table(record: Mapping[str, Any], title: str | None = None, title_style: str | None = None) -> Table:
    """The verdicts, the other metrics and (dimmed) the bench's figures of a `/bench/verdict` record."""
    outcome = record.get("outcome")
    outcome = str(outcome) if outcome is not None else None
    verdicts = [v for v in record.get("verdicts") or [] if isinstance(v, Mapping)]
    metrics = {str(m.get("name")): m for m in record.get("metrics") or [] if isinstance(m, Mapping)}
    judged = {str(v.get("metric") or v.get("name")) for v in verdicts}
    order = [n for n in RUN_METRICS if n in metrics] + sorted(n for n in metrics if n not in RUN_METRICS)
    device = [n for n in order if n not in judged and not is_bench_figure(n)]
    bench = sorted(n for n in metrics if n not in judged and is_bench_figure(n))
    table = Table(title=title, title_justify="left", title_style=title_style,
                  caption=BENCH_CAPTION if bench else None, caption_justify="left", caption_style="dim")
    table.add_column("verdict / metric", no_wrap=True)
    table.add_column("value", justify="right")
    table.add_column("limits")
    table.add_column("outcome", justify="center", no_wrap=True)
    for v in verdicts:
        table.add_row(str(v.get("metric") or v.get("name") or "?"), verdict_value(v), verdict_limits(v),
                      verdict_mark(v, outcome))
    for block, style in ((device, None), (bench, "dim")):
        if block and table.row_count:
            table.add_section()
        for n in block:
            table.add_row(n, metric_value(metrics[n]), "", "", style=style)
    return table


__all__ = ["NOT_JUDGED", "OUTCOME_STYLE", "RUN_METRICS", "outcome_text", "run_table", "verdict_mark"]
