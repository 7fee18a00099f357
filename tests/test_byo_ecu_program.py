"""EPB-X7, the foreign parking-brake ECU of the bring-your-own-ECU guide (tests/byo_ecu/ecu.py),
tested alone: its DBC, its E2E, its logic on frames in simulated time (in process, against the
bench's IEPB plant), its UDS server, and the program itself on the embedded bus with CAN FD
frames and a can-isotp tester.

The bench cannot drive it from tests/byo_ecu/profile.toml until issue 12 is done; these tests
pin down what the ECU does, so that the bench's side can be built against it.
"""

from __future__ import annotations

import ast
import importlib.util
import math
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import can
import cantools
import isotp
import pytest
import udsoncan
import udsoncan.client
import udsoncan.connections
import udsoncan.exceptions

from hil.can.e2e import e2e_crc
from hil.can.embedded import start_embedded_bus_process
from hil.plant.base import PlantInput
from hil.plant.iepb import IepbPlant

ROOT = Path(__file__).resolve().parents[1]
HERE = ROOT / "tests" / "byo_ecu"
PROGRAM = HERE / "ecu.py"
DBC = HERE / "parking_brake.dbc"
BENCH_DBC = ROOT / "dbc" / "brake_hil.dbc"

_spec = importlib.util.spec_from_file_location("byo_ecu_program", PROGRAM)
E = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(E)

DB = cantools.database.load_file(str(DBC), database_format="dbc", strict=True)
REV = 2.0 * math.pi  # rad per revolution
FEEDBACK_MISSING, FEEDBACK_E2E, VEHICLE_MISSING = 0x511087, 0x511083, 0xD10087


def _opts(*argv: str):
    return E.parser().parse_args(list(argv))


class Bench:
    """The ECU's world in simulated time, frame by frame: the vehicle, the requester, the actuator
    (the bench's IEPB plant), each sending what its DBC says, with counters and CRCs."""

    def __init__(self, *argv: str, ignition: str = "On", speed: float = 0.0):
        self.ecu = E.ParkingBrakeEcu(DB, _opts(*argv))
        self.tx = {n: E.Frame(DB.get_message_by_name(n), True) for n in (E.REQUEST, E.VEHICLE, E.FEEDBACK)}
        self.rx = E.Frame(DB.get_message_by_name(E.COMMAND), True)
        self.plant = IepbPlant()
        self.u = PlantInput()
        self.t = 0.0
        self.k = 0
        self.vehicle = {"IgnitionState": ignition, "VehicleSpeed": speed}
        self.request = {"PbReqMode": "Idle", "PbReqTarget": 0.0}
        self.feedback_on = self.vehicle_on = True
        self.commands: list[tuple[float, float, bool]] = []  # (t, duty %, bridge on)
        self.rejected_commands = 0

    def frame(self, name: str, values: dict) -> can.Message:
        return self.tx[name].encode(values)

    def tick(self) -> None:
        """One millisecond: the plant moves, then what is due goes to the ECU, then its 1 ms task."""
        self.plant.step(self.u, 1e-3)
        self.k += 1
        self.t = self.k * 1e-3
        st = self.plant.state
        if self.vehicle_on and self.k % 20 == 0:
            self.ecu.receive(self.frame(E.VEHICLE, self.vehicle), self.t)
        if self.k % 10 == 0:
            self.ecu.receive(self.frame(E.REQUEST, self.request), self.t)
        if self.feedback_on:
            self.ecu.receive(self.frame(E.FEEDBACK, {"ActPotAngle": st.shaft_angle / REV,
                                                     "ActMotorCurrent": max(-327.0, min(327.0, st.current))}), self.t)
        for msg in self.ecu.step(self.t):
            if msg.arbitration_id != self.rx.msg.frame_id:
                continue
            values, _ = self.rx.accept(msg, self.t)
            if values is None:
                self.rejected_commands += 1
                continue
            duty, bridge = float(values["MotDutyCycle"]), str(values["MotBridgeEnable"]) == "On"
            self.commands.append((self.t, duty, bridge))
            self.u = PlantInput(duty / 100.0, bridge)

    def run_until(self, t_end: float) -> None:
        while self.t < t_end - 1e-9:
            self.tick()


# ---------------------------------------------------------------- the DBC and the program


def test_the_dbc_is_strict_and_nothing_like_the_benchs():
    by_name = {m.name: m for m in DB.messages}
    bench = cantools.database.load_file(str(BENCH_DBC), strict=True)
    assert not set(by_name) & {m.name for m in bench.messages}  # no PLANT_Truth, ECU_Internals, ...
    assert all(m.is_extended_frame and m.frame_id > 0x7FF for m in DB.messages)
    assert all(s.byte_order == "big_endian" for m in DB.messages for s in m.signals)
    fb = by_name[E.FEEDBACK]
    assert fb.is_fd and fb.length > 8 and E.Frame(fb, True).brs
    assert fb.get_signal_by_name("ActPotAngle").is_float and fb.get_signal_by_name("ActMotorCurrent").is_signed
    assert all(not m.is_fd and m.length == 8 for n, m in by_name.items() if n != E.FEEDBACK)
    periodic = {E.REQUEST: 10, E.VEHICLE: 20, E.COMMAND: 1, E.FEEDBACK: 1}
    assert {n: m.cycle_time for n, m in by_name.items() if m.cycle_time} == periodic
    # its own request: its labels in its own order, no target type, no controller, no status, no force
    mode = by_name[E.REQUEST].get_signal_by_name("PbReqMode")
    labels = {str(n): v for v, n in mode.choices.items()}
    assert labels == {"Idle": 0, "Open": 3, "Close": 5, "Keep": 6, "SNA": 15}
    signals = {s.name for m in DB.messages for s in m.signals}
    assert not any(re.search(r"type|ctrl|controller|state$|force|clamp", s, re.I) for s in signals - {"IgnitionState"})
    starts = {s.name: s.raw_initial for m in DB.messages for s in m.signals if s.raw_initial is not None}
    assert starts == {"PbReqMode": 15, "PbReqValid": 1, "Standstill": 1, "ActSupplyVoltage": 1350, "ActBoardTemp": 65}


def test_the_program_imports_only_python_can_cantools_and_isotp():
    tree = ast.parse(PROGRAM.read_text())
    top = {a.name.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    top |= {n.module.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module}
    assert top - set(sys.stdlib_module_names) == {"can", "cantools", "isotp"}, top
    assert "udsoncan" not in PROGRAM.read_text().replace("no udsoncan", "")


def test_its_e2e_is_the_benchs_scheme_on_its_own_data_ids():
    """A profile describes it with `data_id` alone: the bench's CRC over the same frame agrees."""
    for name, (_, crc_sig, data_id) in E.E2E.items():
        fr = E.Frame(DB.get_message_by_name(name), True)
        crc_byte = fr.msg.get_signal_by_name(crc_sig).start // 8
        counters = []
        for _ in range(16):
            msg = fr.encode({})
            assert msg.data[crc_byte] == e2e_crc(data_id, msg.data, crc_byte)
            counters.append(fr.msg.decode(bytes(msg.data), decode_choices=False)[E.E2E[name][0]])
        assert counters == [*range(15), 0]  # 0..14, then wraps


def test_unmapped_signals_go_out_at_their_start_value():
    msg = E.Frame(DB.get_message_by_name(E.REQUEST), True).encode({"PbReqMode": "Close", "PbReqTarget": 10})
    decoded = DB.get_message_by_name(E.REQUEST).decode(bytes(msg.data))
    assert str(decoded["PbReqValid"]) == "Valid" and str(decoded["PbReqSource"]) == "Driver"
    assert msg.is_extended_id and msg.arbitration_id == 0x18FF1027 and not msg.is_fd


@pytest.mark.parametrize(("code", "name"), [(0x511087, "C1110-87"), (0x511083, "C1110-83"),
                                            (0xD10087, "U1100-87"), (0xD10187, "U1101-87")])
def test_dtc_codes_in_the_sae_form(code, name):
    assert E.dtc_name(code) == name and code in E.SUPPORTED_DTCS
    assert f"{name} 0x{code:06X}" in PROGRAM.read_text()  # the documented table says the same


def test_a_dbc_that_is_not_its_own_is_exit_2():
    res = subprocess.run([sys.executable, str(PROGRAM), "--dbc", str(BENCH_DBC), "-i", "virtual"],
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and "lacks ACT_Feedback, EPB_MotorCmd, VCU_PbRequest, VCU_Vehicle" in res.stderr


# ---------------------------------------------------------------- its logic, in simulated time


def test_it_answers_each_feedback_frame_and_closes_to_the_target():
    b = Bench()
    b.run_until(0.1)
    b.request = {"PbReqMode": "Close", "PbReqTarget": round(492.0 / REV, 2)}
    b.run_until(1.6)
    target = round(492.0 / REV, 2) * REV
    assert b.ecu.state == "Holding" and b.rejected_commands == 0
    assert abs(b.plant.state.shaft_angle - target) < 0.5
    assert 10e3 < b.plant.state.clamp_force < 20e3
    assert len(b.commands) == 1600  # one per feedback frame
    duties = [d for _, d, _ in b.commands]
    assert max(duties) == 100.0 and min(duties) == 0.0  # saturated, never reversing while applying
    assert b.commands[-1][1:] == (0.0, True)  # Keep: duty 0, bridge shorted
    t_cut = next(t for t, d, on in b.commands if t > 0.2 and d == 0.0)
    assert 0.5 < t_cut < 0.9
    angle_at_cut = b.plant.state.shaft_angle
    b.run_until(2.0)
    assert b.plant.state.shaft_angle == pytest.approx(angle_at_cut, abs=1e-3)  # the spindle self-locks


def test_keep_open_and_idle_requests():
    b = Bench()
    b.request = {"PbReqMode": "Close", "PbReqTarget": 40.0}
    b.run_until(0.25)
    b.request["PbReqMode"] = "Keep"
    b.run_until(0.3)
    assert b.ecu.state == "Holding" and b.commands[-1][1:] == (0.0, True)
    b.request["PbReqMode"] = "Open"
    b.run_until(0.32)
    assert b.ecu.state == "Releasing" and b.commands[-1][1:] == (-100.0, True)
    b.run_until(1.5)
    assert b.ecu.state == "Idle" and b.plant.state.shaft_angle < 0.1 * REV and b.commands[-1][1:] == (0.0, False)


@pytest.mark.parametrize(("case", "vehicle", "req"), [
    ("no vehicle frame", None, {}),
    ("ignition off", {"IgnitionState": "Off", "VehicleSpeed": 0.0}, {}),
    ("moving", {"IgnitionState": "On", "VehicleSpeed": 50.0, "Standstill": "Moving"}, {}),
    ("request invalid", {"IgnitionState": "On", "VehicleSpeed": 0.0}, {"PbReqValid": "Invalid"}),
    ("mode not available", {"IgnitionState": "On", "VehicleSpeed": 0.0}, {"PbReqMode": "SNA"}),
])
def test_it_does_not_close_unless_the_vehicle_and_the_request_let_it(case, vehicle, req):
    b = Bench()
    b.vehicle_on = vehicle is not None
    b.vehicle = vehicle or b.vehicle
    b.request = {"PbReqMode": "Close", "PbReqTarget": 40.0, **req}
    b.run_until(0.2)
    assert b.ecu.state == "Idle" and all(d == 0.0 for _, d, _ in b.commands), case
    assert b.ecu.refused == (1 if not req else 0)
    assert not b.ecu.dtcs.status  # refusing is no fault
    if not req:  # the vehicle becomes ready: the Close in force is taken on its next repeat
        b.vehicle_on, b.vehicle = True, {"IgnitionState": "On", "VehicleSpeed": 0.0}
        b.run_until(0.3)
        assert b.ecu.state == "Applying" and b.commands[-1][1] > 0.0


def test_feedback_lost_mid_apply_stops_the_motor_and_stores_its_dtc():
    b = Bench()
    b.request = {"PbReqMode": "Close", "PbReqTarget": 78.3}
    b.run_until(0.2)
    assert b.ecu.state == "Applying" and b.commands[-1][1:] == (100.0, True)
    b.feedback_on = False
    t_stop = b.t
    b.run_until(0.3)
    off = next(t for t, d, on in b.commands if t > t_stop and not on)
    assert 0.020 < off - t_stop <= 0.022  # the timeout, then within one command cycle
    assert all(d == 0.0 and not on for t, d, on in b.commands if t >= off)
    # while the feedback is missing the command keeps going out on its own 1 ms cycle
    assert len([t for t, _, _ in b.commands if t > off]) == pytest.approx((0.3 - off) / 1e-3, abs=1)
    assert b.ecu.state == "Fault" and b.ecu.fault == FEEDBACK_MISSING
    assert b.ecu.dtcs.status == {FEEDBACK_MISSING: 0x2F}  # failed, pending, confirmed; nothing else
    b.feedback_on = True
    b.run_until(0.35)
    assert b.ecu.dtcs.status == {FEEDBACK_MISSING: 0x2E}  # passed again, still confirmed
    assert b.ecu.state == "Fault"  # latched: the Close in force does not restart the motor
    b.request["PbReqMode"] = "Idle"
    b.run_until(0.37)
    assert b.ecu.state == "Idle" and b.ecu.fault == 0


def test_the_vehicle_frame_lost_is_a_fault_with_its_own_dtc():
    b = Bench()
    b.request = {"PbReqMode": "Close", "PbReqTarget": 78.3}
    b.run_until(0.2)
    b.vehicle_on = False
    b.run_until(0.35)
    assert b.ecu.state == "Fault" and b.ecu.dtcs.status == {VEHICLE_MISSING: 0x2F}
    t_off = next(t for t, _, on in b.commands if t > 0.2 and not on)
    assert 0.2 + 0.1 < t_off <= 0.2 + 0.1 + 0.021  # 100 ms after its last frame (at 0.2 s) + its cycle


def test_corrupted_feedback_frames_are_rejected_and_a_run_of_them_is_a_fault():
    b = Bench()
    b.run_until(0.05)
    good = b.frame(E.FEEDBACK, {"ActPotAngle": 0.0, "ActMotorCurrent": 0.0})
    bad = can.Message(arbitration_id=good.arbitration_id, is_extended_id=True, is_fd=True, bitrate_switch=True,
                      data=bytes([good.data[0] ^ 0xFF, *good.data[1:]]))
    for i in range(11):
        b.ecu.receive(bad, b.t + i * 1e-4)
    assert b.ecu.rejected == 11 and b.ecu.state == "Fault" and b.ecu.fault == FEEDBACK_E2E


# ---------------------------------------------------------------- UDS, in process


@pytest.mark.parametrize(("request_hex", "response_hex"), [
    ("1001", "5001003201f4"), ("1003", "5003003201f4"), ("1081", None), ("1002", "7f1012"), ("10", "7f1013"),
    ("3e00", "7e00"), ("3e80", None), ("3e01", "7f3e12"), ("3e0000", "7f3e13"),
    ("1902ff", "59022f5110872f"), ("190208", "59022f5110872f"), ("190210", "59022f"), ("1901ff", "59012f010001"),
    ("1902", "7f1913"), ("1955", "7f1912"),
    ("14ffffff", "54"), ("14511087", "54"), ("14123456", "7f1431"), ("14ff", "7f1413"),
    ("22f195", "62f195" + b"EPB-X7 3.2.0".hex()), ("22f186", "62f18601"), ("22fd00f186", "62fd0000f18601"),
    ("22f190", "7f2231"), ("22f1", "7f2213"),
    ("2e f195 00".replace(" ", ""), "7f2e11"), ("31010203", "7f3111"),
])
def test_uds_services_and_negative_responses(request_hex, response_hex):
    dtcs = E.DtcMemory()
    dtcs.fail(FEEDBACK_MISSING)
    server = E.UdsServer(dtcs)
    resp = server.handle(bytes.fromhex(request_hex), 0.0)
    assert (resp.hex() if resp is not None else None) == response_hex


def test_uds_clear_empties_the_memory_and_the_session_falls_back_after_s3():
    dtcs = E.DtcMemory()
    dtcs.fail(FEEDBACK_MISSING)
    dtcs.fail(VEHICLE_MISSING)
    dtcs.passed(VEHICLE_MISSING)
    server = E.UdsServer(dtcs)
    assert server.handle(bytes.fromhex("190201"), 0.0).hex() == "59022f5110872f"  # testFailed only
    assert server.handle(bytes.fromhex("190208"), 0.0).hex() == "59022f5110872fd100872e"  # confirmed
    assert server.handle(bytes.fromhex("14d10087"), 0.0) == b"\x54"
    assert server.handle(bytes.fromhex("1902ff"), 0.0).hex() == "59022f5110872f"
    assert server.handle(bytes.fromhex("14ffffff"), 0.0) == b"\x54" and not dtcs.status
    server.handle(bytes.fromhex("1003"), 1.0)
    assert server.handle(bytes.fromhex("22f186"), 5.9) == bytes.fromhex("62f18603")
    assert server.handle(bytes.fromhex("22f186"), 11.0) == bytes.fromhex("62f18601")  # 5 s without a request


class _InProcess(udsoncan.connections.BaseConnection):
    """A udsoncan connection straight to the ECU's UDS server (no transport): each request's response
    is there at once."""

    def __init__(self, server):
        super().__init__("byo-ecu")
        self.server, self.responses, self.opened = server, [], False

    def open(self):
        self.opened = True
        return self

    def close(self):
        self.opened = False

    def is_open(self):
        return self.opened

    def empty_rxqueue(self):
        self.responses.clear()

    def specific_send(self, payload, timeout=None):
        resp = self.server.handle(bytes(payload), 0.0)
        if resp is not None:
            self.responses.append(resp)

    def specific_wait_frame(self, timeout=None):
        if not self.responses:
            raise udsoncan.exceptions.TimeoutException("no response")
        return self.responses.pop(0)


def test_a_uds_library_understands_its_hand_written_answers():
    """udsoncan (the bench's UDS client) reads, decodes and clears its DTCs."""
    dtcs = E.DtcMemory()
    dtcs.fail(FEEDBACK_MISSING)
    dtcs.fail(VEHICLE_MISSING)
    dtcs.passed(VEHICLE_MISSING)
    with _InProcess(E.UdsServer(dtcs)) as conn, udsoncan.client.Client(conn, request_timeout=1) as client:
        client.change_session(3)
        client.tester_present()
        read = client.get_dtc_by_status_mask(0xFF).service_data
        assert read.dtc_count == 2
        got = {d.id: (d.status.test_failed, d.status.confirmed, d.status.get_byte_as_int()) for d in read.dtcs}
        assert got == {FEEDBACK_MISSING: (True, True, 0x2F), VEHICLE_MISSING: (False, True, 0x2E)}
        assert client.get_number_of_dtc_by_status_mask(0x01).service_data.dtc_count == 1
        client.clear_dtc(0xFFFFFF)
        assert client.get_dtc_by_status_mask(0xFF).service_data.dtcs == []
        with pytest.raises(udsoncan.exceptions.NegativeResponseException, match="RequestOutOfRange"):
            client.clear_dtc(0x123456)


@pytest.mark.parametrize("argv", [(), ("--no-diag",)])
def test_uds_over_iso_tp_in_the_ecus_loop(argv):
    """A single-frame request on 0x18DA10F1 is answered on 0x18DAF110, padded with 0xAA, in the step
    that took it; an ECU started with --no-diag does not answer."""
    ecu = E.ParkingBrakeEcu(DB, _opts(*argv))
    ecu.dtcs.fail(FEEDBACK_MISSING)
    request = can.Message(arbitration_id=0x18DA10F1, is_extended_id=True, data=bytes.fromhex("031902ffaaaaaaaa"))
    ecu.receive(request, 0.0)
    out = [m for m in ecu.step(0.0) if m.arbitration_id != 0x0CFF2010]
    if argv:
        assert out == []
        return
    assert [(m.arbitration_id, m.is_extended_id, m.is_fd, bytes(m.data).hex()) for m in out] == [
        (0x18DAF110, True, False, "0759022f5110872f")]  # 7 bytes: a single frame, no padding needed
    request = can.Message(arbitration_id=0x18DA10F1, is_extended_id=True, data=bytes.fromhex("023e00aaaaaaaaaa"))
    ecu.receive(request, 0.1)
    assert [bytes(m.data).hex() for m in ecu.step(0.1) if m.arbitration_id == 0x18DAF110] == ["027e00aaaaaaaaaa"]


# ---------------------------------------------------------------- the program on the embedded bus


class Vehicle(threading.Thread):
    """The ECU's world in real time, on its own bus connection: VCU_Vehicle every 20 ms, VCU_PbRequest
    every 10 ms, and an actuator (angle' = 60 rev/s x duty) sending ACT_Feedback as CAN FD every 1 ms."""

    def __init__(self, bus: can.BusABC):
        super().__init__(daemon=True)
        self.bus = bus
        self.tx = {n: E.Frame(DB.get_message_by_name(n), True) for n in (E.REQUEST, E.VEHICLE, E.FEEDBACK)}
        self.rx = E.Frame(DB.get_message_by_name(E.COMMAND), True)
        self.request = {"PbReqMode": "Idle", "PbReqTarget": 0.0}
        self.feedback = threading.Event()
        self.feedback.set()
        self.stopping = threading.Event()
        self.lock = threading.Lock()
        self.commands: list[tuple[float, float, bool, float]] = []  # (t, duty, bridge, angle)
        self.changed = threading.Condition(self.lock)
        self.angle = 0.0
        self.rejected = 0

    def run(self) -> None:
        duty, k, t0 = 0.0, 0, time.perf_counter()
        while not self.stopping.is_set():
            k += 1
            deadline = t0 + k * 1e-3
            while (msg := self.bus.recv(max(0.0, deadline - time.perf_counter()))) is not None:
                duty = self._command(msg, duty)
            self.angle += 60.0 * duty / 100.0 * 1e-3
            if self.feedback.is_set():
                self.bus.send(self.tx[E.FEEDBACK].encode({"ActPotAngle": self.angle, "ActMotorCurrent": duty / 5}))
            if k % 10 == 0:
                with self.lock:
                    self.bus.send(self.tx[E.REQUEST].encode(self.request))
            if k % 20 == 0:
                self.bus.send(self.tx[E.VEHICLE].encode({"IgnitionState": "On", "VehicleSpeed": 0.0}))

    def _command(self, msg: can.Message, duty: float) -> float:
        if msg.arbitration_id != self.rx.msg.frame_id:
            return duty
        values, _ = self.rx.accept(msg, time.monotonic())
        with self.changed:
            if values is None:
                self.rejected += 1
                return duty
            on = str(values["MotBridgeEnable"]) == "On"
            duty = float(values["MotDutyCycle"]) if on else 0.0
            self.commands.append((time.monotonic(), duty, on, self.angle))
            self.changed.notify_all()
        return duty

    def wait_for(self, what, timeout: float):
        """The first command (t, duty, bridge, angle) for which what(...) holds, waiting up to timeout s."""
        with self.changed:
            seen = 0
            end = time.monotonic() + timeout
            while True:
                hit = next((c for c in self.commands[seen:] if what(*c)), None)
                seen = len(self.commands)
                if hit is not None or time.monotonic() >= end:
                    return hit
                self.changed.wait(end - time.monotonic())


def _uds(stack: isotp.CanStack, request: str, timeout: float = 3.0) -> str:
    stack.send(bytes.fromhex(request))
    resp = stack.recv(block=True, timeout=timeout)
    assert resp is not None, f"no UDS response to {request}"
    return bytes(resp).hex()


def _wait_for_state(stack: isotp.CanStack, state: str, timeout: float) -> bool:
    """Ask for its state (DID 0xFD00) until it is `state` (hex) or timeout s have passed."""
    end = time.monotonic() + timeout
    while (resp := _uds(stack, "22fd00")) != "62fd00" + state and time.monotonic() < end:
        assert resp.startswith("62fd00"), resp
    return resp == "62fd00" + state


def _imported(stderr: str) -> set[str]:
    return {m.group(1).strip().split(".")[0] for m in re.finditer(r"^import time:.*\|\s*(\S+)\s*$", stderr, re.M)}


@pytest.mark.slow
def test_the_program_on_the_embedded_bus_with_fd_frames_and_a_uds_tester():
    with start_embedded_bus_process() as server:
        # timeouts for this shared 2-core machine, whose bus stalls for up to ~100 ms under load
        proc = subprocess.Popen([sys.executable, "-X", "importtime", str(PROGRAM), "-i", "remote", "-c", server.url,
                                 "--fd", "--feedback-timeout", "0.15", "--restbus-timeout", "0.3",
                                 "--request-timeout", "0.5"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                text=True, stdin=subprocess.DEVNULL)
        try:
            with can.Bus(interface="remote", channel=server.url, fd=True) as bus, \
                    can.Bus(interface="remote", channel=server.url, fd=True) as tester_bus:
                world = Vehicle(bus)
                world.start()
                stack = isotp.CanStack(tester_bus, address=isotp.Address(
                    isotp.AddressingMode.Normal_29bits, txid=0x18DA10F1, rxid=0x18DAF110),
                    params={"tx_padding": 0xAA, "blocking_send": False})
                stack.start()
                try:
                    _drive_and_diagnose(world, stack, target=10.0)
                    proc.send_signal(signal.SIGTERM)  # while its world still runs: it ends in the state it was in
                    out, err = proc.communicate(timeout=10)
                finally:
                    stack.stop()
                    world.stopping.set()
                    world.join(5)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.communicate()
    assert proc.returncode == 0, err[-2000:]
    summary = re.search(r"byo-ecu: frames_sent=(\d+) frames_received=(\d+) rejected=(\d+) refused=(\d+) "
                        r"uds_requests=(\d+) final_state=(\w+) dtcs=(\S+)", out)
    assert summary, out
    sent, received, rejected, refused, uds_requests, state, dtcs = summary.groups()
    assert int(sent) > 100 and int(received) > 100 and rejected == "0" and int(uds_requests) >= 8
    assert int(refused) <= 1  # a Close before its first VCU_Vehicle frame is refused once, then taken
    assert state == "Idle" and dtcs == "none"
    mods = _imported(err)
    assert {"can", "cantools", "isotp", "can_remote"} <= mods, sorted(mods)
    assert not mods & {"hil", "ecu_sim", "udsoncan"}


def _drive_and_diagnose(world: Vehicle, stack: isotp.CanStack, target: float) -> None:
    assert world.wait_for(lambda *c: True, 20) is not None, "the ECU never answered a feedback frame"
    with world.lock:
        world.request = {"PbReqMode": "Close", "PbReqTarget": target}
    assert world.wait_for(lambda t, duty, on, a: duty > 50.0, 5), "it never drove the motor"
    assert _wait_for_state(stack, "02", 10), "it never reached Holding"  # its state, over UDS
    t_held = time.monotonic()
    held = world.wait_for(lambda t, duty, on, a: t > t_held, 1)  # the next command after that
    assert held and held[1:3] == (0.0, True) and abs(held[3] - target) < 0.25, held  # duty 0, bridge shorted
    # (within 0.25 rev: this loaded machine delays a command by a few ms, the stand-in motor runs 60 rev/s)
    assert world.rejected == 0  # every command's counter and CRC were right

    # feedback stops: after its timeout the motor is off, and the DTC is stored
    world.feedback.clear()
    t_stop = time.monotonic()
    off = world.wait_for(lambda t, duty, on, a: t > t_stop and not on, 5)
    assert off and off[0] - t_stop >= 0.14, off
    assert _uds(stack, "1902ff") == "59022f5110872f"
    assert _uds(stack, "1003") == "5003003201f4"
    assert _uds(stack, "190a") == "590a2f" + "".join(f"{c:06x}{0x2F if c == 0x511087 else 0:02x}"
                                                     for c in E.SUPPORTED_DTCS)  # multi-frame, flow control
    assert _uds(stack, "1955") == "7f1912"

    # feedback back: testFailed clears, confirmed stays; cleared over UDS; an Idle request ends the fault
    world.feedback.set()
    end = time.monotonic() + 5
    while (resp := _uds(stack, "190201")) != "59022f" and time.monotonic() < end:
        assert resp == "59022f5110872f"  # still failed until the first accepted feedback frame
    assert resp == "59022f"
    assert _uds(stack, "190208") == "59022f5110872e"
    assert _uds(stack, "14ffffff") == "54"
    assert _uds(stack, "1902ff") == "59022f"
    assert _uds(stack, "22fd00") == "62fd0004"  # its state: Fault, latched
    with world.lock:
        world.request = {"PbReqMode": "Idle", "PbReqTarget": 0.0}
    assert _wait_for_state(stack, "00", 5)  # Idle: the fault is over
    assert _uds(stack, "3e00") == "7e00"
