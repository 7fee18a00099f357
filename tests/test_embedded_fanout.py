"""The embedded bus's direct fan-out: every client gets every other client's frames, in order,
and a client that stops reading does not stall the others (its frames wait in its own backlog)."""

from __future__ import annotations

import socket
import threading
import time

import can
import pytest

from hil.can.bus import open_bus
from hil.can.embedded import EmbeddedBusServer


@pytest.mark.slow
def test_a_client_that_never_reads_does_not_stall_the_bus():
    # ~3 MB towards the silent client: more than the loopback socket buffers hold (a blocking
    # send to it stalled every client at ~57,000 frames here)
    with EmbeddedBusServer() as server:
        n = 120_000
        sender, reader, silent = (open_bus(server.spec) for _ in range(3))
        silent.socket.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)

        def send_all():
            for i in range(n):
                sender.send(can.Message(arbitration_id=0x120, data=i.to_bytes(4, "little"), is_extended_id=False))

        th = threading.Thread(target=send_all, daemon=True)
        try:
            t0 = time.monotonic()
            th.start()
            got = []
            deadline = time.monotonic() + 60
            while len(got) < n and time.monotonic() < deadline:
                m = reader.recv(1.0)
                if m is not None:
                    got.append(int.from_bytes(m.data, "little"))
            elapsed = time.monotonic() - t0
            th.join(10)
        finally:
            for b in (sender, reader, silent):
                b.shutdown()
    assert got == list(range(n)), f"{len(got)} of {n} frames, in order: {got[:5]}..."
    assert elapsed < 60


def test_frames_carry_the_servers_timestamp():
    with EmbeddedBusServer() as server:
        a, b = open_bus(server.spec), open_bus(server.spec)
        try:
            before = time.time()
            a.send(can.Message(arbitration_id=0x100, data=b"\x01", is_extended_id=False, timestamp=1.0))
            m = b.recv(5.0)
        finally:
            a.shutdown()
            b.shutdown()
    assert m is not None and m.data == bytearray(b"\x01")
    assert before - 0.1 <= m.timestamp <= time.time() + 0.1  # stamped on the bus, not by the sender
