"""Where the bench's processes run: the lockstep chain on one CPU, the bench's logger beside it.

A lockstep tick is a relay: plant -> embedded bus -> ECU -> embedded bus -> plant, each
waiting for the one before. Waking a process that sleeps on another CPU costs 55-70 us
on the 2-vCPU VMs this bench is tested on, and 20-40 us of the sender's CPU time
(a socket round trip between two processes: 110-150 us across CPUs, 5-9 us on one;
docs/design-notes.md, "Lockstep speed"). Four such wake-ups per tick were most of
it. So in lockstep the plant, the ECU and the embedded bus share one CPU (the relay
never waits for a wake-up across CPUs) and the bench's logger thread, which only
reads what they send, runs on the others and drains the bus on a timer instead of
being woken for every frame.

Linux only (``os.sched_setaffinity``); elsewhere, or with one CPU, nothing is placed.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

from hil.errors import InputError


@dataclass(frozen=True)
class Placement:
    chain: frozenset[int]  # the plant, the ECU and the embedded bus
    bench: frozenset[int]  # the bench's logger thread (the chain's CPU where there is no other)

    def describe(self) -> str:
        return f"plant, ECU and embedded bus on CPU {_cpus(self.chain)}, the bench's logger on CPU {_cpus(self.bench)}"


def _cpus(cpus: frozenset[int]) -> str:
    return ",".join(str(c) for c in sorted(cpus))


def allowed_cpus() -> list[int]:
    """The CPUs this process may run on, in order ([] where the OS does not say)."""
    try:
        return sorted(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return []


def parse_chain_cpu(text: str) -> int | None:
    """``--chain-cpu``: ``auto`` (None), ``off`` (-1) or a CPU number this process may use."""
    if text == "auto":
        return None
    if text == "off":
        return -1
    allowed = allowed_cpus()
    try:
        cpu = int(text)
    except ValueError:
        cpu = -2
    if cpu < 0 or (allowed and cpu not in allowed):
        raise InputError(f"bad --chain-cpu {text!r}", key="--chain-cpu",
                         expected=f"auto, off, or one of the CPUs this process may use: {allowed or 'any'}")
    return cpu


def plan(chain_cpu: int | None = None, slot: int = 0) -> Placement | None:
    """The placement of a lockstep run; None: leave it to the OS.

    ``chain_cpu`` None picks one by ``slot`` (a suite's job number), from the last CPU
    down, so that jobs running side by side get chains on different CPUs; -1 is off.
    """
    allowed = allowed_cpus()
    if chain_cpu == -1 or not hasattr(os, "sched_setaffinity") or (chain_cpu is None and len(allowed) < 2):
        return None
    cpu = chain_cpu if chain_cpu is not None else allowed[-1 - slot % len(allowed)]
    rest = frozenset(c for c in allowed if c != cpu) or frozenset({cpu})
    return Placement(chain=frozenset({cpu}), bench=rest)


def place_process(pid: int, cpus: frozenset[int]) -> bool:
    """Move every thread of process ``pid`` onto ``cpus``; threads it starts later inherit it.

    False where it could not (the process is gone, or the OS refused): placement is an
    optimisation, never a reason for a run to fail.
    """
    try:
        tids = [int(t) for t in os.listdir(f"/proc/{pid}/task")]
    except (OSError, ValueError):
        tids = [pid]
    ok = False
    for tid in tids:
        try:
            os.sched_setaffinity(tid, cpus)
            ok = True
        except OSError:
            pass
    return ok


def place_this_thread(cpus: frozenset[int]) -> bool:
    """Move the calling thread (only) onto ``cpus``; False where the OS refused."""
    try:
        os.sched_setaffinity(0, cpus)  # on Linux, 0 is the calling thread, not the whole process
        return True
    except (AttributeError, OSError):
        return False


__all__ = ["Placement", "allowed_cpus", "parse_chain_cpu", "place_process", "place_this_thread", "plan"]
