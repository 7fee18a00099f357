"""The rest bus: `[restbus.<Message>]` loaded against the DBC, its schedule on a fake clock, its frame
faults by message name, `[station] fd`, and its frames in the log of a lockstep run."""

from __future__ import annotations

import contextlib
import shutil
import threading
from pathlib import Path

import can
import pytest
from hilrun import hil
from test_byo_ecu_program import VEHICLE_MISSING, Bench  # the foreign ECU's world, of its own tests

from hil.bench.restbus import RestBus, RestbusThread
from hil.bench.runner import BenchRun, RunOptions
from hil.can.bus import BusSpec
from hil.can.codec import load_dbc
from hil.can.e2e import e2e_crc
from hil.errors import ProfileError
from hil.log.reader import RunLogReader
from hil.profile import load_profile
from tests.lockstep_golden import digest

HERE = Path(__file__).parent / "restbus"
DBC = HERE / "vehicle.dbc"
VEHICLE_ID = 0x18FF0127
HEAD = """
[profile]
duration = "0.5 s"
[station]
dbc = "vehicle.dbc"
[[requests]]
at = "0.05 s"
mode = "apply"
target = "300 rad"
"""
VEHICLE = """
[restbus.VCU_Vehicle]
e2e = true
data_id = 0xFF01
counter = "VcuAlive"
crc = "VcuCrc"
IgnitionState = "On"
LongAccel = -0.5
"""


def profile_file(tmp_path: Path, body: str) -> Path:
    shutil.copy(DBC, tmp_path / "vehicle.dbc")
    path = tmp_path / "p.toml"
    path.write_text(HEAD + body)
    return path


def restbus_of(tmp_path: Path, body: str) -> RestBus:
    p = load_profile(profile_file(tmp_path, body))
    return RestBus.of(p.station.restbus, load_dbc(p.station.dbc), faults=p.faults, seed=p.seed)


# ------------------------------------------------------------------ the loader

def test_an_entry_resolves_labels_and_takes_the_dbc_cycle_or_its_own(tmp_path):
    p = load_profile(profile_file(tmp_path, VEHICLE + '[restbus.VEH_Body]\ncycle = "50 ms"\nDoorOpen = "Open"\n'))
    veh, body = p.station.restbus["VCU_Vehicle"], p.station.restbus["VEH_Body"]
    assert (veh.cycle, veh.e2e, veh.data_id, veh.counter, veh.crc) == (0.02, True, 0xFF01, "VcuAlive", "VcuCrc")
    assert veh.values == {"IgnitionState": 2.0, "LongAccel": -0.5} and veh.labels == {"IgnitionState": "On"}
    assert (body.cycle, body.values, body.e2e) == (0.05, {"DoorOpen": 1.0}, False)


@pytest.mark.parametrize("body, key, says, offers", [
    ('[restbus.VCU_Vehicles]\nIgnitionState = "On"\n', "restbus.VCU_Vehicles", "no such message",
     "VCU_Vehicle, VEH_Body, VEH_Wheels"),
    ('[restbus.ECU_Status]\nState = 0\n', "restbus.ECU_Status", "role 'status'", "a message no role maps"),
    ('[restbus.VEH_Body]\nDoorOpen = "Closed"\n', "restbus.VEH_Body.cycle", "no GenMsgCycleTime",
     'cycle = "20 ms"'),
    ('[restbus.VCU_Vehicle]\nIgnition = "On"\n', "restbus.VCU_Vehicle.Ignition", "no signal Ignition",
     "IgnitionState, Standstill"),
    ('[restbus.VCU_Vehicle]\nIgnitionState = "Run"\n', "restbus.VCU_Vehicle.IgnitionState", "not a label",
     "Off, Acc, On, Crank"),
    ('[restbus.VCU_Vehicle]\nVehicleSpeed = 300.0\n', "restbus.VCU_Vehicle.VehicleSpeed", "outside",
     "0..250.996"),
    ('[restbus.VCU_Vehicle]\nVehicleSpeed = "fast"\n', "restbus.VCU_Vehicle.VehicleSpeed", "not a label",
     "a number (it has no value table)"),
    ('[restbus.VCU_Vehicle]\ne2e = true\ncounter = "VcuAlive"\n', "restbus.VCU_Vehicle.e2e", "counter and crc",
     "VcuCrc, VcuAlive"),
    ('[restbus.VCU_Vehicle]\ncounter = "Alive"\n', "restbus.VCU_Vehicle.counter", "no signal 'Alive'",
     "VcuCrc, VcuAlive"),
    ('[restbus.VCU_Vehicle]\ncounter = "VcuAlive"\nVcuAlive = 3\n', "restbus.VCU_Vehicle.VcuAlive", "counter",
     "the bench makes it"),
    ('[restbus.VCU_Vehicle]\ne2e = true\ncounter = "VcuCrc"\ncrc = "VcuAlive"\ndata_id = 1\n',
     "restbus.VCU_Vehicle.crc", "must be one whole byte", "an 8-bit signal on one byte"),
    ('[restbus.VCU_Vehicle]\ne2e = true\ncounter = "VcuAlive"\ncrc = "VcuCrc"\n', "restbus.VCU_Vehicle.data_id",
     "no E2EDataID attribute", "a data_id 0..65535"),
    ('[restbus.VCU_Vehicle]\ncycle = "0 ms"\n', "restbus.VCU_Vehicle.cycle", "below", "at least 0.0001"),
    (VEHICLE + '[[faults]]\nkind = "stop"\ntarget = "VEH_Body"\nstart = "0.1 s"\n', "faults[0].target",
     "'VEH_Body'", "VCU_Vehicle"),
    ('[restbus.VEH_Body]\ncycle = "50 ms"\n[[faults]]\nkind = "freeze_counter"\ntarget = "VEH_Body"\n'
     'start = "0.1 s"\n', "faults[0].kind", "no alive counter", "signals.counter"),
])
def test_a_bad_entry_is_refused_naming_file_key_and_what_the_dbc_offers(tmp_path, body, key, says, offers):
    with pytest.raises(ProfileError) as ei:
        load_profile(profile_file(tmp_path, body))
    text = str(ei.value)
    assert "\n" not in text and str(tmp_path / "p.toml") in text and f"'{key}'" in text, text
    assert says in text and offers in text, text


def test_hil_check_refuses_a_bad_entry_with_exit_2_and_one_line(tmp_path):
    path = profile_file(tmp_path, '[restbus.VCU_Vehicle]\nIgnitionState = "Run"\n')
    res = hil("check", str(path), cwd=tmp_path)
    assert res.returncode == 2 and res.stdout == "", res
    assert res.stderr.count("\n") == 1 and "restbus.VCU_Vehicle.IgnitionState" in res.stderr, res.stderr


# ------------------------------------------------------------------ the schedule (fake clock: run times)

def test_frames_come_on_an_absolute_grid_with_counter_crc_and_start_values(tmp_path):
    rb = restbus_of(tmp_path, VEHICLE + '[restbus.VEH_Body]\ncycle = "50 ms"\n')
    db = load_dbc(DBC)
    at = {t: [m.arbitration_id for m in rb.due(t)] for t in (0.0, 0.01, 0.0199, 0.02, 0.045, 0.05, 0.06)}
    assert at == {0.0: [VEHICLE_ID, 0x500], 0.01: [], 0.0199: [], 0.02: [VEHICLE_ID], 0.045: [VEHICLE_ID],
                  0.05: [0x500], 0.06: [VEHICLE_ID]}
    [msg] = rb.due(0.08)
    assert msg.is_extended_id and not msg.is_fd and len(msg.data) == 8
    values = db.decode_message(msg.arbitration_id, bytes(msg.data))
    assert values["VcuAlive"] == 4 and str(values["IgnitionState"]) == "On" and values["LongAccel"] == -0.5
    assert str(values["Standstill"]) == "Standstill"  # not given: its GenSigStartValue
    assert msg.data[0] == e2e_crc(0xFF01, msg.data, 0)
    body = db.decode_message(0x500, bytes(rb.due(0.1)[-1].data))
    assert body["OutsideTemp"] == 20  # GenSigStartValue 60 raw, offset -40


def test_a_late_call_sends_one_frame_and_skips_the_grid_points_it_slept_through(tmp_path):
    rb = restbus_of(tmp_path, VEHICLE)
    assert len(rb.due(0.0)) == 1
    assert len(rb.due(0.105)) == 1  # 0.02 .. 0.1 overslept: one frame, no burst
    assert rb.next_at() == pytest.approx(0.12)
    assert rb.due(0.11) == [] and len(rb.due(0.12)) == 1


def test_an_fd_message_goes_out_as_fd_with_bit_rate_switch(tmp_path):
    rb = restbus_of(tmp_path, '[restbus.VEH_Wheels]\nWheelSpeedFL = 12.5\n')
    [msg] = rb.due(0.0)
    assert msg.is_fd and msg.bitrate_switch and len(msg.data) == 12 and msg.arbitration_id == 0x510
    assert rb.next_at() == pytest.approx(0.01)  # its GenMsgCycleTime


def test_a_stop_fault_on_a_rest_bus_message_silences_it_for_its_window_only(tmp_path):
    rb = restbus_of(tmp_path, VEHICLE + '[[faults]]\nkind = "stop"\ntarget = "VCU_Vehicle"\nstart = "0.1 s"\n'
                                        'duration = "100 ms"\n')
    sent = [round(t, 3) for t in (k * 0.01 for k in range(31)) if rb.due(t)]
    assert sent == [0.0, 0.02, 0.04, 0.06, 0.08, 0.2, 0.22, 0.24, 0.26, 0.28, 0.3]
    assert rb.messages[0].gate.stats() == {"0:stop": 5}


def test_a_corrupt_crc_fault_on_a_rest_bus_message_inverts_its_crc(tmp_path):
    p = load_profile(profile_file(tmp_path, VEHICLE + '[[faults]]\nkind = "corrupt_crc"\ntarget = "VCU_Vehicle"\n'
                                                      'start = "0.02 s"\n'))
    assert p.faults[0].applied_by == "bench"
    rb = RestBus.of(p.station.restbus, load_dbc(DBC), faults=p.faults)
    good, bad = rb.due(0.0)[0], rb.due(0.02)[0]
    assert good.data[0] == e2e_crc(0xFF01, good.data, 0) and bad.data[0] == e2e_crc(0xFF01, bad.data, 0) ^ 0xFF


def test_the_thread_sends_what_is_due_by_its_clock(tmp_path):
    rb = restbus_of(tmp_path, VEHICLE)
    times = iter(k * 0.01 for k in range(1000))
    sent: list[can.Message] = []
    done = threading.Event()

    def send(msg: can.Message) -> None:
        sent.append(msg)
        if len(sent) == 5:
            done.set()
            thread._stop_event.set()

    thread = RestbusThread(rb, 100.0, send, clock=lambda: 100.0 + next(times))
    thread.start()
    assert done.wait(10.0)
    thread.stop()
    assert [m.data[1] >> 4 for m in sent] == [0, 1, 2, 3, 4] and thread.error is None


# ------------------------------------------------------------------ [station] fd and a run

def test_station_fd_opens_the_bench_bus_with_fd_and_hands_it_to_the_children(tmp_path):
    p = load_profile(profile_file(tmp_path, ""))
    assert not p.station.fd
    (tmp_path / "p.toml").write_text((tmp_path / "p.toml").read_text().replace("[station]", "[station]\nfd = true"))
    p = load_profile(tmp_path / "p.toml")
    run = BenchRun(p, RunOptions(bus=BusSpec("virtual", "restbus-fd"), out_dir=tmp_path))
    with contextlib.ExitStack() as stack:
        spec = run._open_bus(stack)
        assert spec.fd and spec.kwargs["fd"] is True and "--fd" in spec.to_argv() and run._bus is not None


def test_a_lockstep_run_logs_the_rest_bus_at_its_cycle_sent_by_the_bench_the_same_every_run(tmp_path):
    logs = [tmp_path / "a.mcap", tmp_path / "b.mcap"]
    for log in logs:
        res = hil("run", str(HERE / "restbus.toml"), "--lockstep", "--no-live", "--log", str(log), cwd=tmp_path)
        assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
    assert digest(logs[0]) == digest(logs[1])
    log = logs[0]
    with RunLogReader(log) as rl:
        frames = [(m.timestamp, m.arbitration_id, s) for m, s in rl.iter_frames() if m.arbitration_id in
                  (VEHICLE_ID, 0x500)]
    t0 = frames[0][0]
    vehicle = [round(t - t0, 6) for t, i, _ in frames if i == VEHICLE_ID]
    body = [round(t - t0, 6) for t, i, _ in frames if i == 0x500]
    assert vehicle == [round(k * 0.02, 6) for k in range(15)] and body == [0.0, 0.05, 0.1, 0.15, 0.2, 0.25]
    assert {s for _, _, s in frames} == {"bench"}


# ------------------------------------------------------------------ the foreign ECU takes the bench's rest bus

def _without(text: str, dropped: tuple[str, ...]) -> str:
    """A profile's text without the tables whose header starts with one of `dropped`."""
    keep, out = True, []
    for line in text.splitlines():
        if line.startswith("["):
            keep = not line.startswith(dropped)
        if keep:
            out.append(line)
    return "\n".join(out) + "\n"


def test_the_foreign_ecu_takes_the_rest_bus_and_stores_its_dtc_when_the_fault_stops_it(tmp_path):
    """fault_vehicle_timeout.toml's rest bus and fault (its role map and DTC verdicts aside), frame by frame
    into EPB-X7 (tests/byo_ecu/ecu.py) in simulated time: it closes on the bench's VCU_Vehicle, and the stop
    makes it store U1100-87 (0xD10087) and nothing else."""
    byo = Path(__file__).parent / "byo_ecu"
    shutil.copy(byo / "parking_brake.dbc", tmp_path / "parking_brake.dbc")
    text = _without((byo / "fault_vehicle_timeout.toml").read_text(), ("[roles", "[diag", "[[verdicts"))
    (tmp_path / "p.toml").write_text(text)
    p = load_profile(tmp_path / "p.toml")
    rb = RestBus.of(p.station.restbus, load_dbc(p.station.dbc), faults=p.faults, seed=p.seed)
    b = Bench()
    b.vehicle_on = False  # the bench's rest bus instead of the test's vehicle
    b.request = {"PbReqMode": "Close", "PbReqTarget": 78.3}
    while b.t < 0.5:
        for msg in rb.due(b.t):
            b.ecu.receive(msg, b.t)
        b.tick()
    assert set(b.ecu.dtcs.status) == {VEHICLE_MISSING} and b.ecu.state == "Fault"
    assert b.ecu.dtcs.status[VEHICLE_MISSING] & 0x08  # confirmed (testFailed cleared: the frame came back)
    assert any(duty > 0 for t, duty, _ in b.commands if t < 0.2)  # it closed before: the vehicle let it


@pytest.mark.slow
def test_a_real_time_run_sends_the_rest_bus_on_its_cycle_from_its_thread(tmp_path):
    log = tmp_path / "run.mcap"
    res = hil("run", str(HERE / "restbus.toml"), "--no-live", "--log", str(log), cwd=tmp_path)
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
    with RunLogReader(log) as rl:
        times = [m.timestamp for m, s in rl.iter_frames() if m.arbitration_id == VEHICLE_ID and s == "bench"]
    periods = sorted(b - a for a, b in zip(times, times[1:]))
    assert len(times) >= 12 and periods[len(periods) // 2] == pytest.approx(0.02, abs=1e-3)  # the median


@pytest.mark.slow
def test_an_fd_station_logs_the_fd_rest_bus_as_fd_and_the_stop_fault_silences_the_vehicle_frame(tmp_path):
    log = tmp_path / "run.mcap"
    res = hil("run", str(HERE / "restbus_fd.toml"), "--lockstep", "--no-live", "--log", str(log), cwd=tmp_path)
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
    with RunLogReader(log) as rl:
        frames = [(m.timestamp, m) for m, s in rl.iter_frames() if s == "bench" and m.arbitration_id != 0xA0]
        events = [e for _, e in rl.iter_json("/bench/events") if e.get("kind") == "fault"]
    t0 = frames[0][0]
    wheels = [m for _, m in frames if m.arbitration_id == 0x510]
    vehicle = [round(t - t0, 6) for t, m in frames if m.arbitration_id == VEHICLE_ID]
    assert len(wheels) == 100 and all(m.is_fd and m.bitrate_switch and len(m.data) == 12 for m in wheels)
    assert vehicle == [round(k * 0.02, 6) for k in range(25) if not 0.2 <= k * 0.02 < 0.35]
    assert {(e["target"], e["applied_by"]) for e in events} == {("VEH_Wheels", "bench"), ("VCU_Vehicle", "bench")}
