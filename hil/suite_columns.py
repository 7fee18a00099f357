"""What the two suite tables share (`hil suite`'s at the end of a run, `hil report SUMMARY.json`'s).

- Case names are broken into lines only after a separator ("-" first, then "_"), never inside a
  word, so that "smc-target=300-screw_friction=0.25" stays readable in a narrow column.
- A parameter is a column only where it varies between the cases, and never a `verdicts[i]...`
  key (that sets a limit, not a condition); drawn numbers are rounded to 4 significant digits.
- A metric column's unit is in its header, one SI prefix for the whole column (`hil.format`); a
  column whose cells are the same in every case (and judged nowhere as failed) is left out of the
  table and said once under it ("in every case: ecu_faults 0, ...").
- A table is fitted to the width by measuring it (`min_width`): metric columns are left out last
  first until it fits, and the caller says which. Only one column of a table wraps (a condition, a
  reason): rich shares the width out badly between two.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any

from rich.console import Console
from rich.measure import Measurement
from rich.table import Table

from hil.format import MISSING, as_number, column, number, quantity

#: the longest line of a case name in a table (a word longer than it keeps its length)
NAME_WIDTH = 22
_SEPARATORS = ("-", "_")


def name_lines(name: str, width: int = NAME_WIDTH) -> str:
    """The name in lines of at most `width`, each break after a separator ("-", else "_")."""
    return "\n".join(_pack(name, width, 0))


def _pack(text: str, width: int, level: int) -> list[str]:
    if len(text) <= width or level >= len(_SEPARATORS):
        return [text]
    sep = re.escape(_SEPARATORS[level])
    pieces = re.findall(rf"[^{sep}]*{sep}|[^{sep}]+$", text)
    lines: list[str] = []
    for piece in pieces:
        for part in _pack(piece, width, level + 1):
            if lines and len(lines[-1]) + len(part) <= width:
                lines[-1] += part
            else:
                lines.append(part)
    return lines


def header_lines(metric: str, unit: str = "", width: int = 9) -> str:
    """'final_angle_error', 'rad' -> 'final\\nangle\\nerror\\n[rad]': a column header in lines of <= width."""
    lines: list[str] = []
    for word in metric.split("_"):
        if lines and len(lines[-1]) + 1 + len(word) <= width:
            lines[-1] += " " + word
        else:
            lines.append(word)
    if unit:
        lines.append(f"[{unit}]")
    return "\n".join(lines)


def is_verdict_key(key: str) -> bool:
    """A `verdicts[i]...` override judges the run; it sets no condition."""
    return key.startswith("verdicts[")


def param_text(value: Any) -> str:
    """A parameter's value in a cell: numbers to 4 significant digits, anything else as written."""
    v = as_number(value)
    if v is None:
        return "" if value is None else str(value)
    return number(v, count=isinstance(value, int))


def varying_params(params: Sequence[Mapping[str, Any]]) -> list[str]:
    """The keys (in order of appearance) whose values differ between the cases; no verdict keys."""
    keys = list(dict.fromkeys(k for p in params for k in p if not is_verdict_key(k)))
    return [k for k in keys if len({repr(p.get(k)) for p in params}) > 1]


def judged_metrics(verdicts: Sequence[Sequence[Mapping[str, Any]]], params: Sequence[Mapping[str, Any]]) -> list[str]:
    """The metrics the cases' verdicts judge: first those the suite made judged (`verdicts[i].metric = X`: a
    Monte Carlo's criterion), then in the verdicts' order."""
    named = [str(v) for p in params for k, v in p.items() if is_verdict_key(k) and k.endswith(".metric")]
    return list(dict.fromkeys([*named, *(str(v.get("metric")) for vs in verdicts for v in vs)]))


class MetricColumn:
    """One metric over the cases: its header unit and cells (one prefix), and which cells failed."""

    def __init__(self, metric: str, values: Sequence[Any], unit: str, failed: Sequence[bool]):
        self.metric, self.failed = metric, list(failed)
        self.unit, self.cells = column(values, unit)
        self.values, self.raw_unit = list(values), unit

    @property
    def header(self) -> str:
        return header_lines(self.metric, self.unit)

    @property
    def constant(self) -> bool:
        """Two or more cases, all the same, none failed."""
        return len(self.cells) > 1 and len(set(self.cells)) == 1 and not any(self.failed)

    @property
    def empty(self) -> bool:
        return all(c == MISSING for c in self.cells)

    def every_case(self) -> str:
        """'ecu_faults 0', 'final_force 13.69 kN': the column said once."""
        return f"{self.metric} {quantity(self.values[0], self.raw_unit)}"


def split_constant(columns: Iterable[MetricColumn]) -> tuple[list[MetricColumn], list[str]]:
    """The columns that vary, and the others said once; empty columns are dropped."""
    kept, same = [], []
    for c in columns:
        if c.empty:
            continue
        if c.constant:
            same.append(c.every_case())
        else:
            kept.append(c)
    return kept, same


def min_width(table: Table) -> int:
    """The narrowest the table prints without breaking a word, or a line of a column that must not wrap.

    (rich's own measure counts a no_wrap column's words, not its lines, and clamps to the console's
    width; its layout then squeezes the wrapping columns below their words.)
    """
    console = Console(width=10_000, color_system=None)
    total = len(table.columns) + 1  # the borders
    for col in table.columns:
        widths = [Measurement.get(console, console.options, cell) for cell in (col.header, *col.cells)]
        total += max(m.maximum if col.no_wrap else m.minimum for m in widths) + 2  # + padding
    return total


def fits(table: Table, width: int) -> bool:
    return min_width(table) <= width


def fit_to_width(build: Callable[[list[str]], Table], metrics: list[str], width: int | None,
                 keep: Sequence[str] = ()) -> tuple[Table, list[str]]:
    """The table of `build(metrics)`, metrics left out from the last (never those in `keep`: asked for, or
    failed in a case) until it fits; returns it and the metrics left out."""
    cols, dropped = list(metrics), []
    table = build(cols)
    while width is not None and not fits(table, width):
        removable = [m for m in cols if m not in keep]
        if not removable:
            break
        dropped.insert(0, removable[-1])
        cols.remove(removable[-1])
        table = build(cols)
    return table, dropped


__all__ = ["MetricColumn", "NAME_WIDTH", "fit_to_width", "fits", "min_width", "header_lines", "is_verdict_key",
           "judged_metrics", "name_lines",
           "param_text", "split_constant", "varying_params"]
