"""The wedge brake end to end: `hil run` of a FIXEWB torque-step profile with the ECU and the
plant in two processes on the embedded bus, and `hil tune`'s relay experiment over the bus."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest
from hilrun import hil

from hil.log.reader import RunLogReader

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.slow


def verdict(log: Path) -> dict:
    with RunLogReader(log) as r:
        return next(o for _, o in r.iter_json("/bench/verdict"))


def test_torque_step_400_passes_in_real_time(tmp_path):
    # the step at 0.5 s settles by ~3.3 s: 6 s of the profile's 10 judge it
    res = hil("run", str(ROOT / "bench_profiles" / "fixewb_step_400.toml"), "--set", "duration=6", "--out",
              str(tmp_path), "--no-live", cwd=tmp_path)
    assert res.returncode == 0, res.stdout + res.stderr
    v = verdict(next(tmp_path.glob("*.mcap")))
    m = {x["name"]: x["value"] for x in v["metrics"]}
    assert abs(m["final_torque"] - 400.0) < 0.02 * 400.0
    assert m["torque_overshoot"] <= 10.0 and m["torque_steps"] == 1
    with RunLogReader(next(tmp_path.glob("*.mcap"))) as r:
        status = [o for _, o in r.iter_json("/can/ECU_Status")]
        meta = r.metadata["hil"]
    assert meta["actuator"] == "fixewb"
    assert {s["ActiveController"] for s in status[-10:]} == {4}  # CASCADE_PID
    assert abs(status[-1]["TrackingError"]) < 10.0  # the ECU's own torque error, N m


def test_relay_tuning_over_the_bus_writes_a_profile_that_passes_its_own_verdicts(tmp_path, monkeypatch):
    out = tmp_path / "tuned.toml"
    scratch = tmp_path / "scratch"  # the temporary folders of `hil tune` go here, to see that they are gone
    scratch.mkdir()
    monkeypatch.setenv("TMPDIR", str(scratch))
    # in lockstep: the relay experiment is the same, and a stalled shared machine cannot spoil it
    res = hil("tune", str(ROOT / "bench_profiles" / "fixewb_step_400.toml"), "--duration", "30", "--out",
              str(tmp_path / "runs"), "--write", str(out), "--no-live", "--lockstep", cwd=tmp_path, timeout=400)
    assert res.returncode == 0, res.stdout + res.stderr
    data = tomllib.loads(out.read_text())
    gains = data["ecu"]["cascade"]
    assert all(gains[k] > 0 for k in ("torque_kp", "torque_ki", "torque_kd"))
    assert data["requests"] == tomllib.loads((ROOT / "bench_profiles" / "fixewb_step_400.toml").read_text())["requests"]
    assert "Ku" in out.read_text() and "Tu" in res.stdout
    # a name of its own, and nothing temporary left: no relay profile in the out folder, no scratch folder
    assert data["profile"]["name"] == "tuned"
    assert not list((tmp_path / "runs").glob("*.toml")) and not list(scratch.iterdir())
    assert "rule no-overshoot: the tuned profile fails: torque_settling_time" in res.stdout
    assert "rule some-overshoot: the tuned profile passes its 5 verdicts" in res.stdout
    # the written profile passes its own verdicts
    run = hil("run", str(out), "--lockstep", "--out", str(tmp_path / "check"), "--no-live", cwd=tmp_path)
    assert run.returncode == 0, run.stdout + run.stderr
    assert next((tmp_path / "check").glob("*.mcap")).name.startswith("tuned_")
