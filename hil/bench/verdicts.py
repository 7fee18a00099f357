"""Verdicts: each declared metric limit checked, outcome kept apart from bench errors.

Outcome PASS / FAIL is the device's; ERROR (the bench broke: a process died,
the bus went away) and ABORTED (Ctrl-C) are the bench's, as in OpenHTF.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass

from hil.measures import METRICS
from hil.sections import VerdictSpec

PASS, FAIL, ERROR, ABORTED = "PASS", "FAIL", "ERROR", "ABORTED"


@dataclass(frozen=True)
class VerdictResult:
    metric: str
    value: float
    unit: str
    min: float | None
    max: float | None
    passed: bool
    description: str = ""
    #: the value(s) the metric had to equal, any one (equals = ...), and their DBC labels if given so
    equals: tuple[float, ...] | None = None
    equals_label: str | None = None  # "SENSOR_TIMEOUT" or "SENSOR_TIMEOUT or FORCE_TIMEOUT"
    #: the DBC label of the value the metric had (a labelled metric such as ecu_fault_code)
    value_label: str | None = None

    def as_dict(self) -> dict:
        d = asdict(self)
        d["name"] = self.metric
        if not math.isfinite(self.value):
            d["value"] = None
        return d

    def limits_text(self) -> str:
        if self.equals is not None:
            return f"= {self.equals_label or ' or '.join(f'{x:g}' for x in self.equals)}"
        return " ".join(x for x in (f">= {self.min:g}" if self.min is not None else "",
                                    f"<= {self.max:g}" if self.max is not None else "") if x)


def evaluate(specs: tuple[VerdictSpec, ...], metrics: dict[str, float],
             labels: Mapping[str, Mapping[int, str]] | None = None) -> list[VerdictResult]:
    """labels: metric -> {value: DBC label} for the labelled metrics (ecu_fault_code)."""
    out = []
    for v in specs:
        value = metrics.get(v.metric, math.nan)
        ok = math.isfinite(value)
        if ok and v.min is not None and value < v.min:
            ok = False
        if ok and v.max is not None and value > v.max:
            ok = False
        if ok and v.equals is not None and value not in v.equals:
            ok = False
        unit = METRICS[v.metric].unit
        scale = 100.0 if unit == "%" else 1.0
        table = (labels or {}).get(v.metric, {})
        vlabel = table.get(int(value)) if math.isfinite(value) and value == int(value) else None
        out.append(VerdictResult(v.metric, value * scale, unit, None if v.min is None else v.min * scale,
                                 None if v.max is None else v.max * scale, ok,
                                 v.description or METRICS[v.metric].description, equals=v.equals,
                                 equals_label=" or ".join(v.equals_labels) or None, value_label=vlabel))
    return out


def outcome(results: list[VerdictResult]) -> str:
    return PASS if all(r.passed for r in results) else FAIL
