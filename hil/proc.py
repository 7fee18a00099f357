"""Process plumbing shared by the bench's child processes (ECU, plant, embedded bus).

- `die_with_parent()`: on Linux, ask the kernel to send SIGTERM when the parent
  dies (prctl PR_SET_PDEATHSIG), so a SIGKILLed bench leaves nothing running.
  `parent_alive()` is the portable fallback the loops also poll.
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


def die_with_parent() -> bool:
    """SIGTERM this process when its parent dies (Linux); True if armed."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        if libc.prctl(PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0) != 0:
            return False
    except (OSError, AttributeError):
        return False
    return True


class StopFlag:
    """Set by SIGTERM/SIGINT (or the parent going away); the loop polls `.set`."""

    def __init__(self) -> None:
        self.set = False
        self.signal: int | None = None
        self._ppid = os.getppid()
        for sig in (signal.SIGTERM, signal.SIGINT):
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
    """Tell the parent the process is up (one line on stdout)."""
    print(READY_PREFIX + json.dumps({"kind": kind, "pid": os.getpid(), **fields}), flush=True)


def report(kind: str, **fields: Any) -> None:
    """The child's closing statistics, one JSON line on stdout."""
    print(REPORT_PREFIX + json.dumps({"kind": kind, "pid": os.getpid(), **fields}, default=float), flush=True)


def parse_report_lines(text: str) -> list[dict[str, Any]]:
    out = []
    for line in text.splitlines():
        if line.startswith(REPORT_PREFIX):
            try:
                out.append(json.loads(line[len(REPORT_PREFIX):]))
            except json.JSONDecodeError:
                continue
    return out


def raise_priority(fifo_priority: int) -> str:
    """Ask for real-time scheduling (SCHED_FIFO at `fifo_priority`) for this process's loop.

    Where that is not permitted (no CAP_SYS_NICE, not Linux) fall back to a lower nice
    value, and to nothing; returns what it got, for the process's report.
    """
    if fifo_priority <= 0:
        return "default"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(fifo_priority))
        return f"SCHED_FIFO {fifo_priority}"
    except (AttributeError, PermissionError, OSError):
        pass
    try:
        os.nice(-10)
        return "nice -10"
    except (AttributeError, PermissionError, OSError):
        return "default"
