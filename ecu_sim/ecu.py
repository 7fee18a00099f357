"""The virtual ECU process loop: bus I/O around `EcuCore`.

Event-driven like a real ECU's 1 ms task triggered by the sensor frame: every
accepted PLANT_Sensors frame runs one control period and the command goes out
at once; ECU_Status and ECU_Internals go out every `status_period` on the ECU's
own clock, and in FAULT (no sensor frames to answer) the safe command is sent
every frame period on that clock too.
"""

from __future__ import annotations

import time

import can

from ecu_sim.controllers import make_controller
from ecu_sim.core import FAULTS, MODES, STATES, EcuCore
from ecu_sim.uds import REQUEST_ID, RESPONSE_ID, UdsServer
from hil.can.codec import FrameCodec, enum_value
from hil.can.e2e import AliveCounter
from hil.can.batching import batch
from hil.diag.transport import ServerPort
from hil.errors import ProfileError
from hil.lockstep import COMMAND, EcuTurn, EcuTurns, FrameKinds, lockstep_sync, sync_frame, sync_id
from hil import rt
from hil.proc import StopFlag
from hil.sections import EcuSection, RunContext


class EcuProcess:
    def __init__(self, ecu: EcuSection, run: RunContext, bus: can.BusABC, codec: FrameCodec,
                 lockstep: bool = False, uds_request_id: int = REQUEST_ID, uds_response_id: int = RESPONSE_ID):
        """ecu: the profile's [ecu] section; run: the frame period, the faults, the profile's path."""
        self.ecu = ecu
        self.ctx = run
        self.lockstep = lockstep
        self.bus = bus
        self.codec = codec
        params = ecu.controller_params
        # the profile's controller settings are this program's to check: fail at start, not mid-run
        for name in {ecu.controller, "release", *params}:
            try:
                make_controller(name, params.get(name))
            except ProfileError as exc:
                raise ProfileError(f"[ecu.{name}] {exc}", file=str(run.path)) from None
        self.core = EcuCore(ecu, lambda name: make_controller(name, params.get(name)), run.frame_period)
        self._status_nums(codec)
        # the request's labels as the profile's value map (else the DBC) numbers them; a field without a signal
        # is at its default
        rq = codec["request"]
        modes = rq.values_of("mode")
        self._mode_label = {modes[m]: m for m in MODES if m in modes}
        self._ctrl_label = {v: k for k, v in rq.values_of("controller").items()}
        self._ttype_label = {v: k for k, v in rq.values_of("target_type").items()}
        # UDS on its own IDs: answered from this loop as request frames arrive (none: nothing sent)
        self.uds = ServerPort(UdsServer(self.core).handle, uds_request_id, uds_response_id, self._send_uds)
        self._command_codec = codec["command"]
        self._cmd_counter = AliveCounter()
        self._status_counter = AliveCounter()
        self.sent = 0
        self.received = 0
        self.unknown = 0
        self.last_cmd_time = 0.0
        self._sid = 0  # lockstep: the sync frames' ID, the turns and the frame classifier (lockstep_begin)
        self._turns: EcuTurns | None = None
        self._kinds: FrameKinds | None = None

    def _status_nums(self, codec: FrameCodec) -> None:
        """The status frame's numbers of states, fault codes and controllers (none: no status frame)."""
        rc = codec.get("status")
        self._state_num: dict[str, int] = {}
        self._fault_num: dict[str, int] = {}
        self._active_num: dict[str, int] = {}
        if rc is None:  # [roles.status] present = false: the ECU sends no status frame
            return
        db, st, sig = codec.db, rc.name, rc.spec.signals
        self._state_num = {s: enum_value(db, st, sig["state"], s) for s in STATES}
        self._fault_num = {f: enum_value(db, st, sig["fault_code"], f) for f in FAULTS}
        active = rc.dbc_message.get_signal_by_name(sig["active_controller"])
        self._active_num = {str(n): int(v) for v, n in (active.choices or {}).items()}

    # -------------------------------------------------------------- frames out
    def send_command(self, now: float) -> None:
        c = self.core.command
        rc = self._command_codec
        self.bus.send(rc.encode({"duty": c.duty * 100.0, "enable": 1 if c.enable else 0},
                                self._cmd_counter.next()))
        self.sent += 1
        self.last_cmd_time = now

    def send_status(self) -> None:
        core = self.core
        rc = self.codec.get("status")
        if rc is not None:
            self.bus.send(rc.encode({
                "state": self._state_num[core.state], "fault_code": self._fault_num[core.fault],
                "active_controller": self._active_num.get(core.controller_name, 0),
                "rejected": min(core.rejected, 4095), "tracking_error": core.tracking_error,
            }, self._status_counter.next()))
            self.sent += 1
        ic = self.codec.get("internals")
        if ic is not None:
            vals = {k: core.internals[k] for k in ("s1", "s2", "i_desired", "speed") if k in core.internals
                    and k in ic.spec.signals}
            self.bus.send(ic.encode(vals))
            self.sent += 1

    def _send_uds(self, msg: can.Message) -> None:
        if self.bus is not None:  # a re-run on a log (ecu_sim.replay_check) has no bus: it answers nobody
            self.bus.send(msg)

    # -------------------------------------------------------------- frames in
    def handle(self, msg: can.Message, now: float) -> None:
        rc = self.codec.lookup(msg)
        if rc is None:
            if not self.uds.feed(msg):
                self.unknown += 1
            return
        self.received += 1
        try:
            d = rc.decode(msg)
        except Exception:  # wrong DLC or garbage: count it like a corrupt frame
            self.core.rejected += 1
            return
        core = self.core
        if rc.role == "sensors":
            core.accept_sensors(d.values, d.counter, d.crc_ok, now)
        elif rc.role == "force":
            core.on_force(d.values, d.counter, d.crc_ok, now)
        elif rc.role == "request":
            mode = self._mode_label.get(int(d.values.get("mode", 0)), "OFF")
            ctrl = self._ctrl_label.get(int(d.values.get("controller", 0)), "DEFAULT")
            ttype = self._ttype_label.get(int(d.values.get("target_type", 0)), "MOTOR_ANGLE")
            core.on_request(d.values, d.counter, d.crc_ok, now, mode, ctrl, ttype)

    def run(self, stop: StopFlag) -> dict[str, float]:
        if self.lockstep:
            return self.run_lockstep(stop)
        period = self.ctx.frame_period
        status_period = self.ecu.status_period
        clock = time.monotonic
        next_status = clock()
        cpu0 = time.process_time()
        wall0 = clock()
        bus = self.bus
        while not stop.set:
            now = clock()
            timeout = max(0.0, min(period, next_status - now))
            msg = bus.recv(timeout)
            now = clock()
            # take everything already queued, then control once on the newest sensor frame
            # (a mailbox, as a CAN controller keeps it): a backlog never turns into stale commands
            n = 0
            while msg is not None:
                self.handle(msg, now)
                n += 1
                msg = bus.recv(0.0) if n < 64 else None
            if self.core.control(now) is not None:
                self.send_command(now)
                rt.in_slack(period - (clock() - now))  # the next sensor frame is a period after this one
            if self.uds.busy:  # consecutive frames paced by the tester's STmin
                self.uds.poll()
            self.core.tick(now)
            if self.core.state == "FAULT" and now - self.last_cmd_time >= period:
                self.send_command(now)
            if now >= next_status:
                self.send_status()
                next_status += status_period
                if next_status < now:
                    next_status = now + status_period
                stop.check_parent()
        wall = clock() - wall0
        return {"frames_sent": self.sent, "frames_received": self.received, "frames_unknown": self.unknown,
                "rejected": self.core.rejected, "cpu_s": time.process_time() - cpu0, "wall_s": wall,
                "final_state": self.core.state, "fault": self.core.fault, "implausible": self.core.implausible,
                "implausible_samples": self.core.implausible_samples,
                "transitions": [[t - wall0, s, f] for t, s, f in self.core.transitions]}

    def lockstep_begin(self) -> None:
        """Start a lockstep run (hil.lockstep.EcuTurns): from here each frame received goes to `lockstep_frame`.

        The process loop (`run_lockstep`) and the bench's in-process lockstep drive the same calls.
        """
        self._sid = sync_id(self.codec.db)
        self._turns = EcuTurns(self.ctx.frame_period, self.ecu.status_period, lockstep_sync(self.ctx.faults))
        self._kinds = FrameKinds(self._sid, sensors=self.codec["sensors"])

    def lockstep_frame(self, msg: can.Message) -> None:
        """A frame from the bus: taken if its kind is the turn's, and the turn run where it ends one."""
        turns = self._turns
        kind = self._kinds.of(msg)
        if turns.takes(kind):
            self.handle(msg, turns.now)
        turn = turns.frame(kind)
        if turn is not None:
            self._lockstep_turn(turns, turn, self._sid)

    def run_lockstep(self, stop: StopFlag) -> dict[str, float]:
        """Lockstep (hil.lockstep.EcuTurns): the clock is the count of the ECU's turns; each ends with one frame.

        A turn is a sensor frame, or with frame faults on the plant's streams the plant's sync
        frame (the tick's sensor frames are then taken as they come, a mailbox). Status and
        internals go out before the turn's last frame when due, so the command (synced, else the
        ECU's sync frame) is always the ECU's last frame of a tick: nothing of this tick follows it.
        """
        self.lockstep_begin()
        cpu0, wall0 = time.process_time(), time.perf_counter()
        idle = 0
        bus = self.bus
        while not stop.set:
            msg = bus.recv(0.1)
            if msg is None:
                idle += 1
                if idle % 10 == 0:
                    stop.check_parent()
                continue
            self.lockstep_frame(msg)
        return self.lockstep_report(cpu=time.process_time() - cpu0, wall=time.perf_counter() - wall0)

    def _lockstep_turn(self, turns: EcuTurns, turn: EcuTurn, sid: int) -> None:
        """One control period and the ECU's frames of the tick, the command (or its sync frame) last."""
        core = self.core
        cmd = core.control(turn.now)  # None if no sensor frame was accepted: the last period's command stands
        core.tick(turn.now)
        with batch(self.bus):  # the tick's frames in one write where the bus can
            if turn.status:
                self.send_status()
            if turns.answer(cmd is not None, core.state == "FAULT") == COMMAND:
                self.send_command(turn.now)
            else:
                self.bus.send(sync_frame(sid, "ecu"))
                self.sent += 1

    def lockstep_report(self, *, cpu: float, wall: float) -> dict:
        """The closing statistics of a lockstep run (cpu, wall: the loop's CPU and wall time)."""
        core = self.core
        return {"mode": "lockstep", "ticks": self._turns.tick, "frames_sent": self.sent,
                "frames_received": self.received, "frames_unknown": self.unknown, "rejected": core.rejected,
                "cpu_s": cpu, "wall_s": wall, "final_state": core.state, "fault": core.fault,
                "implausible": core.implausible, "implausible_samples": core.implausible_samples,
                "transitions": [[t, s, f] for t, s, f in core.transitions]}


__all__ = ["EcuProcess"]
