"""CAN FD on the buses: `BusSpec(..., fd=True)` and python-can's `--fd` open a bus with `fd=True`, handed on
to child processes; the embedded bus (in this process and as `hil bus serve`) carries 64-byte FD frames with
29-bit IDs and their BRS and ESI flags between clients, python-can-remote's own client included."""

from __future__ import annotations

import argparse
import signal
import subprocess
import sys
import uuid

import can
import pytest

from hil.can.bus import BusSpec, add_bus_arguments, bus_spec_from_args, open_bus
from hil.can.embedded import EmbeddedBusServer
from tests.fd_cases import flags
from tests.test_bus import child, child_env

FD64 = can.Message(arbitration_id=0x18FF20A0, is_extended_id=True, is_fd=True, bitrate_switch=True,
                   data=bytes(range(64)))
FD12_ESI = can.Message(arbitration_id=0x2A0, is_extended_id=False, is_fd=True, error_state_indicator=True,
                       data=bytes(range(100, 112)))
CLASSIC = can.Message(arbitration_id=0x123, is_extended_id=False, data=b"\x01\x02\x03")


def parse(argv: list[str]) -> BusSpec | None:
    parser = argparse.ArgumentParser()
    add_bus_arguments(parser)
    return bus_spec_from_args(parser.parse_args(argv))


def test_fd_is_one_option_the_same_as_pythons_can_fd_flag():
    spec = BusSpec("socketcan", "vcan0", fd=True)
    assert spec.fd and spec.kwargs == {"fd": True}
    assert spec == BusSpec("socketcan", "vcan0", kwargs={"fd": True}) == parse(["-i", "socketcan", "-c", "vcan0",
                                                                                 "--fd"])
    assert parse(["--bus", "socketcan:vcan0", "--fd", "--data-bitrate", "2000000"]).fd
    assert not BusSpec("socketcan", "vcan0").fd and not BusSpec("socketcan", "vcan0", kwargs={"fd": False}).fd
    assert "--fd" in spec.to_argv() and parse(spec.to_argv()) == spec
    assert "fd=True" in spec.describe()
    with pytest.raises(Exception, match="bad fd"):
        BusSpec("socketcan", "vcan0", fd="yes")


def test_open_bus_passes_fd_to_the_interface(monkeypatch):
    seen = {}
    real_bus = can.Bus

    def bus(**kwargs):
        seen.update(kwargs)
        return real_bus(**kwargs)

    monkeypatch.setattr(can, "Bus", bus)
    with open_bus(BusSpec("virtual", f"fd-{uuid.uuid4().hex}", fd=True)) as opened:
        opened.send(FD64)
    assert seen["fd"] is True and seen["interface"] == "virtual"


def _exchange(url: str, fd: bool) -> tuple[list[can.Message], list[can.Message]]:
    """FD64, FD12_ESI and CLASSIC from a to b, and back from b to a, on the embedded bus at url."""
    spec = BusSpec("remote", url, fd=fd)
    with open_bus(spec) as a, open_bus(spec) as b:
        for m in (FD64, FD12_ESI, CLASSIC):
            a.send(m)
        at_b = [b.recv(5.0) for _ in range(3)]
        for m in (CLASSIC, FD12_ESI, FD64):
            b.send(m)
        at_a = [a.recv(5.0) for _ in range(3)]
    return at_b, at_a


def test_the_embedded_bus_carries_64_byte_fd_frames_between_two_clients():
    with EmbeddedBusServer() as server:
        at_b, at_a = _exchange(server.url, fd=True)
    assert [flags(m) for m in at_b] == [flags(m) for m in (FD64, FD12_ESI, CLASSIC)]
    assert [flags(m) for m in at_a] == [flags(m) for m in (CLASSIC, FD12_ESI, FD64)]
    assert at_b[0].dlc == 64


def test_python_can_remotes_own_client_gets_the_fd_frames_too():
    from can_remote.client import RemoteBus

    with EmbeddedBusServer() as server, open_bus(server.spec) as ours:
        theirs = RemoteBus(server.url)
        try:
            ours.send(FD64)
            got = theirs.recv(5.0)
            theirs.send(FD12_ESI)
            back = ours.recv(5.0)
        finally:
            theirs.shutdown()
    assert flags(got) == flags(FD64) and flags(back) == flags(FD12_ESI)


@pytest.mark.slow
def test_hil_bus_serve_carries_fd_frames():
    with child([sys.executable, "-m", "hil.cli.main", "bus", "serve", "--port", "0"], stdout=subprocess.PIPE,
               stderr=subprocess.PIPE, env=child_env(), text=True) as serve:
        lines = [serve.stdout.readline() for _ in range(3)]
        url = next(line for line in lines if "--bus remote:" in line).split("--bus remote:", 1)[1].split()[0]
        at_b, at_a = _exchange(url, fd=True)
        serve.send_signal(signal.SIGINT)
        assert serve.wait(10) == 0
    assert [flags(m) for m in at_b] == [flags(m) for m in (FD64, FD12_ESI, CLASSIC)]
    assert [flags(m) for m in at_a] == [flags(m) for m in (CLASSIC, FD12_ESI, FD64)]
