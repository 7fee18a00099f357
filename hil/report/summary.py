"""The suite summary (`summary.json`, written by `hil suite`), read and checked against its format.

The format (the contract between `hil suite` and `hil report`):

    {"suite": str, "suite_path": str, "mode": "lockstep"|"realtime", "started": iso8601,
     "wall_s": float, "interrupted": bool,
     "cases": [{"name": str, "profile": str, "profile_name": str, "actuator": "iepb"|"fixewb",
                "params": {KEY: number or string as written in the suite, e.g. "450 rad"},
                "overrides": ["KEY=VALUE", ...],
                "outcome": "PASS"|"FAIL"|"ERROR"|"ABORTED"|"NOT_RUN", "exit_code": int|null,
                "error": str|null, "log": str|null (relative to the summary's folder),
                "wall_s": float|null, "metrics": {name: number|null}, "units": {name: unit},
                "verdicts": [verdict dicts as in /bench/verdict],
                "group": str|null (optional: the [[montecarlo]] entry the case was drawn for)}],
     "montecarlo": {NAME: {"samples", "passed", "judged", "yield": number|null,
                           "yield_ci95": [lo, hi]|null, "metrics": {name: {"p5", "p50", "p95", "min", "max"}},
                           "vary": {KEY: the distribution as written}, "units": {KEY: SI unit}}}
                   (optional: summaries without it, or written before it, still read)}

A file that is not this (not JSON, a key missing, a value of the wrong type) is an
InputError naming the file, the key and what was expected; keys the format does not
name are ignored (a newer `hil suite` may add some).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hil.errors import InputError

OUTCOMES = ("PASS", "FAIL", "ERROR", "ABORTED", "NOT_RUN")
MODES = ("lockstep", "realtime")


@dataclass(frozen=True)
class Case:
    name: str
    profile: str
    profile_name: str
    actuator: str
    params: Mapping[str, Any]
    overrides: tuple[str, ...]
    outcome: str
    exit_code: int | None
    error: str | None
    log: Path | None  # resolved against the summary's folder
    wall_s: float | None
    metrics: Mapping[str, float | None]
    units: Mapping[str, str]
    verdicts: tuple[Mapping[str, Any], ...]
    group: str | None = None  # the Monte Carlo entry it was drawn for

    def metric(self, name: str) -> float | None:
        v = self.metrics.get(name)
        return v if isinstance(v, float) and math.isfinite(v) else None

    def failed_verdicts(self) -> list[str]:
        return [str(v.get("metric") or v.get("name") or "?") for v in self.verdicts if v.get("passed") is False]


@dataclass(frozen=True)
class Summary:
    path: Path
    suite: str
    suite_path: str
    mode: str
    started: str
    wall_s: float
    interrupted: bool
    cases: tuple[Case, ...] = field(default_factory=tuple)
    montecarlo: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)  # NAME -> its block


class _Check:
    """Typed access to one JSON object with errors that name the file and the key."""

    def __init__(self, path: Path, obj: Any, where: str):
        self.path, self.where = path, where
        if not isinstance(obj, dict):
            raise self.error(where or "the file", f"got {_kind(obj)}", "a JSON object")
        self.obj = obj

    def error(self, key: str, message: str, expected: str) -> InputError:
        return InputError(f"not a suite summary: {message}", file=str(self.path), key=key,
                          expected=expected)

    def key(self, k: str) -> str:
        return f"{self.where}.{k}" if self.where else k

    def get(self, k: str, types: tuple[type, ...], expected: str, *, null: bool = False) -> Any:
        if k not in self.obj:
            raise self.error(self.key(k), "missing", expected)
        v = self.obj[k]
        if v is None and null:
            return None
        if isinstance(v, bool) and bool not in types or not isinstance(v, types):
            raise self.error(self.key(k), f"got {_kind(v)}", expected + (" or null" if null else ""))
        return v

    def str_(self, k: str, choices: tuple[str, ...] | None = None, *, null: bool = False) -> str | None:
        expected = f"one of {', '.join(choices)}" if choices else "a string"
        v = self.get(k, (str,), expected, null=null)
        if v is not None and choices and v not in choices:
            raise self.error(self.key(k), f"got {v!r}", expected)
        return v

    def number(self, k: str, *, null: bool = False) -> float | None:
        v = self.get(k, (int, float), "a number", null=null)
        return None if v is None else float(v)


def _kind(v: Any) -> str:
    if v is None:
        return "null"
    if isinstance(v, bool):
        return f"boolean {str(v).lower()}"
    if isinstance(v, (int, float)):
        return f"number {v!r}"
    if isinstance(v, str):
        return f"string {v[:40]!r}"
    return {list: "a list", dict: "an object"}.get(type(v), type(v).__name__)


def load_summary(path: str | Path) -> Summary:
    """Read and check a summary.json; InputError (exit 2) for anything that is not the format."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputError("file not found", file=str(path), expected="a suite summary.json or a run log .mcap") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"cannot read: {exc}", file=str(path)) from None
    try:
        data = json.loads(text)
    except ValueError as exc:
        raise InputError(f"not JSON ({exc})", file=str(path), expected="a suite summary.json written by hil suite") from None
    return parse_summary(data, path)


def parse_summary(data: Any, path: Path) -> Summary:
    top = _Check(path, data, "")
    cases_raw = top.get("cases", (list,), "a list of cases")
    summary_cases = []
    for i, raw in enumerate(cases_raw):
        c = _Check(path, raw, f"cases[{i}]")
        params = c.get("params", (dict,), "an object of the suite's parameters")
        for k, v in params.items():
            if isinstance(v, bool) or not isinstance(v, (int, float, str)):
                raise c.error(f"{c.key('params')}.{k}", f"got {_kind(v)}", "a number or a string like '450 rad'")
        overrides = c.get("overrides", (list,), 'a list of "KEY=VALUE" strings')
        if not all(isinstance(o, str) for o in overrides):
            raise c.error(c.key("overrides"), "an item is not a string", 'a list of "KEY=VALUE" strings')
        exit_code = c.get("exit_code", (int,), "an integer", null=True)
        log = c.str_("log", null=True)
        metrics = c.get("metrics", (dict,), "an object of metric values")
        for k, v in metrics.items():
            if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float))):
                raise c.error(f"{c.key('metrics')}.{k}", f"got {_kind(v)}", "a number or null")
        units = c.get("units", (dict,), "an object of metric units")
        verdicts = c.get("verdicts", (list,), "a list of verdicts")
        for j, v in enumerate(verdicts):
            if not isinstance(v, dict):
                raise c.error(f"{c.key('verdicts')}[{j}]", f"got {_kind(v)}", "a verdict object")
        summary_cases.append(Case(
            name=c.str_("name") or f"case {i}", profile=c.str_("profile") or "",
            profile_name=c.str_("profile_name") or "", actuator=c.str_("actuator") or "",
            params=dict(params), overrides=tuple(overrides), outcome=c.str_("outcome", OUTCOMES) or "",
            exit_code=exit_code, error=c.str_("error", null=True),
            log=None if log is None else (path.parent / log), wall_s=c.number("wall_s", null=True),
            metrics={k: (None if v is None else float(v)) for k, v in metrics.items()},
            units={str(k): str(v) for k, v in units.items()}, verdicts=tuple(verdicts),
            group=c.str_("group", null=True) if "group" in c.obj else None))
    return Summary(path=path, suite=top.str_("suite") or "", suite_path=top.str_("suite_path") or "",
                   mode=top.str_("mode", MODES) or "", started=top.str_("started") or "",
                   wall_s=top.number("wall_s") or 0.0,
                   interrupted=bool(top.get("interrupted", (bool,), "true or false")),
                   cases=tuple(summary_cases), montecarlo=_montecarlo(top, path))


def _montecarlo(top: _Check, path: Path) -> dict[str, Mapping[str, Any]]:
    """The optional "montecarlo" object: NAME -> an object with its "vary" object and its "yield"."""
    raw = top.obj.get("montecarlo")
    if raw is None:
        return {}
    blocks = _Check(path, raw, "montecarlo").obj
    for name, block in blocks.items():
        b = _Check(path, block, f"montecarlo.{name}")
        b.get("vary", (dict,), "an object of the varied keys' distributions")
        b.number("yield", null=True)
        b.get("metrics", (dict,), "an object of metric percentiles")
    return dict(blocks)


__all__ = ["Case", "Summary", "load_summary", "parse_summary", "OUTCOMES"]
