"""The report's figures say what the data does not: gaps stay gaps, faults are marked, every case of a suite is
drawn, a metric that never varies is said to, and axes show their values as they are. The assertions are on
the figure objects (lines' data, patches, legends, texts), from real lockstep logs of shipped profiles."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from hil.report import series as rs
from hil.report.figures import bars_figure, family_overlay, timeseries_figure, tracking_figure
from hil.report.marks import FaultSpan, fault_spans, gapped
from hil.report.montecarlo import Judged, distribution_figure, scatter_figure, view
from hil.report.suite import plan
from hil.report.summary import parse_summary
from tests.hilrun import hil

ROOT = Path(__file__).resolve().parents[1]
PROFILES = ROOT / "bench_profiles"


def _run(tmp_path_factory, profile: str, *flags: str) -> Path:
    log = tmp_path_factory.mktemp("marks") / f"{profile}.mcap"
    res = hil("run", str(PROFILES / f"{profile}.toml"), "--lockstep", "--log", str(log), "--no-live", *flags,
              cwd=ROOT, timeout=120)
    assert res.returncode in (0, 1), res.stdout + res.stderr
    return log


@pytest.fixture(scope="module")
def fault_run(tmp_path_factory):
    """The sensor frames stopped from 0.3 to 0.4 s under the SMC (the ECU goes to FAULT)."""
    return rs.load_run(_run(tmp_path_factory, "fault_frames_stop_sensors"))


@pytest.fixture(scope="module")
def smc_log(tmp_path_factory):
    return _run(tmp_path_factory, "iepb_smc_492")


# -- gaps and faults ---------------------------------------------------------------------------------
def test_gapped_breaks_a_line_where_samples_stop_and_nowhere_else():
    t = np.r_[np.arange(0.0, 0.3, 1e-3), np.arange(0.4, 0.5, 1e-3)]
    tg, yg = gapped(t, np.ones_like(t))
    assert np.isnan(yg).sum() == 1 and 0.299 < tg[np.isnan(yg)][0] < 0.4
    steady = np.arange(0.0, 1.0, 1e-3)
    assert np.array_equal(gapped(steady, steady)[1], steady)


def test_fault_spans_from_their_events():
    events = [(0.3, {"kind": "fault", "fault": "stop", "target": "sensors", "index": 0, "start": 0.3, "stop": 0.4}),
              (0.4, {"kind": "fault_end", "index": 0}),
              (0.5, {"kind": "fault", "fault": "friction_step", "target": "plant", "index": 1, "start": 0.5,
                     "stop": None})]
    assert fault_spans(events, 1.6) == [FaultSpan("stop of sensors", 0.3, 0.4),
                                        FaultSpan("friction_step of plant", 0.5, 1.6)]


def test_a_fault_runs_stopped_sensors_are_a_gap_and_the_fault_is_marked(fault_run):
    assert fault_run.faults == [FaultSpan("stop of sensors", 0.3, 0.4)]
    fig = timeseries_figure(fault_run)
    angle_ax = fig.axes[0]
    line = next(ln for ln in angle_ax.lines if ln.get_label() == "motor angle")
    t, y = np.asarray(line.get_xdata()), np.asarray(line.get_ydata())
    assert np.isnan(y).any()  # broken, not drawn across the stop
    inside = (t > 0.305) & (t < 0.395)
    assert not np.isfinite(y[inside]).any()
    hatched = [p for p in angle_ax.patches if (p.get_gid() or "").startswith("fault:")]
    assert len(hatched) == 1 and hatched[0].get_hatch()
    x0, x1 = hatched[0].get_x(), hatched[0].get_x() + hatched[0].get_width()
    assert (x0, x1) == pytest.approx((0.3, 0.4))
    labels = [t.get_text() for legend in fig.legends for t in legend.get_texts()]
    assert "fault: stop of sensors 0.3-0.4 s" in labels
    tracking = tracking_figure(fault_run, "angle")
    assert any((p.get_gid() or "").startswith("fault:") for p in tracking.axes[0].patches)


def test_the_fixewb_shaft_panel_names_its_degrees_axis(tmp_path_factory):
    run = rs.load_run(_run(tmp_path_factory, "fixewb_step_400", "--set", "duration=1.5"))
    fig = timeseries_figure(run)
    shaft = next(ax for ax in fig.axes if ax.get_ylabel().startswith("Drive-shaft angle"))
    (sec,) = shaft.child_axes
    assert sec.get_ylabel() == "drive-shaft angle [deg]"


# -- suites --------------------------------------------------------------------------------------------
def _summary(suite: str, cases: list[dict]):
    return parse_summary({"suite": suite, "suite_path": f"suites/{suite}.toml", "mode": "lockstep",
                          "started": "2026-12-25T00:00:00+00:00", "wall_s": 1.0, "interrupted": False,
                          "cases": cases}, ROOT / "summary.json")


def _case(name: str, params: dict, log: Path, metrics: dict, outcome: str = "PASS") -> dict:
    return {"name": name, "profile": "bench_profiles/iepb_smc_492.toml", "profile_name": "iepb_smc_492",
            "actuator": "iepb", "params": params, "overrides": [], "outcome": outcome, "exit_code": 0,
            "error": None, "log": str(log), "wall_s": 1.0, "metrics": metrics,
            "units": {"overshoot": "rad", "settling_time": "s", "final_angle_error": "rad", "rise_time": "s"},
            "verdicts": []}


def test_every_case_of_a_grid_over_target_and_friction_is_in_an_overlay(smc_log):
    """suites/example.toml's grid: SMC at 300 and 492 rad x screw friction 0.25 and 0.4."""
    cases = [_case(f"smc-{t}-{f}", {"request.target": t, "plant.screw_friction": f}, smc_log,
                   {"final_angle_error": -0.01, "overshoot": 0.0, "settling_time": 0.3 + f})
             for t in (300, 492) for f in (0.25, 0.4)]
    summary = _summary("example", cases)
    p = plan(summary, lambda case: rs.load_run(case.log, series=False))
    drawn = [i.case.name for o in p.overlays for i in o.cases]
    assert sorted(drawn) == sorted(c["name"] for c in cases)
    assert [o.title for o in p.overlays] == ["example, SMC, screw friction=0.25", "example, SMC, screw friction=0.4"]
    run = rs.load_run(smc_log)
    fig = family_overlay(p.overlays[1], [(i, run) for i in p.overlays[1].cases])
    assert fig.get_suptitle() == "example, SMC, screw friction=0.4"


def test_step_metrics_have_a_legend_with_one_controller_and_say_when_a_metric_never_varies(smc_log):
    cases = [_case(f"smc-{t}", {"request.target": t}, smc_log,
                   {"final_angle_error": -0.01, "overshoot": 0.0, "rise_time": t / 1500, "settling_time": t / 1000})
             for t in (300, 492)]
    summary = _summary("example", cases)
    p = plan(summary, lambda case: rs.load_run(case.log, series=False))
    (e,) = p.experiments
    assert e.bar_metrics == ["overshoot", "rise_time", "settling_time"]
    fig = bars_figure(e, "example")
    assert [ax.get_ylabel() for ax in fig.axes if ax.get_visible()] == ["Overshoot [rad]", "Rise time [s]",
                                                                        "Settling time [s]"]
    labels = [t.get_text() for legend in fig.legends for t in legend.get_texts()]
    assert labels == ["SMC"]
    overshoot = next(ax for ax in fig.axes if ax.get_ylabel().startswith("Overshoot"))
    assert [t.get_text() for t in overshoot.texts if t.get_gid() == "all-alike"] == ["all 2 cases: 0 rad"]
    assert overshoot.get_ylim()[1] - overshoot.get_ylim()[0] >= 1.0  # not a sliver around 0


# -- Monte Carlo -----------------------------------------------------------------------------------------
def _mc_cases(values: list[float], metric: str, volts: list[float]):
    cases = [{"name": f"mc-{k}", "profile": "p.toml", "profile_name": "iepb_smc_492", "actuator": "iepb",
              "params": {"plant.supply_voltage": f"{v} V"}, "overrides": [], "group": "mc", "outcome": "PASS",
              "exit_code": 0, "error": None, "log": None, "wall_s": 1.0, "metrics": {metric: x},
              "units": {metric: "1" if metric == "ecu_faults" else "N"},
              "verdicts": [{"metric": metric, "max": 0 if metric == "ecu_faults" else 2e4, "passed": True}]}
             for k, (x, v) in enumerate(zip(values, volts))]
    return _summary("mc", cases).cases


def test_a_metric_every_case_has_the_same_value_of_is_said_so_on_a_readable_axis():
    cases = _mc_cases([0.0] * 6, "ecu_faults", [10.0, 11, 12, 13, 14, 12.5])
    j = Judged("ecu_faults", None, 0.0, "1")
    fig = distribution_figure("mc", {}, cases, j)
    for ax in fig.axes:
        lo, hi = ax.get_xlim()
        assert hi - lo >= 1.0  # was +-0.008
        assert [t.get_text() for t in ax.texts if t.get_gid() == "all-alike"] == ["all 6 cases: ecu_faults = 0"]
    scatter = scatter_figure("mc", cases, j, "plant.supply_voltage", "V")
    lo, hi = scatter.axes[0].get_ylim()
    assert hi - lo >= 1.0
    assert view([5.0, 5.0], Judged("x", None, None, "N")) == pytest.approx((4.42, 5.58))


def test_axes_show_absolute_values_not_an_offset():
    forces = [13692.0, 13692.1, 13692.3, 13692.6]
    cases = _mc_cases(forces, "final_force", [10.0, 11.0, 12.0, 13.0])
    fig = scatter_figure("mc", cases, Judged("final_force", None, 2e4, "N"), "plant.supply_voltage", "V")
    ax = fig.axes[0]
    fig.canvas.draw()
    assert ax.yaxis.get_major_formatter().get_offset() == ""
    ticks = [float(t.get_text().replace("−", "-")) for t in ax.get_yticklabels() if t.get_text()]
    assert ticks and all(math.isclose(round(v), 13692, abs_tol=1) for v in ticks)
