"""The in-process bus of the lockstep turns engine: every frame to every other node, in send order."""

from __future__ import annotations

import threading

import can
import pytest

from hil.can.turn_bus import TurnBus


@pytest.fixture
def hub():
    bus = TurnBus()
    yield bus
    bus.close()


def _msg(i: int) -> can.Message:
    return can.Message(arbitration_id=i, data=bytes([i & 0xFF]), is_extended_id=False)


def test_every_other_node_gets_each_frame_in_send_order_and_never_its_own(hub):
    got: dict[str, list[int]] = {"a": [], "b": [], "c": []}
    nodes = {n: hub.node(n, lambda m, n=n: got[n].append(m.arbitration_id)) for n in got}
    nodes["a"].send(_msg(1))
    nodes["b"].send(_msg(2))
    nodes["a"].send(_msg(3))
    assert hub.pump() == 3
    assert got == {"a": [2], "b": [1, 3], "c": [1, 2, 3]}
    assert hub.pump() == 0


def test_a_reaction_goes_behind_what_was_queued_before_it(hub):
    """As on a CAN bus: a frame sent in answer to frame 1 comes after frame 2, which was on the bus already."""
    order: list[int] = []
    sender = hub.node("sender")
    answerer = hub.node("answerer")
    hub.node("listener", lambda m: order.append(m.arbitration_id))

    def answer(m: can.Message) -> None:
        if m.arbitration_id == 1:
            answerer.send(_msg(10))

    answerer.on_frame = answer
    sender.send(_msg(1))
    sender.send(_msg(2))
    hub.pump()
    assert order == [1, 2, 10]


def test_pump_stops_at_its_limit_and_goes_on_later(hub):
    seen: list[int] = []
    a = hub.node("a")
    hub.node("b", lambda m: seen.append(m.arbitration_id))
    for i in range(5):
        a.send(_msg(i))
    assert hub.pump(limit=2) == 2 and seen == [0, 1]
    assert hub.pump() == 3 and seen == [0, 1, 2, 3, 4] and hub.frames == 5


def test_a_node_without_a_receiver_keeps_its_own_copies_for_recv(hub):
    a = hub.node("a")
    b = hub.node("b")  # python-can style: recv, never blocking
    stamper = hub.node("stamper", lambda m: setattr(m, "timestamp", 99.0))
    sent = _msg(7)
    sent.timestamp = 1.0
    a.send(sent)
    assert b.recv(0) is None  # nothing until the pump delivers
    hub.pump()
    got = b.recv(0)
    assert got is not sent and got.arbitration_id == 7 and got.data == sent.data
    assert got.timestamp == 1.0  # the stamper changed its own frame, not b's
    assert b.recv(0) is None
    stamper.shutdown()
    a.send(_msg(8))
    hub.pump()
    assert b.recv(0).arbitration_id == 8 and len(hub.nodes) == 2


def test_another_thread_may_send_while_the_owner_pumps(hub):
    seen: list[int] = []
    other = hub.node("other")
    hub.node("owner", lambda m: seen.append(m.arbitration_id))
    t = threading.Thread(target=lambda: [other.send(_msg(i)) for i in range(2000)])
    t.start()
    while t.is_alive() or hub.queue:
        hub.pump()
    t.join()
    assert seen == list(range(2000))
