"""The plant-emulator process loop: the physics clock of a real-time run.

Every frame period, on an absolute grid: apply the newest accepted command
(none for `command_timeout` -> duty 0, bridge off: the plant's safe state),
advance the model by the elapsed periods, measure through the sensor models and
send PLANT_ClampForce then PLANT_Sensors (the ECU's control step is triggered
by the sensor frame, so the force it uses is of the same cycle); PLANT_Truth
every `truth_period`. Between deadlines the loop waits in the bus receive, so
commands are taken as soon as they arrive; the last 0.2 ms it spins.

Faults (hil/faults.py) the plant applies: sensor faults on the measured values, plant
faults through `Plant.set_params`, frame faults on its own frames before they are sent
and on the ECU's commands as they are received (a gateway in front of the plant). Their
times are run times: in lockstep tick k is k x frame_period; in real time the plant takes
the arrival of the bench's first request frame as the bench's t0 (the bench sends OFF
requests from t0 on). Every duty cut for lack of commands is kept (run time, time since
the last accepted command) and reported.
"""

from __future__ import annotations

import time

import can
import numpy as np

from hil.can.codec import FrameCodec
from hil.can.e2e import AliveCounter, E2EReceiver
from hil.can.batching import batch
from hil.clock import PeriodicClock
from hil.faults import PlantFaults
from hil.lockstep import (
    COMMAND,
    REQUEST,
    SYNC_BENCH,
    SYNC_ECU,
    FrameKinds,
    PlantTurns,
    lockstep_sync,
    request_ticks,
    sync_frame,
    sync_id,
    ticks,
)
from hil.plant.base import Plant, PlantInput
from hil.plant.registry import make_plant
from hil.plant.sensors import build_sensors, dbc_sensor_defaults
from hil.proc import StopFlag
from hil.sections import PlantSection, RunContext

SAFE_INPUT = PlantInput(duty=0.0, enable=False)
MAX_CUTS_REPORTED = 100
#: samples of the model's logged quantities a run keeps (an hour at 10 ms)
MAX_LOGGED = 360_000


class PlantProcess:
    def __init__(self, section: PlantSection, run: RunContext, bus: can.BusABC, codec: FrameCodec,
                 plant: Plant | None = None, lockstep: bool = False):
        """section: the profile's plant section; run: duration, seed, faults, the lockstep request schedule."""
        self.s = section
        self.ctx = run
        self.lockstep = lockstep
        self.bus = bus
        self.codec = codec
        options = {"wedge_model": section.wedge_model} if section.wedge_model != "gs" else {}
        fmu = section.actuator == "fmu"
        if fmu:  # a user's FMU (hil/plant/fmu.py): its sensors default to the DBC signals' resolution and range
            options = {"fmu": section.fmu, "frame_period": section.frame_period}
        self.plant = plant or make_plant(section.actuator, section.params, **options)
        rng = np.random.default_rng(run.seed)
        self.sensors = build_sensors(section.actuator, section.sensors, rng,
                                     dbc_sensor_defaults(codec) if fmu else None)
        #: (run time, values) of the plant's `logged()` quantities, every truth period
        self.logged: list[tuple[float, dict[str, float]]] = []
        self.cmd_rx = E2EReceiver("command", section.command_timeout)
        self.u = SAFE_INPUT
        self.last_cmd: float | None = None
        self._sensor_counter = AliveCounter()
        self._force_counter = AliveCounter()
        self._cmd = codec["command"]
        self._sens = codec["sensors"]
        self._force = codec.get("force")  # None: the ECU has no force sensor, the plant sends no force frame
        self._truth = codec.get("truth")
        self._thermal = codec.get("thermal")  # None: a foreign DBC without PLANT_Thermal
        self.thermal_frames = 0
        self.commands = 0
        self.rejected = 0
        self.timeouts = 0
        self.unknown = 0
        self._timed_out = True
        self.loop_closed = False
        self._req = codec["request"]
        self.requests = 0
        # codec.get: no codec for an absent role, which no frame fault can target (the profile refuses it)
        self.faults = PlantFaults(run.faults, section.actuator, codec.get, run.seed,
                                  section.frame_period)
        #: real time: perf_counter at the bench's first request frame, the run's t0 (None before it)
        self.t0: float | None = None
        #: the model's time at the run's t0 (real time: it stepped from its start; lockstep: 0)
        self._sim_at_t0 = 0.0
        #: (run time, seconds since the last accepted command) of every duty cut for lack of commands
        self.cuts: list[tuple[float | None, float]] = []
        self._sync_id = sync_id(codec.db)
        self._ls: _LockstepRun | None = None  # a lockstep run's turns, from lockstep_begin

    def run_time(self, now: float) -> float | None:
        """Real time: seconds since the bench's t0 (None before its first request)."""
        return None if self.t0 is None else now - self.t0

    def _send(self, role: str, msg: can.Message, t: float | None) -> None:
        gate = self.faults.out[role]
        for m in (gate.push(msg, t) if gate and t is not None else (msg,)):
            self.bus.send(m)

    def _flush_due(self, t: float) -> None:
        """Frames the faults held back (delayed, reordered) whose time has come."""
        for gate in self.faults.out.values():
            if gate:
                for m in gate.due(t):
                    self.bus.send(m)
        if self.faults.command:
            for m in self.faults.command.due(t):
                self._take_realtime(m)

    def _poll(self, timeout: float) -> None:
        faults = self.faults
        if faults and self.t0 is not None:
            due = faults.next_due()
            if due is not None:
                timeout = max(0.0, min(timeout, due - (time.perf_counter() - self.t0)))
        msg = self.bus.recv(timeout)
        if faults and self.t0 is not None:
            self._flush_due(time.perf_counter() - self.t0)
        if msg is None:
            return
        if msg.arbitration_id == self._req.frame_id and msg.is_extended_id == self._req.is_extended:
            self.requests += 1
            if self.t0 is None:  # the bench's first request: its t0 (it sends from t0 on)
                self.t0 = time.perf_counter()
                self._sim_at_t0 = self.plant.t
            return
        if msg.arbitration_id != self._cmd.frame_id or msg.is_extended_id != self._cmd.is_extended:
            self.unknown += 1
            return
        if faults.command and self.t0 is not None:
            for m in faults.command.push(msg, time.perf_counter() - self.t0):
                self._take_realtime(m)
            return
        self._take_realtime(msg)

    def _take_realtime(self, msg: can.Message) -> None:
        try:
            d = self._cmd.decode(msg)
        except Exception:  # wrong DLC / garbage
            self.rejected += 1
            return
        if d.counter is not None and not self.cmd_rx.check(d.counter, d.crc_ok, time.perf_counter()).accepted:
            self.rejected += 1
            return
        self.commands += 1
        if self.commands == 1:
            self.loop_closed = True
        self.last_cmd = time.perf_counter()
        self.u = PlantInput(duty=float(d.values["duty"]) / 100.0, enable=bool(round(d.values.get("enable", 1))))

    def _input(self, now: float, last: float | None, t_run: float | None) -> PlantInput:
        """The command in force, or duty 0 with the bridge open once none came for `command_timeout`."""
        if last is None or now - last > self.s.command_timeout + 1e-9:
            if not self._timed_out and last is not None:
                self.timeouts += 1
                if len(self.cuts) < MAX_CUTS_REPORTED:
                    self.cuts.append((t_run, now - last))
            self._timed_out = True
            return SAFE_INPUT
        self._timed_out = False
        return self.u

    def step(self, periods: int, now: float) -> None:
        dt = self.s.frame_period
        t = self.run_time(now)
        u = self._input(now, self.last_cmd, t)
        if t is not None and self.faults.plant:
            self.faults.update_plant(self.plant, t - periods * dt)
        for _ in range(periods):
            state = self.plant.step(u, dt)
        self._send_measurements(state, periods, t)

    def _send_measurements(self, state, periods: int = 1, t: float | None = None) -> None:
        s, span = self.sensors, self.s.frame_period * periods
        force = s["clamp_force"].measure(state.clamp_force, span)
        angle = s["shaft_angle"].measure(state.shaft_angle, span)
        current = s["motor_current"].measure(state.current, span)
        chain = self.faults.sensors
        if chain and t is not None:
            force = chain.apply("clamp_force", force, t)
            angle = chain.apply("shaft_angle", angle, t)
            current = chain.apply("motor_current", current, t)
        # the counters count periods, not frames: periods stepped but not sent show as lost
        # frames, up to what a receiver still accepts (E2EReceiver.max_delta = 3)
        skipped = min(periods - 1, 2)
        self._force_counter.skip(skipped)
        self._sensor_counter.skip(skipped)
        with batch(self.bus):  # force and sensors of one period reach every node in one write
            if self._force is not None:
                self._send("force", self._force.encode({"force": force}, self._force_counter.next()), t)
            self._send("sensors", self._sens.encode({"angle": angle, "current": current},
                                                    self._sensor_counter.next()), t)

    def send_truth(self, t: float | None = None) -> None:
        """PLANT_Truth (and PLANT_Thermal) now; the model's logged quantities too, at run time t."""
        if t is not None and len(self.logged) < MAX_LOGGED:
            values = self.plant.logged()
            if values:
                self.logged.append((round(t, 9), values))
        if self._truth is None:
            return
        st = self.plant.state
        self.bus.send(self._truth.encode({"stage": st.stage, "angle": st.shaft_angle,
                                          "force": max(0.0, st.clamp_force), "speed": st.speed}))
        drive = self.plant.drive_truth() if self._thermal is not None else None
        if drive is not None:  # the winding's temperature and the driver's limit (PLANT_Truth has no room)
            temperature, resistance, limited = drive
            self.bus.send(self._thermal.encode({"temperature": temperature, "resistance": resistance,
                                                "limited": int(limited)}))
            self.thermal_frames += 1

    def run(self, stop: StopFlag) -> dict[str, float]:
        try:
            return self.run_lockstep(stop) if self.lockstep else self._run_realtime(stop)
        finally:
            self.close()

    def close(self) -> None:
        """Release the model (an FMU's instance and its folder); the process's loop calls it on every path."""
        self.plant.close()

    def _run_realtime(self, stop: StopFlag) -> dict[str, float]:
        period = self.s.frame_period
        truth_every = max(1, round(self.s.truth_period / period))
        clock = PeriodicClock(period, max_catch_up=self.s.max_catch_up)
        cpu0 = time.process_time()
        n = 0
        startup_missed = None
        while not stop.set:
            periods = clock.wait(self._poll)
            if self.loop_closed and startup_missed is None:
                # timing figures count from the first command: the loop is closed, start-up is over
                startup_missed = clock.missed
                clock.reset_stats()
            now = clock.now()
            self.step(periods, now)
            n += 1
            if n % truth_every == 0:
                self.send_truth(self.run_time(now))
                if n % 100 == 0:
                    stop.check_parent()
        stats = clock.stats()
        per_period = 1 + (self._force is not None)
        stats.update({"frames_sent": per_period * n + n // truth_every * (self._truth is not None)
                       + self.thermal_frames,
                      "commands": self.commands,
                      "rejected": self.rejected, "command_timeouts": self.timeouts, "frames_unknown": self.unknown,
                      "cpu_s": time.process_time() - cpu0, "wall_s": clock.now() - clock.t0,
                      "sim_time_s": self.plant.t, "startup_missed_cycles": startup_missed or 0,
                      "requests": self.requests, **self._fault_report()})
        return stats

    def _fault_report(self) -> dict:
        out: dict = {"duty_cuts": [[t, after] for t, after in self.cuts], **self.plant.report()}
        if self.logged:  # the bench writes them to /plant/<model> (hil.bench.plant_log)
            names = list(self.logged[0][1])
            out["plant_log"] = {"topic": f"/plant/{self.plant.name}", "names": names,
                                "t": [t for t, _ in self.logged],
                                "values": [[v.get(n) for n in names] for _, v in self.logged]}
        if "model_range" in out:  # the model's time -> run time
            out["model_range"] = {**out["model_range"], "t": out["model_range"]["t"] - self._sim_at_t0}
        if self.faults:
            out["faults"] = self.faults.stats()
        return out

    # ------------------------------------------------------------------ lockstep
    def _lockstep_feed(self, msg: can.Message) -> None:
        """One frame off the bus while the turns wait for it (hil.lockstep.PlantTurns)."""
        ls = self._ls
        kind = ls.kinds.of(msg)
        accepted = False
        if kind == REQUEST:
            self.requests += 1
        elif kind == COMMAND:
            accepted = self._receive_command(msg, ls.turns.tick * self.s.frame_period)
        elif kind not in (SYNC_BENCH, SYNC_ECU):
            self.unknown += 1
        ls.turns.frame(kind, accepted)

    def _receive_command(self, msg: can.Message, now: float) -> bool:
        """A command frame off the bus, through the faults' gateway if there is one; True if one was taken."""
        gate = self.faults.command
        if not gate:
            return self._take_command(msg, now)
        taken = [self._take_command(m, now) for m in gate.push(msg, now)]
        return any(taken)

    def _take_command(self, msg, now: float) -> bool:
        try:
            d = self._cmd.decode(msg)
        except Exception:  # wrong DLC / garbage
            self.rejected += 1
            return False
        if d.counter is not None and not self.cmd_rx.check(d.counter, d.crc_ok, now).accepted:
            self.rejected += 1
            return False
        self.commands += 1
        self.last_cmd = now
        self.u = PlantInput(duty=float(d.values["duty"]) / 100.0, enable=bool(round(d.values.get("enable", 1))))
        return True

    def _lockstep_tick(self, turns: PlantTurns, state):
        """The start of a tick: commands the gateway held back that are due, then (after tick 0) one model step."""
        dt = self.s.frame_period
        t = turns.tick * dt
        faults = self.faults
        if faults.command:
            for m in faults.command.due(t):
                self._take_command(m, t)
        if turns.tick == 0:
            return state
        u = self._input(t, self.last_cmd, t)
        if faults.plant:
            faults.update_plant(self.plant, t - dt)
        return self.plant.step(u, dt)

    def lockstep_begin(self) -> None:
        """Start a lockstep run (hil.lockstep): its turns, then as far as the first wait for a frame.

        From here each frame received goes to `lockstep_frame`; the run is over at `lockstep_done`.
        The process loop (`run_lockstep`) and the bench's in-process lockstep drive the same calls.
        """
        dt = self.s.frame_period
        n = ticks(self.ctx.duration, dt)
        sync = lockstep_sync(self.faults.specs)
        turns = PlantTurns(n, request_ticks(self.ctx.requests, self.ctx.duration, dt), sync,
                           any_command=bool(self.faults.command))
        self._ls = _LockstepRun(turns, FrameKinds(self._sync_id, request=self._req, command=self._cmd), sync,
                                max(1, round(self.s.truth_period / dt)), self.plant.state)
        self.requests = 0
        self.u = SAFE_INPUT
        self.last_cmd = None
        self._timed_out = True
        self._lockstep_advance()

    @property
    def lockstep_done(self) -> bool:
        return self._ls.turns.done

    def lockstep_frame(self, msg: can.Message) -> None:
        """A frame from the bus: fed to the turns if the run is on, then on as far as the next wait."""
        if self._ls.turns.done:
            return  # the run is over: the bus stays quiet until the bench stops us
        self._lockstep_feed(msg)
        self._lockstep_advance()

    def _lockstep_advance(self) -> None:
        """Step, wait for the tick's request, send, wait for the command: as far as the turns allow."""
        ls = self._ls
        turns = ls.turns
        while not turns.done:
            if ls.phase == _START:
                ls.state = self._lockstep_tick(turns, ls.state)
                ls.phase = _BEFORE_SEND
            if ls.phase == _BEFORE_SEND:
                if turns.waiting:
                    return
                self._lockstep_send(ls, turns.tick * self.s.frame_period)
                turns.sent()
                ls.phase = _AFTER_SEND
            if turns.waiting:
                return
            turns.next()
            ls.phase = _START

    def _lockstep_send(self, ls: _LockstepRun, t: float) -> None:
        with batch(self.bus):  # the tick's frames in one write where the bus can
            if ls.turns.tick % ls.truth_every == 0:
                self.send_truth(t)
            self._send_measurements(ls.state, 1, t)
            if ls.sync.plant:
                self.bus.send(sync_frame(self._sync_id, "plant"))

    def lockstep_report(self, *, cpu: float, wall: float) -> dict[str, float]:
        """The closing statistics of a lockstep run (wall: the loop's wall time, cpu: its CPU time)."""
        k = self._ls.turns.tick
        truth_every = self._ls.truth_every
        sent = (1 + (self._force is not None)) * k + (k + truth_every - 1) // truth_every + self.thermal_frames
        return {"mode": "lockstep", "ticks": k, "frames_sent": sent,
                "commands": self.commands, "requests": self.requests, "rejected": self.rejected,
                "command_timeouts": self.timeouts, "frames_unknown": self.unknown, "cpu_s": cpu,
                "wall_s": wall, "sim_time_s": self.plant.t, "speedup": self.plant.t / wall if wall > 0 else 0.0,
                **self._fault_report()}

    def run_lockstep(self, stop: StopFlag) -> dict[str, float]:
        """One period per exchange (hil.lockstep) on this process's bus connection.

        A rejected command counts and is waited past: the ECU answers every sensor frame, so
        a missing one is a broken ECU, and the bench reports the stall.
        """
        wall0, cpu0 = time.perf_counter(), time.process_time()
        self.lockstep_begin()
        polls = 0
        while not self.lockstep_done and not stop.set:
            msg = self.bus.recv(0.1)
            if msg is None:
                polls += 1
                if polls % 10 == 0:
                    stop.check_parent()
                continue
            self.lockstep_frame(msg)
        wall = time.perf_counter() - wall0
        cpu = time.process_time() - cpu0
        while not stop.set:  # the run is over: the bus stays quiet until the bench stops us
            if self.bus.recv(0.1) is None:
                stop.check_parent()
        return self.lockstep_report(cpu=cpu, wall=wall)


_START, _BEFORE_SEND, _AFTER_SEND = range(3)


class _LockstepRun:
    """Where a lockstep run of the plant is: its turns, the phase of the tick and the model's state."""

    def __init__(self, turns: PlantTurns, kinds: FrameKinds, sync, truth_every: int, state):
        self.turns, self.kinds, self.sync, self.truth_every, self.state = turns, kinds, sync, truth_every, state
        self.phase = _START
