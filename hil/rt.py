"""Real-time scheduling of a real-time run's processes: their SCHED_FIFO priorities, memory locked, gc held.

`hil run --rt auto` (the default) asks for SCHED_FIFO where the process may (root, CAP_SYS_NICE, or
a non-zero RLIMIT_RTPRIO, whose value is then the ceiling); `--rt off` and lockstep runs keep normal
scheduling. The order, highest first (docs/design-notes.md, "Real-time scheduling"):

- the embedded bus (81): the wire between the others. It stamps every frame as it forwards it, so
  its wake-up latency is in every figure the log gives; its work per frame is short and bounded.
- the plant (80): the physics clock; a late wake-up of its is a late sensor frame for the ECU.
- the ECU (79): woken by the plant's sensor frame, it runs when the plant has sent it.
- the bench (70): its requests (every 10 ms, the ECU times them out in tens of ms) and its logger,
  which only drains the bus: it may wait for the others.

A process that got SCHED_FIFO also locks its memory (mlockall: no page fault in the loop) and keeps
the garbage collector out of its loop (`LoopGc`). Nothing here is fatal: a refusal falls back to
normal scheduling and says so.
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import gc
import os
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass

from hil.errors import InputError

try:
    import resource
except ImportError:  # not Unix: no RLIMIT_RTPRIO, and no SCHED_FIFO either
    resource = None  # type: ignore[assignment]

#: `--rt` values
AUTO, OFF = "auto", "off"
MODES = (AUTO, OFF)
#: SCHED_FIFO priority of each process of a real-time run (where the ceiling allows all of them)
PRIORITY = {"bus": 81, "plant": 80, "ecu": 79, "bench": 70}
#: the highest of them: a lower ceiling moves them all down by the difference (order kept, floor 1)
TOP = max(PRIORITY.values())
#: mlockall flags (linux/mman.h)
MCL_CURRENT, MCL_FUTURE, MCL_ONFAULT = 1, 2, 4
#: CAP_SYS_NICE's bit in /proc/self/status CapEff
CAP_SYS_NICE = 23
#: the loop's young collections: at most one every GC_EVERY cycles, only with GC_SLACK s left to the deadline
GC_EVERY = 100
GC_SLACK = 0.3e-3


def parse_mode(text: str) -> str:
    """`--rt`: auto or off; anything else is bad input."""
    if text not in MODES:
        raise InputError(f"bad --rt {text!r}", key="--rt", expected=" or ".join(MODES))
    return text


def _cap_sys_nice() -> bool:
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("CapEff:"):
                    return bool(int(line.split()[1], 16) >> CAP_SYS_NICE & 1)
    except (OSError, ValueError):
        pass
    return False


def ceiling() -> int:
    """The highest SCHED_FIFO priority this process may take: 99 with CAP_SYS_NICE, else RLIMIT_RTPRIO (0: none)."""
    if not hasattr(os, "sched_setscheduler"):
        return 0
    if _cap_sys_nice():
        return os.sched_get_priority_max(os.SCHED_FIFO)
    try:
        soft, _hard = resource.getrlimit(resource.RLIMIT_RTPRIO)
    except (AttributeError, OSError):
        return 0
    return 99 if soft == resource.RLIM_INFINITY else int(soft)


def plan(mode: str, lockstep: bool) -> dict[str, int] | None:
    """role -> the SCHED_FIFO priority each process asks for; None: normal scheduling (off, or lockstep).

    Below a ceiling of RLIMIT_RTPRIO all move down together; with no ceiling at all (0) they are asked
    for all the same: the OS's refusal (PermissionError) is the answer each process reports.
    """
    if mode == OFF or lockstep:
        return None
    top = ceiling()
    shift = TOP - top if 0 < top < TOP else 0
    return {role: max(1, prio - shift) for role, prio in PRIORITY.items()}


def priority(plan_: dict[str, int] | None, role: str) -> int:
    """The SCHED_FIFO priority `plan()` gives `role`; 0 (normal scheduling) without a plan."""
    return plan_[role] if plan_ else 0


def _libc() -> ctypes.CDLL | None:
    try:
        return ctypes.CDLL(None, use_errno=True)
    except OSError:
        return None


def lock_memory() -> str:
    """mlockall(MCL_CURRENT | MCL_FUTURE | MCL_ONFAULT): "mlockall", or why not.

    MCL_ONFAULT locks each page as it is first touched instead of faulting in every mapping at once: a
    plant process stays at its 46 MB resident instead of 156 MB (every page of numpy's and the others'
    libraries, every thread stack's 8 MB), and the loop's pages, touched in its first cycles, stay in.
    A kernel without it (before 4.4) gets the two flags alone.
    """
    libc = _libc()
    if libc is None or not hasattr(libc, "mlockall"):
        return "no mlockall"
    if libc.mlockall(MCL_CURRENT | MCL_FUTURE | MCL_ONFAULT) == 0:
        return "mlockall"
    if ctypes.get_errno() == errno.EINVAL and libc.mlockall(MCL_CURRENT | MCL_FUTURE) == 0:
        return "mlockall"
    return f"mlockall failed ({os.strerror(ctypes.get_errno())})"


def unlock_memory() -> None:
    libc = _libc()
    if libc is not None and hasattr(libc, "munlockall"):
        libc.munlockall()


def set_fifo(priority: int, *, reset_on_fork: bool = False) -> str | None:
    """SCHED_FIFO `priority` for the calling thread (threads it starts later inherit it, unless reset_on_fork:
    then neither they nor processes it starts do); None if done, else why not. The thread is watched from
    then on (`WATCHDOG`): one that stops sleeping goes back to normal scheduling."""
    policy = os.SCHED_FIFO | (os.SCHED_RESET_ON_FORK if reset_on_fork else 0)
    try:
        os.sched_setscheduler(0, policy, os.sched_param(priority))
    except PermissionError:
        return "not permitted"
    except (AttributeError, OSError) as exc:
        return f"{type(exc).__name__}: {exc}"
    WATCHDOG.watch(threading.get_native_id())
    return None


class FifoWatchdog:
    """A SCHED_FIFO thread that stops sleeping is put back to normal scheduling: never a starved machine.

    A real-time loop sleeps most of each period; one that cannot keep up (a machine too slow for the
    period: seen under qemu's emulation, where the plant's cycle outgrew 1 ms and, with the bench's logger,
    kept both CPUs from the ECU, which never finished starting) would run without end at a priority
    above everything else, Linux's RT throttling its only limit. A thread of this process, above every
    priority of the run, reads each watched thread's CPU time every WINDOW s; one that used more than
    SHARE of a CPU in that window is set to SCHED_OTHER, and `demoted` says which and when.
    """

    WINDOW = 0.5
    SHARE = 0.9

    def __init__(self) -> None:
        self._ticks: dict[int, int] = {}
        self.demoted: list[str] = []
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._hz = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100

    def watch(self, tid: int) -> None:
        if not os.path.exists(f"/proc/self/task/{tid}/stat"):
            return  # (Linux only: elsewhere nothing is watched)
        with self._lock:
            self._ticks[tid] = _cpu_ticks(tid)
            if self._thread is None or not self._thread.is_alive():
                self._thread = threading.Thread(target=self._run, name="hil-rt-watchdog", daemon=True)
                self._thread.start()

    def forget(self, tid: int) -> None:
        with self._lock:
            self._ticks.pop(tid, None)

    def _run(self) -> None:
        with contextlib.suppress(OSError, AttributeError):  # above the run's priorities, where it may
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(min(TOP + 1, 99)))
        while True:
            time.sleep(self.WINDOW)
            with self._lock:
                for tid, before in list(self._ticks.items()):
                    now = _cpu_ticks(tid)
                    if now < 0:  # the thread has ended
                        del self._ticks[tid]
                    elif (now - before) / self._hz > self.SHARE * self.WINDOW:
                        self._demote(tid, (now - before) / self._hz / self.WINDOW)
                    else:
                        self._ticks[tid] = now

    def _demote(self, tid: int, share: float) -> None:
        del self._ticks[tid]
        with contextlib.suppress(OSError):
            os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))
        note = f"thread {tid} used {share:.0%} of a CPU at SCHED_FIFO over {self.WINDOW:g} s: normal scheduling now"
        self.demoted.append(note)
        with contextlib.suppress(OSError, ValueError):
            print(f"hil: real time: {note} (the machine cannot keep the period)", file=sys.stderr, flush=True)


def _cpu_ticks(tid: int) -> int:
    """utime + stime of a thread of this process, in clock ticks (-1: no such thread)."""
    try:
        with open(f"/proc/self/task/{tid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        return int(fields[11]) + int(fields[12])
    except (OSError, IndexError, ValueError):
        return -1


#: the process's watchdog over its SCHED_FIFO threads
WATCHDOG = FifoWatchdog()


def enter(priority: int, *, reset_on_fork: bool = False, lock: bool = True) -> tuple[bool, list[str]]:
    """SCHED_FIFO, then memory locked (only where FIFO was granted); (granted, what it got, in words)."""
    if priority <= 0:
        return False, ["SCHED_OTHER"]
    why = set_fifo(priority, reset_on_fork=reset_on_fork)
    if why is not None:
        return False, [f"SCHED_OTHER (SCHED_FIFO {priority} {why})"]
    return True, [f"SCHED_FIFO {priority}", *([lock_memory()] if lock else [])]


def demote_process(pid: int) -> int:
    """Every thread of process `pid` to normal scheduling; how many were changed (0 where not permitted).

    For a process about to be SIGKILLed on purpose (a fault): a process tears down its address space
    after SIGKILL at the priority it had, and a SCHED_FIFO 80 plant with its memory locked takes 6-8 ms
    of kernel time doing so here, above the ECU at 79 on the CPU they share. That stall was the bench's,
    not the ECU's, and it was counted in the ECU's reaction (motor off 26-28 ms after the kill, against
    20.1-20.5 ms from the ECU's own answer to the last sensor frame; `--rt off`: 20-22 ms).
    """
    if not hasattr(os, "sched_setscheduler"):
        return 0
    try:
        tids = [int(t) for t in os.listdir(f"/proc/{pid}/task")]
    except OSError:
        tids = [pid]
    changed = 0
    for tid in tids:
        with contextlib.suppress(OSError):
            os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))
            changed += 1
    return changed


def describe_pid(pid: int) -> str:
    """What process `pid` (its main thread) runs with, read from outside: its class and priority, locked memory."""
    try:
        policy = os.sched_getscheduler(pid) & ~getattr(os, "SCHED_RESET_ON_FORK", 0)
        prio = os.sched_getparam(pid).sched_priority
    except (AttributeError, OSError):
        return "unknown"
    name = {os.SCHED_FIFO: "SCHED_FIFO", os.SCHED_RR: "SCHED_RR"}.get(policy, "SCHED_OTHER")
    out = [f"{name} {prio}" if name != "SCHED_OTHER" else name]
    if _vm_locked_kb(pid):  # the size of the locked mappings, not what is resident (MCL_ONFAULT)
        out.append("mlockall")
    return ", ".join(out)


def _vm_locked_kb(pid: int) -> int:
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmLck:"):
                    return int(line.split()[1])
    except (OSError, ValueError, IndexError):
        pass
    return 0


@dataclass
class GcStats:
    collections: int = 0
    max_pause_s: float = 0.0
    total_pause_s: float = 0.0


class LoopGc:
    """The collector out of a real-time loop: off for the loop, the young generation collected only in its slack.

    The loops call `in_slack(seconds to their next deadline)` once a cycle, after the cycle's work; every
    collection (ours, and any other) is timed through gc.callbacks for the closing report.
    """

    def __init__(self, every: int = GC_EVERY, slack: float = GC_SLACK):
        self.every, self.slack = max(1, every), slack
        self.stats = GcStats()
        self._cycles = 0
        self._t = 0.0
        self._was_enabled = True

    def _timed(self, phase: str, _info: dict) -> None:
        if phase == "start":
            self._t = time.perf_counter()
            return
        pause = time.perf_counter() - self._t
        self.stats.collections += 1
        self.stats.total_pause_s += pause
        self.stats.max_pause_s = max(self.stats.max_pause_s, pause)

    def start(self) -> None:
        self._was_enabled = gc.isenabled()
        gc.disable()
        gc.callbacks.append(self._timed)

    def in_slack(self, remaining: float) -> None:
        self._cycles += 1
        if self._cycles >= self.every and remaining > self.slack:
            self._cycles = 0
            gc.collect(0)

    def stop(self) -> GcStats:
        if self._timed in gc.callbacks:
            gc.callbacks.remove(self._timed)
        if self._was_enabled:
            gc.enable()
        return self.stats


#: the process's loop collector while a real-time loop runs (gc is process-wide: so is its policy)
_loop_gc: LoopGc | None = None


def hold_gc(loop_gc: LoopGc | None) -> None:
    """Install (or, with None, remove) the process's loop collector; `in_slack` calls go to it."""
    global _loop_gc
    if _loop_gc is not None:
        _loop_gc.stop()
    _loop_gc = loop_gc
    if loop_gc is not None:
        loop_gc.start()


@contextlib.contextmanager
def gc_held(loop_gc: LoopGc | None) -> Iterator[LoopGc | None]:
    """hold_gc(loop_gc) for the block (a loop's run), the collector back as it was after it."""
    hold_gc(loop_gc)
    try:
        yield loop_gc
    finally:
        hold_gc(None)


def in_slack(remaining: float) -> None:
    """Called by a real-time loop once a cycle with `remaining` s to its next deadline; a no-op without hold_gc."""
    if _loop_gc is not None:
        _loop_gc.in_slack(remaining)


__all__ = ["AUTO", "MODES", "OFF", "PRIORITY", "WATCHDOG", "FifoWatchdog", "GcStats", "LoopGc", "ceiling", "demote_process", "describe_pid", "enter",
           "gc_held", "hold_gc", "in_slack", "lock_memory", "parse_mode", "plan", "priority", "set_fifo",
           "unlock_memory"]
