"""`hil monitor`: the bus-free state (BusMonitor) on synthetic frames, and the command on a real bus."""

from __future__ import annotations

import re
import subprocess
import sys
import threading
import time
from pathlib import Path

import can
import pytest

from hil.can.bus import open_bus, vcan_exists
from hil.can.busload import frame_bits
from hil.can.codec import FrameCodec, enum_value, load_dbc
from hil.can.embedded import EmbeddedBusServer
from hil.cli.main import main
from hil.monitor import BusMonitor, role_codec_for

ROOT = Path(__file__).resolve().parents[1]
PROFILE = ROOT / "bench_profiles" / "iepb_smc_492.toml"
CODEC = FrameCodec.from_file()


def _at(msg: can.Message, t: float) -> can.Message:
    msg.timestamp = t
    return msg


def sensors(counter: int, t: float, angle: float = 492.0) -> can.Message:
    return _at(CODEC["sensors"].encode({"angle": angle, "current": 1.5}, counter), t)


def command(counter: int, t: float, duty: float = 40.0) -> can.Message:
    return _at(CODEC["command"].encode({"duty": duty, "enable": 1}, counter), t)


def status(counter: int, t: float, state: str = "HOLD", fault: str = "NONE") -> can.Message:
    db = CODEC.db
    return _at(CODEC["status"].encode({"state": enum_value(db, "ECU_Status", "State", state),
                                       "fault_code": enum_value(db, "ECU_Status", "FaultCode", fault),
                                       "active_controller": enum_value(db, "ECU_Status", "ActiveController",
                                                                       "SMC")}, counter), t)


def stream(make, period: float, n: int, t0: float = 100.0) -> list[can.Message]:
    return [make(k % 15, t0 + k * period) for k in range(n)]


def monitor(**kw) -> BusMonitor:
    return BusMonitor(CODEC, **kw)


# ---------------------------------------------------------------- rate

def test_rate_is_frames_in_the_sliding_window():
    mon = monitor(window=1.0)
    mon.add_all(stream(sensors, 0.01, 301))  # 100 Hz for 3 s: t = 100.00 .. 103.00
    assert mon.rate(CODEC["sensors"].frame_id) == pytest.approx(100.0)
    assert mon.rate(CODEC["sensors"].frame_id, now=103.5) == pytest.approx(50.0, abs=1.0)  # the stream stopped
    assert mon.rate(CODEC["sensors"].frame_id, now=104.01) == 0.0
    assert mon.rows(now=104.01)[0].count == 301  # the count stays


def test_rate_before_a_full_window_is_over_the_time_seen():
    mon = monitor(window=1.0)
    mon.add_all(stream(sensors, 0.01, 51))  # 0.5 s of a 100 Hz stream
    assert mon.rate(CODEC["sensors"].frame_id) == pytest.approx(100.0, rel=0.03)
    one = monitor(window=1.0)
    one.add(sensors(0, 5.0))
    assert one.rate(CODEC["sensors"].frame_id) == pytest.approx(10.0)  # one frame is not a MHz rate


def test_two_messages_have_their_own_rates():
    mon = monitor()
    frames = stream(sensors, 0.001, 2000) + stream(status, 0.01, 200)
    mon.add_all(sorted(frames, key=lambda m: m.timestamp))
    now = 100.0 + 1.999
    assert mon.rate(CODEC["sensors"].frame_id, now) == pytest.approx(1000.0, rel=0.002)
    assert mon.rate(CODEC["status"].frame_id, now) == pytest.approx(100.0, rel=0.02)


# ---------------------------------------------------------------- E2E and DLC

def test_a_corrupted_frame_is_a_crc_error():
    mon = monitor()
    frames = stream(command, 0.001, 20)
    bad = frames[7]
    bad.data[2] ^= 0x40  # a bit flipped in MotorDuty: the CRC no longer matches
    mon.add_all(frames)
    st = mon.counts("ECU_MotorCommand")
    assert (st.count, st.crc_errors, st.counter_errors, st.dlc_errors) == (20, 1, 0, 0)
    assert st.lost == 1  # the frame after it steps the counter by 2 past the last good one
    row = next(r for r in mon.rows() if r.name == "ECU_MotorCommand")
    assert (row.crc_errors, row.counter_errors) == (1, 0)


def test_a_repeated_counter_is_a_counter_error():
    mon = monitor()
    mon.add_all([sensors(3, 1.000), sensors(4, 1.001), sensors(4, 1.002), sensors(5, 1.003)])
    st = mon.counts("PLANT_Sensors")
    assert (st.counter_errors, st.crc_errors, st.lost) == (1, 0, 0)


def test_a_counter_jump_past_the_limit_is_a_counter_error_a_small_one_lost_frames():
    mon = monitor()
    mon.add_all([sensors(0, 1.000), sensors(2, 1.001), sensors(9, 1.002), sensors(10, 1.003)])
    st = mon.counts("PLANT_Sensors")
    assert st.lost == 1  # 0 -> 2: one frame missing, the frame accepted
    assert st.counter_errors == 1  # 2 -> 9: stale or replayed, rejected (then resynchronised on)


def test_a_wrong_dlc_is_counted_and_not_decoded():
    mon = monitor()
    good = sensors(0, 1.0)
    short = can.Message(arbitration_id=good.arbitration_id, is_extended_id=False, data=good.data[:6],
                        timestamp=1.001)
    mon.add_all([good, short])
    st = mon.counts("PLANT_Sensors")
    assert (st.count, st.dlc_errors, st.crc_errors, st.counter_errors) == (2, 1, 0, 0)
    row = mon.rows()[0]
    assert row.dlc_errors == 1 and row.signals.startswith("DLC 6, expected 8")


def test_messages_without_e2e_show_no_e2e_figures():
    mon = monitor()
    truth = CODEC["truth"].encode({"stage": 2, "angle": 10.0, "force": 5.0, "speed": 1.0})
    mon.add(_at(truth, 1.0))
    row = mon.rows()[0]
    assert row.name == "PLANT_Truth" and (row.crc_errors, row.counter_errors, row.lost) == (None, None, None)
    assert "Stage=I2_CLAMP" in row.signals and "TrueAngle=10 rad" in row.signals


# ---------------------------------------------------------------- unknown, signals, ECU state

def test_unknown_ids_are_counted():
    mon = monitor()
    mon.add_all([can.Message(arbitration_id=0x7FF, data=b"\x01\x02", is_extended_id=False, timestamp=1 + i * 0.1)
                 for i in range(5)])
    mon.add(can.Message(arbitration_id=0x120, data=bytes(8), is_extended_id=True, timestamp=2.0))  # not 0x120 std
    mon.add(sensors(0, 2.0))
    assert (mon.unknown_ids, mon.unknown_frames, mon.total) == (2, 6, 7)
    rows = mon.rows()
    assert [(r.id_text, r.name) for r in rows] == [("0x120", "PLANT_Sensors"), ("0x7FF", None),
                                                   ("0x00000120", None)]
    assert rows[1].signals == "01 02" and rows[1].count == 5


def test_last_signals_in_physical_units_and_enums_by_label():
    mon = monitor()
    mon.add_all([sensors(0, 1.0, angle=100.0), sensors(1, 1.001, angle=492.125)])
    mon.add(status(0, 1.002, "FAULT", "OVERCURRENT"))
    text = {r.name: r.signals for r in mon.rows()}
    assert text["PLANT_Sensors"] == "ShaftAngle=492.125 rad, MotorCurrent=1.5 A"  # counter and CRC in their columns
    assert text["ECU_Status"].startswith("State=FAULT, FaultCode=OVERCURRENT, ActiveController=SMC")
    assert mon.ecu_state() == {"state": "FAULT", "fault_code": "OVERCURRENT", "active_controller": "SMC"}


def test_no_ecu_state_before_a_status_frame():
    mon = monitor()
    mon.add(sensors(0, 1.0))
    assert mon.ecu_state() is None


# ---------------------------------------------------------------- bus load

def test_bus_load_of_a_known_frame_set():
    mon = monitor(bitrate=500_000, window=1.0)
    frames = sorted(stream(sensors, 0.001, 2000) + stream(status, 0.01, 200), key=lambda m: m.timestamp)
    mon.add_all(frames)  # 2 s: the last second fills the window
    now = frames[-1].timestamp
    in_window = [m for m in frames if now - 1.0 < m.timestamp <= now]
    bits = sum(frame_bits(m.arbitration_id, bytes(m.data), m.is_extended_id) for m in in_window)
    assert mon.bus_load(now) == pytest.approx(bits / 500_000)
    # an 8-byte standard frame is 111..135 bits on the wire (DESIGN.md): 1100 of them a second
    assert 1100 * 111 / 500_000 <= mon.bus_load(now) <= 1100 * 135 / 500_000


def test_bus_load_falls_when_the_bus_goes_quiet():
    mon = monitor()
    mon.add_all(stream(sensors, 0.001, 1000))
    busy = mon.bus_load()
    assert busy > 0.1
    assert mon.bus_load(now=100.999 + 0.5) == pytest.approx(busy / 2, rel=0.01)
    assert mon.bus_load(now=100.999 + 1.0) == 0.0


def test_a_foreign_dbc_keeps_the_roles_that_fit(tmp_path):
    dbc = tmp_path / "foreign.dbc"
    dbc.write_text('VERSION ""\n\nNS_ :\n\nBS_:\n\nBU_: ECU\n\n'
                   'BO_ 512 ECU_Status: 2 ECU\n SG_ State : 0|4@1+ (1,0) [0|4] "" Vector__XXX\n\n'
                   'BO_ 100 Other: 1 ECU\n SG_ X : 0|8@1+ (1,0) [0|255] "" Vector__XXX\n\n'
                   'VAL_ 512 State 0 "IDLE" 2 "HOLD" ;\n')
    codec = role_codec_for(load_dbc(dbc))
    assert list(codec.by_role) == []  # ECU_Status here has no counter/CRC/FaultCode: not the bench's
    mon = BusMonitor(codec)
    mon.add(can.Message(arbitration_id=100, data=b"\x07", is_extended_id=False, timestamp=1.0))
    assert mon.rows()[0].signals == "X=7" and mon.rows()[0].role is None


# ---------------------------------------------------------------- the command

def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.skipif(vcan_exists("vcan0"), reason="this machine has a vcan0, the monitor's default")
def test_no_bus_and_no_vcan0_is_a_usage_error(capsys, monkeypatch):
    port = _free_port()  # nothing serves there (the default port may be another run's)
    monkeypatch.setattr("hil.cli.monitor.SERVE_PORT", port)
    assert main(["monitor", "--duration", "0.1", "--no-live"]) == 2
    err = capsys.readouterr().err
    assert f"no `hil bus serve` on 127.0.0.1:{port}" in err
    assert f"run the bench on it (`hil run PROFILE --bus remote:ws://127.0.0.1:{port}/`)" in err


@pytest.mark.skipif(vcan_exists("vcan0"), reason="this machine has a vcan0, the monitor's default")
def test_no_bus_watches_a_hil_bus_serve_on_its_default_port(capsys, monkeypatch):
    """What the hints promise: with no vcan0, `hil monitor` alone watches the bus `hil bus serve` serves."""
    port = _free_port()
    with EmbeddedBusServer(port=port) as server:
        monkeypatch.setattr("hil.cli.monitor.SERVE_PORT", port)
        with open_bus(server.spec) as client:
            done = threading.Event()

            def send() -> None:
                while not done.is_set():
                    client.send(sensors(0, 0.0))
                    time.sleep(0.01)

            th = threading.Thread(target=send, daemon=True)
            th.start()
            try:
                rc = main(["monitor", "--duration", "0.5", "--no-live"])
            finally:
                done.set()
                th.join(5)
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    assert f"watching remote:ws://127.0.0.1:{port}/" in cap.err
    assert "PLANT_Sensors" in cap.out


def test_the_default_port_is_hil_bus_serves():
    from can_remote import DEFAULT_PORT

    import hil.cli.monitor

    assert hil.cli.monitor.SERVE_PORT == DEFAULT_PORT


def test_a_missing_vcan_says_what_naming_no_bus_does_for_each_command(capsys):
    """The monitor only listens: its hint is not the bench's ("its embedded bus"), and both are true."""
    assert main(["monitor", "--bus", "socketcan:vcan9", "--duration", "0.1", "--no-live"]) == 2
    err = capsys.readouterr().err
    assert "sudo ip link add dev vcan9 type vcan" in err
    assert "embedded bus" not in err
    assert "Or name no bus: `hil monitor` then watches vcan0 where it exists, else the bus of a `hil bus serve`" in err
    assert main(["run", str(PROFILE), "--bus", "socketcan:vcan9", "--no-live"]) == 2
    assert "Or name no bus: the bench then uses its embedded bus" in capsys.readouterr().err


def test_dbc_and_profile_together_are_a_usage_error(capsys):
    rc = main(["monitor", "--dbc", str(ROOT / "dbc" / "brake_hil.dbc"), "--profile", str(PROFILE),
               "--bus", "virtual:x", "--duration", "0.1"])
    assert rc == 2 and "--dbc" in capsys.readouterr().err


def test_monitor_on_a_virtual_bus_prints_the_final_table(capsys):
    """In-process, on python-can's virtual bus: the --profile path and the table's layout."""
    rc = main(["monitor", "--profile", str(PROFILE), "--bus", "virtual:hil-monitor-test", "--duration", "0.2",
               "--no-live"])
    out = capsys.readouterr().out
    assert rc == 0
    assert "ECU: no status frame seen" in out and "load 0.0 % of 1 Mbit/s" in out
    assert re.search(r"ID\s+message\s+role\s+from\s+count\s+Hz\s+DLC err\s+CRC err\s+ctr err\s+lost\s+last signals",
                     out)


def _table(out: str) -> dict[str, list[str]]:
    """Rows of the printed table by message name ('?' + ID for unknown IDs)."""
    rows = {}
    for line in out.splitlines():
        tokens = line.split()
        if tokens and re.fullmatch(r"0x[0-9A-F]+", tokens[0]):
            rows[tokens[1] if tokens[1] != "?" else f"?{tokens[0]}"] = tokens
    return rows


@pytest.mark.slow
def test_hil_monitor_on_the_embedded_bus():
    """Frames encoded with the real DBC from a python-can client, some with a bad CRC; `hil monitor` sees them."""
    period = 0.005  # one tick: PLANT_Sensors every tick (200 Hz), ECU_MotorCommand every 2nd (100 Hz),
    # ECU_Status every 10th (20 Hz), an unknown ID every 20th (10 Hz); every 10th command has a bad CRC
    stop = threading.Event()
    sent = {"bad_crc": 0}

    def send(bus: can.BusABC) -> None:
        n = {"s": 0, "c": 0, "st": 0}
        t0 = time.monotonic()
        k = 0
        while not stop.is_set():
            bus.send(sensors(n["s"] % 15, 0.0))
            n["s"] += 1
            if k % 2 == 0:
                msg = command(n["c"] % 15, 0.0)
                if n["c"] % 10 == 5:
                    msg.data[0] ^= 0xFF
                    sent["bad_crc"] += 1
                bus.send(msg)
                n["c"] += 1
            if k % 10 == 0:
                bus.send(status(n["st"] % 15, 0.0))
                n["st"] += 1
            if k % 20 == 0:
                bus.send(can.Message(arbitration_id=0x7FF, data=b"\xde\xad", is_extended_id=False))
            k += 1
            time.sleep(max(0.0, t0 + k * period - time.monotonic()))  # an absolute schedule

    with EmbeddedBusServer() as server:
        client = open_bus(server.spec)
        th = threading.Thread(target=send, args=(client,), daemon=True)
        th.start()
        try:
            proc = subprocess.run([sys.executable, "-m", "hil.cli.main", "monitor", "--bus", str(server.spec),
                                   "--duration", "1.5", "--no-live"], capture_output=True, text=True, timeout=60)
        finally:
            stop.set()
            th.join(5)
            client.shutdown()
    assert proc.returncode == 0, proc.stderr
    out = proc.stdout
    rows = _table(out)
    assert {"PLANT_Sensors", "ECU_MotorCommand", "ECU_Status", "?0x7FF"} <= set(rows), out
    # columns: ID message role from count Hz DLC CRC ctr lost signals...
    for name, hz in (("PLANT_Sensors", 200), ("ECU_MotorCommand", 100), ("ECU_Status", 20), ("?0x7FF", 10)):
        assert float(rows[name][5]) == pytest.approx(hz, rel=0.2), (name, out)
    sens, cmd = rows["PLANT_Sensors"], rows["ECU_MotorCommand"]
    assert sens[2:4] == ["sensors", "PLANT"] and cmd[2:4] == ["command", "ECU"]
    assert sens[6:9] == ["0", "0", "0"]  # DLC, CRC, counter errors
    count, crc_err = int(cmd[4]), int(cmd[7])
    assert abs(crc_err - count / 10) <= 2 and crc_err > 0, out
    assert cmd[8] == "0"  # a rejected frame's counter is not an error of the next one: it shows as lost
    assert "ShaftAngle=492 rad" in " ".join(sens) and "MotorDuty=40 %" in " ".join(cmd)
    assert "ECU: HOLD  ·  fault NONE  ·  controller SMC" in out
    assert "unknown IDs: 1 (" in out
    load = float(re.search(r"load ([0-9.]+) % of 1 Mbit/s", out).group(1))
    expected = (200 * frame_bits(0x120, bytes(8)) + 100 * frame_bits(0x100, bytes(4))
                + 20 * frame_bits(0x200, bytes(8)) + 10 * frame_bits(0x7FF, bytes(2))) / 1e6 * 100
    assert load == pytest.approx(expected, rel=0.25), out


@pytest.mark.slow
def test_ctrl_c_ends_the_monitor_cleanly_with_its_table():
    import signal

    with EmbeddedBusServer() as server:
        client = open_bus(server.spec)
        try:
            proc = subprocess.Popen([sys.executable, "-m", "hil.cli.main", "monitor", "--bus", str(server.spec),
                                     "--no-live"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            try:
                assert "watching" in proc.stderr.readline()  # the bus is open: frames from now on are seen
                for k in range(20):
                    client.send(sensors(k % 15, 0.0))
                time.sleep(0.5)
                proc.send_signal(signal.SIGINT)
                out, err = proc.communicate(timeout=20)
            finally:
                if proc.poll() is None:
                    proc.kill()
                    proc.communicate()
        finally:
            client.shutdown()
    assert proc.returncode == 0, err
    assert _table(out)["PLANT_Sensors"][4] == "20"


# ---------------------------------------------------------------- the bench's UDS frames, runs one after another

def test_the_benchs_uds_frames_are_diagnostics_not_unknown():
    """The end-of-run DTC read of the virtual ECU (0x18DA10F1 -> 0x18DAF110): named, its service read."""
    from hil.sections import DiagSection

    mon = BusMonitor(role_codec_for(load_dbc()), raw_frames=DiagSection().frames())
    mon.add(can.Message(arbitration_id=0x18DA10F1, data=bytes.fromhex("031902ff"), is_extended_id=True,
                        timestamp=1.0))
    mon.add(can.Message(arbitration_id=0x18DAF110, data=bytes.fromhex("035902ff"), is_extended_id=True,
                        timestamp=1.001))
    mon.add(can.Message(arbitration_id=0x7FF, data=b"\x01", is_extended_id=False, timestamp=1.002))
    assert mon.unknown_frames == 1 and mon.unknown_ids == 1  # only the 0x7FF
    rows = {r.name: r for r in mon.rows()}
    req, resp = rows["UDS request"], rows["UDS response"]
    assert (req.role, req.sender, req.signals) == ("diag", "tester", "SF 19 02 ff: ReadDTCInformation")
    assert (resp.sender, resp.signals) == ("ECU", "SF 59 02 ff: ReadDTCInformation response")
    assert req.id_text == "0x18DA10F1"


def test_a_stream_that_starts_again_after_a_silence_is_a_new_run_not_a_counter_error():
    codec = FrameCodec(load_dbc())
    mon = BusMonitor(codec)
    for k in range(8):  # one run: counters 0..7
        mon.add(sensors(k, 1.0 + k * 1e-3))
    for k in range(5):  # the next run, 3 s later, its counters from 0 again
        mon.add(sensors(k, 4.0 + k * 1e-3))
    st = mon.counts("PLANT_Sensors")
    assert st.counter_errors == 0 and st.lost == 0 and st.restarts == 1
    mon.add(sensors(9, 4.006))  # within a run a jump is still an error
    assert mon.counts("PLANT_Sensors").counter_errors == 1


def test_the_monitor_shows_the_uds_frames_of_a_run_as_diagnostics(capsys):
    done = threading.Event()

    def send() -> None:
        with can.Bus(interface="virtual", channel="hil-monitor-uds") as bus:
            while not done.is_set():
                bus.send(can.Message(arbitration_id=0x18DA10F1, data=bytes.fromhex("031902ff"), is_extended_id=True))
                time.sleep(0.02)

    th = threading.Thread(target=send, daemon=True)
    th.start()
    try:
        rc = main(["monitor", "--bus", "virtual:hil-monitor-uds", "--duration", "0.4", "--no-live"])
    finally:
        done.set()
        th.join(5)
    out = capsys.readouterr().out
    assert rc == 0
    assert "unknown IDs: 0 (0 frames)" in out
    assert re.search(r"0x18DA10F1\s+UDS request\s+diag\s+tester\s", out), out
    assert "SF 19 02 ff: ReadDTCInformation" in out
