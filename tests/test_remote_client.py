"""The embedded bus's buffered client (hil.can.remote) and its batching server: same wire
protocol as python-can-remote, so its stock clients (binary and JSON) and ours share one bus."""

from __future__ import annotations

import threading
import time

import can
import pytest
from can_remote.client import RemoteClientProtocol
from can_remote.protocol import RemoteError
from can_remote.websocket import WebSocket

from hil.can.bus import open_bus
from hil.can.embedded import EmbeddedBusServer
from hil.can.batching import batch
from hil.can.remote import BufferedRemoteBus, _masked_frame


def _frames() -> list[can.Message]:
    return [
        can.Message(arbitration_id=0x123, data=b"\x01\x02\x03", is_extended_id=False),
        can.Message(arbitration_id=0x1ABCDE0, data=bytes(range(8)), is_extended_id=True),
        can.Message(arbitration_id=0x7FF, is_remote_frame=True, dlc=4, is_extended_id=False),
        can.Message(arbitration_id=0x100, data=bytes(range(64)), is_fd=True, bitrate_switch=True,
                    error_state_indicator=True, is_extended_id=False),
        can.Message(arbitration_id=0x0, data=b"", is_extended_id=False),
    ]


def _same(a: can.Message, b: can.Message) -> bool:
    return a.equals(b, timestamp_delta=None, check_channel=False, check_direction=False)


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


def test_open_bus_gives_the_buffered_client_for_remote(server):
    with open_bus(server.spec) as bus:
        assert isinstance(bus, BufferedRemoteBus)
        with pytest.raises(NotImplementedError):
            bus.fileno()  # frames can wait in its buffer: select() on the socket would miss them


@pytest.mark.parametrize("stock_sends", [True, False], ids=["stock-to-buffered", "buffered-to-stock"])
def test_buffered_and_stock_clients_exchange_every_kind_of_frame(server, stock_sends):
    stock = can.Bus(interface="remote", channel=server.url)  # python-can-remote's own RemoteBus
    ours = open_bus(server.spec)
    try:
        tx, rx = (stock, ours) if stock_sends else (ours, stock)
        for m in _frames():
            tx.send(m)
        got = _collect(rx, len(_frames()))
    finally:
        ours.shutdown()
        stock.shutdown()
    assert len(got) == len(_frames())
    for sent, received in zip(_frames(), got):
        assert _same(sent, received), (sent, received)


def test_a_batch_goes_out_in_order_and_only_when_the_block_ends(server):
    a, b = open_bus(server.spec), open_bus(server.spec)
    try:
        with batch(a):
            for i in range(50):
                a.send(can.Message(arbitration_id=0x200, data=i.to_bytes(2, "little"), is_extended_id=False))
            time.sleep(0.2)
            early = b.recv(0)  # timeout 0 still looks at the socket once
        got = _collect(b, 50)
    finally:
        a.shutdown()
        b.shutdown()
    assert early is None
    assert [int.from_bytes(m.data, "little") for m in got] == list(range(50))


def test_another_threads_frames_do_not_wait_for_a_batch(server):
    a, b = open_bus(server.spec), open_bus(server.spec)
    try:
        with batch(a):
            a.send(can.Message(arbitration_id=0x201, data=b"\x01", is_extended_id=False))
            t = threading.Thread(target=a.send, args=(can.Message(arbitration_id=0x202, data=b"\x02",
                                                                  is_extended_id=False),))
            t.start()
            t.join(5)
            first = _collect(b, 1)  # the other thread's frame, while the batch is still held
        rest = _collect(b, 1)
    finally:
        a.shutdown()
        b.shutdown()
    assert [m.arbitration_id for m in first] == [0x202]
    assert [m.arbitration_id for m in rest] == [0x201]


def test_batch_does_nothing_on_other_buses():
    with can.Bus(interface="virtual", channel="hil-batch-test") as a, \
            can.Bus(interface="virtual", channel="hil-batch-test") as b:
        with batch(a):
            a.send(can.Message(arbitration_id=0x1, data=b"\x01", is_extended_id=False))
            assert b.recv(1.0) is not None  # sent at once: a virtual bus has no batching


def test_recv_with_timeout_zero_reads_what_has_arrived(server):
    a, b = open_bus(server.spec), open_bus(server.spec)
    try:
        a.send(can.Message(arbitration_id=0x10, data=b"\xaa", is_extended_id=False))
        deadline = time.monotonic() + 5.0
        m = None
        while m is None and time.monotonic() < deadline:
            m = b.recv(0)
    finally:
        a.shutdown()
        b.shutdown()
    assert m is not None and m.data == bytearray(b"\xaa")


def test_filters_apply_on_the_client(server):
    a = open_bus(server.spec)
    b = BufferedRemoteBus(server.url, can_filters=[{"can_id": 0x300, "can_mask": 0x7FF, "extended": False}])
    try:
        for i in (0x100, 0x300, 0x101, 0x300):
            a.send(can.Message(arbitration_id=i, data=b"\x00", is_extended_id=False))
        got = _collect(b, 2)
        assert b.recv(0.3) is None
    finally:
        a.shutdown()
        b.shutdown()
    assert [m.arbitration_id for m in got] == [0x300, 0x300]


def test_a_json_protocol_client_gets_a_batch_frame_by_frame(server):
    ws = WebSocket(server.url, ["can.json.v1"])  # an old client that knows no binary frames
    json_client = RemoteClientProtocol({}, ws)
    ours = open_bus(server.spec)
    try:
        assert not json_client._use_binary
        with batch(ours):
            for m in _frames()[:2]:
                ours.send(m)
        got = []
        deadline = time.monotonic() + 5.0
        while len(got) < 2 and time.monotonic() < deadline:
            event = json_client.recv(0.2)
            if isinstance(event, can.Message):
                got.append(event)
        json_client.send_msg(_frames()[0])  # and what it sends reaches the binary clients
        back = _collect(ours, 1)
    finally:
        ours.shutdown()
        ws.close()
    assert [m.arbitration_id for m in got] == [m.arbitration_id for m in _frames()[:2]]
    assert [bytes(m.data) for m in got] == [bytes(m.data) for m in _frames()[:2]]
    assert len(back) == 1 and _same(back[0], _frames()[0])


def test_a_periodic_task_of_a_stock_client_reaches_the_buffered_client(server):
    stock = can.Bus(interface="remote", channel=server.url)
    ours = open_bus(server.spec)
    try:
        task = stock.send_periodic(can.Message(arbitration_id=0x55, data=b"\x05", is_extended_id=False), 0.01)
        got = _collect(ours, 5)
        task.stop()
    finally:
        ours.shutdown()
        stock.shutdown()
    assert len(got) == 5 and {m.arbitration_id for m in got} == {0x55}


def test_an_error_event_from_the_server_is_raised(server):
    bus = open_bus(server.spec)
    try:
        bus._reader.feed(b"\x81" + bytes((len(b'{"type": "error", "payload": "bad"}'),)) +
                         b'{"type": "error", "payload": "bad"}')
        with pytest.raises(RemoteError, match="bad"):
            bus.recv(0)
    finally:
        bus.shutdown()


def test_masking_round_trips():
    payload = bytes(range(100))
    wire = _masked_frame(2, payload)
    assert wire[0] == 0x82 and wire[1] == 0x80 | 100
    key, masked = wire[2:6], wire[6:]
    assert bytes(b ^ key[i % 4] for i, b in enumerate(masked)) == payload
    assert _masked_frame(2, b"")[1] == 0x80  # an empty payload: a header and a key


def test_shutdown_is_bounded_when_the_server_is_gone():
    server = EmbeddedBusServer().start()
    bus = open_bus(server.spec)
    server.stop()
    done = threading.Event()
    t0 = time.monotonic()
    threading.Thread(target=lambda: (bus.shutdown(), done.set()), daemon=True).start()
    assert done.wait(5.0)
    assert time.monotonic() - t0 < 3.0
