"""Declared model parameters: each field says its default, unit, source, why, and its limits.

Plants (`hil/plant/`) and the virtual ECU's controllers (`ecu_sim/controllers/`)
declare their parameter dataclasses (subclasses of `Params`) with `param(...)`; one
checker (`check_params`) validates every instance against the declaration, and
`parameter_table` lists them for the docs. A low module: it imports nothing of the bench but its errors.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from hil.errors import ProfileError

#: sources of a parameter value (docs/parameters.md)
SOURCES = ("paper", "derived", "calibrated", "assumed", "numerical")
#: `minimum` of a parameter that may take either sign (it must still be finite)
ANY_SIGN = -math.inf


def param(default: float, unit: str, source: str, note: str, *, minimum: float = 0.0,
          strict: bool = True, maximum: float = math.inf, strict_max: bool = False) -> Any:
    """A parameter field carrying its unit, source, why and limits (read by `check_params`).

    strict: the value must be > minimum (else >= minimum); strict_max: < maximum (else <= maximum).
    """
    if source not in SOURCES:
        raise ValueError(f"unknown parameter source {source!r}")
    return field(default=default, metadata={"unit": unit, "source": source, "note": note,
                                            "minimum": minimum, "strict": strict,
                                            "maximum": maximum, "strict_max": strict_max})


def parameter_table(params_type: type) -> list[dict[str, object]]:
    """One row per field of a params dataclass: name, default, unit, source, note."""
    rows = []
    for f in dataclasses.fields(params_type):
        meta = f.metadata
        rows.append({"name": f.name, "default": f.default, "unit": meta.get("unit", ""),
                     "source": meta.get("source", ""), "note": meta.get("note", "")})
    return rows


def limits_text(meta: Mapping[str, Any]) -> str:
    """The declared limits of a field as words: '> 0', 'in (0, 1]', 'finite'."""
    lo, hi = meta.get("minimum", -math.inf), meta.get("maximum", math.inf)
    lo_txt = f"{lo:g}" if lo is not None else "-inf"
    if lo is None or lo == -math.inf:
        return "finite" if hi == math.inf else f"{'<' if meta.get('strict_max') else '<='} {hi:g}"
    if hi == math.inf:
        return f"{'>' if meta.get('strict', True) else '>='} {lo_txt}"
    return f"in {'(' if meta.get('strict', True) else '['}{lo_txt}, {hi:g}{')' if meta.get('strict_max') else ']'}"


def _within(value: float, meta: Mapping[str, Any]) -> bool:
    lo, hi = meta.get("minimum"), meta.get("maximum", math.inf)
    if lo is not None and not (value > lo if meta.get("strict", True) else value >= lo):
        return False
    return value < hi if meta.get("strict_max") else value <= hi


def _unit(meta: Mapping[str, Any]) -> str:
    unit = str(meta.get("unit", ""))
    return "" if unit in ("", "1") else f" {unit}"


def check_params(obj: object) -> None:
    """Coerce numeric fields to float and check them against their declared limits.

    A ValueError starts with the field's name and says its limits and unit, e.g.
    "g must be > 0 s, got -1.0" (the registries find the bad key by that name).
    """
    for f in dataclasses.fields(obj):  # type: ignore[arg-type]
        value = getattr(obj, f.name)
        if isinstance(f.default, float):
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ValueError(f"{f.name} must be a number, got {type(value).__name__} {value!r}")
            value = float(value)
            object.__setattr__(obj, f.name, value)
            if not math.isfinite(value):
                raise ValueError(f"{f.name} must be finite, got {value!r}")
            if not _within(value, f.metadata):
                raise ValueError(f"{f.name} must be {limits_text(f.metadata)}{_unit(f.metadata)}, got {value!r}")
        elif isinstance(f.default, bool):
            if not isinstance(value, bool):
                raise ValueError(f"{f.name} must be true or false, got {value!r}")
        elif isinstance(f.default, int):
            if isinstance(value, bool) or not isinstance(value, int):
                raise ValueError(f"{f.name} must be an integer, got {value!r}")


@dataclass(frozen=True)
class Params:
    """Base of a declared parameter set: construction runs `check_params`, then `_check`."""

    def __post_init__(self) -> None:
        check_params(self)
        self._check()

    def _check(self) -> None:
        """Rules between fields (e.g. angle_min < angle_max); a ValueError starts with the field's name."""


def build_params(params_type: type, overrides: Mapping[str, object] | None, *, what: str) -> object:
    """defaults + overrides -> params instance; ProfileError names the bad key and lists the valid ones."""
    valid = [f.name for f in dataclasses.fields(params_type)]
    overrides = dict(overrides or {})
    for key in overrides:
        if key not in valid:
            raise ProfileError(f"unknown {what} parameter", key=str(key),
                               expected="one of " + ", ".join(valid))
    try:
        return params_type(**overrides)
    except (TypeError, ValueError) as exc:
        bad = max((k for k in overrides if str(exc).startswith(f"{k} ")), key=len, default=None)
        raise ProfileError(f"invalid {what} parameter: {exc}", key=bad) from exc


def flat_ratio(tc: float, ts: float, dl: float) -> float:
    """|w| / w_s above which tc + (ts - tc) exp(-(|w| / w_s)^dl) rounds to tc exactly (math.inf: never).

    The plants' friction fast path skips the exp above it: the Stribeck term is below
    ulp(tc) / (4 e), 2 e below the half ulp that would change the sum, which covers the
    rounding of exp and of the power.
    """
    dts = ts - tc
    if dts == 0.0:
        return 0.0
    if tc == 0.0:
        return math.inf
    x = (math.log(4.0 * dts / math.ulp(tc)) + 1.0) ** (1.0 / dl)
    return x if tc + dts * math.exp(-(x ** dl)) == tc else math.inf


__all__ = ["SOURCES", "ANY_SIGN", "param", "parameter_table", "limits_text", "check_params", "Params", "build_params",
           "flat_ratio"]
