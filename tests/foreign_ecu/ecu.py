"""A foreign brake ECU: a separate program that knows the bus only through a DBC.

It stands for an ECU from elsewhere in the bench's tests (`hil run --ecu external`): it imports
python-can and cantools and nothing of the bench (neither `hil` nor `ecu_sim`), and it finds its
frames by the message and signal names of the DBC it is given. It knows two DBCs:

- the bench's own `dbc/brake_hil.dbc` (the default): BENCH_BrakeRequest, PLANT_Sensors,
  PLANT_ClampForce in, ECU_MotorCommand, ECU_Status out; alive counter and CRC on every frame,
  data IDs from the DBC's `E2EDataID` attribute;
- its own `foreign.dbc` (beside this file): BrkReq, PotCur, ClampF in, MotCmd, EcuStat out,
  angles in degrees, current in mA, force in kN, duty as a fraction, no counter or CRC on MotCmd,
  data IDs 0x0B01..0x0B04 (its E2E configuration, not in the DBC).

The ECU: a 1 ms task triggered by the sensor frame, with mailbox semantics (every frame already
queued is taken, then one control step on the newest sensor frame, and the command goes out at
once); its status every status cycle (the DBC's GenMsgCycleTime, 10 ms). States IDLE (bridge
open), APPLY (its controller), HOLD (duty 0, bridge shorted: the screw self-locks), RELEASE (full
reverse duty back to the release angle), FAULT (bridge open; latched until an OFF request) on a
sensor, force or request timeout, more than 10 rejected frames in a row, or a target it cannot
serve (not an angle). The controller is not the bench's: a saturated PI on a sliding line,
s = e - g w (e the angle error, w the motor speed estimated from the angle), duty = clip(kp s + i,
0, 1), the integral i clamped to [0, 1]; the power is cut (HOLD) once e <= the tolerance.

E2E, as docs/design-notes.md "E2E" describes it and implemented here from that description:
CRC-8/SAE-J1850 (poly 0x1D, init 0xFF, xor-out 0xFF) over the data ID (low byte, high byte) and
every payload byte but the CRC byte; counter 0..14; a receiver accepts a counter step of 1..3,
rejects a repeat, a jump beyond 3 (and re-synchronises on it) and a bad CRC. `--e2e off`: no
counters or CRCs generated or checked (for `hil run --e2e off`).

    python tests/foreign_ecu/ecu.py -i remote -c ws://127.0.0.1:PORT/ [--dbc FILE] [--e2e off]

Bus flags are python-can's own (`-i/-c/-b/--bus-kwargs`). It runs until SIGTERM or SIGINT and
then prints one line: `foreign-ecu: frames_sent=N frames_received=N rejected=N final_state=S`.
`--silent`: receive and never send (an ECU that does not answer).
"""

from __future__ import annotations

import argparse
import math
import signal
import sys
import time
from pathlib import Path

import can
import can.cli
import cantools

HERE = Path(__file__).resolve().parent
BENCH_DBC = HERE.parents[1] / "dbc" / "brake_hil.dbc"
OWN_DBC = HERE / "foreign.dbc"

DEG = math.pi / 180.0

#: the frames of each DBC this ECU knows: role -> (message, {field: signal}, {field: factor from the
#: signal's physical value to SI (unlisted: 1)}, E2E on, data ID (None: the DBC's E2EDataID attribute))
LAYOUTS = {
    "brake_hil": {
        "request": ("BENCH_BrakeRequest", {"mode": "Mode", "type": "TargetType", "target": "Target",
                                           "counter": "AliveCounter", "crc": "Crc8"}, {}, True, None),
        "sensors": ("PLANT_Sensors", {"angle": "ShaftAngle", "current": "MotorCurrent",
                                      "counter": "AliveCounter", "crc": "Crc8"}, {}, True, None),
        "force": ("PLANT_ClampForce", {"force": "ClampForce", "counter": "AliveCounter", "crc": "Crc8"},
                  {}, True, None),
        "command": ("ECU_MotorCommand", {"duty": "MotorDuty", "enable": "MotorEnable",
                                         "counter": "AliveCounter", "crc": "Crc8"}, {"duty": 0.01}, True, None),
        "status": ("ECU_Status", {"state": "State", "fault": "FaultCode", "rejected": "RejectedFrames",
                                  "error": "TrackingError", "counter": "AliveCounter", "crc": "Crc8"},
                   {}, True, None),
    },
    "brk": {
        "request": ("BrkReq", {"mode": "ReqMode", "type": "ReqTgtKind", "target": "ReqTgt",
                               "counter": "ReqCtr", "crc": "ReqChk"}, {"target": DEG}, True, 0x0B01),
        "sensors": ("PotCur", {"angle": "PotAngle", "current": "MotCurr", "counter": "PotCtr", "crc": "PotChk"},
                    {"angle": DEG, "current": 1e-3}, True, 0x0B02),
        "force": ("ClampF", {"force": "ClampKN", "counter": "ClampCtr", "crc": "ClampChk"}, {"force": 1e3},
                  True, 0x0B03),
        "command": ("MotCmd", {"duty": "PwmDuty", "enable": "MotEn"}, {}, False, None),
        "status": ("EcuStat", {"state": "StatState", "fault": "StatFault", "rejected": "StatRej",
                               "error": "StatTrkErr", "counter": "StatCtr", "crc": "StatChk"},
                   {"error": DEG}, True, 0x0B04),
    },
}

# ---------------------------------------------------------------- E2E (from the design notes)


def _crc_table() -> list[int]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return table


CRC_TABLE = _crc_table()


def crc8(data_id: int, payload: bytes | bytearray, skip: int) -> int:
    """CRC-8/SAE-J1850 over the data ID (low, high byte) and the payload without byte `skip`."""
    crc = 0xFF
    for b in (data_id & 0xFF, (data_id >> 8) & 0xFF, *(b for i, b in enumerate(payload) if i != skip)):
        crc = CRC_TABLE[crc ^ b]
    return crc ^ 0xFF


class Frame:
    """One message of the layout: encode/decode in SI, with its counter and CRC."""

    def __init__(self, db: cantools.database.can.Database, spec: tuple, e2e: bool):
        name, self.fields, self.factor, has_e2e, data_id = spec
        self.msg = db.get_message_by_name(name)
        self.e2e = e2e and has_e2e
        self.counter = 0
        self.last_counter: int | None = None
        self.last_ok: float | None = None
        self.cycle = (self.msg.cycle_time or 0) / 1000.0
        if self.e2e:
            crc_sig = self.msg.get_signal_by_name(self.fields["crc"])
            self.crc_byte = crc_sig.start // 8
            if data_id is None:
                attr = self.msg.dbc.attributes.get("E2EDataID") if self.msg.dbc else None
                if attr is None:
                    raise SystemExit(f"foreign-ecu: {name} has no E2EDataID attribute")
                data_id = int(attr.value)
            self.data_id = data_id

    def label_values(self, field: str) -> dict[str, int]:
        sig = self.msg.get_signal_by_name(self.fields[field])
        return {str(n): int(v) for v, n in (sig.choices or {}).items()}

    def encode(self, values: dict[str, float]) -> can.Message:
        sigs = dict.fromkeys((s.name for s in self.msg.signals), 0)
        for f, v in values.items():
            sig = self.msg.get_signal_by_name(self.fields[f])
            v = v / self.factor.get(f, 1.0)
            lo, hi = sig.minimum, sig.maximum
            sigs[sig.name] = min(max(v, lo if lo is not None else v), hi if hi is not None else v)
        if self.e2e:
            sigs[self.fields["counter"]] = self.counter
            self.counter = (self.counter + 1) % 15
        data = bytearray(self.msg.encode(sigs, scaling=True, padding=False, strict=False))
        if self.e2e:
            data[self.crc_byte] = crc8(self.data_id, data, self.crc_byte)
        return can.Message(arbitration_id=self.msg.frame_id, is_extended_id=self.msg.is_extended_frame, data=data)

    def decode(self, msg: can.Message) -> dict[str, float | str]:
        raw = self.msg.decode(msg.data, decode_choices=True, scaling=True)
        out: dict[str, float | str] = {}
        for f, sig in self.fields.items():
            v = raw.get(sig, 0)
            out[f] = str(v) if not isinstance(v, int | float) else float(v) * self.factor.get(f, 1.0)
        return out

    def accept(self, msg: can.Message, now: float) -> tuple[bool, int]:
        """E2E check of a received frame; (accepted, counter steps since the last accepted one)."""
        if not self.e2e:
            self.last_ok = now
            return True, 1
        if crc8(self.data_id, msg.data, self.crc_byte) != msg.data[self.crc_byte]:
            return False, 0
        counter = int(self.msg.decode(msg.data, decode_choices=False)[self.fields["counter"]])
        if self.last_counter is None:
            step = 1
        else:
            step = (counter - self.last_counter) % 15
            if step == 0:
                return False, 0
            if step > 3:
                self.last_counter = counter  # a stale or replayed frame: re-synchronise on it, reject it
                return False, 0
        self.last_counter = counter
        self.last_ok = now
        return True, step


# ---------------------------------------------------------------- the ECU


class ForeignEcu:
    def __init__(self, db: cantools.database.can.Database, layout: dict, args: argparse.Namespace):
        e2e = args.e2e == "on"
        self.f = {role: Frame(db, spec, e2e) for role, spec in layout.items()}
        self.args = args
        self.state, self.fault = "IDLE", "NONE"
        st = self.f["status"]
        self.state_num, self.fault_num = st.label_values("state"), st.label_values("fault")
        self.period = self.f["sensors"].cycle or 1e-3
        self.status_period = st.cycle or 10e-3
        self.target = 0.0  # rad
        self.angle: float | None = None
        self.speed = 0.0
        self.current = 0.0
        self.force = 0.0
        self.integral = 0.0
        self.steps = 0  # sensor periods since the last control step
        self.duty, self.enable = 0.0, False
        self.last_request: tuple | None = None
        self.rejected = 0
        self.rejected_in_row = 0
        self.sent = self.received = 0
        self.last_cmd = -math.inf

    # -- frames in
    def handle(self, msg: can.Message, now: float) -> None:
        role = next((r for r, fr in self.f.items() if fr.msg.frame_id == msg.arbitration_id
                     and r in ("request", "sensors", "force")), None)
        if role is None:
            return
        self.received += 1
        fr = self.f[role]
        try:
            ok, step = fr.accept(msg, now)
            values = fr.decode(msg) if ok else {}
        except Exception:  # a frame that does not decode (wrong DLC): a rejected frame  # noqa: BLE001
            ok, step, values = False, 0, {}
        if not ok:
            self.rejected += 1
            self.rejected_in_row += 1
            if self.rejected_in_row > 10:
                self.enter_fault("E2E_ERRORS")
            return
        self.rejected_in_row = 0
        if role == "sensors":
            dt = step * self.period
            angle = float(values["angle"])
            if self.angle is not None:
                w = (angle - self.angle) / dt
                self.speed += (w - self.speed) * dt / (self.args.speed_tau + dt)
            self.angle, self.current = angle, float(values["current"])
            self.steps += step
        elif role == "force":
            self.force = float(values["force"])
        else:
            self.on_request(str(values["mode"]), str(values["type"]), float(values["target"]), now)

    def on_request(self, mode: str, kind: str, target: float, now: float) -> None:
        key = (mode, kind, round(target, 6))
        if key == self.last_request and self.state != "FAULT":
            return  # the periodic repeat of the request in force
        self.last_request = key
        if self.state == "FAULT":
            if mode == "OFF" and not self.timed_out(now):
                self.set_state("IDLE", "NONE")
            return
        if mode == "OFF":
            self.set_state("IDLE")
        elif mode == "APPLY":
            if kind not in ("MOTOR_ANGLE", "SHAFT_ANGLE") or not 0.0 <= target <= 2000.0:
                self.enter_fault("TARGET_OUT_OF_RANGE")
                return
            self.target, self.integral = target, 0.0
            self.set_state("APPLY")
        elif mode == "HOLD" and self.state in ("APPLY", "RELEASE"):
            self.set_state("HOLD")
        elif mode == "RELEASE":
            self.target = 0.0
            self.set_state("RELEASE")

    # -- control
    def control(self) -> None:
        """One control step on the newest sensor frame."""
        a = self.args
        dt = max(1, self.steps) * self.period
        self.steps = 0
        error = self.target - (self.angle or 0.0)
        if self.state == "APPLY":
            if error <= a.tolerance:
                self.set_state("HOLD")
            else:
                s = error - a.g * self.speed
                self.integral = min(1.0, max(0.0, self.integral + a.ki * s * dt))
                self.duty, self.enable = min(1.0, max(0.0, a.kp * s + self.integral)), True
        elif self.state == "RELEASE":
            if (self.angle or 0.0) <= a.release_angle:
                self.set_state("IDLE")
            else:
                self.duty, self.enable = -1.0, True

    def timed_out(self, now: float) -> str | None:
        for role, limit, code in (("sensors", self.args.sensor_timeout, "SENSOR_TIMEOUT"),
                                  ("force", self.args.sensor_timeout, "FORCE_TIMEOUT"),
                                  ("request", self.args.request_timeout, "REQUEST_TIMEOUT")):
            last = self.f[role].last_ok
            if last is not None and now - last > limit:
                return code
        return None

    def set_state(self, state: str, fault: str | None = None) -> None:
        self.state = state
        if fault is not None:
            self.fault = fault
        if state in ("IDLE", "FAULT"):
            self.duty, self.enable = 0.0, False
        elif state == "HOLD":
            self.duty, self.enable = 0.0, True  # bridge shorted: the motor brakes, the screw self-locks

    def enter_fault(self, code: str) -> None:
        if self.state != "FAULT":
            self.set_state("FAULT", code)

    # -- frames out
    def send_command(self, bus: can.BusABC, now: float) -> None:
        bus.send(self.f["command"].encode({"duty": self.duty, "enable": 1 if self.enable else 0}))
        self.sent += 1
        self.last_cmd = now

    def send_status(self, bus: can.BusABC) -> None:
        error = self.target - (self.angle or 0.0) if self.state in ("APPLY", "HOLD", "RELEASE") else 0.0
        bus.send(self.f["status"].encode({"state": self.state_num[self.state], "fault": self.fault_num[self.fault],
                                          "rejected": min(self.rejected, 4095), "error": error}))
        self.sent += 1

    def run(self, bus: can.BusABC, stop: list[bool]) -> None:
        clock = time.monotonic
        next_status = clock()
        silent = self.args.silent
        while not stop[0]:
            msg = bus.recv(max(0.0, min(self.period, next_status - clock())))
            now = clock()
            n, new_sensor = 0, False
            while msg is not None:  # the mailbox: everything queued, then one step on the newest sensor frame
                steps = self.steps
                self.handle(msg, now)
                new_sensor = new_sensor or self.steps > steps
                n += 1
                msg = bus.recv(0.0) if n < 64 else None
            code = self.timed_out(now)
            if code is not None:
                self.enter_fault(code)
            if new_sensor:
                self.control()
                if not silent:
                    self.send_command(bus, now)
            elif self.state == "FAULT" and now - self.last_cmd >= self.period and not silent:
                self.send_command(bus, now)  # the safe command keeps going out in FAULT
            if now >= next_status:
                if not silent:
                    self.send_status(bus)
                next_status = max(next_status + self.status_period, now)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="foreign-ecu", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    can.cli.add_bus_arguments(parser)
    parser.add_argument("--dbc", type=Path, default=BENCH_DBC, help=f"the bus's DBC (default {BENCH_DBC})")
    parser.add_argument("--e2e", choices=("on", "off"), default="on", help="alive counters and CRCs (default on)")
    parser.add_argument("--kp", type=float, default=0.2, help="proportional gain on s [1/rad] (default 0.2)")
    parser.add_argument("--ki", type=float, default=2.0, help="integral gain on s [1/(rad s)] (default 2)")
    parser.add_argument("--g", type=float, default=0.02, help="sliding line slope [s] (default 0.02)")
    parser.add_argument("--tolerance", type=float, default=0.05, help="cut the power within this of the target "
                                                                       "[rad] (default 0.05)")
    parser.add_argument("--release-angle", type=float, default=0.5, help="release ends below this [rad]")
    parser.add_argument("--speed-tau", type=float, default=2e-3, help="speed estimate filter [s]")
    parser.add_argument("--sensor-timeout", type=float, default=0.05, help="sensor/force stream timeout [s]")
    parser.add_argument("--request-timeout", type=float, default=0.2, help="request stream timeout [s]")
    parser.add_argument("--silent", action="store_true", help="receive, never send")
    args = parser.parse_args(argv)
    db = cantools.database.load_file(str(args.dbc), database_format="dbc", strict=True)
    names = {m.name for m in db.messages}
    layout = next((lay for lay in LAYOUTS.values() if {spec[0] for spec in lay.values()} <= names), None)
    if layout is None:
        print(f"foreign-ecu: {args.dbc} is neither the bench's DBC nor this ECU's own", file=sys.stderr)
        return 2
    ecu = ForeignEcu(db, layout, args)
    stop = [False]

    def on_signal(signum: int, _frame: object) -> None:
        stop[0] = True

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    with can.cli.create_bus_from_namespace(args) as bus:
        print("foreign-ecu: running", flush=True)
        ecu.run(bus, stop)
    print(f"foreign-ecu: frames_sent={ecu.sent} frames_received={ecu.received} rejected={ecu.rejected} "
          f"final_state={ecu.state} fault={ecu.fault}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
