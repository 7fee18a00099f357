"""The report's figures (PNG), in the papers' style: time on a shared axis, the target dashed.

matplotlib is the `plot` extra: it is imported here, when the first figure is drawn,
through the object API on the Agg canvas (no pyplot, no screen, no global backend).
Without it, `PlottingUnavailable` (an InputError, exit 2) says how to install it.

A run log gives:
- `<stem>_timeseries.png`: the quantities on one time axis, one panel each, the
  tracked one first with its target dashed (IEPB: motor angle, speed, duty, current,
  clamp force; FIXEWB: brake torque with its demand, then the same), the ECU's states
  shaded (apply, hold, release, fault), an injected fault's active interval hatched red,
  a stretch without data left as a gap (hil.report.marks), never bridged by a line.
- `<stem>_tracking.png` (when the requests set a target): the tracked quantity and its
  target (a); for a set-point step a zoom on it, as the paper's Fig. 6(b), with the
  final error written in (b); measured minus target over time (c).
A suite summary gives the figures `hil.report.suite.plan` picks (its docstring says how),
and for an experiment of one case (FIXEWB Fig. 10-12, a model validation run) that
case's time series as `case_<name>_timeseries.png` (at most MAX_SINGLES).
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from hil.errors import InputError
from hil.report.marks import gapped
from hil.report.series import (
    RunData,
    Series,
    controller_display,
    final_segment,
    tracking_error,
)
from hil.report.suite import (
    SETPOINT,
    CaseInfo,
    Experiment,
    Overlay,
    Plan,
    family,
    metric_unit,
    short_key,
    unit_text,
)

INSTALL_HINT = "pip install 'brake-hil[plot]'"

STYLE = {"font.size": 9, "axes.grid": True, "grid.alpha": 0.35, "grid.linestyle": ":", "axes.spines.top": False,
         "axes.spines.right": False, "legend.fontsize": 8, "legend.framealpha": 0.85, "axes.titlesize": 10,
         "axes.titleweight": "bold", "lines.linewidth": 1.3, "savefig.dpi": 130, "figure.dpi": 100,
         "axes.formatter.useoffset": False}
FAULT_STYLE = {"facecolor": "none", "edgecolor": "tab:red", "hatch": "////", "linewidth": 0.0, "alpha": 0.55}
STATE_COLORS = {"APPLY": "#cfe3f7", "HOLD": "#d6efd0", "RELEASE": "#fde2c6", "FAULT": "#f6c4c4"}
CONTROLLER_COLORS = {"bangbang": "tab:blue", "np": "tab:orange", "smc": "tab:green", "cascade": "tab:purple",
                     "position": "tab:brown", "relay": "tab:gray"}
OTHER_COLORS = ("tab:red", "tab:cyan", "tab:olive", "tab:pink", "tab:gray", "tab:brown")
TARGET_STYLE = {"color": "black", "linestyle": "--", "linewidth": 1.1, "drawstyle": "steps-post"}
#: per actuator, the panels of a time-series figure (the tracked quantity goes first)
PANELS = {"fixewb": ("torque", "angle", "speed", "duty", "current", "force"),
          "iepb": ("angle", "speed", "duty", "current", "force")}
#: the panels of a controller overlay (the paper's Fig. 6-8: angle, speed, duty, force)
OVERLAY_PANELS = {"fixewb": ("torque", "angle", "speed", "duty", "force"), "iepb": ("angle", "speed", "duty", "force")}
#: the metric whose value a zoom panel writes in, per tracked quantity
FINAL_ERROR_METRIC = {"angle": "final_angle_error", "torque": "torque_steady_state_error"}
#: the metric a waveform's error panel writes in, per tracked quantity
WAVEFORM_ERROR_METRIC = {"torque": "torque_rms_error"}


#: at most this many time-series figures of single-case experiments per suite
MAX_SINGLES = 12


class PlottingUnavailable(InputError):
    """matplotlib (the `plot` extra) is not installed."""


def _mpl() -> tuple[Any, Any, Any]:
    """(matplotlib, Figure, FigureCanvasAgg), imported now; PlottingUnavailable without matplotlib."""
    try:
        import matplotlib
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ImportError as exc:
        raise PlottingUnavailable(f"the figures need matplotlib, which is not installed ({exc}); "
                                  f"install the plot extra: {INSTALL_HINT}") from None
    return matplotlib, Figure, FigureCanvasAgg


def require_matplotlib() -> None:
    _mpl()


def _new_figure(width: float, height: float) -> Any:
    matplotlib, Figure, FigureCanvasAgg = _mpl()
    with matplotlib.rc_context(STYLE):
        fig = Figure(figsize=(width, height), layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _draw(make: Callable[[], Any], path: Path) -> Path:
    """Build a figure under the report's style and write it."""
    matplotlib, _, _ = _mpl()
    with matplotlib.rc_context(STYLE):
        fig = make()
        fig.savefig(path, format="png")
    return path


def slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9.]+", "_", text).strip("_").lower() or "figure"


def axis_label(series: Series | None, name: str = "") -> str:
    label = (series.label if series is not None else name) or name
    unit = unit_text(series.unit) if series is not None else ""
    label = label[:1].upper() + label[1:]
    return f"{label} [{unit}]" if unit else label


def controller_color(name: str | None, index: int = 0) -> str:
    return CONTROLLER_COLORS.get(name or "", OTHER_COLORS[index % len(OTHER_COLORS)])


# -- pieces ------------------------------------------------------------------------------
def _shade_states(ax: Any, run: RunData) -> None:
    """The ECU's states shaded, and over them each injected fault's active interval hatched red."""
    for span in run.states:
        color = STATE_COLORS.get(span.state)
        if color:
            ax.axvspan(span.start, span.end, color=color, alpha=0.6, linewidth=0, zorder=0)
    for f in run.faults:
        ax.axvspan(f.start, f.end, zorder=0.5, gid=f"fault:{f.label}", **FAULT_STYLE)


def _line(ax: Any, s: Series, **kw: Any) -> Any:
    """A measured series as a line, broken where it has no data (hil.report.marks.gapped)."""
    return ax.plot(*gapped(s.t, s.y), **kw)


def _plain(fig: Any) -> Any:
    """Every axis labelled with its values as they are: no "+1.3692e4" offset (STYLE says so for the files; this
    holds for a figure made outside the style too)."""
    from matplotlib.ticker import ScalarFormatter

    for ax in fig.axes:
        for axis in (ax.xaxis, ax.yaxis):
            fmt = axis.get_major_formatter()
            if isinstance(fmt, ScalarFormatter):
                fmt.set_useOffset(False)
    return fig


def _state_legend(fig: Any, runs: Sequence[RunData]) -> None:
    from matplotlib.patches import Patch

    seen = []
    for run in runs:
        for span in run.states:
            if span.state in STATE_COLORS and span.state not in seen:
                seen.append(span.state)
    handles = [Patch(facecolor=STATE_COLORS[s], alpha=0.6, label=f"ECU {s.lower()}") for s in seen]
    faults = list(dict.fromkeys(f"fault: {f.label} {f.start:g}-{f.end:g} s" for run in runs for f in run.faults))
    handles += [Patch(label=text, **FAULT_STYLE) for text in faults]
    if handles:
        fig.legend(handles=handles, loc="outside lower right", ncols=min(len(handles), 4), frameon=False, fontsize=8)


def _data_end(run: RunData) -> float:
    ends = [float(s.t[-1]) for s in run.series.values() if len(s)]
    return max(ends) if ends else max(run.end_s, 1e-3)


def _panels(run: RunData, order: Sequence[str]) -> list[str]:
    tracked = run.tracked
    panels = [q for q in order if q in run.series]
    if tracked in panels:
        panels.remove(tracked)
        panels.insert(0, tracked)
    return panels


def _title(run: RunData) -> str:
    return f"{run.profile} — {controller_display(run.controller)} — {run.outcome}"


def _subtitle(run: RunData) -> str:
    parts = []
    if run.mode:
        parts.append(run.mode)
    seed = run.metadata.get("seed")
    if seed:
        parts.append(f"seed {seed}")
    overrides = run.metadata.get("overrides")
    if overrides and overrides != "[]":
        parts.append(f"--set {overrides}")
    if not run.complete:
        parts.append("recovered log (not finished): what could be read")
    return ", ".join(parts)


def _degrees_axis(ax: Any, series: Series | None) -> None:
    """A right-hand axis in degrees beside one in rad (the FIXEWB paper gives the drive-shaft angle in deg),
    named like the left one."""
    sec = ax.secondary_yaxis("right", functions=(np.degrees, np.radians))
    sec.set_ylabel(f"{series.label if series is not None else 'angle'} [deg]")


def _plot_target(ax: Any, run: RunData, q: str, label: str | None = None) -> None:
    """The target of quantity q, dashed black ("demand" for a torque, as the FIXEWB paper says)."""
    target = run.targets.get(q)
    if target is not None:
        ax.plot(target.t, target.y, label=label or ("demand" if q == "torque" else "target"), **TARGET_STYLE)


def _zoom_window(measured: Series, target: Series) -> tuple[float, float, float, float, float] | None:
    """(x0, x1, y0, y1, set-point) of the zoom on the final set-point step, or None (no step to zoom on).

    As the paper's Fig. 6(b): from shortly before the measured value comes within 5 % of the
    set-point to a while after it stops moving; y over that stretch and the set-point.
    """
    seg = final_segment(target)
    if seg is None:
        return None
    value, start, end = seg
    defined = target.t[np.isfinite(target.y)]
    span = float(defined[-1] - defined[0]) if defined.size > 1 else 0.0
    if value == 0.0 or end - start < 0.1 or end - start < 0.25 * span:
        return None  # no set-point, or a waveform: nothing to zoom on
    ok = (measured.t >= start) & np.isfinite(measured.y)
    if not ok.any():
        return None
    t, y = measured.t[ok], measured.y[ok]
    near = np.flatnonzero(np.abs(y - value) <= 0.05 * abs(value))
    if near.size == 0:
        return None  # never came near: (a) shows it
    t_in = float(t[near[0]])
    t_end = max(float(t[-1]), end)
    tail = y[-max(1, len(y) // 10):]  # the last tenth: where it came to rest
    band = max(0.002 * abs(value), 3.0 * float(np.std(tail)))  # sensor noise is not motion
    moving = np.flatnonzero(np.abs(y[near[0]:] - float(np.median(tail))) > band)
    t_still = float(t[near[0] + moving[-1]]) if moving.size else t_in
    w = max(t_still - t_in, 0.1 * (t_end - start), 1e-3)
    x0, x1 = max(start, t_in - 0.25 * w), min(t_end, t_still + 0.75 * w)
    window = (t >= t_in) & (t <= x1)
    lo, hi = min(float(y[window].min()), value), max(float(y[window].max()), value)
    pad = max(0.08 * (hi - lo), 0.002 * abs(value))
    return x0, x1, lo - pad, hi + pad, value


def _final_error_text(run: RunData, q: str, metrics: dict[str, str] = FINAL_ERROR_METRIC) -> str | None:
    name = metrics.get(q)
    if name is None:
        return None
    value, unit = run.metric(name)
    if value is None:
        return None
    return f"{name} = {value:+.3g} {unit_text(unit)}".rstrip()


# -- a run ---------------------------------------------------------------------------------
def run_figures(run: RunData, out_dir: Path) -> list[Path]:
    """The figures of one run log (module docstring); returns the PNGs written."""
    _mpl()
    out_dir.mkdir(parents=True, exist_ok=True)
    stem = run.path.stem
    written = []
    if run.series:
        written.append(_draw(lambda: timeseries_figure(run), out_dir / f"{stem}_timeseries.png"))
    tracked = run.tracked
    if tracked is not None and tracked in run.series:
        written.append(_draw(lambda: tracking_figure(run, tracked), out_dir / f"{stem}_tracking.png"))
    return written


def timeseries_figure(run: RunData) -> Any:
    panels = _panels(run, PANELS.get(run.actuator, PANELS["iepb"]))
    fig = _new_figure(8.0, 1.2 + 1.65 * len(panels))
    axes = fig.subplots(len(panels), 1, sharex=True, squeeze=False)[:, 0]
    end = _data_end(run)
    for ax, q in zip(axes, panels):
        s = run.series[q]
        _shade_states(ax, run)
        _line(ax, s, color="tab:blue", label=s.label)
        if q in run.targets:
            _plot_target(ax, run, q)
            ax.legend(loc="best")
        ax.set_ylabel(axis_label(s))
        ax.set_xlim(0.0, end)
        if q == "angle" and run.actuator == "fixewb" and s.unit == "rad":
            _degrees_axis(ax, s)
    axes[-1].set_xlabel("Time since run start [s]")
    fig.suptitle(f"{_title(run)}\n{_subtitle(run)}" if _subtitle(run) else _title(run))
    _state_legend(fig, [run])
    return _plain(fig)


def tracking_figure(run: RunData, q: str) -> Any:
    """(a) the tracked quantity and its target; (b) a zoom on a set-point step with the final
    error written in, or, for a waveform demand, measured minus target over time."""
    measured, target = run.series[q], run.targets[q]
    zoom = _zoom_window(measured, target)
    fig = _new_figure(8.0, 5.8)
    axes = fig.subplots(2, 1, squeeze=False)[:, 0]
    end = _data_end(run)
    ax = axes[0]
    _shade_states(ax, run)
    _line(ax, measured, color="tab:blue", label=measured.label)
    _plot_target(ax, run, q)
    ax.set_xlim(0.0, end)
    ax.set_ylabel(axis_label(measured))
    ax.set_title(f"(a) {measured.label} and its target", loc="left")
    ax.legend(loc="best")
    ax = axes[1]
    _shade_states(ax, run)
    if zoom:
        x0, x1, y0, y1, value = zoom
        _line(ax, measured, color="tab:blue", label=measured.label)
        _plot_target(ax, run, q, label=f"{'demand' if q == 'torque' else 'target'} {value:g} "
                                       f"{unit_text(measured.unit)}".rstrip())
        ax.set_xlim(x0, x1)
        ax.set_ylim(y0, y1)
        ax.set_ylabel(axis_label(measured))
        ax.set_title("(b) zoom on the set-point", loc="left")
        ax.legend(loc="best", title=_final_error_text(run, q))
    else:
        err = tracking_error(measured, target)
        ax.axhline(0.0, color="0.4", linewidth=0.8)
        _line(ax, err, color="tab:red", label=f"{measured.label} − target")
        ax.set_xlim(0.0, end)
        ax.set_ylabel(f"Error [{unit_text(measured.unit)}]" if measured.unit else "Error")
        ax.set_title("(b) tracking error (positive: beyond the target)", loc="left")
        ax.legend(loc="best", title=_final_error_text(run, q, WAVEFORM_ERROR_METRIC))
    ax.set_xlabel("Time since run start [s]")
    fig.suptitle(_title(run))
    _state_legend(fig, [run])
    return _plain(fig)


# -- a suite ---------------------------------------------------------------------------------
def suite_figures(plan: Plan, title: str, out_dir: Path, load_series: Callable[[CaseInfo], RunData | None],
                  ) -> list[Path]:
    """The figures the plan picks (hil.report.suite), per experiment; load_series(info) reads a
    case's log with its series. Where several experiments have figures, their files and titles
    start with the experiment's label."""
    _mpl()
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    several = sum(1 for e in plan.experiments if e.has_figures) > 1
    n = singles = 0
    for e in plan.experiments:
        head = f"{slug(e.label)}_" if several else ""
        e_title = f"{title} {e.label}" if several else title  # as the overlays' titles (suite.plan)
        for key, metric in e.error_figures:
            name = f"{head}{metric}_vs_{slug(short_key(key) if key != SETPOINT else 'set-point')}.png"
            written.append(_draw(lambda k=key, m=metric: error_figure(e, e_title, k, m), out_dir / name))
        if e.bar_metrics and len(bar_cases(e)) > 1:
            written.append(_draw(lambda: bars_figure(e, e_title), out_dir / f"{head}step_metrics.png"))
        if len(e.infos) == 1 and e.infos[0].run is not None and singles < MAX_SINGLES:
            run = load_series(e.infos[0])  # an experiment of one case: its own time series
            if run is not None and run.series:
                singles += 1
                written.append(_draw(lambda r=run: timeseries_figure(r),
                                     out_dir / f"case_{slug(e.infos[0].case.name)}_timeseries.png"))
        for overlay in e.overlays:
            runs = []
            for info in overlay.cases:
                run = load_series(info)
                if run is not None and run.series:
                    runs.append((info, run))
            if len(runs) < 2:
                plan.notes.append(f"overlay '{overlay.title}': fewer than two logs readable; not drawn")
                continue
            n += 1
            name = f"overlay_{n:02d}_{slug(overlay.title)}.png"
            make = (lambda o=overlay, r=runs: controllers_overlay(o, r)) if overlay.kind == "controllers" else \
                (lambda o=overlay, r=runs: family_overlay(o, r))
            written.append(_draw(make, out_dir / name))
    return written


def _line_key(plan: Experiment, info: CaseInfo, x_key: str) -> str:
    cond = plan.condition(info, without=(x_key,))
    label = controller_display(info.controller)
    return f"{label}, {cond}" if cond else label


def error_figure(plan: Experiment, title: str, x_key: str, metric: str) -> Any:
    """metric vs the swept parameter, a line per controller (and other condition); replicates as mean and range."""
    lines: dict[str, dict[float, list[float]]] = {}
    ctrl: dict[str, str | None] = {}
    for info in plan.infos:
        x, y = plan.x_value(info, x_key), info.case.metric(metric)
        if x is None or y is None:
            continue
        key = _line_key(plan, info, x_key)
        ctrl.setdefault(key, info.controller)
        lines.setdefault(key, {}).setdefault(x, []).append(y)
    fig = _new_figure(7.0, 4.4)
    ax = fig.subplots()
    ax.axhline(0.0, color="0.4", linewidth=0.8)
    markers = "osD^v<>p"
    for n, (key, points) in enumerate(lines.items()):
        xs = sorted(points)
        ys = [float(np.mean(points[x])) for x in xs]
        color = controller_color(ctrl[key], n) if list(ctrl.values()).count(ctrl[key]) == 1 else None
        line = ax.plot(xs, ys, marker=markers[n % len(markers)], label=key, color=color)[0]
        spread = [(x, min(points[x]), max(points[x])) for x in xs if len(points[x]) > 1]
        if spread:
            ax.vlines([s[0] for s in spread], [s[1] for s in spread], [s[2] for s in spread], color=line.get_color(),
                      linewidth=2.5, alpha=0.4)
    x_unit = unit_text(plan.x_unit(x_key))
    x_name = "set-point" if x_key == SETPOINT else short_key(x_key)
    ax.set_xlabel(f"{x_name[:1].upper() + x_name[1:]}" + (f" [{x_unit}]" if x_unit else ""))
    y_unit = unit_text(metric_unit(plan.infos, metric))
    ax.set_ylabel(metric.replace("_", " ").capitalize() + (f" [{y_unit}]" if y_unit else ""))
    ax.set_title(f"{title}: {metric.replace('_', ' ')} vs {x_name}")
    ax.legend(loc="best")
    return _plain(fig)


def bar_cases(plan: Experiment) -> list[CaseInfo]:
    """The cases with at least one of the bar metrics (a sine case, or a case that did not run, has none)."""
    return [i for i in plan.infos if any(i.case.metric(m) is not None for m in plan.bar_metrics)]


def bar_group(plan: Experiment, info: CaseInfo) -> str:
    """A case's group of bars: its condition; its name where the cases come from different profile
    families (a step and a square of the same amplitude are not one condition)."""
    if len({family(i.case.profile_name) for i in bar_cases(plan)}) > 1:
        return info.case.name
    return plan.condition(info) or info.case.name


def bar_values(plan: Experiment, metric: str) -> tuple[list[str], list[str | None], dict[tuple[str, str | None], list[float]]]:
    """(groups, controllers, {(group, controller): values}) of a step metric; a group is a case's
    condition (its case name if it has none), values of cases in the same group and controller are
    replicates (seeds, repeated cases)."""
    groups: list[str] = []
    ctrls: list[str | None] = []
    values: dict[tuple[str, str | None], list[float]] = {}
    for info in bar_cases(plan):
        g = bar_group(plan, info)
        if g not in groups:
            groups.append(g)
        if info.controller not in ctrls:
            ctrls.append(info.controller)
        v = info.case.metric(metric)
        if v is not None:
            values.setdefault((g, info.controller), []).append(v)
    return groups, ctrls, values


def bars_figure(plan: Experiment, title: str) -> Any:
    """A panel per step metric: a group of bars per case condition, one bar per controller
    (replicates: their mean, with a min-max bar); "n/a" where a case has no value (never settled)."""
    metrics = plan.bar_metrics
    ncols = 1 if len(metrics) == 1 else 2
    nrows = math.ceil(len(metrics) / ncols)
    groups, ctrls, _ = bar_values(plan, metrics[0])
    width = max(7.0, min(16.0, 0.45 * len(groups) * max(1, len(ctrls)) * ncols + 2))
    fig = _new_figure(width, 0.8 + 3.0 * nrows)
    axes = fig.subplots(nrows, ncols, squeeze=False).ravel()
    bar_w = 0.8 / max(1, len(ctrls))
    long_labels = max(len(g) for g in groups) > 10 or len(groups) > 6
    any_failed = False
    for ax, metric in zip(axes, metrics):
        groups, ctrls, values = bar_values(plan, metric)
        failed = {(bar_group(plan, i), i.controller) for i in bar_cases(plan)
                  if any(str(vd.get("metric")) == metric and vd.get("passed") is False for vd in i.case.verdicts)}
        any_failed = any_failed or bool(failed)
        for j, c in enumerate(ctrls):
            xs, ys, lo, hi, edge, missing = [], [], [], [], [], []
            for gi, g in enumerate(groups):
                x = gi + (j - (len(ctrls) - 1) / 2) * bar_w
                vals = values.get((g, c))
                if not vals:
                    if any(bar_group(plan, i) == g and i.controller == c for i in bar_cases(plan)):
                        missing.append(x)
                    continue
                xs.append(x)
                ys.append(float(np.mean(vals)))
                lo.append(ys[-1] - min(vals))
                hi.append(max(vals) - ys[-1])
                edge.append("red" if (g, c) in failed else "none")
            color = controller_color(c, j)
            if xs:
                spread = any(lo) or any(hi)
                bars = ax.bar(xs, ys, width=bar_w * 0.92, color=color, label=controller_display(c), edgecolor=edge,
                              linewidth=1.5, yerr=[lo, hi] if spread else None, capsize=3 if spread else 0)
                ax.bar_label(bars, fmt="%.3g", fontsize=7, padding=1)
            for x in missing:
                ax.text(x, 0, "n/a", ha="center", va="bottom", fontsize=7, color=color)
        unit = unit_text(metric_unit(plan.infos, metric))
        every = [v for vals in values.values() for v in vals]
        if every and all(v == every[0] for v in every):  # no bar to compare: say so, on a readable axis
            half = max(0.1 * abs(every[0]), 1.0)
            ax.set_ylim(min(0.0, every[0]) - 0.1 * half, max(0.0, every[0]) + half)
            ax.text(0.5, 0.6, f"all {len(every)} cases: {every[0]:g}" + (f" {unit}" if unit else ""),
                    transform=ax.transAxes, ha="center", fontsize=9, fontweight="bold", gid="all-alike")
        ax.set_ylabel(metric.replace("_", " ").capitalize() + (f" [{unit}]" if unit else ""))
        ax.set_xticks(range(len(groups)), groups, rotation=30 if long_labels else 0,
                      ha="right" if long_labels else "center", fontsize=8)
        ax.set_xlim(-0.6, len(groups) - 0.4)
        if not (every and all(v == every[0] for v in every)):
            ax.margins(y=0.15)
        ax.grid(axis="x", visible=False)
    for ax in axes[len(metrics):]:
        ax.set_visible(False)
    handles = {h.get_label(): h for ax in axes for h in ax.get_legend_handles_labels()[0]}
    if handles:  # which colour is which controller, also where there is one
        fig.legend(handles=list(handles.values()), loc="outside upper right", ncols=min(len(handles), 6),
                   frameon=False, title="controller")
    fig.suptitle(f"{title}: step response metrics by case" + (" (red edge: verdict failed)" if any_failed else ""))
    return _plain(fig)


def controllers_overlay(overlay: Overlay, runs: Sequence[tuple[CaseInfo, RunData]]) -> Any:
    """The cases' time series on shared axes, one line per controller (the paper's Fig. 6-8)."""
    first = runs[0][1]
    order = OVERLAY_PANELS.get(first.actuator, OVERLAY_PANELS["iepb"])
    panels = [q for q in _panels(first, order) if any(q in r.series for _, r in runs)]
    tracked = first.tracked
    zoom = None
    if tracked in panels and tracked in first.targets:
        windows = [_zoom_window(r.series[tracked], r.targets[tracked]) for _, r in runs
                   if tracked in r.series and tracked in r.targets]
        windows = [w for w in windows if w is not None]
        if windows:
            zoom = (min(w[0] for w in windows), max(w[1] for w in windows), min(w[2] for w in windows),
                    max(w[3] for w in windows), windows[0][4])
    rows = len(panels) + (1 if zoom else 0)
    fig = _new_figure(8.0, 1.2 + 1.85 * rows)
    axes = list(fig.subplots(rows, 1, squeeze=False)[:, 0])
    end = max(_data_end(r) for _, r in runs)
    slots = list(panels)
    if zoom:
        slots.insert(1, "zoom")
    letters = "abcdefghij"
    for n, (ax, q) in enumerate(zip(axes, slots)):
        quantity = tracked if q == "zoom" else q
        unit_series = None
        for j, (info, run) in enumerate(runs):
            s = run.series.get(quantity)
            if s is None:
                continue
            unit_series = unit_series or s
            _line(ax, s, color=controller_color(info.controller, j), label=info.label)
        if quantity in first.targets:
            _plot_target(ax, first, quantity)
        if q == "zoom":
            ax.set_xlim(zoom[0], zoom[1])
            ax.set_ylim(zoom[2], zoom[3])
            ax.set_title(f"({letters[n]}) zoom on the set-point", loc="left")
        else:
            ax.set_xlim(0.0, end)
            ax.set_title(f"({letters[n]}) {unit_series.label if unit_series else q}", loc="left")
        ax.set_ylabel(axis_label(unit_series, q))
        if quantity == "angle" and first.actuator == "fixewb" and unit_series is not None and unit_series.unit == "rad":
            _degrees_axis(ax, unit_series)
        if n == 0 or q == "zoom":
            ax.legend(loc="best", ncols=2 if len(runs) > 3 else 1)
    axes[-1].set_xlabel("Time since run start [s]")
    fig.suptitle(f"{overlay.title}: " + ", ".join(i.label for i, _ in runs))
    return _plain(fig)


def family_overlay(overlay: Overlay, runs: Sequence[tuple[CaseInfo, RunData]]) -> Any:
    """A panel per case, the tracked quantity against its target (the paper's Fig. 14 a-c)."""
    fig = _new_figure(8.0, 0.8 + 2.3 * len(runs))
    axes = fig.subplots(len(runs), 1, squeeze=False)[:, 0]
    letters = "abcdefghijklmnop"
    for n, (ax, (info, run)) in enumerate(zip(axes, runs)):
        q = run.tracked or ("torque" if "torque" in run.series else "angle")
        s = run.series.get(q)
        if s is None:
            ax.set_visible(False)
            continue
        _shade_states(ax, run)
        _line(ax, s, color="tab:blue", label=s.label)
        _plot_target(ax, run, q)
        ax.set_xlim(0.0, _data_end(run))
        ax.set_ylabel(axis_label(s))
        sp = f"{info.setpoint:g} {unit_text(info.setpoint_unit)}".rstrip() if info.setpoint is not None else ""
        ax.set_title(f"{letters[n % len(letters)]}) {sp or info.case.name}  ({info.case.name}, {info.case.outcome})",
                     loc="left")
        ax.legend(loc="best")
    axes[-1].set_xlabel("Time since run start [s]")
    fig.suptitle(overlay.title)
    _state_legend(fig, [r for _, r in runs])
    return _plain(fig)


__all__ = ["run_figures", "suite_figures", "timeseries_figure", "tracking_figure", "error_figure", "bars_figure",
           "controllers_overlay", "family_overlay", "PlottingUnavailable", "require_matplotlib", "INSTALL_HINT"]
