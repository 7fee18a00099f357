"""benchmarks.cyclictest: the figures read off cyclictest's JSON, and a real run where rt-tests is installed."""

from __future__ import annotations

import math

import pytest

from benchmarks import cyclictest


def _doc(hist: dict[int, int], cycles: int, mx: int) -> dict:
    return {"thread": {"0": {"histogram": {str(k): v for k, v in hist.items()}, "cycles": cycles, "min": min(hist),
                             "max": mx, "avg": 0.0}}}


def test_percentiles_are_the_buckets_at_their_rank():
    hist = {10: 50, 20: 40, 30: 9, 900: 1}  # 100 wake-ups
    assert cyclictest.percentile(hist, 50) == 10
    assert cyclictest.percentile(hist, 90) == 20
    assert cyclictest.percentile(hist, 99) == 30
    assert cyclictest.percentile(hist, 99.9) == 900
    assert math.isnan(cyclictest.percentile({}, 99))


def test_wake_ups_past_the_histogram_count_at_the_maximum():
    lat = cyclictest.parse(_doc({10: 98}, cycles=100, mx=150_000), "SCHED_OTHER")
    assert lat.overflows == 2 and lat.cycles == 100
    assert lat.p50 == pytest.approx(10e-6) and lat.p99 == pytest.approx(0.15) and lat.max == pytest.approx(0.15)


def test_the_command_runs_at_the_bench_period_and_class(tmp_path):
    argv = cyclictest.command(1e-3, 60_000, 80, tmp_path / "o.json")
    assert argv[argv.index("-i") + 1] == "1000" and argv[argv.index("-l") + 1] == "60000"
    assert "-m" in argv and "--policy=fifo" in argv and argv[argv.index("-p") + 1] == "80"
    normal = cyclictest.command(2e-3, 10, None, tmp_path / "o.json")
    assert normal[normal.index("-i") + 1] == "2000" and "-p" not in normal


def test_the_install_hint_names_the_package():
    assert "rt-tests" in cyclictest.INSTALL and "apt-get install" in cyclictest.INSTALL


@pytest.mark.skipif(cyclictest.available() is None, reason="cyclictest (rt-tests) is not installed here")
def test_a_real_run_gives_ordered_figures():
    lat = cyclictest.measure(1e-3, 0.3, None)
    assert lat.cycles == 300 and lat.policy == "SCHED_OTHER"
    assert 0 < lat.p50 <= lat.p99 <= lat.p999 <= lat.max
