"""What the reliability tests measured, collected across the session and printed at its end.

Each test calls `record(fault_class, ...)` with what it injected and measured; the
conftest prints one table row per fault class after the run (pytest's terminal
summary), so CI's output states the figures the issue asks for: faults injected, the
ECU's reaction times (max), runs survived, frames lost beyond the 100 ms window, bad
inputs tried.
"""

from __future__ import annotations

import math
from collections import defaultdict
from dataclasses import dataclass, field


@dataclass
class ClassFigures:
    tests: int = 0
    faults_injected: int = 0
    reaction_s: list[float] = field(default_factory=list)
    runs: int = 0
    runs_survived: int = 0
    frames_lost: int = 0
    bad_inputs: int = 0
    notes: list[str] = field(default_factory=list)


FIGURES: dict[str, ClassFigures] = defaultdict(ClassFigures)


def record(fault_class: str, *, faults_injected: int = 0, reaction_s: float | None = None,
           survived: bool | None = None, frames_lost: int | None = None, bad_inputs: int = 0,
           note: str | None = None) -> None:
    """Add one test's figures to its fault class (e.g. "sensor", "frames", "process", "bad input")."""
    f = FIGURES[fault_class]
    f.tests += 1
    f.faults_injected += faults_injected
    if reaction_s is not None and math.isfinite(reaction_s):
        f.reaction_s.append(reaction_s)
    if survived is not None:
        f.runs += 1
        f.runs_survived += bool(survived)
    if frames_lost is not None:
        f.frames_lost += frames_lost
    f.bad_inputs += bad_inputs
    if note:
        f.notes.append(note)


def table_lines() -> list[str]:
    head = (f"{'fault class':<14} {'tests':>5} {'injected':>8} {'max reaction':>12} {'survived':>9} "
            f"{'frames lost':>11} {'bad inputs':>10}")
    lines = [head, "-" * len(head)]
    for name in sorted(FIGURES):
        f = FIGURES[name]
        react = f"{max(f.reaction_s) * 1e3:.1f} ms" if f.reaction_s else "-"
        surv = f"{f.runs_survived}/{f.runs}" if f.runs else "-"
        lines.append(f"{name:<14} {f.tests:>5} {f.faults_injected:>8} {react:>12} {surv:>9} "
                     f"{f.frames_lost:>11} {f.bad_inputs:>10}")
        lines += [f"  {n}" for n in f.notes]
    return lines
