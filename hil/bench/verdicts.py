"""Verdicts: each declared metric limit checked, outcome kept apart from bench errors.

Outcome PASS / FAIL is the device's; ERROR (the bench broke: a process died,
the bus went away) and ABORTED (Ctrl-C) are the bench's, as in OpenHTF.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

from hil.measures import METRICS
from hil.profile import VerdictSpec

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

    def as_dict(self) -> dict:
        d = asdict(self)
        d["name"] = self.metric
        if not math.isfinite(self.value):
            d["value"] = None
        return d


def evaluate(specs: tuple[VerdictSpec, ...], metrics: dict[str, float]) -> list[VerdictResult]:
    out = []
    for v in specs:
        value = metrics.get(v.metric, math.nan)
        ok = math.isfinite(value)
        if ok and v.min is not None and value < v.min:
            ok = False
        if ok and v.max is not None and value > v.max:
            ok = False
        unit = METRICS[v.metric].unit
        scale = 100.0 if unit == "%" else 1.0
        out.append(VerdictResult(v.metric, value * scale, unit, None if v.min is None else v.min * scale,
                                 None if v.max is None else v.max * scale, ok,
                                 v.description or METRICS[v.metric].description))
    return out


def outcome(results: list[VerdictResult]) -> str:
    return PASS if all(r.passed for r in results) else FAIL
