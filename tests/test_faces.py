"""One verdict, one face (issue 21, items 4, 5, 9 and 12): `hil run`'s table, `hil report`, `hil info`, the
suite tables and JUnit write a value, its unit and its limits the same way (hil.format).

The fast tests render the real tables from made-up figures judged by the real verdicts of shipped
profiles; the slow ones run lockstep profiles and a suite and read their logs back with the CLI.
"""

from __future__ import annotations

import math
import re
import sys
from pathlib import Path

import pytest
from rich.console import Console

import hil.interrupts
from hil.bench import runner
from hil.bench.junit import junit_tree
from hil.bench.outcome import RunResult, metric_entries, verdict_record
from hil.bench.suite import CaseResult, SuiteResult, load_suite, summary_dict, write_summary
from hil.bench.suite_table import summary_table
from hil.bench.verdicts import evaluate
from hil.cli.main import main
from hil.measures import unit_of
from hil.profile import load_profile
from hil.report.suite import plan
from hil.report.summary import load_summary
from hil.report.tables import suite_table
from hil.run_table import run_table

ROOT = Path(__file__).resolve().parents[1]
STOP_SENSORS = ROOT / "bench_profiles" / "fault_frames_stop_sensors.toml"
SMC = ROOT / "bench_profiles" / "iepb_smc_492.toml"
LABELS = {"ecu_fault_code": {1: "SENSOR_TIMEOUT", 2: "FORCE_TIMEOUT"}}
C1100_87 = 0x510087
#: a real-time run of fault_frames_stop_sensors as the issue's user saw it (their figures)
FIGURES = {"ecu_fault_code": 1.0, "motor_off_time": 0.02054, "fault_reaction_time": 0.02854,
           "dtcs": [C1100_87], "settling_time": math.nan, "final_angle_error": -231.3, "ecu_faults": 0.0,
           "frames_total": 34330.0, "plant_loop_late_p50_s": 3e-6, "plant_loop_cpu_s": 0.41,
           "plant_jitter_p99": 7.4e-5, "bus_load": 0.3421, "time_to_contact": 0.00728958}


def row(text: str, name: str) -> list[str]:
    """The cells of the table row of `name` (the first)."""
    for line in text.splitlines():
        cells = [c.strip() for c in line.split("│")]
        if len(cells) > 2 and cells[1] == name:
            return cells[1:-1]
    raise AssertionError(f"no row {name!r} in\n{text}")


def judged(profile: Path = STOP_SENSORS, figures: dict | None = None, aborted: bool = False) -> RunResult:
    p = load_profile(profile)
    res = RunResult(outcome="", exit_code=0, log_path=Path("run.mcap"), metrics=dict(figures or FIGURES))
    res.verdicts = evaluate(p.verdicts, res.metrics, LABELS)
    res.decide("interrupted (Ctrl-C)" if aborted else None, aborted)
    return res


def printed(res: RunResult, profile: Path = STOP_SENSORS, width: int = 100, styles: bool = False) -> str:
    console = Console(width=width, record=True, color_system="standard" if styles else None, force_terminal=styles)
    runner.print_result(console, load_profile(profile), res)
    return console.export_text(styles=styles)


# ------------------------------------------------------------------ hil run's table

def test_the_run_table_writes_values_and_limits_with_their_units():
    out = printed(judged())
    assert row(out, "motor_off_time") == ["motor_off_time", "20.54 ms", "<= 25 ms", "PASS"]  # was 0.02054 s | <= 0.025
    assert row(out, "ecu_fault_code")[1:3] == ["1 (SENSOR_TIMEOUT)", "= SENSOR_TIMEOUT"]
    assert row(out, "dtcs")[1:3] == ["C1100-87", "includes C1100-87"]
    assert row(out, "ecu_faults")[1] == "0"  # was "0 1"
    assert row(out, "frames_total")[1] == "34330"  # was "3.433e+04 1"
    assert row(out, "plant_loop_late_p50_s")[1] == "3 µs"  # was "0.003 ms"
    assert row(out, "settling_time")[1] == "—"  # was "nan s"
    assert row(out, "time_to_contact")[1] == "7.29 ms"  # was "0.00729 s"
    assert row(out, "bus_load")[1] == "34.21 %"


def test_the_run_table_shows_the_verdicts_first_and_the_benchs_figures_last_and_dimmed():
    out = printed(judged())
    names = [c[1] for c in (line.split("│") for line in out.splitlines()) if len(c) > 2]
    names = [n.strip() for n in names]
    verdicts = ["ecu_fault_code", "motor_off_time", "fault_reaction_time", "dtcs"]
    assert names[:4] == verdicts
    bench = [n for n in names if n in ("bus_load", "frames_total", "plant_jitter_p99", "plant_loop_cpu_s",
                                       "plant_loop_late_p50_s")]
    assert names[-len(bench):] == bench == sorted(bench) and len(bench) == 5
    assert names.index("final_angle_error") < names.index("bus_load")
    styled = printed(judged(), styles=True)
    dim = "\x1b[2m"
    assert all(dim in line for line in styled.splitlines() if re.search(r"frames_total|plant_loop_cpu_s", line))
    assert not any(dim in line for line in styled.splitlines() if "motor_off_time" in line)
    assert "the bench's own figures" in out


def test_an_aborted_run_judges_nothing():
    res = judged(aborted=True)
    assert res.outcome == "ABORTED" and all(v.passed for v in res.verdicts if v.metric != "dtcs")
    out = printed(res)
    for name in ("ecu_fault_code", "motor_off_time", "fault_reaction_time", "dtcs"):
        assert row(out, name)[3] == "not judged", out  # was PASS beside each (dtcs: FAIL)
    assert "PASS" not in out.split("ABORTED", 1)[1]


def test_the_run_table_and_the_log_record_give_one_table():
    """hil report and hil info render the log's record; hil run its result: the same rows."""
    res = judged()
    record = verdict_record(res, "fault_frames_stop_sensors", {}, [])
    console = Console(width=100, record=True, color_system=None)
    console.print(run_table(record, "x"))
    from_log = console.export_text()
    from_run = printed(res)
    for name in ("ecu_fault_code", "motor_off_time", "dtcs", "frames_total", "settling_time"):
        assert row(from_log, name) == row(from_run, name)
    assert metric_entries(res)  # (the same entries the log holds)


# ------------------------------------------------------------------ the suite tables

def _results(suite_path: Path, figures) -> SuiteResult:
    suite = load_suite(suite_path)
    rs = []
    for n, case in enumerate(suite.cases):
        metrics = figures(n, case)
        p = load_profile(case.profile, case.overrides)
        verdicts = [v.as_dict() for v in evaluate(p.verdicts, metrics, LABELS)]
        outcome = "PASS" if all(v["passed"] for v in verdicts) else "FAIL"
        rs.append(CaseResult(case, outcome, 0 if outcome == "PASS" else 1, None, None, 0.9, metrics,
                             {m: unit_of(m) for m in metrics}, verdicts))
    return SuiteResult(suite, rs, "2026-01-01T00:00:00+00:00", 5.0, False, Path("out"), Path("out/summary.json"),
                       Path("out/summary.csv"))


def _apply(n: int, case) -> dict[str, float]:
    volts = case.params.get("plant.supply_voltage")
    return {"final_angle_error": -0.015 + 0.001 * n, "final_force": 13692.1 + 0.1 * n, "force_hold_drift": 0.0,
            "ecu_faults": 0.0, "e2e_rejected_bench": 0.0, "overshoot": 0.0,
            "settling_time": 0.5 + (14.0 - volts) * 0.1 if volts else 0.6}


@pytest.fixture(scope="module")
def montecarlo(tmp_path_factory) -> Path:
    text = (ROOT / "suites" / "montecarlo_iepb.toml").read_text().replace("samples = 200", "samples = 6")
    path = tmp_path_factory.mktemp("mc") / "mc.toml"
    path.write_text(text.replace("../bench_profiles/", f"{ROOT}/bench_profiles/"))
    return path


def _table_text(table, width: int = 80) -> str:
    console = Console(width=width, record=True, color_system=None)
    console.print(table)
    return console.export_text()


def test_the_montecarlo_table_has_the_judged_metric_and_rounded_draws_and_no_constants(montecarlo):
    result = _results(montecarlo, _apply)
    table, same, dropped = summary_table(result, 80)
    text = _table_text(table)
    head = text.split("┡")[0]
    assert not re.search(r"\bmetric\b|\bmax\b", head), head  # the suite's verdicts[4].metric / .max: constants
    assert "settling" in head and "[ms]" in head  # the judged metric (verdicts[4]) has its column, in ms
    assert "supply" in head and "[V]" in head
    assert "0.2500369" not in text and "0.25 " in text  # drawn values to 4 significant digits
    assert same == ["final_force 13.69 kN", "force_hold_drift 0 N", "ecu_faults 0"]  # said once, under the table
    assert dropped == ["final_angle_error"] and max(len(line) for line in text.splitlines()) <= 80
    assert row(text, "tolerances-1")[4] == "809.9"  # the failed sample's settling time, in the header's ms


def test_the_grid_table_has_no_column_of_a_verdict_limit_and_names_break_at_their_dashes():
    result = _results(ROOT / "suites" / "example.toml", _apply)
    text = _table_text(summary_table(result, 80)[0])
    head = text.split("┡")[0]
    assert not re.search(r"\bmin\b", head), head  # was a column "min" (verdicts[1].min = "5 kN")
    assert "target" in head and "friction" in head
    firsts = [line.split("│")[1].strip() for line in text.splitlines() if line.startswith("│")]
    assert firsts[:3] == ["iepb_bangbang_492", "smc-target=300-", "screw_friction=0.25"]  # broken at the dash
    assert max(len(line) for line in text.splitlines()) <= 80


def test_the_reports_suite_table_fits_80_columns_without_breaking_a_word(montecarlo, tmp_path):
    for suite_path in (montecarlo, ROOT / "suites" / "example.toml"):
        result = _results(suite_path, _apply)
        summary = summary_dict(result.suite, result.results, started=result.started, wall_s=5.0, interrupted=False,
                               mode="lockstep", base=tmp_path, complete=True)
        path, _ = write_summary(tmp_path, summary)
        the_plan = plan(load_summary(path), lambda case: None)
        table, same, dropped = suite_table(the_plan, "cases", width=80)
        text = _table_text(table)
        assert max(len(line) for line in text.splitlines()) <= 80
        for word in ("condition", "controller", "outcome", "PASS"):
            assert word in text, text  # was "conditi / on", "control / ler" at 80 columns
        assert "ecu_faults 0" in same
        if suite_path == montecarlo:
            assert "settling" in text and "[ms]" in text and not dropped  # the judged metric


# ------------------------------------------------------------------ JUnit

def test_junit_writes_verdicts_and_metrics_as_the_run_table_does():
    res = judged(figures={**FIGURES, "motor_off_time": 0.031})
    case = {"name": "c", "outcome": "FAIL", "verdicts": [v.as_dict() for v in res.verdicts],
            "metrics": {"motor_off_time": 0.031, "frames_total": 34330.0, "settling_time": None},
            "units": {"motor_off_time": "s", "frames_total": "1", "settling_time": "s"}}
    root = junit_tree({"suite": "s", "cases": [case]}).getroot()
    failure = root.find(".//failure")
    assert failure.text.startswith("motor_off_time = 31 ms, limits <= 25 ms")  # was "= 0.031 s, limits <= 0.025 s"
    out = root.find(".//system-out").text
    assert "frames_total = 34330" in out and "motor_off_time = 31 ms" in out and "settling_time = not measured" in out


# ------------------------------------------------------------------ hil tune's table

def test_the_tune_table_gives_every_figure_its_unit():
    from hil.bench.tune import TuneResult
    from hil.cli.tune import _rows

    rows = dict(_rows(TuneResult(run=None, amplitude=12.3, period=0.184, relay=2.0, ku=0.207,
                                 gains=(0.0925, 1.005, 0.00213), rule="no-overshoot")))
    assert rows["relay amplitude d"] == "2 rad"  # was "2"
    assert rows["ultimate gain Ku = 4d/(pi a)"] == "0.207 rad/(N·m)"  # was "0.207"
    assert rows["oscillation amplitude a"] == "12.3 N·m" and rows["ultimate period Tu"] == "184 ms"
    assert rows["torque_kp"] == "0.0925 rad/(N·m)" and rows["torque_ki"] == "1.005 rad/(N·m·s)"
    assert rows["torque_kd"] == "0.00213 rad·s/(N·m)"


# ------------------------------------------------------------------ real runs, read back by the CLI

def _cli(capsys, *args: str) -> str:
    assert main(list(args)) == 0
    return capsys.readouterr().out


@pytest.fixture(scope="module")
def fault_log(tmp_path_factory) -> tuple[Path, str]:
    """fault_frames_stop_sensors in lockstep (ecu_fault_code and dtcs verdicts), and what hil run printed."""
    log = tmp_path_factory.mktemp("run") / "stop.mcap"
    console = Console(width=120, record=True, color_system=None)
    p = load_profile(STOP_SENSORS)
    res = runner.BenchRun(p, runner.RunOptions(out_dir=log.parent, lockstep=True, live=False, log_path=log,
                                               console=console)).run()
    assert res.outcome == "PASS"
    runner.print_result(console, p, res)
    return log, console.export_text()


@pytest.mark.slow
def test_run_report_and_info_give_one_verdict_one_face(fault_log, capsys, monkeypatch):
    log, ran = fault_log
    monkeypatch.setenv("COLUMNS", "120")
    reported = _cli(capsys, "report", str(log), "--no-figures")
    info = _cli(capsys, "info", str(log))
    for name in ("ecu_fault_code", "dtcs", "motor_off_time", "fault_reaction_time", "final_force", "frames_total"):
        assert row(ran, name) == row(reported, name) == row(info, name), name
    assert row(ran, "ecu_fault_code")[1:3] == ["1 (SENSOR_TIMEOUT)", "= SENSOR_TIMEOUT"]  # report: "1", no limits
    assert row(info, "dtcs")[1:3] == ["C1100-87", "includes C1100-87"]  # info: "[5308551]"
    assert row(reported, "motor_off_time")[2] == "<= 25 ms"
    assert "5308551" not in info and "nan" not in ran + reported + info


@pytest.mark.slow
def test_an_aborted_runs_log_shows_its_verdicts_not_judged(tmp_path, capsys, monkeypatch):
    """A real lockstep run stopped by Ctrl-C near its end: its record has verdicts that passed; no face says PASS."""
    calls, real = [0], hil.interrupts.RunInterrupts.check

    def ctrl_c_at_the_15th_look(self):
        calls[0] += 1
        if calls[0] == 15:
            raise KeyboardInterrupt
        return real(self)

    monkeypatch.setattr(hil.interrupts.RunInterrupts, "check", ctrl_c_at_the_15th_look)
    log = tmp_path / "aborted.mcap"
    console = Console(width=120, record=True, color_system=None)
    p = load_profile(STOP_SENSORS)
    res = runner.BenchRun(p, runner.RunOptions(out_dir=tmp_path, lockstep=True, live=False, log_path=log,
                                               console=console)).run()
    assert res.outcome == "ABORTED" and any(v.passed for v in res.verdicts)
    runner.print_result(console, p, res)
    monkeypatch.setenv("COLUMNS", "120")
    for out in (console.export_text(), _cli(capsys, "report", str(log), "--no-figures"), _cli(capsys, "info", str(log))):
        assert row(out, "motor_off_time")[3] == "not judged"
        assert not any(row(out, v.metric)[3] in ("PASS", "FAIL") for v in res.verdicts)


@pytest.mark.slow
def test_a_real_montecarlo_suite_and_its_report(montecarlo, tmp_path, capsys, monkeypatch):
    out_dir = tmp_path / "out"
    monkeypatch.setattr(sys.stdout, "isatty", lambda: False)
    assert main(["suite", str(montecarlo), "--out", str(out_dir), "--no-live", "--jobs", "1"]) == 0
    printed_table = capsys.readouterr().out
    head = printed_table.split("┡")[0]
    assert "settling" in head and not re.search(r"\bmetric\b|\bmax\b", head)
    assert not re.search(r"0\.\d{6,}", printed_table)  # drawn values rounded
    monkeypatch.setenv("COLUMNS", "80")
    report = _cli(capsys, "report", str(out_dir / "summary.json"), "--no-figures")
    assert max(len(line) for line in report.splitlines()) <= 80
    assert "settling" in report and "in every case:" in report
