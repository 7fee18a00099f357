"""How a metric's value, unit and limits are written, wherever they are shown.

`hil run`, `hil report`, `hil info`, the suite tables and the JUnit messages all write a value
through here, so one verdict has one face: `20.54 ms`, `<= 25 ms`, `1 (SENSOR_TIMEOUT)`,
`= SENSOR_TIMEOUT`, `C1100-87`, `includes C1100-87`. The rules:

- a unit is written one way: torque `N·m` (the records and profiles may say `Nm`); a count (unit
  "1") has none and is written as a whole number;
- seconds and newtons take an SI prefix (ms, µs, ns; kN), chosen once for the values shown
  together (a verdict's value and its limits, a table's column) from the largest of them, so that
  it reads between 1 and 1000;
- four significant digits; a value that was not measured (None, nan) is "—"; a time below the
  logs' resolution (whole nanoseconds: a lockstep jitter of float noise) is 0.

What a table writes reads back as a profile quantity (`hil.units` takes "µs", "ns" and "N·m").

Reads plain data (numbers, the verdict and metric dicts of a `/bench/verdict` record), so the bench,
the report and the CLI use it alike; it imports nothing but the metric declarations.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

from hil.measures import unit_of

#: how a value that was not measured is shown in a table
MISSING = "—"
#: ... and in a sentence (a JUnit message, a failure line)
NOT_MEASURED = "not measured"
#: the units that mean "a count, no unit"
COUNT_UNITS = ("1", "", "-")
#: base unit -> its prefixed forms, largest first: (written unit, factor to the base unit)
PREFIXES: dict[str, tuple[tuple[str, float], ...]] = {
    "s": (("s", 1.0), ("ms", 1e-3), ("µs", 1e-6), ("ns", 1e-9)),
    "N": (("kN", 1e3), ("N", 1.0)),
    "m": (("m", 1.0), ("mm", 1e-3)),
}
#: below this a quantity is not resolved (the logs' times are whole nanoseconds): it reads 0
RESOLUTION = {"s": 1e-9}
_TORQUE = re.compile(r"\bN(?:[ .]?m)\b")


def unit_text(unit: str | None) -> str:
    """A unit as it is written: "Nm", "N m", "N.m" -> "N·m" (also in "rad/(N m)"); a count's -> ""."""
    if unit is None or unit in COUNT_UNITS:
        return ""
    return _TORQUE.sub("N·m", unit)


def is_count(unit: str | None) -> bool:
    return unit is None or unit in COUNT_UNITS


@dataclass(frozen=True)
class Scale:
    """A unit with its SI prefix: values in the base unit are divided by `factor` and shown in `unit`."""

    unit: str  # as written ("ms", "N·m", "" for a count)
    factor: float = 1.0
    count: bool = False
    resolution: float = 0.0  # in the base unit: a smaller value reads 0

    def number(self, value: float) -> str:
        if abs(value) < self.resolution / 2:
            value = 0.0
        return number(value / self.factor, count=self.count)

    def text(self, value: Any) -> str:
        """The value with its unit ("20.54 ms"), MISSING for none."""
        v = as_number(value)
        if v is None:
            return MISSING
        return self.number(v) + (f" {self.unit}" if self.unit else "")


def as_number(value: Any) -> float | None:
    """A finite number, else None (None, nan, inf, a bool, a string, a list)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return None
    return float(value) if math.isfinite(value) else None


def scale_for(unit: str | None, values: Iterable[Any] = ()) -> Scale:
    """The prefix of `unit` under which the largest of `values` reads between 1 and 1000 (the base unit
    for none, for zeros, and for units without prefixes)."""
    if is_count(unit):
        return Scale("", count=True)
    unit = str(unit)
    forms = PREFIXES.get(unit)
    if forms is None:
        return Scale(unit_text(unit))
    finite = [abs(v) for v in map(as_number, values) if v is not None]
    top = max(finite, default=0.0)
    if top < RESOLUTION.get(unit, 0.0) / 2 or top == 0.0:
        return Scale(unit, resolution=RESOLUTION.get(unit, 0.0))
    res = RESOLUTION.get(unit, 0.0)
    for written, factor in forms:
        if top >= factor * (1 - 5e-5):  # 0.99996 s reads "1 s", not "1000 ms"
            return Scale(written, factor, resolution=res)
    written, factor = forms[-1]
    return Scale(written, factor, resolution=res)


def number(value: float, *, count: bool = False) -> str:
    """Four significant digits (whole numbers from 1e4 to 1e9, no exponent); a count that is whole as
    such; never "-0"."""
    if count and value.is_integer() and abs(value) < 1e15:
        return str(int(value))
    if value == 0:  # and -0.0
        return "0"
    return f"{value:.0f}" if 1e4 <= abs(value) < 1e9 else f"{value:.4g}"


def quantity(value: Any, unit: str | None) -> str:
    """One value with its unit, its prefix chosen for it: 0.02054, "s" -> "20.54 ms"; nan -> "—"."""
    return scale_for(unit, [value]).text(value)


def column(values: Iterable[Any], unit: str | None) -> tuple[str, list[str]]:
    """A table column: the unit for its header (one prefix for all) and the numbers without it."""
    vals = list(values)
    sc = scale_for(unit, vals)
    return sc.unit, [MISSING if as_number(v) is None else sc.number(float(v)) for v in vals]


# ---------------------------------------------------------------- verdicts and metrics (record dicts)

_LISTS = (("includes", "includes"), ("includes_any", "includes any of"), ("excludes", "excludes"))


def is_dtcs(v: Mapping[str, Any]) -> bool:
    """A dtcs verdict (judged by the codes it includes/excludes), from its record."""
    return any(v.get(k) is not None for k, _ in _LISTS)


def _verdict_scale(v: Mapping[str, Any]) -> Scale:
    return scale_for(_unit(v), [v.get("value"), v.get("min"), v.get("max")])


def _unit(v: Mapping[str, Any]) -> str:
    unit = v.get("unit")
    return str(unit) if unit is not None else unit_of(str(v.get("metric") or v.get("name") or ""))


def verdict_value(v: Mapping[str, Any]) -> str:
    """What the metric was: "20.54 ms", "1 (SENSOR_TIMEOUT)", the DTCs "C1100-87" ("none", "not read")."""
    if is_dtcs(v):
        codes = v.get("codes")
        return "not read" if codes is None else ", ".join(map(str, codes)) or "none"
    text = _verdict_scale(v).text(v.get("value"))
    label = v.get("value_label")
    return f"{text} ({label})" if label and text != MISSING else text


def verdict_limits(v: Mapping[str, Any]) -> str:
    """What it had to be: "<= 25 ms", ">= 10 kN", "-0.5 .. 0.5 rad", "= SENSOR_TIMEOUT", "includes C1100-87"."""
    if is_dtcs(v):
        return "; ".join(f"{word} {', '.join(map(str, v[k]))}" for k, word in _LISTS if v.get(k) is not None)
    sc = _verdict_scale(v)
    unit = f" {sc.unit}" if sc.unit else ""
    equals = v.get("equals")
    if equals is not None:
        if v.get("equals_label"):
            return f"= {v['equals_label']}"
        return "= " + " or ".join(sc.number(float(x)) for x in equals) + unit
    lo, hi = as_number(v.get("min")), as_number(v.get("max"))
    if lo is not None and hi is not None:
        return f"{sc.number(lo)} .. {sc.number(hi)}{unit}"
    if lo is not None:
        return f">= {sc.number(lo)}{unit}"
    return f"<= {sc.number(hi)}{unit}" if hi is not None else ""


def verdict_line(v: Mapping[str, Any], *, description: bool = True) -> str:
    """A verdict in one line: "motor_off_time = 20.54 ms, limits <= 25 ms (why)" (JUnit, failure lines)."""
    name = v.get("metric") or v.get("name") or "?"
    got = verdict_value(v)
    if is_dtcs(v) and v.get("codes") is None and v.get("detail"):
        got = f"not read ({v['detail']})"
    elif got == MISSING:
        got = NOT_MEASURED
    limits = verdict_limits(v)
    text = f"{name} = {got}" + (f", limits {limits}" if limits and not is_dtcs(v) else f", {limits}" if limits else "")
    return text + (f" ({v['description']})" if description and v.get("description") else "")


def metric_value(m: Mapping[str, Any]) -> str:
    """An entry of the record's metrics list with its unit; DTCs as codes ("C1100-87", "none")."""
    codes = m.get("codes")
    if codes is not None:
        return ", ".join(map(str, codes)) or "none"
    return quantity(m.get("value"), _unit(m))


__all__ = ["MISSING", "NOT_MEASURED", "Scale", "as_number", "column", "is_count", "is_dtcs", "metric_value",
           "number", "quantity", "scale_for", "unit_text", "verdict_limits", "verdict_line", "verdict_value"]
