"""CAN FD on a real vcan0 (issue 12, item 4), inside the qemu guest: vcan0 with `mtu 72` carries 64-byte FD
frames with 29-bit IDs and their BRS and ESI flags between two sockets opened with `BusSpec(..., fd=True)`
(python-can's `fd=True`); at the classic MTU an FD frame is refused at sending; `hil replay --fd` puts a log's
FD frames on vcan0 as FD frames. vcan0 is back at the classic MTU after each test."""

from __future__ import annotations

import contextlib
import io
import time

import can
import pytest
from vcan_helpers import ip_link, vcan0_up

from hil.can.bus import BusSpec, open_bus
from hil.can.codec import load_dbc
from hil.log.writer import RunLogWriter
from tests.fd_cases import FD_DBC, fd_frames, flags

FD64 = can.Message(arbitration_id=0x18FF20A0, is_extended_id=True, is_fd=True, bitrate_switch=True,
                   data=bytes(range(64)))
FD12_ESI = can.Message(arbitration_id=0x2A0, is_extended_id=False, is_fd=True, error_state_indicator=True,
                       data=bytes(range(12)))
CLASSIC = can.Message(arbitration_id=0x1ABCDEF, is_extended_id=True, data=b"\x01\x02\x03")


def set_mtu(mtu: int) -> None:
    """vcan0 at this MTU (72: CAN FD, 16: classic); vcan takes a new MTU only while it is down."""
    vcan0_up()
    ip_link("set", "down", "vcan0")
    ip_link("set", "vcan0", "mtu", str(mtu))
    ip_link("set", "up", "vcan0")
    with open("/sys/class/net/vcan0/mtu") as f:
        assert int(f.read()) == mtu


@pytest.fixture
def fd_vcan0():
    set_mtu(72)
    try:
        yield BusSpec("socketcan", "vcan0", fd=True)
    finally:
        set_mtu(16)


def drain(bus: can.BusABC, n: int, timeout: float = 10.0) -> list[can.Message]:
    got = []
    while len(got) < n:
        m = bus.recv(timeout)
        if m is None:
            break
        got.append(m)
    return got


def test_fd_frames_of_64_bytes_on_vcan0_with_mtu_72(fd_vcan0, figures):
    with open_bus(fd_vcan0) as tx, open_bus(fd_vcan0) as rx:
        t0 = time.time()
        for m in (FD64, FD12_ESI, CLASSIC):
            tx.send(m)
        got = drain(rx, 3)
    assert [flags(m) for m in got] == [flags(m) for m in (FD64, FD12_ESI, CLASSIC)]
    assert all(t0 - 1 < m.timestamp < time.time() + 1 for m in got)  # the kernel's timestamps
    figures.add("vcan0 FD frames carried", len(got))


def test_an_fd_frame_on_a_classic_vcan0_is_refused():
    set_mtu(16)
    with open_bus(BusSpec("socketcan", "vcan0", fd=True)) as tx:
        with pytest.raises(can.CanError):
            tx.send(FD64)


def test_hil_replay_puts_fd_frames_on_vcan0(fd_vcan0, tmp_path, figures):
    from hil.cli.main import main

    frames = fd_frames(n=20)
    log = tmp_path / "fd.mcap"
    with RunLogWriter(log, load_dbc(FD_DBC)) as w:
        for m in frames:
            w.write_frame(m, "ecu")
    with open_bus(fd_vcan0) as rx:
        out = io.StringIO()
        t0 = time.time()
        with contextlib.redirect_stdout(out):
            rc = main(["replay", str(log), "--bus", "socketcan:vcan0", "--fd", "--speed", "4"])
        got = drain(rx, len(frames))
    assert rc == 0, out.getvalue()
    assert [flags(m) for m in got] == [flags(m) for m in frames]
    figures.add("hil replay of FD frames onto vcan0", round(time.time() - t0, 1), "s")
