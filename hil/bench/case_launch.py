"""How a suite starts its cases: a launcher turns one case's `hil run` arguments into a running case.

The suite's loop (hil.bench.suite.SuiteRun) only polls, signals and reaps what a launcher gives
it, so where a case runs is the launcher's business: `LocalLauncher` starts `hil run` as a
subprocess in its own process group, and other executors (a warm fork server, a cluster) offer
the same two calls. Each running case ends with its log, stdout and stderr at the paths the suite
gave it, wherever it ran.

Launchers are registered by executor name in `LAUNCHERS` (`hil suite --executor NAME`).
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol


@dataclass(frozen=True)
class CaseFiles:
    """Where a case's results must end up on this machine."""

    log: Path
    stdout: Path
    stderr: Path

    def clear(self) -> None:
        """No file of an earlier run of the case is taken for this one's."""
        for stale in (self.log, self.stdout, self.stderr):
            with contextlib.suppress(FileNotFoundError):
                stale.unlink()


def hil_run_argv(run_args: Sequence[str], files: CaseFiles) -> list[str]:
    """The command line of one case on this machine: `hil run RUN_ARGS --log LOG --out DIR`.

    run_args: the profile first, then the case's flags (the bus flags last: --bus-kwargs takes several values).
    """
    head = [sys.executable, "-m", "hil.cli.main", "run", run_args[0], "--log", str(files.log), "--out",
            str(files.log.parent)]
    return head + list(run_args[1:])


class RunningCase:
    """One case under way: the suite's deadline bookkeeping; subclasses say how it is watched and stopped."""

    def __init__(self, case: Any, files: CaseFiles, timeout: float, slot: int = 0):
        self.case, self.files = case, files
        self.log, self.stderr_path = files.log, files.stderr
        self.started = time.monotonic()
        self.deadline = self.started + timeout
        self.timeout = timeout
        self.timed_out = False
        self.stage = 0  # signals sent so far at the deadline: 1 SIGINT, 2 SIGTERM, 3 SIGKILL
        self.interrupted = False
        self.slot = slot  # its job number (hil.affinity: which CPU its lockstep chain gets)
        self.bus: Any = None  # an embedded bus the suite hosts for this case, closed when it is reaped

    def exited(self) -> bool:
        raise NotImplementedError

    def signal_group(self, sig: int) -> None:
        """SIGINT: finish the log as ABORTED; SIGTERM/SIGKILL: stop now."""
        raise NotImplementedError

    def wait_code(self) -> int | None:
        """Its exit code once it has exited (None: it could not be made to end)."""
        raise NotImplementedError

    @property
    def abandoned(self) -> bool:
        """Stopped as hard as it can be and still not gone a while later: stop waiting for it."""
        return self.stage > 4

    def reap(self) -> int | None:
        rc = self.wait_code()
        if self.bus is not None:
            with contextlib.suppress(Exception):
                self.bus.close()
        return rc


class Launcher(Protocol):
    def start(self, case: Any, run_args: Sequence[str], files: CaseFiles, timeout: float,
              slot: int = 0) -> RunningCase: ...

    def close(self) -> None: ...


def _interrupt_when_parent_dies() -> None:
    """In the child before exec (Linux): SIGINT when the suite dies, so a killed suite leaves no run behind
    (the run finishes its log as ABORTED). Its own session keeps the terminal's Ctrl-C away from it."""
    import ctypes  # (Linux only, before exec)

    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGINT, 0, 0, 0)  # PR_SET_PDEATHSIG


class PopenCase(RunningCase):
    """One case's `hil run` subprocess, in its own process group (pgid = its pid)."""

    def __init__(self, case: Any, files: CaseFiles, timeout: float, slot: int, proc: subprocess.Popen):
        super().__init__(case, files, timeout, slot)
        self.proc = proc

    def exited(self) -> bool:
        """Has the leader exited? Not reaped yet, so the pgid stays ours while we clean up the group."""
        if hasattr(os, "waitid"):
            try:
                return os.waitid(os.P_PID, self.proc.pid, os.WEXITED | os.WNOHANG | os.WNOWAIT) is not None
            except ChildProcessError:  # reaped already
                return True
        return self.proc.poll() is not None

    def signal_group(self, sig: int) -> None:
        """Send sig to this case's process group: only ever the group of a process we started and not yet reaped."""
        if self.proc.returncode is not None:
            return
        try:
            if hasattr(os, "killpg"):
                os.killpg(self.proc.pid, sig)
            else:  # pragma: no cover  (no process groups: the leader alone)
                self.proc.send_signal(sig)
        except (ProcessLookupError, PermissionError):
            pass

    def wait_code(self) -> int | None:
        self.signal_group(signal.SIGKILL)  # anything the case left behind in its group (the leader is a zombie)
        try:
            return self.proc.wait(10.0)
        except subprocess.TimeoutExpired:
            return None


def case_env() -> dict[str, str]:
    """The environment of a case's `hil run`: unbuffered output, a table as wide as a log file holds."""
    return dict(os.environ, PYTHONUNBUFFERED="1", COLUMNS="120")


class LocalLauncher:
    """`hil run` as a new interpreter per case on this machine (`--executor cold`, `--jobs N` at a time)."""

    def idle(self, timeout: float) -> None:
        """A short nap between the suite's looks at its cases (a case's end is a process exit: polled)."""
        time.sleep(min(timeout, 0.01))

    def start(self, case: Any, run_args: Sequence[str], files: CaseFiles, timeout: float,
              slot: int = 0) -> RunningCase:
        files.clear()
        with open(files.stdout, "wb") as out, open(files.stderr, "wb") as err:
            proc = subprocess.Popen(hil_run_argv(run_args, files), stdin=subprocess.DEVNULL, stdout=out,
                                    stderr=err, env=case_env(), start_new_session=True,
                                    preexec_fn=_interrupt_when_parent_dies if sys.platform.startswith("linux")
                                    else None)
        return PopenCase(case, files, timeout, slot, proc)

    def close(self) -> None:
        return None


#: executor name -> a factory of its launcher from the suite's options (hil suite --executor); "local", the
#: warm default, is hil.bench.warm_launch's
LAUNCHERS: dict[str, Callable[[Any], Launcher]] = {"cold": lambda opts: LocalLauncher()}

__all__ = ["CaseFiles", "LAUNCHERS", "Launcher", "LocalLauncher", "PopenCase", "RunningCase", "case_env",
           "hil_run_argv"]
