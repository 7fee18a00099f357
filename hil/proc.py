"""Process plumbing shared by the bench's child processes (ECU, plant, embedded bus).

- `die_with_parent()`: on Linux, ask the kernel to send SIGTERM when the parent
  dies (prctl PR_SET_PDEATHSIG), so a SIGKILLed bench leaves nothing running.
  A bench that died before that (while the child was still importing) is caught
  too: the bench names itself in `HIL_PARENT_PID`, and a child whose parent is no
  longer that process exits at once. `parent_alive()` is the portable fallback the
  loops also poll (it compares with the same PID).
- `StopFlag`: SIGTERM/SIGINT set a flag the loop checks, so the loop ends at a
  cycle boundary and can still report its statistics.
- `report()`: the one JSON line a child prints on stdout when it stops (its
  loop statistics); the bench parses it into the log's events.
"""

from __future__ import annotations

import ctypes
import json
import os
import signal
import sys
from typing import Any

PR_SET_PDEATHSIG = 1
REPORT_PREFIX = "HIL-REPORT "
READY_PREFIX = "HIL-READY "
#: set by the bench for its children (hil.bench.children): the PID they must die with
PARENT_PID_ENV = "HIL_PARENT_PID"


def expected_parent() -> int:
    """The PID this process must die with: HIL_PARENT_PID if the bench set it, else the parent now."""
    text = os.environ.get(PARENT_PID_ENV, "")
    return int(text) if text.isdigit() and int(text) > 0 else os.getppid()


def die_with_parent() -> bool:
    """SIGTERM this process when its parent dies (Linux); True if armed.

    If the parent is already gone (it died before this call: the kernel would never send
    the signal), exit now with code 3 rather than run on with nobody to stop it.
    """
    armed = False
    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            armed = libc.prctl(PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0) == 0
        except (OSError, AttributeError):
            armed = False
    if os.getppid() != expected_parent():  # checked after arming: no window left between the two
        print(f"{os.path.basename(sys.argv[0])}: the bench (pid {expected_parent()}) is gone; exiting",
              file=sys.stderr, flush=True)
        raise SystemExit(3)
    return armed


class StopFlag:
    """Set by SIGTERM/SIGINT/SIGHUP (or the parent going away); the loop polls `.set`. SIGHUP: a closed
    terminal hangs up its whole process group, the bench's children with it; they stop as the bench does.
    An ignored SIGHUP stays ignored (`nohup hil run`: the bench keeps running, so must its children)."""

    def __init__(self) -> None:
        self.set = False
        self.signal: int | None = None
        self._ppid = expected_parent()
        hup = getattr(signal, "SIGHUP", None)
        for sig in (signal.SIGTERM, signal.SIGINT, hup):
            if sig is not None and not (sig == hup and signal.getsignal(sig) is signal.SIG_IGN):
                signal.signal(sig, self._handler)

    def _handler(self, signum: int, _frame: object) -> None:
        self.set = True
        self.signal = signum

    def parent_alive(self) -> bool:
        return os.getppid() == self._ppid

    def check_parent(self) -> bool:
        """Stop if the parent died (the fallback where PDEATHSIG is not available)."""
        if not self.parent_alive():
            self.set = True
        return self.set


def announce(kind: str, **fields: Any) -> None:
    """Tell the parent the process is up (one line on stdout); exit 3 if it no longer listens."""
    try:
        print(READY_PREFIX + json.dumps({"kind": kind, "pid": os.getpid(), **fields}), flush=True)
    except (BrokenPipeError, ValueError):
        _stdout_to_devnull()
        raise SystemExit(3) from None


def report(kind: str, **fields: Any) -> bool:
    """The child's closing statistics, one JSON line on stdout; False if nobody reads it any more.

    A bench that died closed the pipe: the line is dropped and stdout pointed at /dev/null, so
    the interpreter's own flush at exit does not fail with BrokenPipeError either.
    """
    line = REPORT_PREFIX + json.dumps({"kind": kind, "pid": os.getpid(), **fields}, default=float)
    try:
        print(line, flush=True)
    except (BrokenPipeError, ValueError):  # ValueError: stdout already closed
        _stdout_to_devnull()
        return False
    return True


def _stdout_to_devnull() -> None:
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (OSError, ValueError):
        pass


def parse_report_lines(text: str) -> list[dict[str, Any]]:
    out = []
    for line in text.splitlines():
        if line.startswith(REPORT_PREFIX):
            try:
                out.append(json.loads(line[len(REPORT_PREFIX):]))
            except json.JSONDecodeError:
                continue
    return out
