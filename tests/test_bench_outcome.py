"""The run's outcome without a bus: exit codes, "lost real time", the ECU's reported faults, the metrics."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import pytest

from hil.bench.outcome import (
    RealTimeFacts,
    RunResult,
    ecu_reported,
    loop_metrics,
    lost_real_time,
    metric_entries,
    timing_free,
    verdict_record,
)
from hil.bench.verdicts import ABORTED, ERROR, FAIL, PASS, VerdictResult
from hil.errors import EXIT_BENCH, EXIT_FAIL, EXIT_INTERRUPTED, EXIT_PASS

FACTS = RealTimeFacts(request_gap_max=0.012, request_timeout=0.1, sensor_timeout=0.02, frame_period=1e-3,
                      duration=1.0)


def result() -> RunResult:
    return RunResult(outcome=ERROR, exit_code=EXIT_BENCH, log_path=Path("x.mcap"))


def verdict(passed: bool) -> VerdictResult:
    return VerdictResult(metric="overshoot", value=1.0 if passed else 9.0, unit="rad", min=None, max=2.0,
                         passed=passed)


@pytest.mark.parametrize(("error", "aborted", "verdicts", "expected"), [
    (None, False, [True, True], (PASS, EXIT_PASS, None)),
    (None, False, [True, False], (FAIL, EXIT_FAIL, None)),
    ("the ecu died", False, [True], (ERROR, EXIT_BENCH, "the ecu died")),
    ("interrupted (Ctrl-C)", True, [True], (ABORTED, EXIT_INTERRUPTED, "interrupted (Ctrl-C)")),
])
def test_the_outcome_and_its_exit_code(error, aborted, verdicts, expected):
    r = result()
    r.verdicts = [verdict(v) for v in verdicts]
    r.decide(error, aborted)
    assert (r.outcome, r.exit_code, r.error) == expected
    assert EXIT_INTERRUPTED == 130


def test_a_run_that_kept_real_time_is_judged():
    assert lost_real_time(FACTS, {"plant_jitter_max": 2e-4}) is None


def test_a_request_gap_past_the_ecus_timeout_is_the_benchs_error():
    why = lost_real_time(replace(FACTS, request_gap_max=0.1), {})
    assert why is not None and "sent no request for 100 ms" in why and "request timeout of 100 ms" in why


def test_a_gap_near_the_timeout_counts_only_where_the_ecu_timed_out():
    near = replace(FACTS, request_gap_max=0.085)
    assert lost_real_time(near, {}) is None
    assert "lost real time" in lost_real_time(replace(near, ecu_request_timeout=True), {})


def test_a_plant_cut_before_any_fault_is_a_stall_one_after_is_the_faults():
    cut = (0.4, 0.021)
    why = lost_real_time(replace(FACTS, plant_cuts=(cut,)), {})
    assert why is not None and "no command for 21 ms at 0.400 s" in why
    assert lost_real_time(replace(FACTS, plant_cuts=(cut,), first_fault=0.3), {}) is None


def test_a_sensor_gap_past_the_ecus_sensor_timeout_is_the_benchs_error():
    why = lost_real_time(FACTS, {"plant_jitter_max": 0.025})
    assert why is not None and "no sensor frame on the bus for 26 ms" in why
    assert lost_real_time(FACTS, {"plant_jitter_max": math.nan}) is None


def test_the_ecu_reported_a_fault_code_only_within_the_run():
    labels = {0: "NONE", 3: "REQUEST_TIMEOUT"}
    changes = [(10.0, 1, 0), (10.5, 4, 3)]
    assert ecu_reported(changes, 10.0, 1.0, labels, "REQUEST_TIMEOUT")
    assert not ecu_reported(changes, 10.0, 0.4, labels, "REQUEST_TIMEOUT")  # after the run's end
    assert not ecu_reported(changes, None, 1.0, labels, "REQUEST_TIMEOUT")  # the run never started
    assert not ecu_reported(changes, 10.0, 1.0, labels, "SENSOR_TIMEOUT")


def test_loop_figures_and_lockstep_metrics():
    reports = {"ecu": {"late_p99_s": 1e-4, "pid": 7}, "plant": {"cpu_s": 0.5, "missed_cycles": 2}}
    assert loop_metrics(reports) == {"ecu_loop_late_p99_s": 1e-4, "plant_loop_missed_cycles": 2.0,
                                     "plant_loop_cpu_s": 0.5}
    m = {"overshoot": 1.0, "plant_jitter_max": 1e-3, "latency_p50": 2e-3, "plant_period_p50": 1e-3}
    assert timing_free(m) == {"overshoot": 1.0, "plant_period_p50": 1e-3}


def test_the_verdict_record_lists_metrics_in_their_units_and_marks_the_judged():
    r = result()
    r.metrics = {"overshoot": 9.0, "bus_load": 0.25, "settling_time": math.nan}
    r.verdicts = [verdict(False)]
    r.decide(None, False)
    entries = {e["name"]: e for e in metric_entries(r)}
    assert entries["overshoot"] == {"name": "overshoot", "value": 9.0, "unit": "rad", "passed": False}
    assert entries["bus_load"]["value"] == pytest.approx(25.0) and entries["bus_load"]["unit"] == "%"
    assert entries["settling_time"]["value"] is None and "passed" not in entries["settling_time"]
    rec = verdict_record(r, "p", {}, [])
    assert (rec["outcome"], rec["exit_code"], rec["profile"]) == (FAIL, EXIT_FAIL, "p")
    assert rec["run"] == {"mode": "realtime", "sim_s": None, "wall_s": None, "speedup": None}
