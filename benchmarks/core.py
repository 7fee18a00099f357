"""What a benchmark returns, and how targets are judged: one shape for all six.

A benchmark is a module in this package with ``NAME``, a one-line ``TITLE`` and
``run(size) -> Result``; ``size`` is "full" (the figures README quotes) or "smoke"
(a tiny size that only proves it runs: tests/test_benchmarks_smoke.py). Ratios
against peers are measured side by side in the same call, so they hold on a noisy
machine; absolute figures are what this machine gave at that moment.
"""

from __future__ import annotations

import math
import operator
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field

_OPS: dict[str, Callable[[float, float], bool]] = {"<=": operator.le, ">=": operator.ge, "<": operator.lt,
                                                   ">": operator.gt, "==": operator.eq}


@dataclass
class Figure:
    name: str
    value: float
    unit: str = ""
    note: str = ""


@dataclass
class Target:
    figure: str
    op: str
    value: float
    unit: str = ""
    met: bool | None = None  # None: the figure was not measured


@dataclass
class Result:
    name: str
    title: str
    size: str
    figures: list[Figure] = field(default_factory=list)
    targets: list[Target] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    wall_s: float = 0.0
    error: str | None = None

    def add(self, name: str, value: float, unit: str = "", note: str = "") -> float:
        self.figures.append(Figure(name, float(value), unit, note))
        return float(value)

    def target(self, figure: str, op: str, value: float, unit: str = "") -> None:
        self.targets.append(Target(figure, op, float(value), unit))

    def figure(self, name: str) -> Figure | None:
        return next((f for f in self.figures if f.name == name), None)

    def judge(self) -> None:
        for t in self.targets:
            f = self.figure(t.figure)
            t.met = None if f is None or not math.isfinite(f.value) else _OPS[t.op](f.value, t.value)

    def as_dict(self) -> dict:
        d = asdict(self)
        for f in d["figures"]:
            if not math.isfinite(f["value"]):
                f["value"] = None
        return d


@contextmanager
def timed() -> Iterator[list[float]]:
    """with timed() as t: ...; t[0] is the wall time the block took (perf_counter)."""
    out = [math.nan]
    t0 = time.perf_counter()
    try:
        yield out
    finally:
        out[0] = time.perf_counter() - t0


def percentiles(values, qs=(50, 99, 99.9)) -> dict[float, float]:
    import numpy as np

    a = np.asarray(list(values), dtype=float)
    return {q: (float(np.percentile(a, q)) if a.size else math.nan) for q in qs}
