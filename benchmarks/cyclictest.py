"""The machine's own wake-up limit, measured in the same benchmark run: `cyclictest` (rt-tests).

cyclictest sleeps one thread to an absolute deadline every interval and records how late it woke
(µs): the standard measure of what a Linux machine allows a periodic task at a scheduling class.
The bench's figures are judged against it (benchmarks/realtime.py), not against fixed numbers
that a shared 2-core machine may not allow. It is not a project dependency: where it is missing,
`INSTALL` says how to get it and the bench's figures stand alone.
"""

from __future__ import annotations

import json
import math
import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

INSTALL = ("cyclictest not found: install rt-tests (Debian/Ubuntu: `apt-get install rt-tests`; Fedora/RHEL: "
           "`dnf install realtime-tests`; or build it from "
           "https://git.kernel.org/pub/scm/utils/rt-tests/rt-tests.git) for the machine's own limit beside the "
           "bench's figures")

#: histogram range, µs: a wake-up later than this is counted as an overflow, its value still in `max`
HIST_US = 100_000


@dataclass(frozen=True)
class Latency:
    """cyclictest's wake-up latency at one class: p50/p99/p99.9/max in s; what it ran at."""

    p50: float
    p99: float
    p999: float
    max: float
    cycles: int
    overflows: int
    policy: str


def available() -> str | None:
    return shutil.which("cyclictest")


def command(interval_s: float, loops: int, fifo_priority: int | None, json_path: Path) -> list[str]:
    """One measuring thread at the bench's period, memory locked (-m) as the bench locks its own."""
    exe = available() or "cyclictest"
    argv = [exe, "-q", "-m", "-t1", "-i", str(max(1, round(interval_s * 1e6))), "-l", str(loops),
            "-h", str(HIST_US), f"--json={json_path}"]
    if fifo_priority:
        argv += ["-p", str(fifo_priority), "--policy=fifo"]
    return argv


def percentile(hist: dict[int, int], q: float) -> float:
    """The q-th percentile (µs) of a histogram {µs: count}: the smallest bucket at or past that rank."""
    total = sum(hist.values())
    if total == 0:
        return math.nan
    rank = q / 100.0 * total
    seen = 0
    for us in sorted(hist):
        seen += hist[us]
        if seen >= rank:
            return float(us)
    return float(max(hist))


def parse(doc: dict, policy: str) -> Latency:
    """Figures of cyclictest's --json output (its thread 0); overflows are past the histogram, in max only."""
    thread = doc["thread"]["0"]
    hist = {int(k): int(v) for k, v in thread.get("histogram", {}).items()}
    cycles = int(thread["cycles"])
    over = max(0, cycles - sum(hist.values()))
    if over:  # past the range: counted at the maximum, so no percentile is understated
        hist[int(thread["max"])] = hist.get(int(thread["max"]), 0) + over
    us = 1e-6
    return Latency(p50=percentile(hist, 50) * us, p99=percentile(hist, 99) * us, p999=percentile(hist, 99.9) * us,
                   max=float(thread["max"]) * us, cycles=cycles, overflows=over, policy=policy)


def measure(interval_s: float, duration_s: float, fifo_priority: int | None) -> Latency:
    """Run cyclictest for duration_s at the class given (None/0: normal scheduling)."""
    loops = max(1, round(duration_s / interval_s))
    policy = f"SCHED_FIFO {fifo_priority}" if fifo_priority else "SCHED_OTHER"
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "cyclictest.json"
        res = subprocess.run(command(interval_s, loops, fifo_priority, out), capture_output=True, text=True,
                             timeout=duration_s * 3 + 30)
        if res.returncode != 0 or not out.exists():
            raise RuntimeError(f"cyclictest exited {res.returncode}: {(res.stderr or res.stdout)[-400:]}")
        return parse(json.loads(out.read_text()), policy)


__all__ = ["INSTALL", "Latency", "available", "command", "measure", "parse", "percentile"]
