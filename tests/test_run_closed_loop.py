"""The closed loop end to end: `hil run` with the ECU and the plant in two processes on the
embedded bus (python-can-remote on 127.0.0.1), in real time, and the MCAP log it writes read
back with the plain `mcap` reader and decoded with cantools."""

from __future__ import annotations

import base64
import json
import os
import subprocess
from pathlib import Path

import pytest
from hilrun import hil
from mcap.reader import make_reader

from hil.can.codec import load_dbc
from hil.sections import DiagSection

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.slow


def hil_run(profile: str, out: Path, *extra: str) -> subprocess.CompletedProcess[str]:
    return hil("run", str(ROOT / "bench_profiles" / profile), "--out", str(out), "--no-live", *extra,
               cwd=out, timeout=90)


def read_log(path: Path):
    with path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        msgs = [(ch.topic, msg.log_time, json.loads(msg.data)) for _, ch, msg in reader.iter_messages()]
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        attachments = {a.name: a.data for a in reader.iter_attachments()}
    return summary, msgs, metadata, attachments


@pytest.fixture(scope="module")
def smc_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("smc")
    res = hil_run("iepb_smc_492.toml", out)
    logs = sorted(out.glob("*.mcap"))
    return res, logs


def test_default_profile_passes_in_real_time(smc_run):
    res, logs = smc_run
    assert res.returncode == 0, res.stdout + res.stderr
    assert len(logs) == 1
    assert "PASS" in res.stdout


def test_log_reads_back_and_frames_decode_to_the_decoded_channels(smc_run):
    _, logs = smc_run
    summary, msgs, metadata, attachments = read_log(logs[0])
    assert summary is not None and summary.statistics.message_count == len(msgs)
    db = load_dbc()
    frames = [m for m in msgs if m[0] == "/can/frames"]
    decoded = {}
    for topic, t, obj in msgs:
        if topic.startswith("/can/") and topic != "/can/frames":
            decoded.setdefault(topic[len("/can/"):], {})[t] = obj
    checked = 0
    by_name = {}
    uds = {DiagSection().request_id, DiagSection().response_id}  # the end-of-run DTC read: ISO-TP, not the DBC's
    assert {fr["id"] for _, _, fr in frames if fr["id"] in uds} == uds
    frames = [f for f in frames if f[2]["id"] not in uds]
    for _, t, fr in frames:
        msg = db.get_message_by_frame_id(fr["id"])
        values = msg.decode(base64.b64decode(fr["data"]), decode_choices=False)
        raw = msg.decode(base64.b64decode(fr["data"]), decode_choices=False, scaling=False)
        by_name[msg.name] = by_name.get(msg.name, 0) + 1
        if t in decoded.get(msg.name, {}):
            logged = decoded[msg.name][t]
            for k, v in values.items():
                sig = msg.get_signal_by_name(k)
                if (sig.choices or {}).get(raw[k]) == "SNA":  # signal not available: null in the log, never a number
                    assert logged[k] is None, (msg.name, k, logged[k])
                else:
                    assert logged[k] == pytest.approx(v), (msg.name, k)
            checked += 1
    # 1 kHz streams for ~1.6 s, 10 ms streams, both ways, from three senders
    assert by_name["PLANT_Sensors"] > 1200 and by_name["ECU_MotorCommand"] > 1200
    assert by_name["PLANT_ClampForce"] > 1200 and by_name["ECU_Status"] > 100 and by_name["BENCH_BrakeRequest"] > 100
    assert checked > 0.95 * len(frames)
    senders = {fr["sender"] for _, _, fr in frames}
    assert {"ecu", "plant", "bench"} <= senders
    assert "hil" in metadata and metadata["hil"]["mode"] == "realtime"
    assert any(n.endswith(".dbc") for n in attachments) and "iepb_smc_492.toml" in attachments


def test_ecu_and_plant_ran_in_two_processes(smc_run):
    _, logs = smc_run
    _, msgs, _, _ = read_log(logs[0])
    starts = {o["process"]: o["pid"] for topic, _, o in msgs if topic == "/bench/events" and o["kind"] == "process_start"}
    assert set(starts) == {"ecu", "plant"}
    assert starts["ecu"] != starts["plant"] and os.getpid() not in starts.values()
    stops = [o for topic, _, o in msgs if topic == "/bench/events" and o["kind"] == "process_stop"]
    assert {s["process"] for s in stops} == {"ecu", "plant"}
    assert all(s["report"].get("exit_code") == 0 for s in stops)


def test_verdict_in_the_log(smc_run):
    _, logs = smc_run
    _, msgs, _, _ = read_log(logs[0])
    verdicts = [o for topic, _, o in msgs if topic == "/bench/verdict"]
    assert len(verdicts) == 1 and verdicts[0]["outcome"] == "PASS"
    metrics = {m["name"]: m["value"] for m in verdicts[0]["metrics"]}
    assert abs(metrics["final_angle_error"]) < 0.5
    assert 10e3 < metrics["final_force"] < 20e3
    assert abs(metrics["force_hold_drift"]) < 100
    assert 0 < metrics["bus_load"] < 50
    truth = [o for topic, _, o in msgs if topic == "/plant/truth"]
    internals = [o for topic, _, o in msgs if topic == "/ecu/internals"]
    assert len(truth) > 100 and len(internals) > 100
    assert max(o["TrueForce"] for o in truth) > 10e3


@pytest.mark.parametrize(("profile", "sign"), [("iepb_bangbang_492.toml", +1), ("iepb_np_492.toml", -1)])
def test_paper_signs_of_bangbang_and_np_over_the_bus(tmp_path, profile, sign):
    res = hil_run(profile, tmp_path)
    assert res.returncode == 0, res.stdout + res.stderr
    _, msgs, _, _ = read_log(next(tmp_path.glob("*.mcap")))
    v = next(o for topic, _, o in msgs if topic == "/bench/verdict")
    err = {m["name"]: m["value"] for m in v["metrics"]}["final_angle_error"]
    assert err * sign > 0


def test_release_returns_to_the_gap(tmp_path):
    res = hil_run("iepb_smc_492_release.toml", tmp_path)
    assert res.returncode == 0, res.stdout + res.stderr


def test_verdict_lists_the_ecu_state_changes(smc_run):
    _, logs = smc_run
    _, msgs, _, _ = read_log(logs[0])
    v = next(o for topic, _, o in msgs if topic == "/bench/verdict")
    states = [c["state"] for c in v["ecu_state_changes"]]
    assert states[-2:] == ["APPLY", "HOLD"]  # applied, then the power cut at the target
    cut = next(c["t"] for c in v["ecu_state_changes"] if c["state"] == "HOLD")
    assert 0.5 < cut < 1.2  # s into the run: the request at 0.1 s, the paper's ~0.77 s
