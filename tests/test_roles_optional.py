"""Optional roles, value maps and the bench's own frames beside a foreign DBC (issue 12, items 1-3).

The foreign DBC is EPB-X7's (tests/byo_ecu/parking_brake.dbc): 29-bit IDs, Motorola, no status frame,
no force sensor, its own request values, no PLANT_Truth or ECU_Internals.
"""

from __future__ import annotations

import shutil
import textwrap
from dataclasses import replace
from pathlib import Path

import can
import cantools
import numpy as np
import pytest
from hilrun import hil

from hil.bench.metrics import compute_metrics
from hil.bench.runner import BenchRun, RunOptions
from hil.bench.record import RunRecord
from hil.bench.states import EcuStates
from hil.can.codec import DEFAULT_DBC, FrameCodec, load_dbc, load_station_dbc, merge_bench_frames
from hil.can.roles import RoleMap
from ecu_sim.ecu import EcuProcess
from hil.errors import EXIT_USAGE, DbcError, HilTimeout, ProfileError
from hil.log.reader import RunLogReader
from hil.measures import METRICS
from hil.plant.process import PlantProcess
from hil.profile import load_profile

ROOT = Path(__file__).resolve().parents[1]
EPB_DBC = ROOT / "tests" / "byo_ecu" / "parking_brake.dbc"

#: EPB-X7's role map, as tests/byo_ecu/profile.toml gives it
EPB_ROLES = """
[roles.request]
message = "VCU_PbRequest"
data_id = 0xFF10
[roles.request.signals]
mode = "PbReqMode"
target = "PbReqTarget"
counter = "PbReqAlive"
crc = "PbReqCrc"
[roles.request.scale]
target = 6.283185307179586
[roles.request.values.mode]
OFF = "Idle"
APPLY = "Close"
HOLD = "Keep"
RELEASE = "Open"

[roles.command]
message = "EPB_MotorCmd"
data_id = 0xFF20
[roles.command.signals]
duty = "MotDutyCycle"
enable = "MotBridgeEnable"
counter = "MotCmdAlive"
crc = "MotCmdCrc"

[roles.sensors]
message = "ACT_Feedback"
data_id = 0xFF30
[roles.sensors.signals]
angle = "ActPotAngle"
current = "ActMotorCurrent"
counter = "FbAlive"
crc = "FbCrc"
[roles.sensors.scale]
angle = 6.283185307179586

[roles.force]
present = false

[roles.status]
present = false
"""

REQUESTS = """
[[requests]]
at = "0.1 s"
mode = "apply"
target = "492 rad"
"""


def epb_profile(tmp_path: Path, roles: str = EPB_ROLES, extra: str = "", requests: str = REQUESTS,
                dbc_text: str | None = None) -> Path:
    """A profile for EPB-X7 in tmp_path, its DBC beside it (dbc_text: another DBC instead)."""
    if dbc_text is None:
        shutil.copy(EPB_DBC, tmp_path / "parking_brake.dbc")
    else:
        (tmp_path / "parking_brake.dbc").write_text(dbc_text)
    p = tmp_path / "epb.toml"
    p.write_text(textwrap.dedent("""
        [profile]
        duration = "1.6 s"
        [station]
        dbc = "parking_brake.dbc"
        e2e = true
    """) + requests + extra + roles)
    return p


def load_error(path: Path) -> ProfileError:
    with pytest.raises(ProfileError) as info:
        load_profile(path)
    err = info.value
    assert err.exit_code == EXIT_USAGE and "\n" not in str(err) and str(path) in str(err)
    return err


# ---------------------------------------------------------------- optional roles

def test_the_epb_profile_loads_with_its_absent_roles_and_its_value_map(tmp_path):
    p = load_profile(epb_profile(tmp_path))
    roles = p.station.roles
    assert not roles["force"].present and not roles["status"].present
    assert p.station.has("truth") and not p.station.has("status")
    assert roles["request"].values == {"mode": {"OFF": 0, "APPLY": 5, "HOLD": 6, "RELEASE": 3}}
    assert "status" not in p.station.role_map() and "force" not in p.station.role_map()


def test_the_shipped_byo_profiles_role_tables_load(tmp_path):
    """The [roles] tables of tests/byo_ecu/*.toml as they are (the other sections are other work's)."""
    for name in ("profile.toml", "fault_feedback_stop.toml"):
        text = (ROOT / "tests" / "byo_ecu" / name).read_text()
        roles = text[text.index("[roles.request]"):]
        roles = roles[:roles.index("[restbus") if "[restbus" in roles else len(roles)]
        load_profile(epb_profile(tmp_path, roles=roles))


def test_a_codec_has_no_absent_role_and_needs_only_command_sensors_request(tmp_path):
    p = load_profile(epb_profile(tmp_path))
    codec = FrameCodec(load_station_dbc(p.station.dbc, p.station.role_map()), p.station.role_map())
    assert codec.get("status") is None and codec.get("force") is None
    assert codec["truth"].name == "PLANT_Truth"  # the bench's own, beside the foreign DBC
    assert EcuStates.of(codec).labels == {}


@pytest.mark.parametrize("role", ["command", "sensors", "request"])
def test_a_required_role_cannot_be_absent(tmp_path, role):
    err = load_error(epb_profile(tmp_path, roles=f"[roles.{role}]\npresent = false\n"))
    assert err.key == f"roles.{role}.present" and "force, status, internals, truth" in str(err)


@pytest.mark.parametrize(("metric", "missing"), [
    ("release_time", "status"), ("ecu_fault_code", "status"), ("e2e_rejected_ecu", "status"),
    ("fault_reaction_time", "status"),
])
def test_a_verdict_on_a_metric_of_an_absent_role_is_refused_at_load(tmp_path, metric, missing):
    verdict = f'[[verdicts]]\nmetric = "{metric}"\nmax = 1\n'
    err = load_error(epb_profile(tmp_path, extra=verdict))
    assert err.key == "verdicts[0].metric" and metric in str(err) and f"[roles.{missing}]" in str(err)


def test_a_force_verdict_without_force_sensor_or_truth_is_refused(tmp_path):
    roles = EPB_ROLES + "\n[roles.truth]\npresent = false\n"
    err = load_error(epb_profile(tmp_path, roles=roles, extra='[[verdicts]]\nmetric = "final_force"\nmax = "1 kN"\n'))
    assert "force or truth" in str(err)


def test_a_force_verdict_without_force_sensor_reads_the_truth(tmp_path):
    p = load_profile(epb_profile(tmp_path, extra='[[verdicts]]\nmetric = "final_force"\nmax = "20 kN"\n'))
    assert p.verdicts[0].metric == "final_force"
    assert "PLANT_Truth" in METRICS["final_force"].without


def test_a_frame_fault_on_an_absent_role_is_refused(tmp_path):
    fault = '[[faults]]\nkind = "stop"\ntarget = "force"\nstart = "0.2 s"\nduration = "0.1 s"\n'
    err = load_error(epb_profile(tmp_path, extra=fault))
    assert err.key == "faults[0].target" and "absent" in str(err)


# ---------------------------------------------------------------- metrics without status or force

def _record(duty: list[float], truth_force: list[float], dt: float = 0.01) -> RunRecord:
    rec = RunRecord()
    for i, (d, f) in enumerate(zip(duty, truth_force, strict=True)):
        t = i * dt
        rec.series["command"].append(t, {"duty": d, "enable": 1.0})
        rec.series["sensors"].append(t, {"angle": 10.0 * min(i, 50), "current": 1.0})
        rec.series["truth"].append(t, {"force": f, "speed": 1.0, "angle": 0.0, "stage": 0.0})
    return rec


def test_with_no_status_the_power_cut_is_the_first_duty_0_after_driving():
    duty = [0.0] * 10 + [50.0] * 40 + [0.0] * 50  # drives from 0.1 s, cut at 0.5 s
    force = [0.0] * 30 + [1000.0] * 70
    rec = _record(duty, force)
    m = compute_metrics(rec, [(0.1, "apply", 500.0, "motor_angle")], start=0.0, end=0.99, bitrate=1e6,
                        frame_period=0.01, absent=("status", "force"))
    assert m["power_cut_time"] == pytest.approx(0.4)
    assert m["angle_hold_drift"] == pytest.approx(0.0)
    assert m["final_force"] == pytest.approx(1000.0)  # PLANT_Truth's force: no force sensor
    assert m["force_hold_drift"] == pytest.approx(0.0)
    for name in ("ecu_faults", "e2e_rejected_ecu", "release_time"):
        assert name not in m  # not measured


def test_with_status_the_metrics_are_as_before():
    rec = _record([0.0] * 10 + [50.0] * 40 + [0.0] * 50, [0.0] * 100)
    m = compute_metrics(rec, [(0.1, "apply", 500.0, "motor_angle")], start=0.0, end=0.99, bitrate=1e6,
                        frame_period=0.01)
    assert "power_cut_time" not in m and m["ecu_faults"] == 0.0  # no status frames: no HOLD reported


def test_a_zero_crossing_or_chatter_is_not_the_power_cut():
    duty = [0.0] * 10 + [50.0, 0.0] * 20 + [50.0] * 10 + [0.0] * 40  # chatters, drives, cut at 0.6 s
    rec = _record(duty, [0.0] * 100)
    m = compute_metrics(rec, [(0.1, "apply", 500.0, "motor_angle")], start=0.0, end=0.99, bitrate=1e6,
                        frame_period=0.01, absent=("status",))
    assert m["power_cut_time"] == pytest.approx(0.5)


def test_a_cut_at_the_end_of_the_record_counts():
    rec = _record([0.0] * 10 + [50.0] * 88 + [0.0] * 2, [0.0] * 100)
    m = compute_metrics(rec, [(0.1, "apply", 500.0, "motor_angle")], start=0.0, end=0.99, bitrate=1e6,
                        frame_period=0.01, absent=("status",))
    assert m["power_cut_time"] == pytest.approx(0.88)


def test_no_power_cut_without_driving_first():
    rec = _record([0.0] * 100, [0.0] * 100)
    m = compute_metrics(rec, [(0.1, "apply", 500.0, "motor_angle")], start=0.0, end=0.99, bitrate=1e6,
                        frame_period=0.01, absent=("status",))
    assert "power_cut_time" not in m


# ---------------------------------------------------------------- value maps

def _with_mode_map(body: str) -> str:
    head, tail = EPB_ROLES.split("[roles.request.values.mode]\n")
    return head + "[roles.request.values.mode]\n" + body + tail[tail.index("\n[roles.command]"):]


@pytest.mark.parametrize(("body", "key", "says"), [
    ('OFF = "Idle"\nAPPLY = "Clos"\nHOLD = "Keep"\nRELEASE = "Open"\n', "APPLY",
     "'Clos' is not a label of VCU_PbRequest.PbReqMode"),
    ('OFF = "Idle"\nAPPLY = 16\nHOLD = "Keep"\nRELEASE = "Open"\n', "APPLY", "16 is out of the range"),
    ('OFF = "Idle"\nAPPLY = true\n', "APPLY", "got bool"),
    ('OFF = "Idle"\nCLOSE = "Close"\n', "CLOSE", "not a label of the bench"),
])
def test_bad_value_maps_name_the_key_signal_and_labels(tmp_path, body, key, says):
    err = load_error(epb_profile(tmp_path, roles=_with_mode_map(body)))
    assert err.key == f"roles.request.values.mode.{key}" and says in str(err)
    if "bench" not in says:
        assert "Idle, Open, Close, Keep, SNA" in str(err)  # what the DBC offers


def test_a_mode_the_requests_use_that_the_map_does_not_give(tmp_path):
    err = load_error(epb_profile(tmp_path, roles=_with_mode_map('OFF = "Idle"\nHOLD = "Keep"\n')))
    assert err.key == "roles.request.values.mode" and "APPLY" in str(err) and "Close" in str(err)


def test_integers_are_ecu_values_too(tmp_path):
    p = load_profile(epb_profile(tmp_path, roles=_with_mode_map("OFF = 0\nAPPLY = 5\n")))
    assert p.station.roles["request"].values["mode"] == {"OFF": 0, "APPLY": 5}


def test_without_a_map_the_dbc_must_have_the_benchs_labels(tmp_path):
    roles = _with_mode_map("").replace("[roles.request.values.mode]\n", "")
    err = load_error(epb_profile(tmp_path, roles=roles))
    assert err.key == "roles.request.values.mode" and "PbReqMode has no such label" in str(err)
    assert "APPLY = one of Close, Idle, Keep, Open, SNA" in str(err)


def test_a_field_without_a_signal_cannot_be_mapped(tmp_path):
    roles = EPB_ROLES + '[roles.request.values.controller]\nSMC = "Idle"\n'
    err = load_error(epb_profile(tmp_path, roles=roles.replace("[roles.request.values.mode]",
                                                                "[roles.request.values.mode]", 1)))
    assert err.key == "roles.request.values.controller" and "no signal is mapped" in str(err)


def test_a_field_with_no_labels_cannot_be_mapped(tmp_path):
    roles = EPB_ROLES.replace('[roles.request.values.mode]', '[roles.request.values.target]\nX = 1\n'
                              '[roles.request.values.mode]')
    err = load_error(epb_profile(tmp_path, roles=roles))
    assert err.key == "roles.request.values.target" and "no labels" in str(err)


def test_a_status_value_map_names_the_ecus_states_by_the_benchs_labels(tmp_path):
    """The bench's own DBC with its ECU_Status numbered otherwise: IDLE = 4, FAULT = "IDLE" (its label 0)."""
    roles = '[roles.status.values.state]\nIDLE = 4\nFAULT = "IDLE"\nHOLD = "HOLD"\n'
    p = tmp_path / "p.toml"
    p.write_text('[profile]\nduration = "1 s"\n' + REQUESTS + roles)
    prof = load_profile(p)
    codec = FrameCodec(load_dbc(DEFAULT_DBC), prof.station.role_map())
    states = EcuStates.of(codec)
    assert states.name(4) == "IDLE" and states.name(0) == "FAULT" and states.number("HOLD") == 2
    assert states.mask(np.array([4.0, 0.0, 2.0]), "FAULT").tolist() == [False, True, False]


# ---------------------------------------------------------------- the bench's frames beside a foreign DBC

def test_the_foreign_dbc_gets_plant_truth_and_ecu_internals_on_their_ids():
    db = load_dbc(EPB_DBC)
    added = merge_bench_frames(db, RoleMap(), EPB_DBC)
    assert added == ("PLANT_Truth", "ECU_Internals")
    assert db.get_message_by_name("PLANT_Truth").frame_id == 0x300
    assert load_dbc(DEFAULT_DBC).get_message_by_name("ECU_Internals").frame_id == \
        db.get_message_by_name("ECU_Internals").frame_id


def test_the_benchs_own_dbc_is_left_as_it_is():
    db = load_dbc(DEFAULT_DBC)
    assert merge_bench_frames(db, RoleMap(), DEFAULT_DBC) == ()


def test_an_absent_truth_is_not_added():
    roles = load_profile_roles_absent("truth")
    db = load_dbc(EPB_DBC)
    assert merge_bench_frames(db, roles, EPB_DBC) == ("ECU_Internals",)


def load_profile_roles_absent(role: str) -> RoleMap:
    base = RoleMap()
    return RoleMap({**base.roles, role: replace(base.roles[role], present=False)})


CLASH = """
BO_ 768 VCU_Odometer: 8 VCU
 SG_ Odometer : 7|32@0+ (0.1,0) [0|429496729.5] "km" EPB
"""


def test_an_id_the_foreign_dbc_uses_is_refused_naming_both_messages(tmp_path):
    text = EPB_DBC.read_text().replace("\n\nCM_ ", CLASH + "\n\nCM_ ", 1)
    (tmp_path / "x.dbc").write_text(text)
    with pytest.raises(DbcError, match=r"PLANT_Truth \(0x300.*VCU_Odometer"):
        merge_bench_frames(load_dbc(tmp_path / "x.dbc"), RoleMap(), tmp_path / "x.dbc")
    err = load_error(epb_profile(tmp_path, dbc_text=text))
    assert err.key == "station.dbc" and "PLANT_Truth" in str(err) and "VCU_Odometer" in str(err)
    assert str(err).count("expected") == 1 and "[roles.truth] present = false" in str(err)


def test_the_merged_dbc_reads_back_with_every_frame():
    db = load_station_dbc(EPB_DBC)
    again = cantools.database.load_string(db.as_dbc_string(), database_format="dbc", strict=True)
    assert {m.name for m in again.messages} == {m.name for m in db.messages}
    fb = again.get_message_by_name("ACT_Feedback")
    assert fb.is_extended_frame and fb.is_fd and fb.length == 16


# ---------------------------------------------------------------- the bench, the plant and the ECU with absent roles

class _Sent:
    """A bus stand-in that keeps what is sent."""

    def __init__(self) -> None:
        self.frames: list[can.Message] = []

    def send(self, msg: can.Message) -> None:
        self.frames.append(msg)


class _Heard:
    """The logger's part _await_first_frames reads."""

    def __init__(self, *roles: str) -> None:
        self.first_seen = dict.fromkeys(roles, 0.0)


def _bench(tmp_path: Path, **opts) -> BenchRun:
    return BenchRun(load_profile(epb_profile(tmp_path)), RunOptions(ecu="external", plant="external", **opts))


def test_the_request_goes_out_in_the_ecus_own_values(tmp_path):
    run = _bench(tmp_path)
    step = load_profile(epb_profile(tmp_path)).requests[0]
    msg = run._request_msg(step, step.target)
    assert msg.is_extended_id and msg.arbitration_id == 0x18FF1027
    raw = run.db.get_message_by_name("VCU_PbRequest").decode(msg.data, decode_choices=False)
    assert raw["PbReqMode"] == 5  # APPLY = "Close"
    assert raw["PbReqTarget"] == pytest.approx(78.30, abs=0.01)  # 492 rad in its revolutions
    assert raw["PbReqValid"] == 1 and raw["PbReqSource"] == 0  # not mapped: their start values
    assert set(run._request_nums) == {"mode"}  # no target_type, no controller signal: not sent


def test_with_no_status_role_the_ecu_is_there_from_its_first_command(tmp_path):
    run = _bench(tmp_path, first_frames_timeout=0.05)
    assert run.ecu.alive_role == "command"
    assert run._await_first_frames(_Heard("sensors", "command")) is None
    with pytest.raises(HilTimeout, match=r"no command frames within 0.05 s .*heard on the bus: sensors\)"):
        run._await_first_frames(_Heard("sensors"))


def test_with_a_status_role_the_bench_waits_for_status(tmp_path):
    p = tmp_path / "p.toml"
    p.write_text('[profile]\nduration = "1 s"\n' + REQUESTS)
    run = BenchRun(load_profile(p), RunOptions(ecu="external", plant="external", first_frames_timeout=0.05))
    with pytest.raises(HilTimeout, match="no status frames"):
        run._await_first_frames(_Heard("sensors", "command"))


def _bench_dbc_profile(tmp_path: Path, roles: str, duration: str = "1 s") -> Path:
    p = tmp_path / "p.toml"
    p.write_text(f'[profile]\nduration = "{duration}"\n' + REQUESTS + roles)
    return p


def test_the_plant_sends_no_force_frame_when_the_ecu_has_no_force_sensor(tmp_path):
    prof = load_profile(_bench_dbc_profile(tmp_path, "[roles.force]\npresent = false\n"))
    roles = prof.station.role_map()
    bus = _Sent()
    plant = PlantProcess(prof.plant, prof.run, bus, FrameCodec(load_station_dbc(prof.station.dbc, roles), roles))
    plant._send_measurements(plant.plant.state)
    plant.send_truth()
    assert [m.arbitration_id for m in bus.frames] == [0x120, 0x300]  # PLANT_Sensors, PLANT_Truth


def test_the_virtual_ecu_sends_no_status_frame_when_the_role_is_absent(tmp_path):
    prof = load_profile(_bench_dbc_profile(tmp_path, "[roles.status]\npresent = false\n"))
    roles = prof.station.role_map()
    bus = _Sent()
    ecu = EcuProcess(prof.ecu, prof.run, bus, FrameCodec(load_station_dbc(prof.station.dbc, roles), roles))
    ecu.send_status()
    assert [m.arbitration_id for m in bus.frames] == [0x210]  # ECU_Internals only


@pytest.mark.slow
def test_a_loop_without_status_and_force_frames_closes_and_is_judged(tmp_path):
    """The virtual ECU and plant in lockstep with no ECU_Status and no PLANT_ClampForce on the bus:
    the power cut is inferred from the commands, the force is PLANT_Truth's."""
    verdicts = ('[[verdicts]]\nmetric = "power_cut_time"\nmax = "1.4 s"\n'
                '[[verdicts]]\nmetric = "final_force"\nmin = "1 kN"\n'
                '[[verdicts]]\nmetric = "final_angle_error"\nmin = "-2 rad"\nmax = "2 rad"\n')
    p = _bench_dbc_profile(tmp_path, verdicts + "[roles.force]\npresent = false\n[roles.status]\npresent = false\n",
                           duration="1.6 s")
    log = tmp_path / "run.mcap"
    res = hil("run", str(p), "--lockstep", "--log", str(log), cwd=tmp_path, timeout=300)
    assert res.returncode == 0, res.stdout[-800:] + res.stderr[-800:]
    with RunLogReader(log) as r:
        verdict = [v for _t, v in r.iter_json("/bench/verdict")][-1]
        ids = {m.arbitration_id for m, _sender in r.iter_frames()}
    assert 0x200 not in ids and 0x121 not in ids  # no ECU_Status, no PLANT_ClampForce
    metrics = {m["name"]: m["value"] for m in verdict["metrics"]}
    assert 0.1 < metrics["power_cut_time"] < 1.4 and "ecu_faults" not in metrics


@pytest.mark.slow
def test_the_virtual_ecu_and_plant_close_the_loop_on_epb_x7s_dbc(tmp_path):
    """The bench's own ECU and plant, on EPB-X7's DBC and role map alone: its request values, no status,
    no force sensor; PLANT_Truth and ECU_Internals beside its frames; the log attaches the merged DBC."""
    verdicts = ('[[verdicts]]\nmetric = "final_angle_error"\nmin = "-0.5 rad"\nmax = "0.5 rad"\n'
                '[[verdicts]]\nmetric = "power_cut_time"\nmax = "1.2 s"\n'
                '[[verdicts]]\nmetric = "angle_hold_drift"\nmin = "-0.1 rad"\nmax = "0.1 rad"\n')
    log = tmp_path / "run.mcap"
    res = hil("run", str(epb_profile(tmp_path, extra=verdicts)), "--lockstep", "--log", str(log), cwd=tmp_path,
              timeout=300)
    assert res.returncode == 0, res.stdout[-800:] + res.stderr[-800:]
    with RunLogReader(log) as r:
        dbc = next(data for name, kind, data in r.attachments if kind == "text/x-dbc")
        names = {m.name for m in cantools.database.load_string(dbc.decode(), database_format="dbc").messages}
        topics = r.topics()
    assert {"PLANT_Truth", "ECU_Internals", "ACT_Feedback", "VCU_PbRequest"} <= names
    assert topics.get("/plant/truth", 0) > 0 and topics.get("/ecu/internals", 0) > 0


def test_a_profile_whose_role_map_does_not_fit_the_dbc_loads_and_fails_at_start(tmp_path):
    """The bench's default roles on EPB-X7's DBC: no label check at load (no BENCH_BrakeRequest to check);
    the codec refuses it when the run starts, naming the message and what the DBC has."""
    p = load_profile(epb_profile(tmp_path, roles=""))
    with pytest.raises(DbcError, match="needs message .ECU_MotorCommand., which the DBC does not define"):
        FrameCodec(load_station_dbc(p.station.dbc, p.station.role_map()), p.station.role_map())
