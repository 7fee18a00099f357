"""Each benchmark runs on a tiny size and returns its figures and judged targets (the figures are not judged here)."""

from __future__ import annotations

import importlib
import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from benchmarks import MODULES

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.slow
@pytest.mark.parametrize("module", MODULES)
def test_benchmark_runs_on_a_tiny_size(module):
    m = importlib.import_module(f"benchmarks.{module}")
    r = m.run("smoke")
    r.judge()
    assert r.error is None
    assert r.name == m.NAME and r.figures
    assert all(isinstance(f.value, float) for f in r.figures)
    names = {f.name for f in r.figures}
    for t in r.targets:
        assert t.figure in names, f"target on a figure the benchmark does not report: {t.figure}"
        f = r.figure(t.figure)
        assert t.met is (None if not math.isfinite(f.value) else t.met)


def test_the_entry_point_writes_results_json(tmp_path):
    out = tmp_path / "results.json"
    res = subprocess.run([sys.executable, "-m", "benchmarks", "decode", "--smoke", "--out", str(out)], cwd=ROOT,
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr[-2000:]
    doc = json.loads(out.read_text())
    assert doc["size"] == "smoke" and doc["machine"]["cores"] >= 1 and doc["versions"]["python-can"]
    b = doc["benchmarks"]["decode"]
    assert b["figures"] and all("met" in t for t in b["targets"])


def test_an_unknown_benchmark_is_refused():
    res = subprocess.run([sys.executable, "-m", "benchmarks", "nope"], cwd=ROOT, capture_output=True, text=True,
                         timeout=60)
    assert res.returncode != 0 and "unknown benchmark" in res.stderr
