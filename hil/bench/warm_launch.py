"""Warm starts for a suite's local cases: a fork server (`python -m hil.cli.fork_server`) runs each `hil run`.

A case's own start-up is mostly imports (~0.5 s of a 1.6 s lockstep case here); the server pays
them once per suite and forks a fresh process per case, so each case still starts from the same
state, nothing of another case in it (the server never runs a case itself). To the suite a
forked case is a process group like a subprocess's: `ForkedCase` polls, signals and reaps it the
same way, the reaping done by the server (its parent) when the suite says so.

`--executor cold` keeps a new interpreter per case (hil.bench.case_launch.LocalLauncher).
"""

from __future__ import annotations

import json
import os
import select
import signal
import subprocess
import sys
import time
from collections.abc import Sequence
from typing import Any

from hil.bench.case_launch import LAUNCHERS, CaseFiles, LocalLauncher, RunningCase, case_env
from hil.errors import HilTimeout, ProcessDied

#: how long the server may take to import the bench before the suite gives up on it
READY_TIMEOUT = 60.0


class ForkServer:
    """The suite's side of one fork server: start it, ask it to run and reap cases, hear what ended."""

    def __init__(self) -> None:
        self.proc = subprocess.Popen([sys.executable, "-m", "hil.cli.fork_server"], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, env=case_env(),
                                     start_new_session=True)
        self._buf = b""
        self.exited: set[int] = set()
        self._replies: list[dict[str, Any]] = []
        self._next_id = 0
        self._ready = False  # it imports while the suite checks its cases; waited for at the first case

    def _wait_ready(self) -> None:
        if not self._ready:
            self._wait_for("ready", READY_TIMEOUT)
            self._ready = True

    def _read(self, timeout: float) -> None:
        fd = self.proc.stdout.fileno()
        ready, _, _ = select.select([fd], [], [], timeout)
        if not ready:
            return
        chunk = os.read(fd, 65536)
        if not chunk:
            raise ProcessDied(f"the suite's fork server (pid {self.proc.pid}) exited with {self.proc.poll()}")
        self._buf += chunk
        while b"\n" in self._buf:
            line, self._buf = self._buf.split(b"\n", 1)
            msg = json.loads(line)
            if "exited" in msg:
                self.exited.add(int(msg["exited"]))
            else:
                self._replies.append(msg)

    def _wait_for(self, key: str, timeout: float, value: Any = None) -> dict[str, Any]:
        deadline = time.monotonic() + timeout
        while True:
            for i, msg in enumerate(self._replies):
                if key in msg and (value is None or msg[key] == value):
                    return self._replies.pop(i)
            left = deadline - time.monotonic()
            if left <= 0:
                raise HilTimeout(f"the suite's fork server (pid {self.proc.pid}) did not answer {key!r} within "
                                 f"{timeout:g} s")
            self._read(min(left, 0.05))

    def _send(self, obj: dict[str, Any]) -> None:
        self.proc.stdin.write((json.dumps(obj) + "\n").encode())
        self.proc.stdin.flush()

    def run(self, argv: Sequence[str], files: CaseFiles) -> int:
        """Fork a case; its pid (its process group)."""
        self._wait_ready()
        self._next_id += 1
        self._send({"op": "run", "id": self._next_id, "argv": list(argv), "stdout": str(files.stdout),
                    "stderr": str(files.stderr), "env": case_env(), "cwd": os.getcwd()})
        reply = self._wait_for("started", 10.0, self._next_id)
        return int(reply["pid"])

    def poll(self, timeout: float = 0.0) -> None:
        """Take in what the server said, waiting up to timeout for it to say something."""
        self._read(timeout)

    def reap(self, pid: int) -> int | None:
        self._send({"op": "reap", "pid": pid})
        rc = self._wait_for("reaped", 15.0, pid)["rc"]
        self.exited.discard(pid)
        return rc

    def close(self) -> None:
        """Close its stdin: it interrupts any case still running, reaps them and exits."""
        if self.proc.poll() is None:
            try:
                self.proc.stdin.close()
                self.proc.wait(30.0)
            except (OSError, subprocess.TimeoutExpired):
                self.proc.kill()
                self.proc.wait(5.0)


class ForkedCase(RunningCase):
    """A case forked by the fork server, in its own process group (pgid = its pid)."""

    def __init__(self, case: Any, files: CaseFiles, timeout: float, slot: int, server: ForkServer, pid: int):
        super().__init__(case, files, timeout, slot)
        self.server, self.pid = server, pid
        self._reaped = False

    def exited(self) -> bool:
        self.server.poll()
        return self.pid in self.server.exited

    def signal_group(self, sig: int) -> None:
        """Only ever the group of a case the server forked and has not reaped (so the pgid is still its)."""
        if self._reaped:
            return
        try:
            os.killpg(self.pid, sig)
        except (ProcessLookupError, PermissionError):
            pass

    def wait_code(self) -> int | None:
        self.signal_group(signal.SIGKILL)  # anything the case left behind in its group
        self._reaped = True
        return self.server.reap(self.pid)


class WarmLauncher:
    """Cases forked from one fork server per suite (where the OS can fork; else a new interpreter per case)."""

    def __init__(self) -> None:
        self._cold = LocalLauncher() if not hasattr(os, "fork") else None
        self._server: ForkServer | None = ForkServer() if self._cold is None else None

    def start(self, case: Any, run_args: Sequence[str], files: CaseFiles, timeout: float,
              slot: int = 0) -> RunningCase:
        if self._cold is not None:
            return self._cold.start(case, run_args, files, timeout, slot)
        files.clear()
        if self._server is None:  # (closed, then started again)
            self._server = ForkServer()
        argv = ["run", run_args[0], "--log", str(files.log), "--out", str(files.log.parent), *run_args[1:]]
        return ForkedCase(case, files, timeout, slot, self._server, self._server.run(argv, files))

    def idle(self, timeout: float) -> None:
        """Until the server says something (a case ended) or timeout: the suite's loop wakes when there is news."""
        if self._server is not None:
            self._server.poll(timeout)
        else:
            time.sleep(timeout)

    def close(self) -> None:
        if self._server is not None:
            self._server.close()
            self._server = None


LAUNCHERS["local"] = lambda opts: WarmLauncher()

__all__ = ["ForkServer", "ForkedCase", "WarmLauncher"]
