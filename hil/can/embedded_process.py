"""Starting the embedded bus in a process of its own (`python -m hil.can.embedded`), and stopping it.

Apart from the server (hil.can.embedded), so that whoever only starts one, as the bench does
where no bus is given, does not import python-can-remote's server and client to do so (~70 ms).
"""

from __future__ import annotations

import logging
import os
import select
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from types import TracebackType

import hil
from hil.can.bus import BusSpec
from hil.errors import BusError, HilTimeout, InputError
from hil.proc import PARENT_PID_ENV

logger = logging.getLogger("hil.can.embedded")

DEFAULT_HOST = "127.0.0.1"


def check_port(port: int) -> int:
    if isinstance(port, bool) or not isinstance(port, int) or not 0 <= port <= 65535:
        raise InputError(f"bad port {port!r}", key="port", expected="an integer 0..65535 (0 = a free port)")
    return port


class EmbeddedBusProcess:
    """A running ``python -m hil.can.embedded``; stop it with ``.stop()`` or ``with``."""

    def __init__(self, popen: subprocess.Popen[bytes], stderr_file: object) -> None:
        self._popen = popen
        self._stderr = stderr_file
        #: ws://HOST:PORT/ as the process reported it ("" until it is ready)
        self.url = ""

    @property
    def spec(self) -> BusSpec:
        return BusSpec("remote", self.url)

    @property
    def pid(self) -> int:
        return self._popen.pid

    @property
    def returncode(self) -> int | None:
        return self._popen.poll()

    def stderr_text(self) -> str:
        return _read_all(self._stderr)

    def stop(self, timeout: float = 5.0) -> int:
        """SIGTERM to its PID, SIGKILL after ``timeout`` s, reap. Returns the exit code."""
        popen = self._popen
        if popen.poll() is None:
            popen.terminate()
            try:
                popen.wait(timeout)
            except subprocess.TimeoutExpired:
                popen.kill()
                try:
                    popen.wait(timeout)
                except subprocess.TimeoutExpired:  # stuck in the kernel even after SIGKILL: do not hang on it
                    logger.warning("embedded bus process %d did not end after SIGKILL", popen.pid)
        if popen.stdout is not None:
            popen.stdout.close()
        return popen.returncode

    def close(self) -> None:
        self.stop()
        self._stderr.close()

    def __enter__(self) -> EmbeddedBusProcess:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()


def _read_all(file: object) -> str:
    try:
        file.seek(0)
        return file.read().decode(errors="replace").strip()
    except (OSError, ValueError):
        return ""


def _read_line(popen: subprocess.Popen[bytes], deadline: float) -> bytes | None:
    """One line of the child's stdout; b"" if it closed stdout; None at the deadline."""
    fd = popen.stdout.fileno()
    buffer = b""
    while b"\n" not in buffer:
        left = deadline - time.monotonic()
        if left <= 0:
            return None
        ready, _, _ = select.select([fd], [], [], left)
        if ready:
            chunk = os.read(fd, 4096)
            if not chunk:
                return buffer
            buffer += chunk
    return buffer.split(b"\n", 1)[0]


def start_embedded_bus_process(host: str = DEFAULT_HOST, port: int = 0, timeout: float = 10.0,
                               rt_priority: int = 0) -> EmbeddedBusProcess:
    """Start the embedded bus in its own process and wait for it to listen (at SCHED_FIFO `rt_priority`
    where permitted, hil.rt; 0: normal scheduling).

    It runs in its own session, so a Ctrl-C at the terminal reaches the bench, which
    then stops it in order. Raises HilTimeout (with its stderr) if it is not ready in
    ``timeout`` s, BusError if it ends first (e.g. the port is in use).
    """
    check_port(port)
    root = str(Path(hil.__file__).resolve().parent.parent)  # so `-m hil.can.embedded` imports this very package
    env = dict(os.environ)
    env[PARENT_PID_ENV] = str(os.getpid())  # it ends when this process is gone, even if that was before it looked
    env["PYTHONPATH"] = os.pathsep.join(p for p in (root, env.get("PYTHONPATH")) if p)
    stderr_file = tempfile.TemporaryFile()
    command = [sys.executable, "-m", "hil.can.embedded", "--host", host, "--port", str(port)]
    if rt_priority > 0:
        command += ["--rt-priority", str(rt_priority)]
    popen = subprocess.Popen(command, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=stderr_file,
                             env=env, start_new_session=True)
    process = EmbeddedBusProcess(popen, stderr_file)
    try:
        line = _read_line(popen, time.monotonic() + timeout)
        if line is None:
            process.stop(timeout=1.0)
            raise HilTimeout(f"embedded bus process (pid {popen.pid}, {host}:{port}) did not report READY within "
                             f"{timeout:g} s; its stderr: {process.stderr_text() or '(empty)'}")
        text = line.decode(errors="replace").strip()
        if not text.startswith("READY "):
            code = process.stop(timeout=1.0)
            stderr = process.stderr_text() or "(empty)"
            raise BusError(f"embedded bus process for {host}:{port} ended (exit code {code}) before it was ready: "
                           f"{stderr}" + (f"; stdout: {text}" if text else ""))
    except BaseException:
        process.close()
        raise
    process.url = text.split(" ", 1)[1]
    return process


__all__ = ["DEFAULT_HOST", "EmbeddedBusProcess", "check_port", "start_embedded_bus_process"]
