"""A client of the embedded bus opened with receive_own_messages=True gets its own frames back: in the
order every other client sees them, with the server's timestamp, is_rx False; without it, never."""

from __future__ import annotations

import time

import can
import pytest

from hil.can.bus import open_bus
from hil.can.embedded import EmbeddedBusServer
from hil.can.remote import FLAG_OWN, FLAGS_OFFSET, _masked_frame, binary_payload, message_from_binary


def _msg(arbitration_id: int, n: int) -> can.Message:
    return can.Message(arbitration_id=arbitration_id, data=n.to_bytes(2, "little"), is_extended_id=False)


def _collect(bus: can.BusABC, n: int, timeout: float = 5.0) -> list[can.Message]:
    got, deadline = [], time.monotonic() + timeout
    while len(got) < n and time.monotonic() < deadline:
        m = bus.recv(0.2)
        if m is not None:
            got.append(m)
    return got


@pytest.fixture
def server():
    with EmbeddedBusServer() as s:
        yield s


def test_own_frames_come_back_in_the_buss_order_with_its_timestamps(server):
    own = open_bus(server.spec, receive_own_messages=True)
    other, observer = open_bus(server.spec), open_bus(server.spec)
    try:
        for i in range(20):  # both send at once: the server puts their frames in one order
            own.send(_msg(0x100, i))
            other.send(_msg(0x200, i))
        seen_by_own, seen = _collect(own, 40), _collect(observer, 40)
    finally:
        for bus in (own, other, observer):
            bus.shutdown()
    assert len(seen) == 40
    assert [(m.arbitration_id, bytes(m.data)) for m in seen_by_own] == [(m.arbitration_id, bytes(m.data)) for m in seen]
    assert [m.timestamp for m in seen_by_own] == [m.timestamp for m in seen]  # one source: the server's clock
    assert [m.is_rx for m in seen_by_own] == [m.arbitration_id != 0x100 for m in seen]
    assert all(m.is_rx for m in seen) and all(m.channel == server.url for m in seen_by_own + seen)


def test_by_default_a_client_does_not_get_its_own_frames(server):
    a, b = open_bus(server.spec), open_bus(server.spec)
    try:
        a.send(_msg(0x100, 1))
        assert _collect(b, 1)[0].arbitration_id == 0x100
        b.send(_msg(0x200, 2))  # a's own frame, had it come back, would come before this one
        got = a.recv(5.0)
    finally:
        a.shutdown()
        b.shutdown()
    assert got is not None and got.arbitration_id == 0x200


def test_a_periodic_task_of_a_client_that_asked_comes_back_as_its_own(server):
    own = open_bus(server.spec, receive_own_messages=True)
    try:
        own.send_periodic(_msg(0x300, 3), 0.01, 0.05)  # through the server's virtual bus, not the direct path
        got = _collect(own, 1)
    finally:
        own.shutdown()
    assert len(got) == 1 and got[0].arbitration_id == 0x300 and got[0].is_rx is False


def test_a_client_cannot_mark_the_frames_it_sends_as_the_receivers_own(server):
    forger, reader = open_bus(server.spec), open_bus(server.spec)
    try:
        payload = bytearray(binary_payload(_msg(0x400, 4)))
        payload[FLAGS_OFFSET] |= FLAG_OWN
        forger._write(_masked_frame(2, bytes(payload)))
        got = _collect(reader, 1)
    finally:
        forger.shutdown()
        reader.shutdown()
    assert len(got) == 1 and got[0].arbitration_id == 0x400 and got[0].is_rx is True


def test_binary_payload_round_trips_with_the_own_flag():
    m = can.Message(arbitration_id=0x1ABCDE0, data=bytes(range(12)), is_fd=True, bitrate_switch=True,
                    is_extended_id=True, timestamp=12.5)
    for own in (False, True):
        back = message_from_binary(bytearray(binary_payload(m, own=own)), "ws://x/")
        assert back.equals(m, check_channel=False, check_direction=False)
        assert back.is_rx is (not own) and back.channel == "ws://x/"
