"""The papers' scoring (tools/paper_results.py): strict labels, and the suites' verdicts equal to the table's limits."""

from __future__ import annotations

import importlib.util
import math
import sys
from pathlib import Path

import pytest

from hil.bench.suite import load_suite
from hil.profile import load_profile

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def pr():
    spec = importlib.util.spec_from_file_location("paper_results", ROOT / "tools" / "paper_results.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules["paper_results"] = mod  # dataclasses look their module up
    spec.loader.exec_module(mod)
    return mod


def test_tolerance_is_ten_percent_or_one_stated_digit(pr):
    assert pr.tol(5.0, 1.0) == 1.0 and pr.tol(13.6, 0.1) == pytest.approx(1.36) and pr.tol(0.0, 0.1) == 0.1


@pytest.mark.parametrize(("lo", "hi", "bench", "label"), [
    (4.0, 6.0, 4.86, "agrees"),
    (4.0, 11.0, 3.0, "disagrees"),   # right sign, too small: no half-agreement
    (4.0, 6.0, -5.0, "disagrees"),
    (0.0, None, 0.01, "agrees"),     # one-sided: > 0
    (None, 1e4, 1.2e4, "disagrees"),
    (4.0, 6.0, math.nan, "not run"),
])
def test_within_knows_no_sign_only(pr, lo, hi, bench, label):
    assert pr.within(lo, hi, bench) == label


def test_a_case_that_ran_but_never_reached_the_figure_disagrees(pr):
    class S:
        def by_name(self, name):
            return {"name": name, "outcome": "PASS", "metrics": {"torque_time_to_target": None}}
    n = pr.Num("Fig. 17", "t100", "c", "torque_time_to_target", "0.36 s", 0.32, 0.4)
    c = pr.judge(n, S())
    assert (c.agree, c.bench) == ("disagrees", "never")


def test_every_claim_says_fitted_or_predicted(pr):
    for n in pr.iepb_nums() + pr.fixewb_nums():
        assert n.fitted == pr.PREDICTED or n.fitted.startswith("fitted: ") or n.fitted == "paper's gains", n
        assert n.source != "sim" or n.lo is not None or n.hi is not None


@pytest.mark.parametrize("key", ["iepb", "fixewb"])
def test_committed_suites_are_the_generated_ones(pr, key):
    assert pr.SUITES[key].read_text() == pr.suite_text(key), "run python tools/paper_results.py --write-suites"


@pytest.mark.parametrize("key", ["iepb", "fixewb"])
def test_each_simulation_claim_is_a_verdict_of_its_case_with_the_same_limits(pr, key):
    """So a case FAILS exactly where the table says 'disagrees'."""
    suite = {c.name: c for c in load_suite(pr.SUITES[key]).cases}
    nums = pr.iepb_nums() if key == "iepb" else pr.fixewb_nums()
    for n in nums:
        if n.source != "sim":
            continue
        case = suite[n.case]
        verdicts = [v for v in load_profile(case.profile, case.overrides).verdicts if v.metric == n.metric]
        assert len(verdicts) == 1, (n.case, n.metric)
        scale = 0.01 if pr.METRIC_UNITS[n.metric] == "%" else 1.0
        v = verdicts[0]
        if n.lo is not None:
            assert v.min == pytest.approx(n.lo * scale, rel=1e-5), (n.case, n.metric)
        if n.hi is not None:
            assert v.max == pytest.approx(n.hi * scale, rel=1e-5), (n.case, n.metric)


def test_wedge_statics_claims_agree_with_eq_9(pr):
    rows = pr.wedge_claims()
    assert [r.agree for r in rows] == ["agrees", "agrees"]
    assert rows[0].bench.startswith("14.036")


def test_report_groups_cases_by_their_conditions_not_their_verdict_limits():
    from hil.report.suite import is_verdict_key
    assert is_verdict_key("verdicts[0].min") and not is_verdict_key("request.target")
