"""Bus naming, opening and the embedded bus (hil.can.bus, hil.can.embedded, hil bus serve)."""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import socket
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import can
import pytest
from hypothesis import given
from hypothesis import strategies as st

from hil.can.bus import (
    BusSpec,
    add_bus_arguments,
    bus_spec_from_args,
    default_bus_spec,
    open_bus,
    vcan_exists,
)
from hil.can.embedded import EmbeddedBusServer, start_embedded_bus_process
from hil.errors import BusError, BusNotFoundError, HilTimeout, InputError

ROOT = Path(__file__).resolve().parent.parent


def frame(arbitration_id: int, data: bytes = b"") -> can.Message:
    return can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False)


def recv_n(bus: can.BusABC, n: int, timeout: float = 5.0) -> list[can.Message]:
    got, deadline = [], time.monotonic() + timeout
    while len(got) < n and (left := deadline - time.monotonic()) > 0:
        msg = bus.recv(left)
        if msg is not None:
            got.append(msg)
    return got


def parse(argv: list[str]) -> BusSpec | None:
    parser = argparse.ArgumentParser()
    add_bus_arguments(parser)
    return bus_spec_from_args(parser.parse_args(argv))


@pytest.fixture
def no_can_env(monkeypatch):
    """python-can's config loading also reads CAN_* variables; keep the runner's out."""
    for name in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG"):
        monkeypatch.delenv(name, raising=False)


# ---------------------------------------------------------------- BusSpec

@pytest.mark.parametrize("text, interface, channel", [
    ("socketcan:vcan0", "socketcan", "vcan0"),
    ("remote:ws://127.0.0.1:54701/", "remote", "ws://127.0.0.1:54701/"),
    ("pcan:PCAN_USBBUS1", "pcan", "PCAN_USBBUS1"),
    ("virtual:hil0", "virtual", "hil0"),
])
def test_short_form_parses_on_the_first_colon_and_prints_back(text, interface, channel):
    spec = BusSpec.parse(text)
    assert (spec.interface, spec.channel, spec.bitrate, spec.kwargs) == (interface, channel, None, {})
    assert str(spec) == text


channels = st.text(st.characters(blacklist_categories=("Cs", "Cc", "Zs", "Zl", "Zp")), min_size=1, max_size=40)


@given(interface=st.sampled_from(sorted(can.VALID_INTERFACES)), channel=channels)
def test_short_form_round_trips(interface, channel):
    spec = BusSpec(interface, channel)
    assert BusSpec.parse(str(spec)) == spec


@pytest.mark.parametrize("text", ["vcan0", ":vcan0", "socketcan:", "socketcan:  ", "", "nosuchbus:x"])
def test_bad_short_form_is_input_error(text):
    with pytest.raises(InputError) as info:
        BusSpec.parse(text)
    assert info.value.exit_code == 2
    if text == "nosuchbus:x":
        assert "socketcan" in str(info.value) and "virtual" in str(info.value)  # lists the valid ones


def test_spec_rejects_reserved_kwargs_and_keeps_its_own_copy():
    with pytest.raises(InputError, match="bitrate"):
        BusSpec("virtual", "x", kwargs={"bitrate": 1})
    with pytest.raises(InputError, match="receive_own_messages"):
        BusSpec("virtual", "x", kwargs={"receive_own_messages": True})
    kwargs = {"rx_queue_size": 5}
    spec = BusSpec("virtual", "x", kwargs=kwargs)
    kwargs["rx_queue_size"] = 6
    assert spec.kwargs == {"rx_queue_size": 5}


# ---------------------------------------------------------------- command line

def test_nothing_given_means_default():
    assert parse([]) is None


def test_python_can_flags():
    spec = parse(["-i", "virtual", "-c", "hil0", "-b", "500000", "--fd", "--data-bitrate", "2000000",
                  "--bus-kwargs", "rx_queue_size=10", "preserve_timestamps=True"])
    assert spec == BusSpec("virtual", "hil0", 500000,
                           {"fd": True, "data_bitrate": 2000000, "rx_queue_size": 10, "preserve_timestamps": True})


def test_short_form_flag_with_bitrate_and_kwargs():
    spec = parse(["--bus", "remote:ws://127.0.0.1:54701/", "-b", "1000000", "--bus-kwargs", "fd=False"])
    assert spec == BusSpec("remote", "ws://127.0.0.1:54701/", 1000000, {"fd": False})


def test_timing_flag_round_trips_through_argv(capsys):
    spec = parse(["--bus", "pcan:PCAN_USBBUS1", "--timing", "f_clock=8000000", "brp=2", "tseg1=5", "tseg2=2",
                  "sjw=2", "nof_samples=1"])
    assert isinstance(spec.kwargs["timing"], can.BitTiming)
    assert parse(spec.to_argv()) == spec


@pytest.mark.parametrize("argv, names", [
    (["--bus", "virtual:a", "-i", "virtual"], "-i/--interface"),
    (["--bus", "virtual:a", "-c", "a"], "-c/--channel"),
    (["--bus", "virtual:a", "--bus-config", "x.conf"], "--bus-config"),
])
def test_bus_conflicts_with_naming_flags(argv, names):
    with pytest.raises(InputError, match="conflicts") as info:
        parse(argv)
    assert names in str(info.value)


@pytest.mark.parametrize("argv", [["-c", "vcan0"], ["-b", "500000"], ["-i", "virtual"]])
def test_incomplete_python_can_flags_are_input_errors(argv):
    with pytest.raises(InputError):
        parse(argv)


def test_config_file_read_with_python_can_loader(tmp_path, no_can_env):
    conf = tmp_path / "bench.conf"
    conf.write_text("[default]\ninterface = virtual\nchannel = rig7\nbitrate = 250000\nrx_queue_size = 100\n")
    assert parse(["--bus-config", str(conf)]) == BusSpec("virtual", "rig7", 250000, {"rx_queue_size": 100})
    # flags given as well win over the file
    assert parse(["--bus-config", str(conf), "-c", "rig8", "-b", "500000"]) == \
        BusSpec("virtual", "rig8", 500000, {"rx_queue_size": 100})


def test_config_file_beats_the_environment(tmp_path, no_can_env, monkeypatch):
    conf = tmp_path / "bench.conf"
    conf.write_text("[default]\ninterface = virtual\nchannel = rig7\n")
    monkeypatch.setenv("CAN_CHANNEL", "from-env")
    assert parse(["--bus-config", str(conf)]).channel == "rig7"


@pytest.mark.parametrize("content, key", [
    ("[default]\nchannel = vcan0\n", "interface"),
    ("[default]\ninterface = virtual\n", "channel"),
    ("[default]\ninterface = nosuchbus\nchannel = x\n", "interface"),
    ("[other]\ninterface = virtual\nchannel = x\n", "interface"),
])
def test_bad_config_file_names_file_and_key(tmp_path, no_can_env, content, key):
    conf = tmp_path / "bad.conf"
    conf.write_text(content)
    with pytest.raises(InputError) as info:
        parse(["--bus-config", str(conf)])
    assert str(conf) in str(info.value) and key in str(info.value)


def test_missing_config_file(tmp_path):
    with pytest.raises(InputError, match="not found"):
        parse(["--bus-config", str(tmp_path / "nope.conf")])


plain_strings = st.from_regex(r"\A[A-Za-z_][A-Za-z0-9_./-]{0,12}\Z").filter(
    lambda s: s.lower() not in ("true", "false"))
kwarg_values = st.one_of(st.integers(-10**9, 10**9), st.booleans(), plain_strings,
                         st.floats(0.001, 1000.0).map(lambda x: round(x, 3)))
kwarg_names = st.from_regex(r"\A[a-z_][a-z0-9_]{0,10}\Z").filter(
    lambda s: s not in ("interface", "bustype", "channel", "bitrate", "receive_own_messages", "timing"))


@given(interface=st.sampled_from(sorted(can.VALID_INTERFACES)), channel=channels,
       bitrate=st.one_of(st.none(), st.integers(1, 8_000_000)),
       kwargs=st.dictionaries(kwarg_names, kwarg_values, max_size=4))
def test_to_argv_gives_a_child_the_same_bus(interface, channel, bitrate, kwargs):
    spec = BusSpec(interface, channel, bitrate, kwargs)
    assert parse(spec.to_argv()) == spec


@pytest.mark.parametrize("value", ["two words", "123", "True", 1e20])
def test_to_argv_refuses_what_a_command_line_cannot_carry(value):
    with pytest.raises(InputError, match="cannot be passed"):
        BusSpec("virtual", "x", kwargs={"key": value}).to_argv()


# ---------------------------------------------------------------- opening

def test_missing_socketcan_channel_prints_how_to_create_it():
    name = "vcan0" if not vcan_exists("vcan0") else "hilnovcan9"
    with pytest.raises(BusNotFoundError) as info:
        open_bus(BusSpec("socketcan", name))
    text = str(info.value)
    assert f"sudo ip link add dev {name} type vcan" in text
    assert f"sudo ip link set up {name}" in text
    assert "embedded bus" in text and "default" in text
    assert info.value.exit_code == 2


def test_default_is_vcan0_where_it_exists_else_embedded():
    assert default_bus_spec() == (BusSpec("socketcan", "vcan0") if vcan_exists("vcan0") else None)
    assert not vcan_exists("no/such")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_other_open_failures_are_bus_errors_from_the_vendor_error():
    url = f"ws://127.0.0.1:{free_port()}/"
    with pytest.raises(BusError) as info:
        open_bus(BusSpec("remote", url))
    assert not isinstance(info.value, BusNotFoundError)
    assert "remote" in str(info.value) and url in str(info.value)
    assert isinstance(info.value.__cause__, ConnectionRefusedError)


def test_open_virtual_bus_with_own_messages():
    with open_bus(BusSpec("virtual", "hil-own-test"), receive_own_messages=True) as bus:
        bus.send(frame(0x10, b"\x01"))
        assert bus.recv(1.0).arbitration_id == 0x10


# ---------------------------------------------------------------- embedded bus, in this process

@pytest.fixture
def embedded_server():
    with EmbeddedBusServer() as server:
        yield server


def test_embedded_clients_exchange_frames_and_a_logger_sees_both(embedded_server):
    spec = embedded_server.spec
    with open_bus(spec) as ecu, open_bus(spec) as plant, open_bus(spec) as logger:
        ecu.send(frame(0x100, b"\x01\x02"))
        plant.send(frame(0x200, b"\x03"))
        assert [(m.arbitration_id, bytes(m.data)) for m in recv_n(plant, 1)] == [(0x100, b"\x01\x02")]
        assert [(m.arbitration_id, bytes(m.data)) for m in recv_n(ecu, 1)] == [(0x200, b"\x03")]
        assert sorted(m.arbitration_id for m in recv_n(logger, 2)) == [0x100, 0x200]
        assert ecu.recv(0.1) is None  # no echo of its own frames
        # both ends without Nagle: else a frame sent right after another waits ~40 ms for a delayed ACK
        assert ecu.socket.getsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY)
        accepted = list(embedded_server._server._connections)
        assert len(accepted) == 3
        assert all(sock.getsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY) for sock in accepted)


def test_embedded_listens_on_loopback_only_on_a_free_port(embedded_server):
    host, port = embedded_server.address
    assert host == "127.0.0.1" and port > 0
    assert embedded_server.url == f"ws://127.0.0.1:{port}/"
    assert embedded_server.spec == BusSpec("remote", f"ws://127.0.0.1:{port}/")
    # another address of this machine must not reach it
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        try:
            probe.connect(("10.255.255.255", 9))  # no packet is sent; picks the outgoing address
            own = probe.getsockname()[0]
        except OSError:
            own = "127.0.0.1"
    if own.startswith("127."):
        pytest.skip("no non-loopback address here to probe")
    with pytest.raises(ConnectionRefusedError):
        socket.create_connection((own, port), timeout=2).close()


def test_two_servers_in_one_process_never_share():
    with EmbeddedBusServer() as one, EmbeddedBusServer() as two:
        assert one.port != two.port and one.channel != two.channel
        with open_bus(one.spec) as a, open_bus(one.spec) as a2, open_bus(two.spec) as b:
            a.send(frame(0x1))
            assert len(recv_n(a2, 1)) == 1
            assert b.recv(0.2) is None


def test_stop_releases_the_port_and_a_busy_port_is_named():
    with EmbeddedBusServer() as first:
        port = first.port
        with pytest.raises(BusError, match=f"port {port} is in use"):
            EmbeddedBusServer(port=port).start()
    with EmbeddedBusServer(port=port) as again:
        assert again.port == port


# ---------------------------------------------------------------- embedded bus, process form

@contextlib.contextmanager
def child(argv: list[str], **kwargs):
    """A child process this test started; always ended by its own PID and reaped."""
    proc = subprocess.Popen(argv, **kwargs)
    try:
        yield proc
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait()
        for stream in (proc.stdin, proc.stdout, proc.stderr):
            if stream is not None:
                stream.close()


def child_env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH")) if p)}


@pytest.mark.slow
def test_process_form_carries_1000_frames_each_way_and_stops_cleanly():
    with start_embedded_bus_process() as server:
        assert server.url.startswith("ws://127.0.0.1:") and server.spec.interface == "remote"
        port = int(server.url.rsplit(":", 1)[1].strip("/"))
        with open_bus(server.spec) as a, open_bus(server.spec) as b:
            for i in range(1000):
                a.send(frame(0x100, i.to_bytes(2, "big")))
                b.send(frame(0x200, i.to_bytes(2, "big")))
            at_b, at_a = recv_n(b, 1000), recv_n(a, 1000)
        assert [int.from_bytes(m.data, "big") for m in at_b if m.arbitration_id == 0x100] == list(range(1000))
        assert [int.from_bytes(m.data, "big") for m in at_a if m.arbitration_id == 0x200] == list(range(1000))
        assert len(at_a) == len(at_b) == 1000
        assert server.stop() == 0  # SIGTERM is a clean exit
        assert server.returncode == 0  # reaped
    with EmbeddedBusServer(port=port) as again:  # the port is free again
        assert again.port == port


@pytest.mark.slow
def test_process_form_busy_port_and_timeout():
    with EmbeddedBusServer() as taken:
        with pytest.raises(BusError, match=f"port {taken.port} is in use"):
            start_embedded_bus_process(port=taken.port)
    with pytest.raises(HilTimeout, match="READY"):
        start_embedded_bus_process(timeout=0.001)


@pytest.mark.slow
def test_process_form_prints_ready_and_ends_when_its_parent_dies():
    # a parent that starts the server and is then killed: the server must notice and exit
    parent_code = textwrap.dedent("""
        import sys, time
        from hil.can.embedded import start_embedded_bus_process
        proc = start_embedded_bus_process()
        print(proc.pid, proc.url, flush=True)
        time.sleep(60)
    """)
    with child([sys.executable, "-c", parent_code], stdout=subprocess.PIPE, env=child_env(),
               text=True) as parent:
        pid_text, url = parent.stdout.readline().split()
        server_pid = int(pid_text)
        try:
            assert url.startswith("ws://127.0.0.1:")
            parent.kill()
            parent.wait()
            deadline = time.monotonic() + 5
            while _alive(server_pid) and time.monotonic() < deadline:
                time.sleep(0.05)
            assert not _alive(server_pid)
        finally:
            if _alive(server_pid):  # started (indirectly) by this test: end it by its PID
                os.kill(server_pid, signal.SIGKILL)


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


@pytest.mark.slow
def test_a_killed_client_does_not_leave_its_server_side_bus_behind(embedded_server):
    from can.interfaces import virtual

    client_code = textwrap.dedent(f"""
        import sys
        from hil.can.bus import BusSpec, open_bus
        bus = open_bus(BusSpec("remote", "{embedded_server.url}"))
        print("connected", flush=True)
        sys.stdin.read()
    """)
    with open_bus(embedded_server.spec) as sender:
        with child([sys.executable, "-c", client_code], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                   env=child_env(), text=True) as client:
            assert client.stdout.readline().strip() == "connected"
            assert len(virtual.channels[embedded_server.channel]) == 2
            for _ in range(200):  # frames in flight towards the client while it dies
                sender.send(frame(0x300, b"\x00" * 8))
            client.kill()
        deadline = time.monotonic() + 5
        while len(virtual.channels[embedded_server.channel]) > 1 and time.monotonic() < deadline:
            sender.send(frame(0x300))
            time.sleep(0.05)
        assert len(virtual.channels[embedded_server.channel]) == 1


# ---------------------------------------------------------------- hil bus serve

def test_bus_serve_arguments():
    from can_remote import DEFAULT_PORT

    from hil.cli import bus as bus_cli

    parser = argparse.ArgumentParser(prog="hil")
    bus_cli.register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["bus", "serve"])
    assert (args.host, args.port, args.func) == ("127.0.0.1", DEFAULT_PORT, bus_cli.serve_command)
    with pytest.raises(SystemExit):
        parser.parse_args(["bus", "serve", "--port", "70000"])


@pytest.mark.slow
def test_bus_serve_prints_the_bus_flag_and_exits_0_on_ctrl_c():
    driver = textwrap.dedent("""
        import argparse, sys
        from hil.cli import bus
        parser = argparse.ArgumentParser(prog="hil")
        bus.register(parser.add_subparsers(dest="command"))
        args = parser.parse_args(sys.argv[1:])
        sys.exit(args.func(args))
    """)
    with child([sys.executable, "-c", driver, "bus", "serve", "--port", "0"], stdout=subprocess.PIPE,
               stderr=subprocess.PIPE, env=child_env(), text=True) as serve:
        lines = [serve.stdout.readline() for _ in range(3)]
        flag = next(line for line in lines if "--bus remote:" in line)
        url = flag.split("--bus remote:", 1)[1].split()[0]
        assert url.startswith("ws://127.0.0.1:") and url in lines[0]
        with open_bus(BusSpec("remote", url)) as a, open_bus(BusSpec("remote", url)) as b:
            a.send(frame(0x7))
            assert len(recv_n(b, 1)) == 1
        serve.send_signal(signal.SIGINT)
        assert serve.wait(10) == 0
        assert "stopped" in serve.stdout.read()


def test_interface_up_flag_is_read_from_sysfs(tmp_path):
    """A SocketCAN interface that exists but is down is refused at opening (flags' IFF_UP bit)."""
    from hil.can.bus import interface_is_up

    (tmp_path / "vcan0").mkdir()
    (tmp_path / "vcan0" / "flags").write_text("0x80\n")  # NOARP, not up
    (tmp_path / "vcan1").mkdir()
    (tmp_path / "vcan1" / "flags").write_text("0xc1\n")  # UP, RUNNING, NOARP
    assert interface_is_up("vcan0", sysfs=str(tmp_path)) is False
    assert interface_is_up("vcan1", sysfs=str(tmp_path)) is True
    assert interface_is_up("nothere", sysfs=str(tmp_path)) is None
