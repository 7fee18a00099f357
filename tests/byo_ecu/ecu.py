"""EPB-X7: the parking-brake ECU of another supplier, for the bring-your-own-ECU guide.

A separate program that stands for foreign firmware: it imports python-can, cantools and
can-isotp and nothing of the bench (neither `hil` nor `ecu_sim`), knows only its own DBC
(`parking_brake.dbc` beside this file) and follows none of the bench's conventions:

- 29-bit J1939-style IDs, Motorola signals, a CAN FD feedback frame (16 bytes, bit rate switch);
- no status frame and no force sensor: what it does shows only in its motor command and its DTCs;
- its own request: `VCU_PbRequest.PbReqMode` Idle=0, Open=3, Close=5, Keep=6, SNA=15 (ignored),
  a target in motor revolutions (`PbReqTarget`), no target type and no controller choice, and
  `PbReqValid` (its DBC start value is Valid=1; a request marked Invalid is ignored);
- it needs the vehicle's `VCU_Vehicle` (20 ms): it closes only once that frame is heard, with
  the ignition On and at standstill (or below 3 km/h); otherwise a Close is refused (counted).

Frames: in VCU_PbRequest, VCU_Vehicle, ACT_Feedback (potentiometer angle as a float in rev,
motor current in A), out EPB_MotorCmd (signed duty in %, bridge enable), one per feedback
frame: the 1 ms task runs on each ACT_Feedback with mailbox semantics (every queued frame is
taken, then one control step on the newest feedback, the command goes out at once). Without
feedback for 3 ms (1 ms in Fault) the command still goes out, at its own cycle.

E2E on every periodic message: alive counter 0..14 (a receiver accepts a step of 1..3, rejects
a repeat, a jump beyond 3 and re-synchronises on it) and CRC-8/SAE-J1850 (poly 0x1D, init 0xFF,
xor-out 0xFF) over the data ID (low byte, high byte) and every payload byte but the CRC byte;
the data ID is the message's PGN (VCU_PbRequest 0xFF10, EPB_MotorCmd 0xFF20, ACT_Feedback
0xFF30, VCU_Vehicle 0xFF01). `--e2e off`: none generated or checked.

States Idle (bridge open), Applying (its controller), Holding (duty 0, bridge shorted: the
spindle self-locks), Releasing (-100 % until the release angle), Fault (bridge open, latched
until an Idle request once every monitored frame is back). The controller: a saturated PI with
speed damping on the angle error e [rev] and the speed w [rev/s], u = kp e - kd w + i with the
integral i clamped to [0, i_max], duty = 100 % x clip(u, 0, 1); the power is cut once e <= the
tolerance.

Monitors, each stored as a UDS DTC (SAE J2012 form, 3 bytes: code, failure type byte), only
once the message has been heard: a frame missing for its timeout (FTB 0x87 missing message) or
more than 10 rejected in a row (FTB 0x83 signal protection incorrect) puts the ECU in Fault.

    ACT_Feedback   C1110-87 0x511087 (timeout --feedback-timeout, 20 ms)   C1110-83 0x511083
    VCU_Vehicle    U1100-87 0xD10087 (timeout --restbus-timeout, 100 ms)   U1100-83 0xD10083
    VCU_PbRequest  U1101-87 0xD10187 (timeout --request-timeout, 200 ms)   U1101-83 0xD10183

A DTC's status: testFailed, testFailedThisOperationCycle, pending, confirmed and
testFailedSinceLastClear set on failure (availability mask 0x2F); testFailed clears when the
frame is back; the memory is volatile (a new process starts empty).

UDS on ISO-TP (can-isotp's transport logic, the services written here by hand): requests on
0x18DA10F1, responses on 0x18DAF110 (`--diag-request-id/--diag-response-id`; IDs above 0x7FF
are 29-bit, normal addressing), padding 0xAA. 0x10 01/03 session control, 0x3E 00 tester present
(0x80: no response), 0x19 01/02 (by status mask) and 0x0A (supported), 0x14 clear (0xFFFFFF or
one DTC), 0x22 read data (0xF195 software version, 0xF18C serial number, 0xF186 session, 0xFD00
its state: 0 Idle, 1 Applying, 2 Holding, 3 Releasing, 4 Fault);
negative responses 0x11, 0x12, 0x13, 0x31; the extended session falls back after 5 s (S3).

    python tests/byo_ecu/ecu.py -i remote -c ws://127.0.0.1:PORT/ --fd

Bus flags are python-can's own (`-i/-c/-b/--fd/--data-bitrate/--bus-kwargs`). It runs until
SIGTERM or SIGINT and then prints one line: `byo-ecu: frames_sent=N frames_received=N
rejected=N refused=N uds_requests=N final_state=S dtcs=CODE:STATUS,...`.
"""

from __future__ import annotations

import argparse
import collections
import math
import signal
import sys
import time
from collections.abc import Callable
from pathlib import Path

import can
import can.cli
import cantools
import isotp

HERE = Path(__file__).resolve().parent
DBC = HERE / "parking_brake.dbc"

REQUEST, VEHICLE, COMMAND, FEEDBACK = "VCU_PbRequest", "VCU_Vehicle", "EPB_MotorCmd", "ACT_Feedback"
#: message -> (alive counter signal, CRC signal, data ID: the message's PGN)
E2E = {
    REQUEST: ("PbReqAlive", "PbReqCrc", 0xFF10),
    COMMAND: ("MotCmdAlive", "MotCmdCrc", 0xFF20),
    FEEDBACK: ("FbAlive", "FbCrc", 0xFF30),
    VEHICLE: ("VcuAlive", "VcuCrc", 0xFF01),
}
COUNTER_MODULO = 15  # counters 0..14
MAX_COUNTER_STEP = 3
MAX_REJECTED_IN_ROW = 10

FTB_MISSING, FTB_E2E = 0x87, 0x83
#: monitored message -> its DTC without the failure type byte (C1110, U1100, U1101)
DTC_BASE = {FEEDBACK: 0x5110, VEHICLE: 0xD100, REQUEST: 0xD101}
SUPPORTED_DTCS = tuple(base << 8 | ftb for base in DTC_BASE.values() for ftb in (FTB_MISSING, FTB_E2E))

DIAG_REQUEST_ID, DIAG_RESPONSE_ID = 0x18DA10F1, 0x18DAF110
SOFTWARE_VERSION = b"EPB-X7 3.2.0"
SERIAL_NUMBER = b"X7-0004711"

# ---------------------------------------------------------------- E2E


def _crc_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


CRC_TABLE = _crc_table()


def crc8(data_id: int, payload: bytes | bytearray, skip: int) -> int:
    """CRC-8/SAE-J1850 over the data ID (low, high byte) and the payload without byte `skip`."""
    crc = 0xFF
    for b in (data_id & 0xFF, (data_id >> 8) & 0xFF, *(b for i, b in enumerate(payload) if i != skip)):
        crc = CRC_TABLE[crc ^ b]
    return crc ^ 0xFF


def dtc_name(code: int) -> str:
    """A 3-byte DTC in the SAE J2012 form, e.g. 0x511087 -> "C1110-87"."""
    hi = code >> 16
    return f"{'PCBU'[hi >> 6]}{(hi >> 4) & 3}{hi & 0xF:X}{(code >> 8) & 0xFF:02X}-{code & 0xFF:02X}"


class Frame:
    """One message of the DBC: encode with its counter and CRC, check and decode on receipt."""

    def __init__(self, msg: cantools.database.can.Message, e2e: bool):
        self.msg = msg
        self.e2e = e2e and msg.name in E2E
        self.counter = 0
        self.last_counter: int | None = None
        self.last_ok: float | None = None
        self.rejected_in_row = 0
        self.start = {s.name: (s.initial if s.initial is not None else 0) for s in msg.signals}
        if self.e2e:
            self.counter_sig, crc_sig, self.data_id = E2E[msg.name]
            self.crc_byte = msg.get_signal_by_name(crc_sig).start // 8
        brs = msg.dbc.attributes.get("CANFD_BRS") if msg.dbc else None
        self.brs = bool(msg.is_fd and (brs is None or int(brs.value)))

    def encode(self, values: dict[str, float | str]) -> can.Message:
        """Signals not given go out at their DBC start value (GenSigStartValue) or 0."""
        sigs = {**self.start, **values}
        if self.e2e:
            sigs[self.counter_sig] = self.counter
            self.counter = (self.counter + 1) % COUNTER_MODULO
        data = bytearray(self.msg.encode(sigs, scaling=True, padding=False, strict=True))
        if self.e2e:
            data[self.crc_byte] = crc8(self.data_id, data, self.crc_byte)
        return can.Message(arbitration_id=self.msg.frame_id, is_extended_id=self.msg.is_extended_frame,
                           is_fd=self.msg.is_fd, bitrate_switch=self.brs, data=data)

    def accept(self, msg: can.Message, now: float) -> tuple[dict | None, int]:
        """(decoded signals, counter steps since the last accepted frame), or (None, 0): rejected."""
        try:
            values = self.msg.decode(bytes(msg.data), decode_choices=True, scaling=True)
        except Exception:  # wrong length or a value the DBC cannot decode: a rejected frame  # noqa: BLE001
            return None, 0
        step = 1
        if self.e2e:
            if crc8(self.data_id, msg.data, self.crc_byte) != msg.data[self.crc_byte]:
                return None, 0
            counter = int(values[self.counter_sig])
            if self.last_counter is not None:
                step = (counter - self.last_counter) % COUNTER_MODULO
                if step == 0 or step > MAX_COUNTER_STEP:
                    self.last_counter = counter if step else self.last_counter  # a jump: re-synchronise
                    return None, 0
            self.last_counter = counter
        self.last_ok = now
        return values, step


# ---------------------------------------------------------------- fault memory and UDS

TEST_FAILED, CONFIRMED = 0x01, 0x08
FAILED_BITS = 0x2F  # testFailed, ...ThisOperationCycle, pending, confirmed, testFailedSinceLastClear
AVAILABILITY_MASK = FAILED_BITS


class DtcMemory:
    """The stored DTCs: code -> ISO 14229 status byte."""

    def __init__(self) -> None:
        self.status: dict[int, int] = {}

    def fail(self, code: int) -> None:
        self.status[code] = self.status.get(code, 0) | FAILED_BITS

    def passed(self, code: int) -> None:
        if code in self.status:
            self.status[code] &= ~TEST_FAILED

    def clear(self, group: int) -> bool:
        """Clear all (0xFFFFFF) or one DTC; False: no such group."""
        if group == 0xFFFFFF:
            self.status.clear()
        elif group in SUPPORTED_DTCS:
            self.status.pop(group, None)
        else:
            return False
        return True

    def matching(self, mask: int) -> list[tuple[int, int]]:
        return [(c, s & AVAILABILITY_MASK) for c, s in sorted(self.status.items()) if s & mask & AVAILABILITY_MASK]


def negative(sid: int, nrc: int) -> bytes:
    return bytes((0x7F, sid, nrc))


STATES = ("Idle", "Applying", "Holding", "Releasing", "Fault")
NRC_SERVICE, NRC_SUBFUNCTION, NRC_LENGTH, NRC_RANGE = 0x11, 0x12, 0x13, 0x31
S3_TIMEOUT = 5.0  # s without a request: back to the default session


class UdsServer:
    """The EPB's UDS services, by hand: one method per service, each returns the response or None."""

    def __init__(self, dtcs: DtcMemory, state: Callable[[], str] = lambda: "Idle"):
        self.dtcs = dtcs
        self.state = state
        self.session = 0x01
        self.last_request = -math.inf
        self.requests = 0
        self.services = {0x10: self.session_control, 0x3E: self.tester_present, 0x19: self.read_dtcs,
                         0x14: self.clear_dtcs, 0x22: self.read_data}

    def handle(self, req: bytes, now: float) -> bytes | None:
        if not req:
            return None
        self.requests += 1
        if now - self.last_request > S3_TIMEOUT:
            self.session = 0x01
        self.last_request = now
        service = self.services.get(req[0])
        return negative(req[0], NRC_SERVICE) if service is None else service(req)

    def session_control(self, req: bytes) -> bytes | None:
        if len(req) != 2:
            return negative(0x10, NRC_LENGTH)
        sub = req[1] & 0x7F
        if sub not in (0x01, 0x03):
            return negative(0x10, NRC_SUBFUNCTION)
        self.session = sub
        return None if req[1] & 0x80 else bytes((0x50, sub, 0x00, 0x32, 0x01, 0xF4))  # P2 50 ms, P2* 5 s

    def tester_present(self, req: bytes) -> bytes | None:
        if len(req) != 2:
            return negative(0x3E, NRC_LENGTH)
        if req[1] & 0x7F:
            return negative(0x3E, NRC_SUBFUNCTION)
        return None if req[1] & 0x80 else b"\x7e\x00"

    def read_dtcs(self, req: bytes) -> bytes:
        if len(req) < 2:
            return negative(0x19, NRC_LENGTH)
        sub = req[1]
        if sub not in (0x01, 0x02, 0x0A):
            return negative(0x19, NRC_SUBFUNCTION)
        if len(req) != (2 if sub == 0x0A else 3):
            return negative(0x19, NRC_LENGTH)
        head = bytes((0x59, sub, AVAILABILITY_MASK))
        if sub == 0x01:
            n = len(self.dtcs.matching(req[2]))
            return head + bytes((0x01, n >> 8, n & 0xFF))  # format: ISO 14229-1
        records = (self.dtcs.matching(req[2]) if sub == 0x02
                   else [(c, self.dtcs.status.get(c, 0) & AVAILABILITY_MASK) for c in SUPPORTED_DTCS])
        return head + b"".join(code.to_bytes(3, "big") + bytes((status,)) for code, status in records)

    def clear_dtcs(self, req: bytes) -> bytes:
        if len(req) != 4:
            return negative(0x14, NRC_LENGTH)
        if not self.dtcs.clear(int.from_bytes(req[1:4], "big")):
            return negative(0x14, NRC_RANGE)
        return b"\x54"

    def read_data(self, req: bytes) -> bytes:
        if len(req) < 3 or len(req) % 2 == 0:
            return negative(0x22, NRC_LENGTH)
        data = {0xF195: SOFTWARE_VERSION, 0xF18C: SERIAL_NUMBER, 0xF186: bytes((self.session,)),
                0xFD00: bytes((STATES.index(self.state()),))}
        out = bytearray(b"\x62")
        for i in range(1, len(req), 2):
            did = int.from_bytes(req[i:i + 2], "big")
            if did not in data:
                return negative(0x22, NRC_RANGE)
            out += req[i:i + 2] + data[did]
        return bytes(out)


class DiagLink:
    """ISO-TP between the bus and the UDS server: can-isotp's transport logic, driven by the ECU's loop
    (no thread of its own): frames in are queued by `feed`, `poll` runs the transport and the server."""

    def __init__(self, server: UdsServer, request_id: int, response_id: int, fd: bool, padding: int | None):
        self.server = server
        self.rx: collections.deque[isotp.CanMessage] = collections.deque()
        self.out: list[can.Message] = []
        self.errors = 0
        mode = (isotp.AddressingMode.Normal_29bits if max(request_id, response_id) > 0x7FF
                else isotp.AddressingMode.Normal_11bits)
        address = isotp.Address(mode, txid=response_id, rxid=request_id)
        params = {"tx_padding": padding, "tx_data_length": 64 if fd else 8, "can_fd": fd, "bitrate_switch": fd,
                  "blocking_send": False}
        self.tp = isotp.TransportLayerLogic(rxfn=self._rx, txfn=self._tx, address=address,
                                            error_handler=self._error, params=params)
        self.request_id = request_id

    def _rx(self, _timeout: float) -> isotp.CanMessage | None:
        return self.rx.popleft() if self.rx else None

    def _tx(self, m: isotp.CanMessage) -> None:
        self.out.append(can.Message(arbitration_id=m.arbitration_id, is_extended_id=m.is_extended_id,
                                    is_fd=m.is_fd, bitrate_switch=m.bitrate_switch, data=bytes(m.data)))

    def _error(self, _exc: Exception) -> None:
        self.errors += 1  # a broken ISO-TP exchange: the tester retries, the ECU goes on

    def feed(self, msg: can.Message) -> None:
        self.rx.append(isotp.CanMessage(arbitration_id=msg.arbitration_id, dlc=msg.dlc, data=bytes(msg.data),
                                        extended_id=msg.is_extended_id, is_fd=msg.is_fd,
                                        bitrate_switch=msg.bitrate_switch))

    def poll(self, now: float) -> list[can.Message]:
        self.tp.process()
        while (req := self.tp.recv()) is not None:
            resp = self.server.handle(bytes(req), now)
            if resp is not None:
                self.tp.send(resp)
                self.tp.process()
        out, self.out = self.out, []
        return out


# ---------------------------------------------------------------- the ECU


class PiDamped:
    """Saturated PI with speed damping: u = kp e - kd w + i, i clamped to [0, i_max], u clipped to [0, 1]."""

    def __init__(self, kp: float, ki: float, kd: float, i_max: float):
        self.kp, self.ki, self.kd, self.i_max = kp, ki, kd, i_max
        self.i = 0.0

    def reset(self) -> None:
        self.i = 0.0

    def step(self, e: float, w: float, dt: float) -> float:
        self.i = min(self.i_max, max(0.0, self.i + self.ki * e * dt))
        return min(1.0, max(0.0, self.kp * e - self.kd * w + self.i))


class ParkingBrakeEcu:
    """The EPB's logic on frames: `receive` each frame, then `step` returns what to send. Bus-free:
    the time is an argument, so the same code runs on a bus and in a test."""

    def __init__(self, db: cantools.database.can.Database, opts: argparse.Namespace):
        e2e = opts.e2e == "on"
        self.frames = {n: Frame(db.get_message_by_name(n), e2e) for n in (REQUEST, VEHICLE, COMMAND, FEEDBACK)}
        self.inputs = {self.frames[n].msg.frame_id: n for n in (REQUEST, VEHICLE, FEEDBACK)}
        self.timeouts = {FEEDBACK: opts.feedback_timeout, VEHICLE: opts.restbus_timeout,
                         REQUEST: opts.request_timeout}
        self.opts = opts
        self.period = (self.frames[FEEDBACK].msg.cycle_time or 1) / 1000.0
        self.dtcs = DtcMemory()
        self.uds = UdsServer(self.dtcs, lambda: self.state)
        self.diag = None if opts.no_diag else DiagLink(self.uds, opts.diag_request_id, opts.diag_response_id,
                                                        opts.diag_fd, opts.diag_padding)
        self.controller = PiDamped(opts.kp, opts.ki, opts.kd, opts.i_max)
        self.state, self.fault = "Idle", 0
        self.target = 0.0  # rev
        self.angle: float | None = None  # rev
        self.speed = self.current = 0.0  # rev/s, A
        self.vehicle: dict = {}
        self.steps = 0  # feedback periods since the last control step
        self.duty, self.bridge = 0.0, False
        self.last_request: tuple | None = None
        self.refused_request: tuple | None = None
        self.sent = self.received = self.rejected = self.refused = 0
        self.last_cmd = -math.inf

    # -- frames in
    def receive(self, msg: can.Message, now: float) -> None:
        if self.diag is not None and msg.arbitration_id == self.diag.request_id and msg.is_extended_id == (
                self.diag.request_id > 0x7FF):
            self.diag.feed(msg)
            return
        name = self.inputs.get(msg.arbitration_id)
        if name is None or not msg.is_extended_id:
            return
        self.received += 1
        fr = self.frames[name]
        values, step = fr.accept(msg, now)
        if values is None:
            self.rejected += 1
            fr.rejected_in_row += 1
            if fr.rejected_in_row > MAX_REJECTED_IN_ROW:
                self.enter_fault(DTC_BASE[name] << 8 | FTB_E2E)
            return
        fr.rejected_in_row = 0
        for ftb in (FTB_MISSING, FTB_E2E):
            self.dtcs.passed(DTC_BASE[name] << 8 | ftb)
        if name == FEEDBACK:
            self.on_feedback(values, step)
        elif name == VEHICLE:
            self.vehicle = values
        else:
            self.on_request(values, now)

    def on_feedback(self, values: dict, step: int) -> None:
        angle = float(values["ActPotAngle"])
        if self.angle is not None:
            dt = step * self.period
            w = (angle - self.angle) / dt
            self.speed += (w - self.speed) * dt / (self.opts.speed_tau + dt)
        self.angle, self.current = angle, float(values["ActMotorCurrent"])
        self.steps += step

    def may_close(self, now: float) -> bool:
        """The vehicle lets it close: VCU_Vehicle heard and fresh, ignition On, at standstill or crawling."""
        last = self.frames[VEHICLE].last_ok
        v = self.vehicle
        return (last is not None and now - last <= self.timeouts[VEHICLE] and str(v["IgnitionState"]) == "On"
                and (str(v["Standstill"]) == "Standstill" or float(v["VehicleSpeed"]) <= 3.0))

    def on_request(self, values: dict, now: float) -> None:
        mode, target = str(values["PbReqMode"]), float(values["PbReqTarget"])
        if str(values["PbReqValid"]) != "Valid" or mode == "SNA":
            return
        key = (mode, round(target, 4))
        if key == self.last_request and self.state != "Fault":
            return  # the periodic repeat of the request in force
        if self.state == "Fault":
            if mode == "Idle" and self.missing(now) is None:
                self.set_state("Idle")
                self.fault = 0
            return
        if mode == "Close" and not (self.may_close(now) and 0.0 < target):
            if key != self.refused_request:
                self.refused += 1
                self.refused_request = key
            return  # not taken: tried again on the next repeat
        self.last_request, self.refused_request = key, None
        if mode == "Idle":
            self.set_state("Idle")
        elif mode == "Close":
            self.target = target
            self.controller.reset()
            self.set_state("Applying")
        elif mode == "Keep" and self.state in ("Applying", "Releasing"):
            self.set_state("Holding")
        elif mode == "Open":
            self.target = 0.0
            self.set_state("Releasing")

    # -- control and monitoring
    def control(self) -> None:
        """One control step on the newest feedback."""
        dt = max(1, self.steps) * self.period
        self.steps = 0
        angle = self.angle or 0.0
        if self.state == "Applying":
            error = self.target - angle
            if error <= self.opts.tolerance:
                self.set_state("Holding")
            else:
                self.duty, self.bridge = 100.0 * self.controller.step(error, self.speed, dt), True
        elif self.state == "Releasing":
            if angle <= self.opts.release_angle:
                self.set_state("Idle")
            else:
                self.duty, self.bridge = -100.0, True

    def missing(self, now: float) -> str | None:
        """The first monitored message heard once and now silent for longer than its timeout."""
        return next((n for n, limit in self.timeouts.items()
                     if self.frames[n].last_ok is not None and now - self.frames[n].last_ok > limit), None)

    def set_state(self, state: str) -> None:
        self.state = state
        if state in ("Idle", "Fault"):
            self.duty, self.bridge = 0.0, False
        elif state == "Holding":
            self.duty, self.bridge = 0.0, True  # bridge shorted: the motor brakes, the spindle self-locks

    def enter_fault(self, code: int) -> None:
        self.dtcs.fail(code)
        if self.state != "Fault":
            self.set_state("Fault")
            self.fault = code
        self.last_request = None

    def step(self, now: float) -> list[can.Message]:
        """After a mailbox of frames: monitors, one control step on new feedback, the command, UDS."""
        for name in self.timeouts:
            last = self.frames[name].last_ok
            if last is not None and now - last > self.timeouts[name]:
                self.enter_fault(DTC_BASE[name] << 8 | FTB_MISSING)
        out = []
        new_feedback = self.steps > 0
        if new_feedback:
            self.control()
        keepalive = self.period if self.state == "Fault" else 3 * self.period
        if new_feedback or now - self.last_cmd >= keepalive - 1e-9:
            out.append(self.frames[COMMAND].encode({"MotDutyCycle": round(self.duty, 2),
                                                    "MotBridgeEnable": "On" if self.bridge else "Off"}))
            self.last_cmd = now
        if self.diag is not None:
            out += self.diag.poll(now)
        return out

    def summary(self) -> str:
        dtcs = ",".join(f"{c:06X}:{s:02X}" for c, s in sorted(self.dtcs.status.items())) or "none"
        return (f"byo-ecu: frames_sent={self.sent} frames_received={self.received} rejected={self.rejected} "
                f"refused={self.refused} uds_requests={self.uds.requests} final_state={self.state} dtcs={dtcs}")


def run(ecu: ParkingBrakeEcu, bus: can.BusABC, stop: list[bool], silent: bool) -> None:
    """The ECU's loop: wait for a frame (at most one feedback period), take the mailbox, step, send."""
    clock = time.monotonic
    while not stop[0]:
        msg = bus.recv(ecu.period)
        now = clock()
        n = 0
        while msg is not None:
            ecu.receive(msg, now)
            n += 1
            msg = bus.recv(0.0) if n < 64 else None
        for out in ecu.step(now):
            if not silent:
                bus.send(out)
                ecu.sent += 1


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="byo-ecu", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    can.cli.add_bus_arguments(p)
    p.add_argument("--dbc", type=Path, default=DBC, help=f"its DBC (default {DBC.name} beside this program)")
    p.add_argument("--e2e", choices=("on", "off"), default="on", help="alive counters and CRCs (default on)")
    p.add_argument("--kp", type=float, default=2.5, help="proportional gain [1/rev] (default 2.5)")
    p.add_argument("--ki", type=float, default=12.5, help="integral gain [1/(rev s)] (default 12.5)")
    p.add_argument("--kd", type=float, default=0.06, help="speed damping [s/rev] (default 0.06)")
    p.add_argument("--i-max", type=float, default=1.0, help="integral clamp (default 1)")
    p.add_argument("--tolerance", type=float, default=0.01, help="cut the power within this of the target [rev]")
    p.add_argument("--release-angle", type=float, default=0.1, help="release ends below this [rev]")
    p.add_argument("--speed-tau", type=float, default=2e-3, help="speed estimate filter [s]")
    p.add_argument("--feedback-timeout", type=float, default=0.02, help="ACT_Feedback timeout [s] (default 0.02)")
    p.add_argument("--restbus-timeout", type=float, default=0.1, help="VCU_Vehicle timeout [s] (default 0.1)")
    p.add_argument("--request-timeout", type=float, default=0.2, help="VCU_PbRequest timeout [s] (default 0.2)")
    p.add_argument("--diag-request-id", type=lambda s: int(s, 0), default=DIAG_REQUEST_ID,
                   help=f"UDS request ID (default 0x{DIAG_REQUEST_ID:X})")
    p.add_argument("--diag-response-id", type=lambda s: int(s, 0), default=DIAG_RESPONSE_ID,
                   help=f"UDS response ID (default 0x{DIAG_RESPONSE_ID:X})")
    p.add_argument("--diag-padding", type=lambda s: None if s == "none" else int(s, 0), default=0xAA,
                   help="ISO-TP padding byte, or none (default 0xAA)")
    p.add_argument("--diag-fd", action="store_true", help="ISO-TP on CAN FD frames (up to 64 bytes)")
    p.add_argument("--no-diag", action="store_true", help="do not answer UDS (an ECU without diagnostics)")
    p.add_argument("--silent", action="store_true", help="receive, never send")
    return p


def main(argv: list[str] | None = None) -> int:
    opts = parser().parse_args(argv)
    db = cantools.database.load_file(str(opts.dbc), database_format="dbc", strict=True)
    missing = {REQUEST, VEHICLE, COMMAND, FEEDBACK} - {m.name for m in db.messages}
    if missing:
        print(f"byo-ecu: {opts.dbc} lacks {', '.join(sorted(missing))}: it is not this ECU's DBC", file=sys.stderr)
        return 2
    ecu = ParkingBrakeEcu(db, opts)
    stop = [False]

    def on_signal(_signum: int, _frame: object) -> None:
        stop[0] = True

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    with can.cli.create_bus_from_namespace(opts) as bus:
        print("byo-ecu: running", flush=True)
        run(ecu, bus, stop, opts.silent)
    print(ecu.summary(), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
