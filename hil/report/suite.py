"""Which figures a suite gets, decided from its cases' params (and their logs where params are silent).

For each case: its controller (params "controller" / "ecu.controller", else what its log
says: `series.controller_of`), its set-point (params "request.target" / "target", else
the largest target in its log: a step's set-point, a waveform's amplitude).

The cases are split into experiments: cases of one actuator, with the same parameter
keys (the controller and seeds aside) and the same profile family (the profile name
without its set-point and controller: fixewb_step_400 -> fixewb_step, iepb_smc_492 ->
iepb). A paper suite's grids are its experiments (IEPB: Fig. 6-12 over target and
controller, Fig. 13 over screw friction; FIXEWB: the step, sine, sawtooth, square
families). Within an experiment:

- Error vs parameter (IEPB Fig. 12, 13): for every numeric parameter that takes two or
  more values (the set-point, screw friction, supply voltage, ...; seeds excepted: cases
  that differ only in seed, or repeat a condition, are replicates, drawn as their mean
  with a min-max bar) and every error metric the cases have (final_angle_error,
  torque_steady_state_error): the metric against the parameter, one line per controller
  (and per value of any other parameter that varies).
- Bars (overshoot, settling, rise time: FIXEWB Fig. 14-17, IEPB overshoot): one panel
  per such metric a case has, a group of bars per condition (the varying parameters
  but the controller), one bar per controller.
- Overlays of the cases' time series: cases that share everything but the controller
  give one figure with a line per controller (IEPB Fig. 6-8: Bb, NP, SMC at 492 rad).
  Cases left over that differ in set-point give one figure with a panel per set-point
  (FIXEWB Fig. 14: a) 400, b) 800, c) 1200 Nm), one per controller and condition beside the
  set-point (SMC at screw friction 0.25, SMC at 0.4), so that every case is in one.
  At most MAX_OVERLAYS in all.
An experiment of one case gets its time series (hil.report.figures).
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hil.errors import InputError
from hil.format import unit_text  # (how a unit is written on an axis: Nm -> N·m, 1 -> nothing)
from hil.report.series import RunData, controller_display
from hil.report.summary import Case, Summary
from hil.units import SI_UNIT, UNIT_CHARS, UNITS, UnitError, parse_quantity

CONTROLLER_KEYS = ("controller", "ecu.controller")
TARGET_KEYS = ("request.target", "target")
SETPOINT = "set-point"  # the pseudo-parameter of set-points read from the logs
ERROR_METRICS = ("final_angle_error", "torque_steady_state_error")
BAR_METRICS = ("overshoot", "rise_time", "settling_time", "torque_overshoot", "torque_rise_time",
               "torque_time_to_target", "torque_settling_time")
MAX_OVERLAYS = 12

_QUANTITY = re.compile(rf"^\s*[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?\s*([{UNIT_CHARS}]+)\s*$")
_NUMBER = re.compile(r"^\d+(?:\.\d+)?$")


def is_seed_key(key: str) -> bool:
    return key.split(".")[-1] == "seed"


def param_number(value: Any) -> tuple[float, str] | None:
    """A parameter value as (SI number, SI unit): 450 -> (450.0, ""), "450 rad" -> (450.0, "rad"),
    "150 mm" -> (0.15, "m"); None for a value that is not a number (a controller name)."""
    if isinstance(value, bool):
        return None
    if isinstance(value, (int, float)):
        return (float(value), "") if math.isfinite(value) else None
    if not isinstance(value, str):
        return None
    m = _QUANTITY.match(value)
    if m is None or m.group(1) not in UNITS:
        try:
            return float(value), ""
        except ValueError:
            return None
    dim = UNITS[m.group(1)][0]
    try:
        return parse_quantity(value, dim), SI_UNIT[dim]
    except UnitError:
        return None


CONTROLLER_TOKENS = ("smc", "bangbang", "np", "cascade", "position", "relay")


def family(profile_name: str) -> str:
    """The profile family: the name without its set-point and its controller,
    fixewb_step_400 -> fixewb_step, iepb_smc_492 -> iepb, iepb_np_492_release -> iepb_release."""
    parts = [p for p in profile_name.split("_") if p not in CONTROLLER_TOKENS and not _NUMBER.match(p)]
    return "_".join(parts) or profile_name


def is_verdict_key(key: str) -> bool:
    """A case's `verdicts[i]...` override judges the run (the paper suites' limits); it sets no condition."""
    return key.startswith("verdicts[")


def name_prefix(case: Case) -> str:
    """The grid or case part of a case name: "fig12" of "fig12-target=300rad-controller=np",
    "fig14-17" of "fig14-17-fixewb_step_400"; the whole name where there is none."""
    if case.profile_name and case.name.endswith("-" + case.profile_name):
        return case.name[: -len(case.profile_name) - 1]
    m = re.match(r"^(.*?)-[^-=]+=", case.name)
    return m.group(1) if m else case.name


@dataclass
class CaseInfo:
    case: Case
    controller: str | None
    setpoint: float | None
    setpoint_unit: str
    run: RunData | None  # the log read without its series (None: no log, or unreadable)
    problem: str | None = None  # why the log could not be read

    @property
    def label(self) -> str:
        return controller_display(self.controller)


@dataclass
class Overlay:
    kind: str  # "controllers": one axes per quantity, a line per case; "family": a panel per case
    title: str
    cases: list[CaseInfo]


@dataclass
class Experiment:
    """Cases of one actuator, parameter keys and profile family: what one set of figures compares."""

    label: str
    infos: list[CaseInfo]
    varying: list[str] = field(default_factory=list)  # params that differ between its cases (not the controller)
    error_figures: list[tuple[str, str]] = field(default_factory=list)  # (x parameter, metric)
    bar_metrics: list[str] = field(default_factory=list)
    overlays: list[Overlay] = field(default_factory=list)

    def x_value(self, info: CaseInfo, key: str) -> float | None:
        if key == SETPOINT:
            return info.setpoint
        got = param_number(info.case.params.get(key))
        return got[0] if got else None

    def x_unit(self, key: str) -> str:
        if key == SETPOINT or key in TARGET_KEYS:
            units = {i.setpoint_unit for i in self.infos if i.setpoint_unit}
            return units.pop() if len(units) == 1 else ""
        units = {u for i in self.infos if (got := param_number(i.case.params.get(key))) and (u := got[1])}
        return units.pop() if len(units) == 1 else ""

    def condition(self, info: CaseInfo, *, without: Sequence[str] = ()) -> str:
        """The case's condition: the varying parameters (not the controller, seeds, `without`) as text;
        a set-point alone is its value ("300 rad"), anything else key=value."""
        keys = [k for k in self.varying if k not in without and not is_seed_key(k)]
        parts = []
        for k in keys:
            v = info.case.params.get(k)
            if v is None and k == SETPOINT and info.setpoint is not None:
                v = f"{info.setpoint:g} {unit_text(info.setpoint_unit)}".strip()
            if v is None:
                continue
            alone = len(keys) == 1 and (k == SETPOINT or k in TARGET_KEYS)
            parts.append(str(v) if alone else f"{short_key(k)}={v}")
        return ", ".join(parts)

    @property
    def has_figures(self) -> bool:
        return bool(self.error_figures or self.bar_metrics or self.overlays)


@dataclass
class Plan:
    infos: list[CaseInfo]
    experiments: list[Experiment] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    montecarlo: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)  # the summary's entries

    def experiment_of(self, info: CaseInfo) -> Experiment | None:
        return next((e for e in self.experiments if any(i is info for i in e.infos)), None)

    def condition(self, info: CaseInfo) -> str:
        e = self.experiment_of(info)
        if e is None and info.case.group in self.montecarlo:  # a Monte Carlo sample: its drawn values
            drawn = {k: info.case.params.get(k) for k in self.montecarlo[info.case.group].get("vary", {})}
            return ", ".join(f"{short_key(k)}={v:.4g}" if isinstance(v, float) else f"{short_key(k)}={v}"
                             for k, v in drawn.items())
        return e.condition(info) if e is not None else ""

    @property
    def overlays(self) -> list[Overlay]:
        return [o for e in self.experiments for o in e.overlays]


def short_key(key: str) -> str:
    return {"request.target": "target", "plant.screw_friction": "screw friction",
            "plant.supply_voltage": "supply", "plant.pad_friction": "pad friction"}.get(key, key)


def case_controller(case: Case, run: RunData | None) -> str | None:
    for k in CONTROLLER_KEYS:
        v = case.params.get(k)
        if isinstance(v, str) and v:
            return v
    return run.controller if run is not None else None


def case_setpoint(case: Case, run: RunData | None) -> tuple[float | None, str]:
    """(set-point, unit) of a case: its target parameter; else from its log, the largest target of
    the tracked quantity (a step's set-point, a waveform's amplitude)."""
    unit = ""
    target = None
    if run is not None and run.tracked is not None:
        target = run.targets[run.tracked]
        unit = target.unit
    for k in TARGET_KEYS:
        if k in case.params:
            got = param_number(case.params[k])
            if got is not None:
                return got[0], got[1] or unit
    if target is not None:
        y = target.y[np.isfinite(target.y)]
        if y.size:
            return float(y[np.argmax(np.abs(y))]), unit
    return None, unit


def plan(summary: Summary, load: Callable[[Case], RunData]) -> Plan:
    """Decide the figures for a suite; `load(case)` reads a case's log without its series."""
    infos = []
    for case in summary.cases:
        run, problem = None, None
        if case.group is not None and case.group in summary.montecarlo:
            pass  # a Monte Carlo sample: its figures come from the summary (hundreds of logs take minutes to read)
        elif case.log is not None:
            try:
                run = load(case)
            except InputError as exc:
                problem = str(exc)
        elif case.outcome in ("PASS", "FAIL"):
            problem = "no log"
        sp, unit = case_setpoint(case, run)
        infos.append(CaseInfo(case, case_controller(case, run), sp, unit, run, problem))
    p = Plan(infos, montecarlo=summary.montecarlo)
    for i in infos:
        if i.problem:
            p.notes.append(f"case {i.case.name}: {i.problem}")
        elif i.run is not None and not i.run.complete:
            p.notes.append(f"case {i.case.name}: its log was not finished (the run was killed); what could be "
                           "read is shown")
    groups: dict[tuple, list[CaseInfo]] = {}
    for i in infos:
        if i.case.group is not None and i.case.group in summary.montecarlo:
            continue  # a Monte Carlo entry's cases: its own figures (hil.report.montecarlo)
        keys = tuple(sorted(k for k in i.case.params if k not in CONTROLLER_KEYS and not is_seed_key(k)
                            and not is_verdict_key(k)))
        groups.setdefault((i.case.actuator, keys, family(i.case.profile_name)), []).append(i)
    several = sum(1 for g in groups.values() if len(g) > 1) > 1
    for (actuator, keys, fam), group in groups.items():
        prefixes = list(dict.fromkeys(name_prefix(i.case) for i in group))
        named = len(prefixes) <= 3 and any(pre != i.case.name for pre, i in zip(map(name_prefix, (
            i.case for i in group)), group))
        label = "+".join(prefixes) if named else (fam or actuator)
        if named and not keys and fam and fam not in label:
            label = f"{label} {fam}"
        p.experiments.append(_experiment(f"{summary.suite} {label}" if several else summary.suite, label, group))
    n = 0
    for e in p.experiments:
        if n + len(e.overlays) > MAX_OVERLAYS:
            dropped = len(e.overlays) - max(0, MAX_OVERLAYS - n)
            p.notes.append(f"{e.label}: {dropped} overlay figure(s) left out (at most {MAX_OVERLAYS} in all)")
            del e.overlays[max(0, MAX_OVERLAYS - n):]
        n += len(e.overlays)
    if not infos:
        p.notes.append("the summary has no cases: no figures")
    return p


def _experiment(title_head: str, label: str, infos: list[CaseInfo]) -> Experiment:
    e = Experiment(label, infos)
    if len(infos) < 2:
        return e
    for k in sorted({k for i in infos for k in i.case.params if k not in CONTROLLER_KEYS and not is_verdict_key(k)}):
        if len({repr(i.case.params.get(k)) for i in infos}) > 1:
            e.varying.append(k)
    if not any(k in TARGET_KEYS for k in e.varying) and len({i.setpoint for i in infos}) > 1:
        e.varying.insert(0, SETPOINT)

    # error vs parameter: numeric parameters with two or more values
    swept = []
    for k in e.varying:
        xs = {e.x_value(i, k) for i in infos}
        if not is_seed_key(k) and None not in xs and len(xs) > 1:
            swept.append(k)
    for metric in ERROR_METRICS:
        if sum(1 for i in infos if i.case.metric(metric) is not None) >= 2:
            e.error_figures += [(k, metric) for k in swept]
    e.bar_metrics = [m for m in BAR_METRICS if any(i.case.metric(m) is not None for i in infos)]

    # overlays: a line per controller where only the controller differs; else a panel per set-point
    with_logs = [i for i in infos if i.run is not None]
    by_condition: dict[str, list[CaseInfo]] = {}
    for i in with_logs:
        by_condition.setdefault(e.condition(i), []).append(i)
    used: set[int] = set()
    title_head = title_head.strip() or label
    for cond, group in by_condition.items():
        one_each: dict[str | None, CaseInfo] = {}
        for i in group:
            one_each.setdefault(i.controller, i)
        if len(one_each) >= 2:
            chosen = list(one_each.values())
            if not cond and chosen[0].setpoint is not None:
                cond = f"{chosen[0].setpoint:g} {unit_text(chosen[0].setpoint_unit)}".rstrip()
            e.overlays.append(Overlay("controllers", f"{title_head}: {cond}" if cond else title_head, chosen))
            used.update(id(i) for i in chosen)
    # the rest: a figure per controller and condition beside the set-point (screw friction 0.25, 0.4, ...), a
    # panel per set-point, so that every case is in one (cases of the same set-point again are replicates)
    by_family: dict[tuple[str | None, str], list[CaseInfo]] = {}
    for i in with_logs:
        if id(i) not in used:
            by_family.setdefault((i.controller, e.condition(i, without=(SETPOINT, *TARGET_KEYS))), []).append(i)
    for (controller, cond), group in by_family.items():
        by_setpoint: dict[float | None, CaseInfo] = {}
        for i in group:
            by_setpoint.setdefault(i.setpoint, i)
        if len(by_setpoint) >= 2:
            chosen = sorted(by_setpoint.values(), key=lambda i: (i.setpoint is None, i.setpoint or 0.0))
            title = f"{title_head}, {controller_display(controller)}" + (f", {cond}" if cond else "")
            e.overlays.append(Overlay("family", title, chosen))
    return e


def metric_unit(infos: Sequence[CaseInfo], metric: str) -> str:
    units = {i.case.units.get(metric, "") for i in infos if i.case.metric(metric) is not None}
    units.discard("")
    return units.pop() if len(units) == 1 else ""


__all__ = ["Plan", "Experiment", "CaseInfo", "Overlay", "plan", "name_prefix", "param_number", "family", "is_seed_key", "metric_unit",
           "unit_text", "short_key", "SETPOINT"]
