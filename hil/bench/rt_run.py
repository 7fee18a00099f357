"""A real-time run's scheduling (hil.rt) as the bench applies and records it: its own, and what each process got.

The bench's main thread (its requests) takes SCHED_FIFO with SCHED_RESET_ON_FORK, so the processes it
starts and the threads it starts (progress bar, floods, rest bus) begin at normal priority; its logger
thread takes the same priority itself. Afterwards the calling thread gets its scheduling back and its
memory unlocked: the bench may run inside a user's pytest or a suite.
"""

from __future__ import annotations

import contextlib
import os
import threading
from collections.abc import Iterator

from hil import rt
from hil.bench.endpoints import Endpoint

#: what the log's `rt` metadata record says of a process the bench did not start
EXTERNAL = "external (not the bench's to schedule)"


@contextlib.contextmanager
def bench_scheduling(priority: int | None) -> Iterator[str]:
    """The calling thread at SCHED_FIFO `priority` (None: left alone) for the block; yields what it got."""
    if not priority:
        yield "SCHED_OTHER"
        return
    try:
        before = os.sched_getscheduler(0), os.sched_getparam(0)
    except (AttributeError, OSError):
        before = None
    granted, got = rt.enter(priority, reset_on_fork=True)
    try:
        yield ", ".join(got)
    finally:
        if granted:
            rt.WATCHDOG.forget(threading.get_native_id())
            rt.unlock_memory()
            if before is not None:
                with contextlib.suppress(OSError):
                    os.sched_setscheduler(0, before[0], before[1])


def endpoint_got(ep: Endpoint) -> str:
    """What a child said it got in its HIL-READY line (hil.endpoint_main), else read from outside."""
    child = getattr(ep, "child", None)
    if child is None:
        return EXTERNAL if ep.pid is None else rt.describe_pid(ep.pid)
    return str(child.ready_info.get("rt") or rt.describe_pid(ep.pid))


def rt_record(plant: Endpoint, ecu: Endpoint, bench: str, bus_pid: int | None,
              bus_priority: int | None) -> dict[str, str]:
    """The log's `rt` metadata record: plant, ecu, bench, bus -> what each got, in words."""
    out = {"plant": endpoint_got(plant), "ecu": endpoint_got(ecu), "bench": bench}
    bus = rt.describe_pid(bus_pid) if bus_pid is not None else "not the bench's (a bus given)"
    if bus_priority and bus.startswith("SCHED_OTHER"):  # it asked, and was refused (its stderr says so too)
        bus = f"SCHED_OTHER (SCHED_FIFO {bus_priority} not permitted)"
    out["bus"] = bus
    return out


def fallbacks(record: dict[str, str]) -> list[str]:
    """The processes that asked for real time and did not get all of it: a line each, for the console."""
    return [f"{name}: {got}" for name, got in record.items() if got.startswith("SCHED_OTHER (") or "failed" in got]


def summary(record: dict[str, str]) -> str:
    """One line for the run's printout: the class and priority of each process."""
    return ", ".join(f"{name} {got.split(',')[0]}" for name, got in record.items())


__all__ = ["EXTERNAL", "bench_scheduling", "endpoint_got", "fallbacks", "rt_record", "summary"]
