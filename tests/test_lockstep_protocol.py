"""The lockstep protocol without a bus: sync frames, frame kinds, each party's turns, and the three together.

The last part plays the bench, the plant and the ECU against each other on an in-memory bus
that delivers every frame to the other parties in one order (as CAN does), with the same turn
machines the processes use: the frame order comes out the same whichever party runs first.
"""

from __future__ import annotations

import itertools
from collections import deque
from dataclasses import dataclass

import can
import pytest

from hil.can.codec import FrameCodec
from hil.faults import FaultSpec
from hil.lockstep import (
    COMMAND,
    OTHER,
    REQUEST,
    SENSORS,
    SYNC_BENCH,
    SYNC_ECU,
    SYNC_PLANT,
    BenchTurns,
    EcuTurns,
    FrameKinds,
    LockstepSync,
    PlantTurns,
    RequestTick,
    lockstep_sync,
    request_ticks,
    sync_frame,
    sync_id,
    sync_party,
    ticks,
)

CODEC = FrameCodec.from_file()
DT = 1e-3
PLAIN = LockstepSync()
PLANT_SYNC = LockstepSync(plant=True)
BENCH_SYNC = LockstepSync(bench=True)


@dataclass(frozen=True)
class Step:
    """A request step by its shape only: the schedule needs no profile."""

    at: float
    mode: str
    target: float = 0.0

    def target_at(self, t: float) -> float:
        return self.target


def spec(kind: str, target: str, **params) -> FaultSpec:
    return FaultSpec(index=0, kind=kind, target=target, start=0.0, stop=None, params=params)


# ---------------------------------------------------------------- schedules and sync frames

def test_the_request_schedule_takes_plain_steps():
    sched = list(request_ticks([Step(0.025, "apply", 7.0)], 0.05, DT))
    assert [(r.tick, r.step.mode, r.target, r.changed) for r in sched] == [
        (0, "off", 0.0, False), (10, "off", 0.0, False), (20, "off", 0.0, False),
        (25, "apply", 7.0, True), (35, "apply", 7.0, False), (45, "apply", 7.0, False)]
    assert ticks(0.05, DT) == 50 and ticks(1e-5, DT) == 1


def test_sync_frames_are_on_an_unused_id_and_name_their_sender():
    sid = sync_id(CODEC.db)
    assert sid == 0x7FF and all(m.frame_id != sid for m in CODEC.db.messages)
    for party in ("bench", "plant", "ecu"):
        assert sync_party(sync_frame(sid, party), sid) == party
    assert sync_party(CODEC["sensors"].encode({"angle": 1.0, "current": 0.0}, 0), sid) is None
    assert sync_party(can.Message(arbitration_id=sid, is_extended_id=False, data=b"\x02\x00"), sid) is None
    assert lockstep_sync([spec("stop", "sensors")]) == PLANT_SYNC
    assert lockstep_sync([spec("drop", "force", rate=0.5)]) == PLANT_SYNC
    assert lockstep_sync([spec("drop", "request", rate=0.5)]) == BENCH_SYNC
    assert lockstep_sync([spec("stuck", "shaft_angle"), spec("stop", "command")]) == PLAIN


def test_frame_kinds_name_the_roles_a_party_follows_and_the_sync_frames():
    sid = sync_id(CODEC.db)
    kinds = FrameKinds(sid, request=CODEC["request"], command=CODEC["command"], sensors=CODEC["sensors"])
    assert kinds.of(CODEC["sensors"].encode({"angle": 1.0, "current": 0.0}, 0)) == SENSORS
    assert kinds.of(CODEC["command"].encode({"duty": 10.0, "enable": 1}, 0)) == COMMAND
    assert kinds.of(sync_frame(sid, "bench")) == SYNC_BENCH
    assert kinds.of(sync_frame(sid, "plant")) == SYNC_PLANT
    assert kinds.of(sync_frame(sid, "ecu")) == SYNC_ECU
    assert kinds.of(CODEC["force"].encode({"force": 1.0}, 0)) == OTHER  # a role this party does not follow
    rq = CODEC["request"]
    assert kinds.of(can.Message(arbitration_id=rq.frame_id, is_extended_id=not rq.is_extended, data=b"")) == OTHER


# ---------------------------------------------------------------- the plant's turns

def _requests_at(*ticks_: int) -> list[RequestTick]:
    return [RequestTick(k, Step(0.0, "off"), 0.0, False) for k in ticks_]


def test_the_plant_waits_for_the_bench_only_at_its_request_ticks():
    turns = PlantTurns(3, _requests_at(0, 2), PLAIN)
    assert turns.waiting  # tick 0: the request first
    assert not turns.frame(COMMAND, accepted=True)  # a command is no request (and not the ECU's turn yet)
    assert turns.frame(REQUEST)
    turns.sent()
    assert turns.waiting and turns.frame(COMMAND, accepted=True)
    turns.next()
    assert turns.tick == 1 and not turns.waiting  # no request due at tick 1: the plant goes on
    turns.sent()
    turns.frame(COMMAND, accepted=True)
    turns.next()
    assert turns.waiting  # tick 2's request
    turns.frame(REQUEST)
    turns.sent()
    turns.frame(COMMAND, accepted=True)
    turns.next()
    assert turns.done and not turns.waiting


def test_a_request_that_came_early_counts_for_its_tick():
    turns = PlantTurns(2, _requests_at(0, 1), PLAIN)
    turns.frame(REQUEST)
    turns.sent()
    turns.frame(REQUEST)  # the next tick's, while the plant waits for the ECU (a held-back frame)
    assert turns.waiting
    turns.frame(COMMAND, accepted=True)
    turns.next()
    assert not turns.waiting


def test_a_rejected_command_does_not_end_the_ecus_turn_unless_a_gateway_may_spoil_it():
    plain = PlantTurns(2, _requests_at(0), PLAIN)
    gated = PlantTurns(2, _requests_at(0), PLAIN, any_command=True)
    for turns in (plain, gated):
        turns.frame(REQUEST)
        turns.sent()
    assert not plain.frame(COMMAND, accepted=False) and plain.waiting
    assert gated.frame(COMMAND, accepted=False) and not gated.waiting


def test_the_ecus_sync_frame_ends_its_turn():
    turns = PlantTurns(2, _requests_at(0), PLANT_SYNC)
    assert turns.frame(REQUEST)  # the plant's turn
    turns.frame(SYNC_ECU)  # before the plant has sent: not the end of an ECU turn
    turns.sent()
    assert turns.waiting and turns.frame(SYNC_ECU) and not turns.waiting


def test_with_bench_syncs_the_plant_waits_every_tick_for_the_bench_sync_not_the_request():
    turns = PlantTurns(2, _requests_at(0), BENCH_SYNC)
    turns.frame(REQUEST)
    assert turns.waiting  # the request may be dropped or doubled: it is not the bench's turn end
    assert turns.frame(SYNC_BENCH)
    turns.sent()
    turns.frame(COMMAND, accepted=True)
    turns.next()
    assert turns.waiting  # tick 1 has no request, but the bench's sync
    assert turns.frame(SYNC_BENCH)


# ---------------------------------------------------------------- the ECU's turns

def test_the_ecu_turns_on_every_sensor_frame_with_status_every_status_period():
    turns = EcuTurns(DT, 0.01, PLAIN)
    assert turns.takes(SYNC_BENCH) and turns.frame(SYNC_BENCH) is None  # unsynced: a frame like any other
    assert turns.frame(REQUEST) is None and turns.frame(SYNC_PLANT) is None
    got = [turns.frame(SENSORS) for _ in range(21)]
    assert [t.now for t in got] == pytest.approx([k * DT for k in range(21)])
    assert [k for k, t in enumerate(got) if t.status] == [0, 10, 20]
    assert turns.tick == 21
    assert turns.answer(False, False) == COMMAND  # it answers every sensor frame


def test_synced_the_ecu_turns_on_the_plants_sync_and_answers_with_a_sync_when_it_has_nothing():
    turns = EcuTurns(DT, 0.01, PLANT_SYNC)
    assert turns.takes(SENSORS) and turns.frame(SENSORS) is None  # a mailbox: taken, no turn
    assert not turns.takes(SYNC_PLANT) and not turns.takes(SYNC_BENCH)
    turn = turns.frame(SYNC_PLANT)
    assert turn is not None and turn.now == 0.0 and turn.status
    assert turns.answer(True, False) == COMMAND
    assert turns.answer(False, True) == COMMAND  # in FAULT it sends its safe command
    assert turns.answer(False, False) == SYNC_ECU


# ---------------------------------------------------------------- the bench's turns

def test_the_bench_sends_each_tick_s_requests_after_the_ecus_turn_before_it():
    sched = list(request_ticks([Step(0.0025, "apply", 1.0)], 0.005, DT))
    turns = BenchTurns(sched, ticks(0.005, DT))
    assert [r.tick for r in turns.due()] == [0]
    assert turns.turn_next() is False  # nothing due at tick 1: the others need not wait for the bench
    assert turns.ecu_ended() and turns.due() == []
    assert turns.turn_next() is False
    assert turns.ecu_ended() and turns.due() == []
    assert turns.turn_next()  # tick 2 -> 3: the apply step
    turns.ecu_ended()
    assert [(r.tick, r.changed) for r in turns.due()] == [(3, True)]
    assert turns.ecu_ended() and not turns.ecu_ended()  # tick 5 is past the end
    assert turns.done and not turns.ecu_ended() and turns.tick == 5
    assert BenchTurns([], 3, every_tick=True).turn_next()


# ---------------------------------------------------------------- the three on one bus

class _Bus:
    """Delivers every frame to every other party, all in one order, and keeps that order."""

    def __init__(self):
        self.log: list[tuple[int, str, str]] = []  # (the sender's tick, sender, kind)
        self.inbox = {p: deque() for p in ("bench", "plant", "ecu")}

    def send(self, tick: int, sender: str, kind: str) -> None:
        self.log.append((tick, sender, kind))
        for party, box in self.inbox.items():
            if party != sender:
                box.append(kind)


class _Run:
    """The three parties' loops in miniature: receive, feed the turn machine, send when it says so."""

    def __init__(self, n: int, steps, sync: LockstepSync, lose_sensors=frozenset()):
        sched = list(request_ticks(steps, n * DT, DT))
        self.bus, self.sync, self.lose = _Bus(), sync, lose_sensors
        self.bench = BenchTurns(sched, n, every_tick=sync.bench)
        self.plant = PlantTurns(n, sched, sync)
        self.ecu = EcuTurns(DT, 0.01, sync)
        self.plant_sent = False
        self.mailbox = False  # the ECU has a sensor frame to control on
        self._bench_turn()

    def _bench_turn(self) -> None:
        for _ in self.bench.due():
            self.bus.send(self.bench.tick, "bench", REQUEST)
        if self.sync.bench:
            self.bus.send(self.bench.tick, "bench", SYNC_BENCH)

    def bench_step(self) -> bool:
        box = self.bus.inbox["bench"]
        if not box:
            return False
        if box.popleft() in (COMMAND, SYNC_ECU) and self.bench.ecu_ended():
            self._bench_turn()
        return True

    def plant_step(self) -> bool:
        p, box = self.plant, self.bus.inbox["plant"]
        if p.done:
            return False
        if p.waiting:
            if not box:
                return False
            p.frame(box.popleft(), accepted=True)
            return True
        if self.plant_sent:  # the ECU's turn is over
            p.next()
            self.plant_sent = False
            return True
        if p.tick % 10 == 0:
            self.bus.send(p.tick, "plant", "truth")
        self.bus.send(p.tick, "plant", "force")
        if p.tick not in self.lose:
            self.bus.send(p.tick, "plant", SENSORS)
        if self.sync.plant:
            self.bus.send(p.tick, "plant", SYNC_PLANT)
        p.sent()
        self.plant_sent = True
        return True

    def ecu_step(self) -> bool:
        box = self.bus.inbox["ecu"]
        if not box:
            return False
        kind = box.popleft()
        if self.ecu.takes(kind) and kind == SENSORS:
            self.mailbox = True
        turn = self.ecu.frame(kind)
        if turn is not None:
            k = self.ecu.tick - 1
            if turn.status:
                self.bus.send(k, "ecu", "status")
            self.bus.send(k, "ecu", self.ecu.answer(self.mailbox, False))
            self.mailbox = False
        return True

    def run(self, order: tuple[str, ...]) -> list[tuple[int, str, str]]:
        steps = [getattr(self, f"{party}_step") for party in order]
        while any([step() for step in steps]):
            pass
        return self.bus.log


ORDERS = list(itertools.permutations(("bench", "plant", "ecu")))


def _expected(n: int, request_ticks_: set[int], sync: LockstepSync, lose=frozenset()) -> list[tuple[int, str, str]]:
    out = []
    for k in range(n):
        if k in request_ticks_:
            out.append((k, "bench", REQUEST))
        if sync.bench:
            out.append((k, "bench", SYNC_BENCH))
        if k % 10 == 0:
            out.append((k, "plant", "truth"))
        out.append((k, "plant", "force"))
        if k not in lose:
            out.append((k, "plant", SENSORS))
        if sync.plant:
            out.append((k, "plant", SYNC_PLANT))
        if k % 10 == 0:
            out.append((k, "ecu", "status"))
        out.append((k, "ecu", SYNC_ECU if k in lose else COMMAND))
    return out


@pytest.mark.parametrize("order", ORDERS, ids=["-".join(o) for o in ORDERS])
def test_the_frame_order_is_the_protocols_whoever_runs_first(order):
    steps = [Step(0.0125, "apply", 3.0)]
    n = 30
    log = _Run(n, steps, PLAIN).run(order)
    assert log == _expected(n, {0, 10, 13, 23}, PLAIN)


@pytest.mark.parametrize("sync", [PLANT_SYNC, BENCH_SYNC, LockstepSync(plant=True, bench=True)],
                         ids=["plant-sync", "bench-sync", "both"])
@pytest.mark.parametrize("order", ORDERS[::2], ids=["-".join(o) for o in ORDERS[::2]])
def test_with_sync_frames_a_lost_sensor_frame_gets_the_ecus_sync_and_the_run_goes_on(order, sync):
    lose = frozenset({3, 4, 17}) if sync.plant else frozenset()
    run = _Run(20, [Step(0.0, "apply", 3.0)], sync, lose)
    assert run.run(order) == _expected(20, {0, 10}, sync, lose)
    assert run.bench.done and run.plant.done and run.ecu.tick == 20


def test_without_sync_frames_a_lost_sensor_frame_stalls_the_run():
    """Why the sync frames exist: the ECU has no turn, so no frame ends the plant's wait."""
    run = _Run(20, [Step(0.0, "apply", 3.0)], PLAIN, frozenset({3}))
    run.run(("bench", "plant", "ecu"))
    assert run.plant.tick == 3 and run.plant.waiting and not run.bench.done
