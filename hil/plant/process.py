"""The plant-emulator process loop: the physics clock of a real-time run.

Every frame period, on an absolute grid: apply the newest accepted command
(none for `command_timeout` -> duty 0, bridge off: the plant's safe state),
advance the model by the elapsed periods, measure through the sensor models and
send PLANT_ClampForce then PLANT_Sensors (the ECU's control step is triggered
by the sensor frame, so the force it uses is of the same cycle); PLANT_Truth
every `truth_period`. Between deadlines the loop waits in the bus receive, so
commands are taken as soon as they arrive; the last 0.2 ms it spins.
"""

from __future__ import annotations

import time

import can
import numpy as np

from hil.can.codec import FrameCodec
from hil.can.e2e import AliveCounter, E2EReceiver
from hil.clock import PeriodicClock
from hil.plant.base import Plant, PlantInput
from hil.plant.registry import make_plant
from hil.plant.sensors import build_sensors
from hil.proc import StopFlag
from hil.profile import Profile

SAFE_INPUT = PlantInput(duty=0.0, enable=False)

class PlantProcess:
    def __init__(self, profile: Profile, bus: can.BusABC, codec: FrameCodec, plant: Plant | None = None,
                 lockstep: bool = False):
        self.p = profile
        self.lockstep = lockstep
        self.bus = bus
        self.codec = codec
        self.plant = plant or make_plant(profile.plant.actuator, profile.plant.params)
        rng = np.random.default_rng(profile.seed)
        self.sensors = build_sensors(profile.plant.actuator, profile.plant.sensors, rng)
        self.cmd_rx = E2EReceiver("command", profile.plant.command_timeout)
        self.u = SAFE_INPUT
        self.last_cmd: float | None = None
        self._sensor_counter = AliveCounter()
        self._force_counter = AliveCounter()
        self._cmd = codec["command"]
        self._sens = codec["sensors"]
        self._force = codec["force"]
        self._truth = codec.get("truth")
        self.commands = 0
        self.rejected = 0
        self.timeouts = 0
        self.unknown = 0
        self._timed_out = True
        self.loop_closed = False

    def _poll(self, timeout: float) -> None:
        msg = self.bus.recv(timeout)
        if msg is None:
            return
        if msg.arbitration_id != self._cmd.frame_id or msg.is_extended_id != self._cmd.is_extended:
            self.unknown += 1
            return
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

    def step(self, periods: int, now: float) -> None:
        dt = self.p.plant.frame_period
        if self.last_cmd is None or now - self.last_cmd > self.p.plant.command_timeout:
            if not self._timed_out and self.last_cmd is not None:
                self.timeouts += 1
            self._timed_out = True
            u = SAFE_INPUT
        else:
            self._timed_out = False
            u = self.u
        for _ in range(periods):
            state = self.plant.step(u, dt)
        self._send_measurements(state, periods)

    def _send_measurements(self, state, periods: int = 1) -> None:
        s, span = self.sensors, self.p.plant.frame_period * periods
        force = s["clamp_force"].measure(state.clamp_force, span)
        angle = s["shaft_angle"].measure(state.shaft_angle, span)
        current = s["motor_current"].measure(state.current, span)
        bus = self.bus
        # the counters count periods, not frames: periods stepped but not sent show as lost
        # frames, up to what a receiver still accepts (E2EReceiver.max_delta = 3)
        skipped = min(periods - 1, 2)
        self._force_counter.skip(skipped)
        self._sensor_counter.skip(skipped)
        bus.send(self._force.encode({"force": force}, self._force_counter.next()))
        bus.send(self._sens.encode({"angle": angle, "current": current}, self._sensor_counter.next()))

    def send_truth(self) -> None:
        if self._truth is None:
            return
        st = self.plant.state
        self.bus.send(self._truth.encode({"stage": st.stage, "angle": st.shaft_angle,
                                          "force": max(0.0, st.clamp_force), "speed": st.speed}))

    def run(self, stop: StopFlag) -> dict[str, float]:
        if self.lockstep:
            return self.run_lockstep(stop)
        period = self.p.plant.frame_period
        truth_every = max(1, round(self.p.plant.truth_period / period))
        clock = PeriodicClock(period, max_catch_up=self.p.plant.max_catch_up)
        cpu0 = time.process_time()
        n = 0
        startup_missed = None
        while not stop.set:
            periods = clock.wait(self._poll)
            if self.loop_closed and startup_missed is None:
                # timing figures count from the first command: the loop is closed, start-up is over
                startup_missed = clock.missed
                clock.reset_stats()
            self.step(periods, clock.now())
            n += 1
            if n % truth_every == 0:
                self.send_truth()
                if n % 100 == 0:
                    stop.check_parent()
        stats = clock.stats()
        stats.update({"frames_sent": 2 * n + n // truth_every, "commands": self.commands,
                      "rejected": self.rejected, "command_timeouts": self.timeouts, "frames_unknown": self.unknown,
                      "cpu_s": time.process_time() - cpu0, "wall_s": clock.now() - clock.t0,
                      "sim_time_s": self.plant.t, "startup_missed_cycles": startup_missed or 0})
        return stats

    # ------------------------------------------------------------------ lockstep
    def _wait_frame(self, stop: StopFlag, want_command: bool, want_requests: int, now: float) -> bool:
        """Receive until an accepted command (want_command) or `want_requests` requests in all; False on stop."""
        cmd, req = self._cmd, self._req
        polls = 0
        while not stop.set:
            msg = self.bus.recv(0.1)
            if msg is None:
                polls += 1
                if polls % 10 == 0:
                    stop.check_parent()
                continue
            if msg.arbitration_id == req.frame_id and msg.is_extended_id == req.is_extended:
                self.requests += 1
            elif msg.arbitration_id == cmd.frame_id and msg.is_extended_id == cmd.is_extended:
                if self._take_command(msg, now) and want_command:
                    return True
            else:
                self.unknown += 1
            if not want_command and self.requests >= want_requests:
                return True
        return False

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
        self.u = PlantInput(duty=float(d.values["duty"]) / 100.0, enable=bool(round(d.values.get("enable", 1))))
        return True

    def run_lockstep(self, stop: StopFlag) -> dict[str, float]:
        """One period per exchange (see hil.lockstep): step, wait for the tick's request, send, wait for the command.

        A rejected command counts and is waited past: the ECU answers every sensor frame, so
        a missing one is a broken ECU, and the bench reports the stall.
        """
        from hil.lockstep import request_ticks, ticks

        dt = self.p.plant.frame_period
        truth_every = max(1, round(self.p.plant.truth_period / dt))
        n = ticks(self.p)
        self._req = self.codec["request"]
        self.requests = 0
        due = [rt.tick for rt in request_ticks(self.p)]
        wall0, cpu0 = time.perf_counter(), time.process_time()
        self.u = SAFE_INPUT
        state = self.plant.state
        need = 0
        k = 0
        while k < n and not stop.set:
            t = k * dt
            if k > 0:
                state = self.plant.step(self.u, dt)
            while need < len(due) and due[need] <= k:
                need += 1
            if self.requests < need and not self._wait_frame(stop, False, need, t):
                break
            if k % truth_every == 0:
                self.send_truth()
            self._send_measurements(state)
            if not self._wait_frame(stop, True, 0, t):
                break
            k += 1
        wall = time.perf_counter() - wall0
        while not stop.set:  # the run is over: the bus stays quiet until the bench stops us
            if self.bus.recv(0.1) is None:
                stop.check_parent()
        return {"mode": "lockstep", "ticks": k, "frames_sent": 2 * k + (k + truth_every - 1) // truth_every,
                "commands": self.commands, "requests": self.requests, "rejected": self.rejected,
                "frames_unknown": self.unknown, "cpu_s": time.process_time() - cpu0, "wall_s": wall,
                "sim_time_s": self.plant.t, "speedup": self.plant.t / wall if wall > 0 else 0.0}
