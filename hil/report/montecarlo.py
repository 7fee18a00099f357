"""The figures of a suite's Monte Carlo entries (summary.json's "montecarlo"), so the pass region shows.

Per entry NAME and per judged metric (a metric a verdict of its cases judges, with a value):
- `mc_<NAME>_<metric>_distribution.png`: (a) the histogram of the metric over the entry's
  cases, failed cases stacked in red; (b) its empirical CDF; the verdict's limits dashed on
  both, the yield and its Wilson interval in the title.
- `mc_<NAME>_<metric>_vs_<key>.png` for each varied key: the metric against the key's drawn
  value, passed cases as dots, cases that failed any verdict as red crosses (those that
  failed this metric's verdict filled), the limits dashed: where the crosses start is the
  boundary of the pass region along that key.
The cases of a Monte Carlo entry get these instead of the grid figures of hil.report.suite.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hil.report.figures import _draw, _new_figure, _plain, slug
from hil.report.suite import param_number, unit_text
from hil.report.summary import Case, Summary

PASS_STYLE = {"marker": "o", "s": 14, "color": "tab:green", "alpha": 0.7, "linewidths": 0}
FAIL_STYLE = {"marker": "x", "s": 30, "color": "tab:red", "linewidths": 1.4}
LIMIT_STYLE = {"color": "black", "linestyle": "--", "linewidth": 1.0}


@dataclass(frozen=True)
class Judged:
    """A metric a verdict of the entry judges: its limits (SI) and unit."""

    metric: str
    lo: float | None
    hi: float | None
    unit: str


def entry_cases(summary: Summary, name: str) -> list[Case]:
    return [c for c in summary.cases if c.group == name]


def judged_metrics(cases: Sequence[Case]) -> list[Judged]:
    """The metrics the cases' verdicts judge with a number and a min or max, in verdict order."""
    found: dict[str, Judged] = {}
    for c in cases:
        for v in c.verdicts:
            m = v.get("metric")
            if not isinstance(m, str) or m in found or (v.get("min") is None and v.get("max") is None):
                continue
            lo, hi = _number(v.get("min")), _number(v.get("max"))
            if lo is not None or hi is not None:
                found[m] = Judged(m, lo, hi, str(v.get("unit") or c.units.get(m, "")))
    return list(found.values())


def _number(v: Any) -> float | None:
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) else None


def failed_metric(case: Case, metric: str) -> bool:
    return any(v.get("metric") == metric and v.get("passed") is False for v in case.verdicts)


def montecarlo_figures(summary: Summary, out_dir: Path) -> list[Path]:
    """Every entry's distribution and scatter figures; returns the files written."""
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for name, block in summary.montecarlo.items():
        cases = [c for c in entry_cases(summary, name) if c.outcome in ("PASS", "FAIL")]
        if not cases:
            continue
        head = f"mc_{slug(name)}"
        for j in judged_metrics(cases):
            if not any(c.metric(j.metric) is not None for c in cases):
                continue
            written.append(_draw(lambda j=j: distribution_figure(name, block, cases, j),
                                 out_dir / f"{head}_{slug(j.metric)}_distribution.png"))
            for key in block.get("vary", {}):
                unit = str((block.get("units") or {}).get(key, ""))
                written.append(_draw(lambda j=j, k=key, u=unit: scatter_figure(name, cases, j, k, u),
                                     out_dir / f"{head}_{slug(j.metric)}_vs_{slug(key.split('.')[-1])}.png"))
    return written


def _yield_title(name: str, block: Mapping[str, Any]) -> str:
    y, ci = block.get("yield"), block.get("yield_ci95")
    if not isinstance(y, (int, float)) or not isinstance(ci, list) or len(ci) != 2:
        return f"Monte Carlo {name}"
    return (f"Monte Carlo {name}: yield {100 * y:.1f} % ({block.get('passed')}/{block.get('judged')}), "
            f"95 % CI {100 * ci[0]:.1f}-{100 * ci[1]:.1f} %")


def _label(j: Judged) -> str:
    unit = unit_text(j.unit)
    return j.metric.replace("_", " ").capitalize() + (f" [{unit}]" if unit else "")


def view(values: Sequence[float], j: Judged) -> tuple[float, float]:
    """The metric's axis range: its values, and a limit only where it is near them (within twice their
    spread): a limit far off would squeeze the cases into a line. Values all alike (no spread: every case
    0 ECU faults) get a range of +-10 % of the value, at least +-0.5 (a count's neighbours), not a sliver."""
    lo, hi = float(min(values)), float(max(values))
    if hi == lo:
        half = max(0.1 * abs(hi), 0.5)
        lo, hi = lo - half, hi + half
    span = hi - lo
    for lim in (j.lo, j.hi):
        if lim is not None and lo - 2 * span <= lim <= hi + 2 * span:
            lo, hi = min(lo, lim), max(hi, lim)
    pad = 0.08 * (hi - lo or span)
    return lo - pad, hi + pad


def _limits(ax: Any, j: Judged, shown: tuple[float, float], *, vertical: bool) -> None:
    """The verdict's limits dashed; one beyond the axis range is named in the legend as such."""
    for lim, text in ((j.lo, "min"), (j.hi, "max")):
        if lim is not None:
            off = "" if shown[0] <= lim <= shown[1] else ", beyond the axis"
            (ax.axvline if vertical else ax.axhline)(lim, label=f"limit ({text} {lim:g}{off})", **LIMIT_STYLE)
    (ax.set_xlim if vertical else ax.set_ylim)(*shown)


def constant(values: Sequence[float]) -> float | None:
    """The value every case has, or None where they differ (a distribution to draw)."""
    vs = [float(v) for v in values]
    return vs[0] if vs and all(v == vs[0] for v in vs) else None


def _all_alike(ax: Any, values: Sequence[float], j: Judged) -> None:
    """Say what a degenerate distribution is, on the axes: every case has the same value."""
    v = constant(values)
    if v is not None:
        unit = unit_text(j.unit)
        ax.text(0.5, 0.5, f"all {len(values)} cases: {j.metric} = {v:g}" + (f" {unit}" if unit else ""),
                transform=ax.transAxes, ha="center", va="center", fontsize=10, fontweight="bold",
                bbox={"facecolor": "white", "alpha": 0.85, "edgecolor": "0.6"}, gid="all-alike")


def distribution_figure(name: str, block: Mapping[str, Any], cases: Sequence[Case], j: Judged) -> Any:
    """(a) histogram, failed cases stacked in red; (b) empirical CDF; the verdict's limits on both. A metric
    every case has the same value of is said so on both, over a readable axis (`view`)."""
    ok = np.array([c.metric(j.metric) for c in cases if c.outcome == "PASS" and c.metric(j.metric) is not None])
    bad = np.array([c.metric(j.metric) for c in cases if c.outcome == "FAIL" and c.metric(j.metric) is not None])
    every = np.sort(np.concatenate([ok, bad]))
    fig = _new_figure(10.0, 4.0)
    ax_h, ax_c = fig.subplots(1, 2)
    shown = view(every, j)
    span = float(every[-1] - every[0])
    bins = np.linspace(*shown, 11) if span == 0 else min(30, max(5, int(every.size ** 0.5) * 2))
    ax_h.hist([ok, bad], bins=bins, stacked=True, color=["tab:green", "tab:red"], label=["PASS", "FAIL"])
    _limits(ax_h, j, shown, vertical=True)
    ax_h.set_xlabel(_label(j))
    ax_h.set_ylabel("Cases")
    ax_h.set_title("(a) histogram")
    ax_h.legend(loc="best")
    ax_c.step(every, np.arange(1, every.size + 1) / every.size, where="post", color="tab:blue", label="CDF")
    _limits(ax_c, j, shown, vertical=True)
    ax_c.set_xlabel(_label(j))
    ax_c.set_ylabel("Fraction of cases <= x")
    ax_c.set_ylim(0.0, 1.02)
    ax_c.set_title("(b) empirical CDF")
    ax_c.legend(loc="best")
    for ax in (ax_h, ax_c):
        _all_alike(ax, every, j)
    fig.suptitle(f"{_yield_title(name, block)}: {j.metric.replace('_', ' ')}", fontweight="bold")
    return _plain(fig)


def key_values(cases: Sequence[Case], key: str) -> tuple[list[float | None], list[str]]:
    """The key's value per case as a number (a choice of names: its index among them) and the names."""
    numbers = [param_number(c.params.get(key)) for c in cases]
    if all(n is not None for n in numbers):
        return [n[0] for n in numbers], []
    names = list(dict.fromkeys(str(c.params.get(key)) for c in cases if key in c.params))
    return [float(names.index(str(c.params[key]))) if key in c.params else None for c in cases], names


def scatter_figure(name: str, cases: Sequence[Case], j: Judged, key: str, unit: str) -> Any:
    """The metric against the key's drawn values: passed dots, failed crosses (filled where this metric
    failed), the limits dashed."""
    xs, names = key_values(cases, key)
    groups: dict[str, tuple[list[float], list[float]]] = {"PASS": ([], []), "FAIL": ([], []),
                                                          f"FAIL ({j.metric})": ([], [])}
    ys = []
    for c, x in zip(cases, xs):
        y = c.metric(j.metric)
        if x is None or y is None:
            continue
        ys.append(y)
        g = "PASS" if c.outcome == "PASS" else (f"FAIL ({j.metric})" if failed_metric(c, j.metric) else "FAIL")
        groups[g][0].append(x)
        groups[g][1].append(y)
    fig = _new_figure(7.0, 4.4)
    ax = fig.subplots()
    styles = {"PASS": PASS_STYLE, "FAIL": FAIL_STYLE,
              f"FAIL ({j.metric})": {**FAIL_STYLE, "marker": "X", "s": 40}}
    for g, (gx, gy) in groups.items():
        if gx:
            ax.scatter(gx, gy, label=f"{g} ({len(gx)})", **styles[g])
    _limits(ax, j, view(ys or [0.0], j), vertical=False)
    if names:
        ax.set_xticks(range(len(names)), names)
    u = unit_text(unit)
    ax.set_xlabel(key + (f" [{u}]" if u else ""))
    ax.set_ylabel(_label(j))
    ax.set_title(f"Monte Carlo {name}: {j.metric.replace('_', ' ')} vs {key}")
    ax.legend(loc="best")
    _all_alike(ax, ys, j)
    return _plain(fig)


__all__ = ["Judged", "constant", "view", "distribution_figure", "entry_cases", "judged_metrics", "key_values",
           "montecarlo_figures", "scatter_figure"]
