"""Verdicts: each declared metric limit checked, outcome kept apart from bench errors.

Outcome PASS / FAIL is the device's; ERROR (the bench broke: a process died,
the bus went away) and ABORTED (Ctrl-C) are the bench's, as in OpenHTF.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any

from hil.diag.dtc import format_dtc
from hil.format import verdict_limits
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
    #: a dtcs verdict: the ECU's DTCs (SAE form), those it had to include / must not, why none were read
    codes: tuple[str, ...] | None = None
    includes: tuple[str, ...] | None = None
    excludes: tuple[str, ...] | None = None
    detail: str | None = None
    includes_any: tuple[str, ...] | None = None

    def as_dict(self) -> dict:
        d = asdict(self)
        if d["includes_any"] is None:  # written only where a verdict has it: the other records as they were
            del d["includes_any"]
        d["name"] = self.metric
        if not math.isfinite(self.value):
            d["value"] = None
        return d

    def limits_text(self) -> str:
        """What the metric had to be, as every table writes it (hil.format): "<= 25 ms", "= SENSOR_TIMEOUT"."""
        return verdict_limits(self.as_dict())


def evaluate(specs: tuple[VerdictSpec, ...], metrics: Mapping[str, Any],
             labels: Mapping[str, Mapping[int, str]] | None = None, dtc_error: str | None = None
             ) -> list[VerdictResult]:
    """labels: metric -> {value: DBC label} for the labelled metrics (ecu_fault_code); dtc_error: why the
    DTCs were not read (the dtcs verdicts fail with it)."""
    out = []
    for v in specs:
        if METRICS[v.metric].kind == "dtcs":
            out.append(_judge_dtcs(v, metrics.get(v.metric), dtc_error))
            continue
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


def _judge_dtcs(v: VerdictSpec, codes: Sequence[int] | None, error: str | None) -> VerdictResult:
    """includes: every one reported; includes_any: one of them at least; excludes: none reported. Not read (no
    answer): FAIL, with the reason."""
    def sae(xs: Sequence[int] | None) -> tuple[str, ...] | None:
        return None if xs is None else tuple(format_dtc(c) for c in xs)

    have = set(codes or ())
    ok = codes is not None and set(v.includes or ()) <= have and not have & set(v.excludes or ())
    ok = ok and (v.includes_any is None or bool(have & set(v.includes_any)))
    detail = error if codes is None else None
    if codes is None and detail is None:
        detail = "the DTCs were not read (the run did not reach its end, or no [diag] for an external ECU)"
    return VerdictResult(v.metric, math.nan if codes is None else float(len(codes)), METRICS[v.metric].unit,
                         None, None, ok, v.description or METRICS[v.metric].description, codes=sae(codes),
                         includes=sae(v.includes), excludes=sae(v.excludes), detail=detail,
                         includes_any=sae(v.includes_any))


def outcome(results: list[VerdictResult]) -> str:
    return PASS if all(r.passed for r in results) else FAIL
