"""The bench's logger thread: every frame on its bus connection into the MCAP log and the run record.

It also keeps what the runner watches (first and latest frame of each role, the ECU's state
changes, when anything was last heard) and, in a lockstep run, drives the bench's turns: it
sees each command first, so the bench's frames are logged in the order they went on the bus.
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Callable
from typing import Protocol

import can

from hil import rt
from hil.affinity import place_this_thread
from hil.bench.record import RunRecord
from hil.bench.states import EcuStates
from hil.can.codec import FrameCodec
from hil.lockstep import sync_id, sync_party
from hil.log.writer import RunLogWriter

#: a placed run (hil.affinity): the logger drains the bus this often instead of being woken by every frame
LOGGER_POLL = 0.0003  # s


class TurnDriver(Protocol):
    """The bench's side of a lockstep run as the logger drives it (hil.bench.runner's lockstep driver)."""

    tick: int
    dt: float
    base: float

    def command_seen(self) -> None: ...

    def turn_next(self) -> bool: ...


class BusLogger(threading.Thread):
    """Receives every frame on the bench's bus connection: to the MCAP log and the run record."""

    def __init__(self, bus: can.BusABC, codec: FrameCodec, writer: RunLogWriter, record: RunRecord,
                 senders: dict[int, str], lock: threading.Lock, states: EcuStates | None = None):
        super().__init__(name="hil-logger", daemon=True)
        self.bus, self.codec, self.writer, self.record = bus, codec, writer, record
        self.senders, self.lock = senders, lock
        self.states = EcuStates.of(codec) if states is None else states
        self.running = True
        self.error: BaseException | None = None
        self.first_seen: dict[str, float] = {}
        self.last_seen: dict[str, float] = {}  # bus time of each role's latest frame from the bus
        self.latest_bus_time = 0.0  # bus time of the latest frame from the bus
        self.last_rx_wall = time.time()  # wall time the logger last received anything
        self.latest: dict[str, dict[str, float]] = {}
        self.state_changes: list[tuple[float, int, int]] = []
        self.t0: float | None = None  # the run's start (bus time), once it has started
        self._last_state: tuple[int, int] | None = None
        self.lockstep: TurnDriver | None = None
        self.sync_id = sync_id(codec.db)  # lockstep sync frames (hil.lockstep.LockstepSync): who sent them
        #: a placed run: drain the bus every `poll` s instead of a wake-up per frame, on these CPUs (hil.affinity)
        self.poll: float | None = None
        self.cpus: frozenset[int] | None = None
        #: a real-time run's SCHED_FIFO priority for this thread (hil.rt; 0: normal), and what it got
        self.rt_priority = 0
        self.rt_got = ""
        #: a receiver of every frame from the bus, after it is logged (the end-of-run UDS link's feed)
        self.tap: Callable[[can.Message], object] | None = None

    def stop(self, timeout: float = 2.0) -> None:
        self.running = False
        self.join(timeout)

    def run(self) -> None:
        # not niced: a niced thread holding the GIL while the kernel keeps it off a contended CPU
        # stalls every thread of the bench (its requests for 100-340 ms here, frames lost on a
        # SIGKILL of the bench: docs/robustness.md)
        if self.cpus is not None:
            place_this_thread(self.cpus)
        if self.rt_priority:  # memory is the process's: the bench locks it (hil.bench.rt_run)
            self.rt_got = ", ".join(rt.enter(self.rt_priority, lock=False)[1])
        try:
            poll = self.poll
            while self.running:
                if poll is None:
                    msg = self.bus.recv(0.05)
                    if msg is not None:
                        self.handle(msg)
                    continue
                msg = self.bus.recv(0)
                if msg is None:  # drained: the others go on without waking this thread for every frame
                    ls = self.lockstep
                    if ls is not None and ls.turn_next():  # they will wait for the bench: it spins, yielding
                        os.sched_yield()  # its CPU to anything else that wants it (a suite's other job)
                    else:
                        time.sleep(poll)
                    continue
                self.handle(msg)
        except Exception as exc:  # the bus went away under us (python-can-remote raises its own WebsocketClosed)
            if self.running:
                self.error = exc

    def handle(self, msg: can.Message, sender: str | None = None) -> None:
        ls = self.lockstep
        if ls is not None:  # simulated time: the tick the frame belongs to (exact, the same every run)
            t = ls.tick * ls.dt
            msg.timestamp = ls.base + t
        else:
            t = msg.timestamp
        turn_over = self.take(msg, sender, t, lockstep=ls is not None)
        if turn_over:
            ls.command_seen()

    def take(self, msg: can.Message, sender: str | None, t: float, lockstep: bool) -> bool:
        """Log and record one frame at record time t (the tap gets it too); True where, in lockstep, it ends the
        ECU's turn (its command, or its sync frame), so the bench has its turn."""
        rc = self.codec.lookup(msg)
        decoded = self.codec.decode(msg) if rc is not None else None
        if rc is None and sender is None and lockstep:
            party = sync_party(msg, self.sync_id)
            if party is not None:
                sender = party
                if party == "ecu":  # the ECU ended its turn without a command (no sensor frame to answer)
                    with self.lock:
                        self.writer.write_frame(msg, sender)
                        self.record.add(t, msg.arbitration_id, bytes(msg.data), msg.is_extended_id, None, None)
                    return True
        with self.lock:
            self.writer.write_frame(msg, sender or self.senders.get(msg.arbitration_id))
            self.record.add(t, msg.arbitration_id, bytes(msg.data), msg.is_extended_id,
                            rc.name if rc else None, decoded)
        tap = self.tap
        if tap is not None and sender is None:
            tap(msg)
        if decoded is None:
            return False
        self._seen(decoded.role, decoded.values, t, sender)
        if decoded.role == "status":
            self._status(decoded.values, t, msg.timestamp)
        return decoded.role == "command" and lockstep and sender is None

    def _seen(self, role: str, values: dict[str, float], t: float, sender: str | None) -> None:
        if role not in self.first_seen:
            self.first_seen[role] = t
        if sender != "bench":  # what the others sent, in bus time: a lagging logger lags for all alike
            self.last_seen[role] = t
            if t > self.latest_bus_time:
                self.latest_bus_time = t
            self.last_rx_wall = time.time()
        self.latest[role] = values

    def _status(self, values: dict[str, float], t: float, stamp: float) -> None:
        """A state change of the ECU (state or fault code) is kept and logged as an event."""
        key = (int(values.get("state", 0)), int(values.get("fault_code", 0)))
        if key == self._last_state:
            return
        self._last_state = key
        self.state_changes.append((t, *key))
        t_run = t - self.t0 if self.t0 is not None else None
        self.writer.write_json("/bench/events", int(stamp * 1e9),
                               {"kind": "ecu_state", "t": t_run, "state": self.states.name(key[0]),
                                "fault_code": key[1]})

    def run_state_changes(self) -> list[dict]:
        """The ECU's state changes as its status frames reported them, in seconds into the run."""
        t0 = self.t0
        return [{"t": None if t0 is None else t - t0, "state": self.states.name(st), "fault_code": fc}
                for t, st, fc in self.state_changes]


__all__ = ["BusLogger", "LOGGER_POLL", "TurnDriver"]
