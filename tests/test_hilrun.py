"""A run retried after the bench lost real time is counted and reported (tests/hilrun.py, tests/conftest.py)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

pytest_plugins = ["pytester"]

HERE = Path(__file__).resolve().parent


def test_retried_runs_are_listed_in_the_summary_and_the_file(pytester: pytest.Pytester, monkeypatch):
    for name in ("conftest.py", "hilrun.py"):
        shutil.copy(HERE / name, pytester.path / name)
    pytester.makepyfile(test_user="""
        from hilrun import note_retry

        def test_stalled():
            note_retry("exit 3, the bench lost real time")

        def test_fine():
            pass
        """)
    report = pytester.path / "out" / "retries.json"
    monkeypatch.setenv("HIL_RETRIES_FILE", str(report))
    res = pytester.runpytest_subprocess("-p", "no:cacheprovider")
    res.assert_outcomes(passed=2)
    res.stdout.fnmatch_lines(["1 runs retried after the bench lost real time: test_user.py::test_stalled",
                              "  test_user.py::test_stalled: exit 3, the bench lost real time"])
    assert json.loads(report.read_text()) == {
        "retried": 1, "tests": ["test_user.py::test_stalled"],
        "runs": [{"test": "test_user.py::test_stalled", "why": "exit 3, the bench lost real time"}]}


def test_no_retry_is_reported_as_none(pytester: pytest.Pytester, monkeypatch):
    for name in ("conftest.py", "hilrun.py"):
        shutil.copy(HERE / name, pytester.path / name)
    pytester.makepyfile(test_user="def test_fine():\n    pass\n")
    report = pytester.path / "retries.json"
    monkeypatch.setenv("HIL_RETRIES_FILE", str(report))
    res = pytester.runpytest_subprocess("-p", "no:cacheprovider")
    res.stdout.fnmatch_lines(["0 runs retried after the bench lost real time"])
    assert json.loads(report.read_text())["retried"] == 0
