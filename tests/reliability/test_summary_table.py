"""The summary table itself: figures add up per class and print as one row each."""

from collections import defaultdict

import reliability_summary as rs


def test_figures_add_up_per_class(monkeypatch):
    monkeypatch.setattr(rs, "FIGURES", defaultdict(rs.ClassFigures))
    rs.record("sensor", faults_injected=2, reaction_s=0.012, survived=True, frames_lost=0)
    rs.record("sensor", faults_injected=1, reaction_s=0.030, survived=False, frames_lost=3)
    rs.record("bad input", bad_inputs=250)
    f = rs.FIGURES["sensor"]
    assert (f.tests, f.faults_injected, max(f.reaction_s), f.runs, f.runs_survived, f.frames_lost) == (
        2, 3, 0.030, 2, 1, 3)
    lines = rs.table_lines()
    row = next(line for line in lines if line.startswith("sensor"))
    assert "30.0 ms" in row and "1/2" in row
    assert any(line.startswith("bad input") and line.rstrip().endswith("250") for line in lines)
