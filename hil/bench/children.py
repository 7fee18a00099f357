"""Child processes of the bench (virtual ECU, plant emulator): start, watch, stop, reap.

Each child is started by module name (`python -m ecu_sim`, `python -m hil.plant`),
exactly as any other ECU program would be; it prints one HIL-READY line when it
is on the bus and one HIL-REPORT line with its statistics when it stops. A reader
thread collects its stdout; stderr goes to a temporary file so a crash's message
can be shown. Stopping is by the child's own PID: SIGTERM, then SIGKILL after a
grace period; the child is always reaped, and every wait is bounded.

The child learns the bench's PID from `HIL_PARENT_PID` (hil.proc.die_with_parent): a
bench that dies while the child is still starting is noticed too, not only one that
dies later (PR_SET_PDEATHSIG).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Sequence

from hil import rt
from hil.errors import EXIT_USAGE, HilTimeout, InputError, ProcessDied
from hil.proc import PARENT_PID_ENV, READY_PREFIX, parse_report_lines


class ChildProcess:
    def __init__(self, name: str, module: str, args: Sequence[str]):
        self.name = name
        self.argv = [sys.executable, "-m", module, *args]
        self.proc: subprocess.Popen[str] | None = None
        self._stdout: list[str] = []
        self._ready = threading.Event()
        self.ready_info: dict = {}
        self._stderr = tempfile.TemporaryFile(mode="w+t")
        self._reader: threading.Thread | None = None
        self.started_at: float | None = None
        self.exited_at: float | None = None
        self.stopping = False

    @property
    def pid(self) -> int | None:
        return self.proc.pid if self.proc else None

    def start(self) -> None:
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        env[PARENT_PID_ENV] = str(os.getpid())
        self.proc = subprocess.Popen(self.argv, stdout=subprocess.PIPE, stderr=self._stderr, text=True,
                                     stdin=subprocess.DEVNULL, env=env, start_new_session=False)
        self.started_at = time.time()
        self._reader = threading.Thread(target=self._read, name=f"{self.name}-stdout", daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc is not None and self.proc.stdout is not None
        for line in self.proc.stdout:
            self._stdout.append(line)
            if line.startswith(READY_PREFIX):
                try:
                    self.ready_info = json.loads(line[len(READY_PREFIX):])
                except json.JSONDecodeError:
                    pass
                self._ready.set()

    def wait_ready(self, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self._ready.wait(0.05):
                return
            if self.poll() is not None:
                if self.proc.returncode == EXIT_USAGE:  # the program refused its input: the user's to fix
                    raise InputError(f"{self.name} (python -m {self.argv[2]}) refused its input: "
                                     f"{self.stderr_tail()}")
                raise ProcessDied(f"{self.name} (pid {self.pid}) exited with code {self.proc.returncode} "
                                  f"before it was ready: {self.stderr_tail()}")
        raise HilTimeout(f"{self.name} (pid {self.pid}) was not ready within {timeout:g} s: {self.stderr_tail()}")

    def poll(self) -> int | None:
        if self.proc is None:
            return None
        rc = self.proc.poll()
        if rc is not None and self.exited_at is None:
            self.exited_at = time.time()
        return rc

    def stderr_tail(self, n: int = 600) -> str:
        self._stderr.flush()
        self._stderr.seek(0)
        text = self._stderr.read().strip()
        return (text[-n:] if text else "(no output on stderr)")

    def stop(self, grace: float = 3.0) -> int | None:
        """SIGTERM by PID, SIGKILL after `grace`; reaps. Returns the exit code.

        None only for a child that outlives even SIGKILL for `grace` seconds (stuck in the
        kernel): it is left to be reaped when it ends, and the bench goes on.
        """
        if self.proc is None:
            return None
        self.stopping = True
        if self.proc.poll() is None:
            try:
                self.proc.terminate()
                self.proc.wait(grace)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                try:
                    self.proc.wait(grace)
                except subprocess.TimeoutExpired:
                    return None
        rc = self.proc.returncode
        if self._reader is not None:
            self._reader.join(2.0)
        if self.exited_at is None:
            self.exited_at = time.time()
        return rc

    #: the signals the bench may send a child on its own (fault injection): kill, stall, resume
    INJECTABLE = (signal.SIGKILL, signal.SIGSTOP, signal.SIGCONT)

    def send_signal(self, sig: int) -> float | None:
        """Send SIGKILL, SIGSTOP or SIGCONT to this child by its PID; the time it was sent (None if it had exited)."""
        if sig not in self.INJECTABLE:
            raise ValueError(f"not an injectable signal: {sig!r}")
        if self.proc is None or self.proc.poll() is not None:
            return None
        if sig == signal.SIGKILL:  # its teardown at normal scheduling: not above the ECU (hil.rt.demote_process)
            rt.demote_process(self.proc.pid)
        t = time.time()
        try:
            os.kill(self.proc.pid, sig)
        except ProcessLookupError:
            return None
        return t

    def report(self) -> dict:
        reports = parse_report_lines("".join(self._stdout))
        return reports[-1] if reports else {}

    def close(self) -> None:
        self.stop()
        self._stderr.close()
        if self.proc is not None and self.proc.stdout is not None and (
                self._reader is None or not self._reader.is_alive()):
            self.proc.stdout.close()
