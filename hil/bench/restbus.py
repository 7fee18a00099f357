"""The rest bus: the profile's `[restbus.<Message>]` frames, each on its cycle for the whole run.

Bus-free: `RestBus.due(t)` says which frames go out at run time t (each message on its own absolute
grid, k * cycle from run time 0, as `hil.clock.PeriodicClock` keeps deadlines: a late call sends one
frame and skips the grid points it slept through, no burst), with the alive counter and CRC where
the entry declares them, through the frame faults that target the message by name (hil/faults.py).
`RestbusThread` sends them in real time by the wall clock; a lockstep run asks `due` at each tick,
in the bench's turn. The tests drive it with a fake clock.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Iterable, Mapping
from typing import Any

import can

from hil.can.codec import RoleCodec
from hil.can.e2e import AliveCounter
from hil.faults import FaultSpec, FrameGate, frame_gate
from hil.sections import RestbusEntry

_EPS = 1e-9


class RestbusMessage:
    """One rest-bus message: its frame at each point of its grid (k * period), through its fault gate."""

    def __init__(self, entry: RestbusEntry, codec: RoleCodec, gate: FrameGate | None = None):
        self.entry, self.codec = entry, codec
        self.period = float(entry.cycle or codec.cycle_time_s)
        self.values = dict(entry.values)
        self.gate = gate or FrameGate()
        self.counter = AliveCounter()
        self.k = 0  # the next grid point
        self.sent = 0

    @property
    def name(self) -> str:
        return self.codec.name

    def next_at(self) -> float:
        """Run time of its next frame (or of a delayed one its gate holds, if sooner)."""
        t = self.k * self.period
        held = self.gate.next_due()
        return t if held is None else min(t, held)

    def due(self, t: float, stamp: float = 0.0) -> list[can.Message]:
        """The frames to send at run time t (stamp: their timestamp)."""
        out = self.gate.due(t) if self.gate else []
        if t + _EPS < self.k * self.period:
            return out
        msg = self.codec.encode(self.values, self.counter.next() if self.codec.e2e else None, timestamp=stamp)
        self.sent += 1
        self.k = int(math.floor((t + _EPS) / self.period)) + 1  # the points slept through are skipped
        return out + (self.gate.push(msg, t) if self.gate else [msg])


class RestBus:
    """The rest-bus messages of a run; `due(t)` gives every frame due at run time t, in profile order."""

    def __init__(self, messages: Iterable[RestbusMessage] = ()):
        self.messages = list(messages)

    def __bool__(self) -> bool:
        return bool(self.messages)

    @classmethod
    def of(cls, entries: Mapping[str, RestbusEntry], db: Any, *, e2e: bool = True,
           faults: Iterable[FaultSpec] = (), seed: int = 0) -> RestBus:
        """From a station's entries and its DBC; E2E where an entry has it and `e2e` (the station's) allows."""
        faults = list(faults)
        out = []
        for name, entry in entries.items():
            rc = RoleCodec(name, entry.role(e2e), db.get_message_by_name(name))
            out.append(RestbusMessage(entry, rc, frame_gate(faults, name, rc, seed)))
        return cls(out)

    def due(self, t: float, stamp: float = 0.0) -> list[can.Message]:
        return [m for msg in self.messages for m in msg.due(t, stamp)]

    def next_at(self) -> float:
        """Run time of the next frame of any message (inf without messages)."""
        return min((m.next_at() for m in self.messages), default=math.inf)


class RestbusThread(threading.Thread):
    """The rest bus in real time: the frames due, by the wall clock from run time 0 (t0), until stopped."""

    def __init__(self, restbus: RestBus, t0: float, send: Callable[[can.Message], None],
                 clock: Callable[[], float] = time.time):
        super().__init__(name="hil-restbus", daemon=True)
        self.restbus, self.t0, self.send = restbus, t0, send
        self._clock = clock
        self._stop_event = threading.Event()
        self.error: BaseException | None = None

    def run(self) -> None:
        try:
            while not self._stop_event.is_set():
                now = self._clock()
                for m in self.restbus.due(now - self.t0, now):
                    self.send(m)
                wait = self.restbus.next_at() - (self._clock() - self.t0)
                if wait > 0:
                    self._stop_event.wait(min(wait, 0.05))
        except Exception as exc:  # the bus went away: the logger reports that
            self.error = exc

    def stop(self, timeout: float = 2.0) -> None:
        self._stop_event.set()
        self.join(timeout)


__all__ = ["RestBus", "RestbusMessage", "RestbusThread"]
