"""Every listening socket binds to 127.0.0.1 unless the user passes an address (issue 6, item 5).

The sockets are checked where the kernel keeps them (/proc/PID/fd and /proc/net/tcp*),
not from what the programs print: the embedded bus in-process, its process form (as the
bench and `hil replay` start it), `hil bus serve`; `--host 0.0.0.0` binds there and
says, on stderr, that anyone who reaches the port can read and send frames.
"""

from __future__ import annotations

import os
import select
import signal
import subprocess
import sys
import time

import pytest
from bench_process import ROOT, listening_addresses
from reliability_summary import record

from hil.can.embedded import EmbeddedBusServer, start_embedded_bus_process

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="/proc/net/tcp")


def _line(proc: subprocess.Popen, stream, timeout: float = 30.0) -> str:
    deadline = time.monotonic() + timeout
    buffer = b""
    fd = stream.fileno()
    while b"\n" not in buffer and time.monotonic() < deadline:
        ready, _, _ = select.select([fd], [], [], 0.1)
        if ready:
            chunk = os.read(fd, 4096)
            if not chunk:
                break
            buffer += chunk
    return buffer.decode(errors="replace")


def test_the_embedded_bus_in_process_listens_on_loopback_only():
    with EmbeddedBusServer() as server:
        port = server.port
        assert server.address[0] == "127.0.0.1"
        mine = listening_addresses(os.getpid())
        assert ("127.0.0.1", port) in mine
        assert not [a for a in mine if a[1] == port and a[0] != "127.0.0.1"], mine
    record("security", note=f"embedded bus (in process): listens on 127.0.0.1:{port} only")


@pytest.mark.slow
def test_the_embedded_bus_process_the_bench_starts_listens_on_loopback_only():
    with start_embedded_bus_process() as bus:
        port = int(bus.url.rsplit(":", 1)[1].strip("/"))
        assert listening_addresses(bus.pid) == [("127.0.0.1", port)]
    record("security", note="embedded bus process (hil run, hil replay): 127.0.0.1 only")


def _serve(*args: str) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH")) if p)}
    return subprocess.Popen([sys.executable, "-m", "hil.cli.main", "bus", "serve", "--port", "0", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, stdin=subprocess.DEVNULL, env=env)


@pytest.mark.slow
@pytest.mark.parametrize(("host", "bound", "warns"), [(None, "127.0.0.1", False), ("0.0.0.0", "0.0.0.0", True)],
                         ids=["default", "all-addresses"])
def test_hil_bus_serve_binds_loopback_unless_told_and_warns_when_told(host, bound, warns):
    proc = _serve(*(["--host", host] if host else []))
    try:
        banner = _line(proc, proc.stdout)
        assert "listening on ws://" in banner, banner
        port = int(banner.split("ws://", 1)[1].split("/", 1)[0].rsplit(":", 1)[1])
        assert listening_addresses(proc.pid) == [(bound, port)]
        proc.send_signal(signal.SIGINT)
        assert proc.wait(15) == 0
        err = proc.stderr.read().decode()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        proc.stdout.close()
        proc.stderr.close()
    if warns:
        assert f"warning: listening on {host}" in err and "anyone who can reach this port" in err, err
    else:
        assert "warning" not in err, err
    assert "Traceback" not in err, err
    record("security", note=f"hil bus serve{' --host ' + host if host else ''}: listens on {bound}:{port}"
                            + (", warns on stderr" if warns else ""))
