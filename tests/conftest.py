"""Shared fixtures."""

from __future__ import annotations

import contextlib
import json
import os
import signal
from pathlib import Path

import can
import pytest
from hilrun import RETRIED

# A session started where SIGINT is ignored (a background job of a non-interactive shell, as a
# CI runner may start it) passes SIG_IGN on to every process the tests start, and the tests of
# Ctrl-C would send a signal nobody hears: the session, and so its children, get the default.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)


def _child_pids() -> set[int]:
    """PIDs whose parent is this process (Linux /proc; empty elsewhere)."""
    me, pids = os.getpid(), set()
    with contextlib.suppress(OSError):
        for name in os.listdir("/proc"):
            if name.isdigit():
                with contextlib.suppress(OSError, IndexError, ValueError):
                    with open(f"/proc/{name}/stat") as f:
                        if int(f.read().rsplit(")", 1)[1].split()[1]) == me:
                            pids.add(int(name))
    return pids


@pytest.fixture(autouse=True)
def no_leaked_buses_or_processes():
    """Fail a test that leaves a python-can bus open or a child process (running or unreaped) behind.

    What it finds it cleans up (shuts the bus down; kills that child by its PID and reaps it),
    so one leaking test does not break the next.
    """
    opened: list[can.BusABC] = []
    original_init = can.BusABC.__init__

    def tracking_init(self, *args, **kwargs):
        original_init(self, *args, **kwargs)
        opened.append(self)

    before = _child_pids()
    can.BusABC.__init__ = tracking_init
    try:
        yield
    finally:
        can.BusABC.__init__ = original_init
    leaked_buses = [bus for bus in opened if not bus._is_shutdown]
    for bus in leaked_buses:
        with contextlib.suppress(Exception):
            bus.shutdown()
    leaked_pids = sorted(_child_pids() - before)
    for pid in leaked_pids:
        with contextlib.suppress(OSError):
            os.kill(pid, signal.SIGKILL)
        with contextlib.suppress(ChildProcessError):
            os.waitpid(pid, 0)
    problems = [f"bus left open: {type(bus).__name__} {bus.channel_info}" for bus in leaked_buses]
    problems += [f"child process left behind: pid {pid}" for pid in leaked_pids]
    if problems:
        pytest.fail("; ".join(problems), pytrace=False)


def pytest_terminal_summary(terminalreporter, exitstatus, config):
    """Say how many runs were made once more after the bench lost real time, and in which tests.

    Also written as JSON (to $HIL_RETRIES_FILE, default .pytest_cache/hil-retries.json) for CI.
    """
    tests = sorted({test for test, _ in RETRIED})
    terminalreporter.write_line(f"{len(RETRIED)} runs retried after the bench lost real time"
                                + (f": {', '.join(tests)}" if tests else ""))
    for test, why in RETRIED:
        terminalreporter.write_line(f"  {test}: {why}")
    path = Path(os.environ.get("HIL_RETRIES_FILE") or config.rootpath / ".pytest_cache" / "hil-retries.json")
    with contextlib.suppress(OSError):
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps({"retried": len(RETRIED), "tests": tests,
                                    "runs": [{"test": t, "why": w} for t, w in RETRIED]}, indent=1) + "\n")
