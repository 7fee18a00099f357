"""`hil tune` writes only a profile that passes its own verdicts (hil.bench.tune.tune_from): each rule's
profile is run in lockstep first. The relay oscillation is given (the figures a lockstep relay run of
fixewb_step_400 measured: a = 2.206 N m, Tu = 2.542 s at d = 2), so only the checks run here; the whole
`hil tune` is tests/test_run_fixewb.py's."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest
from rich.console import Console

from hil.bench.outcome import RunResult
from hil.bench.runner import RunOptions
from hil.bench.tune import relay_profile_data, tune_from, tuned_name
from hil.profile import load_profile

ROOT = Path(__file__).resolve().parents[1]
STEP = ROOT / "bench_profiles" / "fixewb_step_400.toml"
RELAY = {"relay": 2.0, "amplitude": 2.206, "period": 2.542}


def _tune(tmp_path: Path, rule: str, write: Path | None):
    opts = RunOptions(out_dir=tmp_path / "runs", live=False, console=Console(stderr=True, quiet=True))
    (tmp_path / "runs").mkdir()
    scratch = tmp_path / "scratch"
    scratch.mkdir()
    relay_run = RunResult(outcome="PASS", exit_code=0, log_path=tmp_path / "relay.mcap")
    return tune_from(load_profile(STEP), opts, scratch, run=relay_run, rule=rule, write=write, **RELAY)


def test_a_named_rule_whose_profile_fails_its_verdicts_is_not_written(tmp_path):
    out = tmp_path / "out.toml"
    res = _tune(tmp_path, "no-overshoot", out)
    assert not out.exists() and res.written is None and not res.passed
    [check] = res.checks
    assert check.rule == "no-overshoot" and not check.passed
    assert "torque_settling_time" in check.failures() and check.failures().endswith("<= 6 s FAIL")
    assert not list((tmp_path / "runs").iterdir())  # a failing check's log is not kept


def test_auto_writes_the_first_rule_that_passes_under_a_name_of_its_own(tmp_path):
    out = tmp_path / "out.toml"
    res = _tune(tmp_path, "auto", out)
    assert [c.rule for c in res.checks] == ["no-overshoot", "some-overshoot"]
    assert [c.passed for c in res.checks] == [False, True]
    assert res.written == out and res.rule == "some-overshoot" and res.name == "out"
    data = tomllib.loads(out.read_text())
    assert data["profile"]["name"] == "out"
    assert data["ecu"]["cascade"]["torque_kp"] == pytest.approx(res.gains[0], rel=1e-5)
    # the profile as written passes when loaded from where it was written, and its check's log is kept
    assert load_profile(out).name == "out"
    [log] = (tmp_path / "runs").glob("*.mcap")
    assert log.name.startswith("out_") and res.checks[1].result.log_path == log


def test_the_tuned_name_is_the_output_files_stem_unless_that_is_the_original_name(tmp_path):
    p = load_profile(STEP)
    assert tuned_name(p, tmp_path / "mine.toml") == "mine"
    assert tuned_name(p, tmp_path / "fixewb_step_400.toml") == "fixewb_step_400_tuned"
    assert tuned_name(p, None) == "fixewb_step_400_tuned"


def test_the_relay_experiment_leaves_the_profiles_faults_out():
    p = load_profile(ROOT / "bench_profiles" / "fault_sensor_cascade.toml")
    data = relay_profile_data(p, level=400.0, relay=2.0, hysteresis=0.2, duration=30.0)
    assert "faults" not in data and p.faults
