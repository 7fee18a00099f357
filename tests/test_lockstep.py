"""Lockstep mode: the schedule of the bench's requests, and determinism through the real processes and bus."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from mcap.reader import make_reader

from hil.can.codec import load_dbc
from hil.lockstep import REQUEST_PERIOD, request_ticks, ticks
from hil.log.reader import RunLogReader
from hil.profile import load_profile
from hil.sections import DiagSection
from tests.hilrun import hil

ROOT = Path(__file__).resolve().parent.parent
PROFILES = ROOT / "bench_profiles"


# ---------------------------------------------------------------- the schedule (bus-free)

def test_ticks_cover_the_duration():
    p = load_profile(PROFILES / "iepb_smc_492.toml")
    assert ticks(p.duration, p.plant.frame_period) == round(p.duration / p.plant.frame_period) == 1600


def test_requests_every_10_ms_with_off_before_the_first_step():
    p = load_profile(PROFILES / "iepb_smc_492.toml")  # apply at 0.1 s
    sched = list(request_ticks(p.requests, p.duration, p.plant.frame_period))
    dt = p.plant.frame_period
    every = round(REQUEST_PERIOD / dt)
    assert sched[0].tick == 0 and sched[0].step.mode == "off" and not sched[0].changed
    assert [r.tick for r in sched] == list(range(0, ticks(p.duration, p.plant.frame_period), every))
    apply = [r for r in sched if r.changed]
    assert len(apply) == 1 and apply[0].tick == 100 and apply[0].step.mode == "apply"
    assert apply[0].target == pytest.approx(492.0)
    assert all(r.step.mode == "off" for r in sched if r.tick < 100)
    assert all(r.step.mode == "apply" for r in sched if r.tick >= 100)


def test_a_change_between_periods_is_sent_on_its_own_tick():
    p = load_profile(PROFILES / "iepb_smc_492_release.toml")
    sched = list(request_ticks(p.requests, p.duration, p.plant.frame_period))
    dt = p.plant.frame_period
    for step in p.requests:
        k = next(r.tick for r in sched if r.changed and r.step is step)
        assert k == pytest.approx(step.at / dt, abs=1.0)  # the first tick at or after the step's time
        assert k * dt >= step.at - 1e-9
    ticks_ = [r.tick for r in sched]
    assert ticks_ == sorted(set(ticks_))  # one request per tick at most, in order


def test_a_demand_signal_is_sampled_on_the_ticks():
    p = load_profile(PROFILES / "fixewb_sine_400.toml")
    step = next(s for s in p.requests if s.signal is not None)
    dt = p.plant.frame_period
    for r in request_ticks(p.requests, p.duration, p.plant.frame_period):
        if r.step is step:
            assert r.target == pytest.approx(step.target_at(r.tick * dt))


# ---------------------------------------------------------------- real runs

def _payloads(path: Path) -> list[tuple[str, bytes]]:
    """(topic, payload) of every bus message in log order: what must be byte-identical."""
    out = []
    with path.open("rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages(log_time_order=True):
            if not channel.topic.startswith("/bench/"):
                out.append((channel.topic, message.data))
    return out


def _verdict(path: Path) -> dict:
    with RunLogReader(path) as r:
        return [v for _t, v in r.iter_json("/bench/verdict")][-1]


#: the sine's first 4 s (its demand changes every request) are enough, and 5x shorter
SHORT = {"fixewb_sine_400": ("--set", "duration=4")}


@pytest.mark.slow
@pytest.mark.parametrize("profile", ["iepb_smc_492", "fixewb_sine_400"])
def test_two_lockstep_runs_give_identical_frames_and_metrics(tmp_path, profile):
    logs = []
    for i in range(2):
        log = tmp_path / f"run{i}.mcap"
        res = hil("run", str(PROFILES / f"{profile}.toml"), "--lockstep", "--no-live", "--log", str(log),
                  *SHORT.get(profile, ()), cwd=tmp_path, timeout=180)
        assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]  # deterministic: both profiles pass
        assert "x real time" in res.stderr + res.stdout
        logs.append(log)
    a, b = (_payloads(log) for log in logs)
    p = load_profile(PROFILES / f"{profile}.toml", SHORT.get(profile, ())[1::2])
    n = ticks(p.duration, p.plant.frame_period)
    assert len(a) > 2 * n  # sensors + force + command per tick at least, decoded and raw
    assert a == b
    va, vb = (_verdict(log) for log in logs)
    assert va["metrics"] == vb["metrics"]
    assert va["outcome"] == vb["outcome"]
    assert va["run"]["mode"] == "lockstep" and va["run"]["sim_s"] == pytest.approx(p.duration, abs=1e-9)
    with RunLogReader(logs[0]) as r:
        meta = r.metadata["hil"]
    assert meta["mode"] == "lockstep"
    assert json.loads(meta["overrides"]) == list(SHORT.get(profile, ())[1::2])


@pytest.mark.slow
def test_lockstep_run_follows_the_protocol(tmp_path):
    """One command per sensor frame, the command last in its tick, requests only on the schedule's ticks."""
    p = load_profile(PROFILES / "iepb_smc_492.toml")
    log = tmp_path / "run.mcap"
    res = hil("run", str(PROFILES / "iepb_smc_492.toml"), "--lockstep", "--no-live", "--log", str(log),
              cwd=tmp_path, timeout=180)
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
    with RunLogReader(log) as r:
        frames = [(m.arbitration_id, s) for m, s in r.iter_frames()]
    senders = [s for _id, s in frames]
    n = ticks(p.duration, p.plant.frame_period)
    assert senders.count("plant") >= 2 * n
    db = load_dbc(p.station.dbc)
    cmd_id = db.get_message_by_name("ECU_MotorCommand").frame_id
    sens_id = db.get_message_by_name("PLANT_Sensors").frame_id
    assert sum(1 for i, _ in frames if i == cmd_id) == n
    assert sum(1 for i, _ in frames if i == sens_id) == n
    # between two sensor frames exactly one command, and it is the last ECU frame before the next tick's
    last = None
    for fid, _s in frames:
        if fid in (cmd_id, sens_id):
            assert fid != last, "two sensor frames without a command between them, or two commands"
            last = fid
    requests = list(request_ticks(p.requests, p.duration, p.plant.frame_period))
    uds = DiagSection().request_id  # after the last tick the bench reads the ECU's DTCs (hil.bench.dtc_read)
    assert sum(1 for i, s in frames if s == "bench" and i != uds) == len(requests)
    assert [i for i, s in frames if s == "bench"][-1] == uds


def test_lockstep_refuses_an_external_ecu(tmp_path):
    res = hil("run", str(PROFILES / "iepb_smc_492.toml"), "--lockstep", "--ecu", "external", "--no-live",
              cwd=tmp_path, timeout=60)
    assert res.returncode == 2
    assert "--lockstep needs the virtual ECU" in res.stderr
    assert not list(tmp_path.rglob("*.mcap"))  # refused before anything was written
