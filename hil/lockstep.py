"""Lockstep mode: one frame period per exchange of frames, the same frames as in real time.

The bus is the only thing the bench, the plant and the ECU share, so the lockstep
protocol is an order of frames, not a clock. Tick k (simulated time k * frame_period):

    bench  BENCH_BrakeRequest          (only at the ticks `request_ticks` gives)
    plant  PLANT_Truth                 (every truth_period), PLANT_ClampForce, PLANT_Sensors
    ecu    ECU_Status, ECU_Internals   (every status_period), ECU_MotorCommand

- The plant steps its model one period with the command of tick k-1, waits for the
  request of tick k where one is due, then sends its frames; the sensor frame is its last.
- The ECU runs one control period per sensor frame, its clock is the count of sensor
  frames; it answers every sensor frame with exactly one command, its last frame.
- The bench sends the request of tick k once it has the command of tick k-1.
- After `ticks(duration, frame_period)` ticks the plant stops sending: the bus goes quiet.

Each sender waits for the frame before its turn, so the order is the same on every run
on any bus that delivers frames to every node in one order, as CAN does (SocketCAN,
python-can's virtual bus, the embedded bus). The bench sends an OFF request from tick 0
until the profile's first request so that the plant has a request to start on; the rest
is the real-time schedule: every 10 ms and on change.

Frame faults change how many frames a party sends in a tick, so then a party ends its
turns with a sync frame instead (`LockstepSync`). Who waits for which frame is a bus-free
state machine per party (`PlantTurns`, `EcuTurns`, `BenchTurns`) fed with the kinds of
the frames it receives (`FrameKinds`); the parties' loops only receive, feed and send.
The module takes plain values (duration, frame period, request steps, faults), not a
profile, so that every layer can use it.
"""

from __future__ import annotations

import bisect
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from typing import Any

import can

from hil.can.codec import RoleCodec
from hil.faults import FaultSpec, unused_ids
from hil.sections import RequestStep

REQUEST_PERIOD = 0.01  # s, BENCH_BrakeRequest's cycle time
_EPS = 1e-9


# ------------------------------------------------------------------ the schedules

OFF_STEP = RequestStep(at=0.0, mode="off")


def ticks(duration: float, frame_period: float) -> int:
    """Sensor frames (control periods) in a lockstep run of `duration` seconds."""
    return max(1, round(duration / frame_period))


@dataclass(frozen=True)
class RequestTick:
    tick: int
    step: RequestStep  # OFF_STEP or one of the profile's steps
    target: float
    changed: bool  # the first tick of a request step (a profile step, not the leading OFF)


def request_ticks(steps: Iterable[RequestStep], duration: float, frame_period: float) -> Iterator[RequestTick]:
    """The bench's requests of a lockstep run, in tick order: 10 ms and on change."""
    dt = frame_period
    pending = list(steps)
    current: RequestStep = OFF_STEP
    next_send = 0.0
    first = True
    for k in range(ticks(duration, frame_period)):
        t = k * dt
        changed = False
        while pending and pending[0].at <= t + _EPS:
            current = pending.pop(0)
            changed = True
        if first or changed or t >= next_send - _EPS:
            yield RequestTick(k, current, current.target_at(t), changed)
            next_send = t + REQUEST_PERIOD
            first = False


# ------------------------------------------------------------------ sync frames

@dataclass(frozen=True)
class LockstepSync:
    """Which parties end their lockstep turn with an explicit sync frame (see docs/design-notes.md).

    Frame faults change how many frames a party sends in a tick (none, two, a late one), so
    the frame the next party waits for may not come: then that party ends every turn with a
    sync frame instead, on an ID the DBC does not use, one data byte naming the party.
    plant: frame faults on the plant's streams (sensors, force): the plant sends a sync as
    its last frame of every tick, the ECU ticks on it, and answers with its command or (no
    accepted sensor frame, not in FAULT: a real ECU sends nothing then) an ECU sync.
    bench: frame faults on the requests: the bench sends a sync at every tick, the plant waits for it.
    """

    plant: bool = False
    bench: bool = False


SYNC_PARTIES = {"bench": 1, "plant": 2, "ecu": 3}
_PARTY_OF = {v: k for k, v in SYNC_PARTIES.items()}


def lockstep_sync(faults: Iterable[FaultSpec]) -> LockstepSync:
    frames = [f for f in faults if f.klass == "frames"]
    return LockstepSync(plant=any(f.target in ("sensors", "force") for f in frames),
                        bench=any(f.target == "request" for f in frames))


def sync_id(db: Any) -> int:
    """The lockstep sync frame's ID: 0x7FF (the lowest priority) unless the DBC uses it."""
    return unused_ids(db)[-1]


def sync_frame(arbitration_id: int, party: str) -> can.Message:
    return can.Message(arbitration_id=arbitration_id, is_extended_id=False, data=bytes([SYNC_PARTIES[party]]))


def sync_party(msg: can.Message, arbitration_id: int) -> str | None:
    """"bench", "plant" or "ecu" for a sync frame, else None."""
    if msg.arbitration_id != arbitration_id or msg.is_extended_id or len(msg.data) != 1:
        return None
    return _PARTY_OF.get(msg.data[0])


# ------------------------------------------------------------------ what a frame is to the protocol

REQUEST, COMMAND, SENSORS, OTHER = "request", "command", "sensors", "other"
SYNC_BENCH, SYNC_PLANT, SYNC_ECU = "sync:bench", "sync:plant", "sync:ecu"


class FrameKinds:
    """Classifies frames for one party: the roles it follows, a party's sync frame, or OTHER."""

    def __init__(self, sync_arbitration_id: int, *, request: RoleCodec | None = None, command: RoleCodec | None = None,
                 sensors: RoleCodec | None = None):
        self.sync_id = sync_arbitration_id
        roles = {REQUEST: request, COMMAND: command, SENSORS: sensors}
        self._roles = {(rc.frame_id, rc.is_extended): kind for kind, rc in roles.items() if rc is not None}

    def of(self, msg: can.Message) -> str:
        kind = self._roles.get((msg.arbitration_id, msg.is_extended_id))
        if kind is not None:
            return kind
        party = sync_party(msg, self.sync_id)
        return OTHER if party is None else f"sync:{party}"


# ------------------------------------------------------------------ the parties' turns

class PlantTurns:
    """The plant's turns. Tick k: (step the model,) wait for the bench's turns due by k, send, wait for the ECU.

    The bench's turns are its request frames at the schedule's ticks; with faults on the
    requests, its sync frames, one every tick. The ECU's turn ends with an accepted command;
    with faults on the commands (a gateway may drop or spoil one after it was on the bus)
    with any command frame; with frame faults on the plant's streams also with the ECU's sync.
    """

    _BENCH, _ECU, _OVER = "bench", "ecu", "over"

    def __init__(self, n: int, requests: Iterable[RequestTick], sync: LockstepSync, *, any_command: bool = False):
        self.n = n
        self.sync = sync
        self.any_command = any_command
        self._due = list(range(n)) if sync.bench else [rt.tick for rt in requests]
        self.tick = 0
        self.bench_turns = 0  # the bench's turns seen so far
        self._need = bisect.bisect_right(self._due, 0)
        self._phase = self._BENCH

    @property
    def done(self) -> bool:
        return self.tick >= self.n

    @property
    def waiting(self) -> bool:
        """True while the plant waits for a frame: the bench's before it sends, the ECU's after."""
        return self._phase == self._ECU or (self._phase == self._BENCH and self.bench_turns < self._need)

    def frame(self, kind: str, accepted: bool = False) -> bool:
        """Take one received frame (accepted: a command the plant took); True when the wait is over."""
        if kind == SYNC_BENCH or (kind == REQUEST and not self.sync.bench):
            self.bench_turns += 1
        elif self._phase == self._ECU and (kind == SYNC_ECU or (kind == COMMAND and (accepted or self.any_command))):
            self._phase = self._OVER
        return not self.waiting

    def sent(self) -> None:
        """The plant has sent its frames of the tick: the ECU's turn."""
        self._phase = self._ECU

    def next(self) -> None:
        """The ECU's turn is over: the next tick."""
        self.tick += 1
        self._need = bisect.bisect_right(self._due, self.tick)
        self._phase = self._BENCH


@dataclass(frozen=True)
class EcuTurn:
    now: float  # the ECU's clock: the tick's simulated time
    status: bool  # ECU_Status and ECU_Internals are due, before the tick's last frame


class EcuTurns:
    """The ECU's turns: one control period per sensor frame, or with `sync.plant` per plant sync frame.

    Synced, the tick's sensor and force frames are taken as they come (a mailbox) and the
    ECU answers with its command as in real time (after a control step, or in FAULT),
    else with its own sync frame. Its clock is the count of its turns.
    """

    def __init__(self, frame_period: float, status_period: float, sync: LockstepSync):
        self.frame_period = frame_period
        self.status_period = status_period
        self.synced = sync.plant
        self.tick = 0
        self._next_status = 0.0

    @property
    def now(self) -> float:
        return self.tick * self.frame_period

    def takes(self, kind: str) -> bool:
        """The frame goes to the ECU's receive handling (synced: every frame but the sync frames)."""
        return not (self.synced and kind.startswith("sync:"))

    def frame(self, kind: str) -> EcuTurn | None:
        """Take one received frame; the ECU's turn if the frame starts one."""
        if kind != (SYNC_PLANT if self.synced else SENSORS):
            return None
        now = self.now
        self.tick += 1
        status = now >= self._next_status - _EPS
        if status:
            self._next_status += self.status_period
        return EcuTurn(now, status)

    def answer(self, commanded: bool, fault: bool) -> str:
        """The ECU's last frame of its turn: COMMAND, or synced with no control step and not in FAULT, SYNC_ECU."""
        return COMMAND if not self.synced or commanded or fault else SYNC_ECU


class BenchTurns:
    """The bench's turns: the requests of tick k go out once the ECU's turn of tick k-1 is over.

    every_tick: the bench has business at every tick (its faults), not only at request ticks.
    """

    def __init__(self, requests: Iterable[RequestTick], n: int, *, every_tick: bool = False):
        self.pending = list(requests)
        self.n = n
        self.every_tick = every_tick
        self.tick = 0

    @property
    def done(self) -> bool:
        return self.tick >= self.n

    def ecu_ended(self) -> bool:
        """The ECU's turn is over (its command or its sync frame): the next tick; False once the run is over."""
        if self.done:
            return False
        self.tick += 1
        return not self.done

    def due(self) -> list[RequestTick]:
        """The requests to send at this tick."""
        out = []
        while self.pending and self.pending[0].tick <= self.tick:
            out.append(self.pending.pop(0))
        return out

    def turn_next(self) -> bool:
        """True when the bench has a turn once the awaited ECU turn is over: the others wait for it then."""
        return self.every_tick or bool(self.pending and self.pending[0].tick <= self.tick + 1)


__all__ = ["REQUEST_PERIOD", "OFF_STEP", "RequestTick", "request_ticks", "ticks",
           "LockstepSync", "lockstep_sync", "SYNC_PARTIES", "sync_id", "sync_frame", "sync_party",
           "REQUEST", "COMMAND", "SENSORS", "OTHER", "SYNC_BENCH", "SYNC_PLANT", "SYNC_ECU", "FrameKinds",
           "PlantTurns", "EcuTurn", "EcuTurns", "BenchTurns"]
