"""Monte Carlo entries of suites: distributions, the draws' order and reproducibility, the yield and its
interval, the summary block, every rejection, and the report's figures of a real run."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from rich.console import Console

from hil.bench.montecarlo import MAX_DRAWS, MonteCarlo, parse_dist, percentiles, summary_block, vary_line, wilson
from hil.bench.suite import (
    CaseResult,
    SuiteError,
    SuiteResult,
    load_suite,
    summary_dict,
)
from hil.bench.suite_table import print_summary
from hil.cli.main import main
from hil.overrides import parse_override
from hil.profile import load_profile
from hil.report.montecarlo import distribution_figure, entry_cases, judged_metrics, scatter_figure
from hil.report.suite import plan
from hil.report.summary import load_summary, parse_summary

ROOT = Path(__file__).resolve().parents[1]
IEPB = ROOT / "bench_profiles" / "iepb_smc_492.toml"
DEMAG = ROOT / "bench_profiles" / "fault_plant_demagnetisation.toml"
FRICTION = '"plant.screw_friction" = { dist = "normal", mean = 0.25, sd = 0.03, min = 0.15, max = 0.40 }'
SUPPLY = '"plant.supply_voltage" = { dist = "uniform", low = "10 V", high = "14 V" }'


def mc_suite(folder: Path, vary: str, *, samples: int = 5, seed: int = 7, extra: str = "",
             profile: Path = IEPB, name: str = "s.toml") -> Path:
    path = folder / name
    path.write_text(textwrap.dedent(f"""\
        [[montecarlo]]
        profile = "{profile}"
        name = "mc"
        samples = {samples}
        seed = {seed}
        {extra}
        [montecarlo.vary]
        """) + vary + "\n")
    return path


def fail(key: str, message: str, expected: str) -> Exception:
    return ValueError(f"{key}: {message} ({expected})")


# ---------------------------------------------------------------- statistics

@pytest.mark.parametrize(("k", "n", "lo", "hi"), [
    (0, 10, 0.0, 0.2775), (10, 10, 0.7225, 1.0), (5, 10, 0.2366, 0.7634),  # the textbook table (z = 1.96)
    (81, 263, 0.2553, 0.3662)])
def test_wilson_interval_against_known_values(k, n, lo, hi):
    got = wilson(k, n)
    assert got == pytest.approx((lo, hi), abs=6e-5)
    # and the interval's ends solve |p - p_hat| = z sqrt(p (1 - p) / n), the score test it inverts
    for p in got:
        if 1e-12 < p < 1.0 - 1e-12:
            assert abs(p - k / n) == pytest.approx(1.959963984540054 * math.sqrt(p * (1 - p) / n), rel=1e-9)


def test_percentiles_are_numpys():
    x = np.random.default_rng(3).normal(size=257)
    got = percentiles(list(x))
    assert got == {"n": 257, "p5": np.percentile(x, 5), "p50": np.percentile(x, 50), "p95": np.percentile(x, 95),
                   "min": x.min(), "max": x.max()}
    assert percentiles([2.0]) == {"n": 1, "p5": 2.0, "p50": 2.0, "p95": 2.0, "min": 2.0, "max": 2.0}


# ---------------------------------------------------------------- the draws

def test_draws_are_pcg64_sample_by_sample_keys_in_file_order_redrawn_outside_the_bounds(tmp_path):
    vary = '"plant.screw_friction" = { dist = "normal", mean = 0.25, sd = 0.05, min = 0.22, max = 0.40 }\n' + SUPPLY
    suite = load_suite(mc_suite(tmp_path, vary, samples=40, seed=11))
    rng = np.random.Generator(np.random.PCG64(11))
    expected = []
    for _ in range(40):
        mu = float(rng.normal(0.25, 0.05))
        while not 0.22 <= mu <= 0.40:  # truncation by resampling, from the same stream
            mu = float(rng.normal(0.25, 0.05))
        expected.append({"plant.screw_friction": mu, "plant.supply_voltage": float(rng.uniform(10.0, 14.0))})
    assert [c.params for c in suite.cases] == expected
    assert [c.name for c in suite.cases] == [f"mc-{i:02d}" for i in range(40)]
    assert {c.group for c in suite.cases} == {"mc"}
    assert suite.montecarlo[0].name == "mc"


def test_each_case_passes_its_drawn_values_to_hil_run_exactly(tmp_path):
    suite = load_suite(mc_suite(tmp_path, FRICTION + "\n" + SUPPLY, samples=3))
    for case in suite.cases:
        sets = dict(parse_override(item) for item in case.overrides)
        assert sets == case.params  # repr of a float reads back equal
        plant = load_profile(case.profile, case.overrides).plant.params
        assert plant["screw_friction"] == case.params["plant.screw_friction"]
        assert plant["supply_voltage"] == case.params["plant.supply_voltage"]
        assert 10.0 <= plant["supply_voltage"] <= 14.0 and 0.15 <= plant["screw_friction"] <= 0.40


def test_fault_parameters_units_lognormal_and_choice(tmp_path):
    vary = textwrap.dedent("""\
        "faults[0].kt_drop" = { dist = "uniform", low = "20 %", high = "40 %" }
        "faults[0].start" = { dist = "lognormal", median = "100 ms", sigma = 0.2, max = "0.3 s" }
        controller = { dist = "choice", values = ["smc", "np"], weights = [3, 1] }
        """)
    suite = load_suite(mc_suite(tmp_path, vary, samples=200, seed=1, profile=DEMAG))
    kt = [c.params["faults[0].kt_drop"] for c in suite.cases]
    start = [c.params["faults[0].start"] for c in suite.cases]
    assert 0.2 <= min(kt) and max(kt) <= 0.4  # "%" read in the key's SI unit (a fraction)
    assert max(start) <= 0.3 and 0.07 < float(np.median(start)) < 0.13
    assert 120 < sum(c.params["controller"] == "smc" for c in suite.cases) < 180  # weights 3:1
    p = load_profile(suite.cases[0].profile, suite.cases[0].overrides)
    assert p.faults[0].params["kt_drop"] == kt[0]
    assert p.ecu.controller == suite.cases[0].params["controller"]


def test_lognormal_mu_is_of_ln_x_as_numpys():
    d = parse_dist({"dist": "lognormal", "mu": 0.5, "sigma": 0.1}, "k", fail)
    numpy_draw = np.random.Generator(np.random.PCG64(2)).lognormal(0.5, 0.1)
    assert d.draw(np.random.Generator(np.random.PCG64(2))) == numpy_draw
    assert parse_dist({"dist": "lognormal", "median": math.exp(0.5), "sigma": 0.1}, "k", fail).a == pytest.approx(0.5)


def test_bounds_so_tight_that_resampling_finds_nothing_fail_instead_of_clipping():
    d = parse_dist({"dist": "normal", "mean": 0.0, "sd": 1.0, "min": 6.0}, "k", fail)  # keeps ~1e-9 of it
    with pytest.raises(ValueError, match=f"in {MAX_DRAWS} draws"):
        d.draw(np.random.Generator(np.random.PCG64(0)))


CASE_LIST = ("import json, sys\nfrom hil.bench.suite import load_suite\n"
             "s = load_suite(sys.argv[1])\n"
             "print(json.dumps([[c.name, c.params, list(c.overrides)] for c in s.cases]))\n")


def test_the_same_file_gives_byte_identical_cases_every_time_and_in_another_process(tmp_path):
    path = mc_suite(tmp_path, FRICTION + "\n" + SUPPLY, samples=20)
    here = [json.dumps([[c.name, c.params, list(c.overrides)] for c in load_suite(path).cases]) for _ in range(2)]
    procs = [subprocess.run([sys.executable, "-c", CASE_LIST, str(path)], capture_output=True, text=True, check=True,
                            cwd=ROOT, timeout=60) for _ in range(2)]
    assert here[0] == here[1] == procs[0].stdout.strip() == procs[1].stdout.strip()
    other = load_suite(mc_suite(tmp_path, FRICTION + "\n" + SUPPLY, samples=20, seed=8, name="t.toml"))
    assert [c.params for c in other.cases] != [c.params for c in load_suite(path).cases]


def test_the_example_suite_loads_200_cases(capsys):
    assert main(["suite", str(ROOT / "suites" / "montecarlo_iepb.toml"), "--list"]) == 0
    out = capsys.readouterr().out
    assert "200 cases" in out and "tolerances-000" in out and "tolerances-199" in out


# ---------------------------------------------------------------- bad input

BAD = [
    ('"plant.screw_fricton" = { dist = "normal", mean = 0.25, sd = 0.03 }', "montecarlo[0].vary.plant.screw_fricton",
     "unknown key"),
    ('"plant.screw_friction" = { dist = "gauss", mean = 0.25, sd = 0.03 }',
     "montecarlo[0].vary.plant.screw_friction.dist", "unknown distribution 'gauss'"),
    ('"plant.screw_friction" = { mean = 0.25, sd = 0.03 }', "montecarlo[0].vary.plant.screw_friction.dist", "missing"),
    ('"plant.screw_friction" = { dist = "normal", mean = 0.25, sd = 0 }', "vary.plant.screw_friction.sd",
     "not positive"),
    ('"plant.screw_friction" = { dist = "normal", mean = 0.25, sd = -0.1 }', "vary.plant.screw_friction.sd",
     "not positive"),
    ('"plant.screw_friction" = { dist = "lognormal", mu = -1.4, sigma = 0 }', "vary.plant.screw_friction.sigma",
     "not positive"),
    ('"plant.supply_voltage" = { dist = "uniform", low = "14 V", high = "10 V" }', "vary.plant.supply_voltage.low",
     "above high"),
    ('"plant.screw_friction" = { dist = "normal", mean = 0.25, sd = 0.03, min = 0.4, max = 0.2 }',
     "vary.plant.screw_friction.min", "above max"),
    ('"plant.screw_friction" = { dist = "normal", mean = 0.25, sd = 0.03, min = 0.6, max = 0.9 }',
     "vary.plant.screw_friction.min", "exclude the distribution"),
    ('"plant.supply_voltage" = { dist = "uniform", low = "10 V", high = "14 V", max = "9 V" }',
     "vary.plant.supply_voltage.max", "exclude the distribution"),
    ('"plant.screw_friction" = { dist = "choice", values = [0.2, 0.3], min = 0.35 }',
     "vary.plant.screw_friction.min", "exclude the distribution"),
    ('"plant.screw_friction" = { dist = "normal", mean = 0.25 }', "vary.plant.screw_friction.sd", "missing"),
    ('"plant.screw_friction" = { dist = "normal", mean = "a lot", sd = 0.03 }', "vary.plant.screw_friction.mean",
     "cannot read"),
    ('"plant.screw_friction" = { dist = "normal", mean = 0.25, sd = 0.03, spread = 1 }',
     "vary.plant.screw_friction.spread", "unknown key"),
    ('"plant.screw_friction" = { dist = "choice", values = [] }', "vary.plant.screw_friction.values", "non-empty"),
    ('"plant.screw_friction" = { dist = "choice", values = [0.2, 0.3], weights = [1] }',
     "vary.plant.screw_friction.weights", "2 non-negative numbers"),
    ('"plant.screw_friction" = 0.25', "vary.plant.screw_friction", "a distribution table"),
    ('"plant.screw_friction" = { dist = "normal", mean = "0.25 V", sd = 0.03 }', "vary.plant.screw_friction",
     "plain number"),
    ('"plant.supply_voltage" = { dist = "uniform", low = "10 V", high = "14 A" }', "vary.plant.supply_voltage",
     "mix units"),
]


@pytest.mark.parametrize(("vary", "key", "says"), BAD)
def test_bad_distributions_are_refused_naming_the_file_the_line_and_the_key(tmp_path, vary, key, says):
    path = mc_suite(tmp_path, vary)
    with pytest.raises(SuiteError) as info:
        load_suite(path)
    text = str(info.value)
    assert text.startswith(f"{path.resolve()}:8: key '"), text  # line 8: the vary key's line
    assert key in text and says in text, text
    assert info.value.exit_code == 2


@pytest.mark.parametrize(("samples", "seed", "extra", "key", "says"), [
    (0, 7, "", "montecarlo[0].samples", "an integer >= 1"),
    ("2.5", 7, "", "montecarlo[0].samples", "an integer >= 1"),
    ('"10"', 7, "", "montecarlo[0].samples", "got str"),
    (5, -1, "", "montecarlo[0].seed", "an integer >= 0"),
    (5, "true", "", "montecarlo[0].seed", "got bool"),
    (5, 7, "repeat = 2", "montecarlo[0].repeat", "unknown key"),
    (5, 7, 'set = { "plant.screw_friction" = 0.3 }', "montecarlo[0].vary.plant.screw_friction",
     "also in the entry's set"),
])
def test_bad_entries_are_refused_naming_the_key(tmp_path, samples, seed, extra, key, says):
    path = mc_suite(tmp_path, FRICTION, samples=samples, seed=seed, extra=extra)
    with pytest.raises(SuiteError) as info:
        load_suite(path)
    assert str(info.value).startswith(str(path.resolve()) + ":") and f"key '{key}'" in str(info.value)
    assert says in str(info.value), str(info.value)


@pytest.mark.parametrize(("text", "key", "says"), [
    (f'[[montecarlo]]\nprofile = "{IEPB}"\nsamples = 2\nseed = 1\n[montecarlo.vary]\n{FRICTION}\n',
     "montecarlo[0].name", "missing"),
    (f'[[montecarlo]]\nprofile = "{IEPB}"\nname = "mc"\nseed = 1\n[montecarlo.vary]\n{FRICTION}\n',
     "montecarlo[0].samples", "missing"),
    (f'[[montecarlo]]\nprofile = "{IEPB}"\nname = "mc"\nsamples = 2\n[montecarlo.vary]\n{FRICTION}\n',
     "montecarlo[0].seed", "missing"),
    (f'[[montecarlo]]\nprofile = "{IEPB}"\nname = "mc"\nsamples = 2\nseed = 1\n', "montecarlo[0].vary", "missing"),
    (f'[[montecarlo]]\nname = "mc"\nsamples = 2\nseed = 1\n[montecarlo.vary]\n{FRICTION}\n',
     "montecarlo[0].profile", "missing"),
    (f'[[montecarlo]]\nprofile = "{IEPB}"\nname = "m c"\nsamples = 2\nseed = 1\n[montecarlo.vary]\n{FRICTION}\n',
     "montecarlo[0].name", "a file name"),
    ('montecarlo = 3\n', "montecarlo", "array of tables"),
])
def test_missing_fields_and_wrong_types(tmp_path, text, key, says):
    path = tmp_path / "s.toml"
    path.write_text(text)
    with pytest.raises(SuiteError) as info:
        load_suite(path)
    assert f"key '{key}'" in str(info.value) and says in str(info.value), str(info.value)


def test_hil_suite_exits_2_on_a_bad_distribution_and_runs_nothing(tmp_path, capsys):
    path = mc_suite(tmp_path, '"plant.screw_friction" = { dist = "normal", mean = 0.25, sd = 0 }')
    out = tmp_path / "out"
    assert main(["suite", str(path), "--out", str(out)]) == 2
    assert f"{path.resolve()}:8" in capsys.readouterr().err
    assert not out.exists()


def test_vary_line_finds_quoted_and_bare_keys_of_the_right_entry():
    text = ('[[montecarlo]]\nname = "a"\n[montecarlo.vary]\nseed = {}\n'
            '[[montecarlo]]\nname = "b"\n[montecarlo.vary]\n"plant.x" = {}\nseed = {}\n')
    assert (vary_line(text, 0, "seed"), vary_line(text, 1, "seed"), vary_line(text, 1, "plant.x")) == (4, 9, 8)
    assert vary_line(text, 1, "missing") == 5  # the entry's header


# ---------------------------------------------------------------- the summary

def _results(tmp_path: Path) -> tuple[object, list[CaseResult]]:
    extra = f'\n[[cases]]\nprofile = "{IEPB}"\nname = "plain"\n'
    suite = load_suite(mc_suite(tmp_path, FRICTION + "\n" + SUPPLY + extra, samples=6))
    outcomes = ["PASS", "PASS", "PASS", "FAIL", "PASS", "ERROR", "NOT_RUN"]  # the plain case first
    results = []
    for n, (case, outcome) in enumerate(zip(suite.cases, outcomes)):
        r = CaseResult(case=case, outcome=outcome)
        if outcome in ("PASS", "FAIL"):
            r.metrics = {"final_force": 7000.0 if n == 0 else 1000.0 * n, "settling_time": None}
        results.append(r)
    return suite, results


def test_summary_block_counts_yield_interval_and_percentiles(tmp_path):
    suite, results = _results(tmp_path)
    s = summary_dict(suite, results, started="now", wall_s=1.0, interrupted=False, mode="lockstep", base=tmp_path,
                     complete=True)
    block = s["montecarlo"]["mc"]
    forces = [1000.0, 2000.0, 3000.0, 4000.0]  # the judged cases' (not the plain case's 7000)
    assert (block["samples"], block["passed"], block["failed"], block["judged"]) == (6, 3, 1, 4)
    assert (block["errors"], block["not_run"]) == (1, 1)
    assert block["yield"] == 0.75 and block["yield_ci95"] == list(wilson(3, 4))
    assert block["metrics"] == {"final_force": percentiles(forces)}
    assert block["vary"]["plant.supply_voltage"] == {"dist": "uniform", "low": "10 V", "high": "14 V"}
    assert block["units"] == {"plant.screw_friction": "", "plant.supply_voltage": "V"}
    assert [c["group"] for c in s["cases"]] == [None] + ["mc"] * 6
    json.dumps(s, allow_nan=False)
    parsed = parse_summary({**s, "cases": [{**c, "log": f"cases/{c['name']}.mcap"} for c in s["cases"]]},
                           tmp_path / "summary.json")
    assert parsed.montecarlo["mc"]["yield"] == 0.75 and parsed.cases[1].group == "mc"
    loaded = []
    the_plan = plan(parsed, lambda case: loaded.append(case.name))  # the samples: their own figures, no log read
    assert loaded == ["plain"] and [i.case.name for e in the_plan.experiments for i in e.infos] == ["plain"]
    drawn = parsed.cases[1].params
    assert the_plan.condition(the_plan.infos[1]) == (f"screw friction={drawn['plant.screw_friction']:.4g}, "
                                                     f"supply={drawn['plant.supply_voltage']:.4g}")
    del s["montecarlo"]  # a summary written before Monte Carlo entries
    for c in s["cases"]:
        del c["group"]
    old = parse_summary(s, tmp_path / "summary.json")
    assert old.montecarlo == {} and old.cases[1].group is None
    assert "montecarlo" not in summary_dict(load_suite(ROOT / "suites" / "example.toml"), [], started="", wall_s=0,
                                            interrupted=False, mode="lockstep", base=tmp_path, complete=False)


def test_the_table_prints_each_entrys_yield_with_its_interval(tmp_path):
    suite, results = _results(tmp_path)
    result = SuiteResult(suite=suite, results=results, started="now", wall_s=1.0, interrupted=False,
                         out_dir=tmp_path, summary_path=tmp_path / "summary.json", csv_path=tmp_path / "summary.csv")
    console = Console(record=True, width=200)
    print_summary(console, result)
    lo, hi = wilson(3, 4)
    assert (f"montecarlo mc: yield 75.0 % (3 of 4 judged passed), 95 % interval {100 * lo:.1f}-{100 * hi:.1f} %"
            in console.export_text())


def test_summary_block_of_nothing_judged_yet():
    mc = MonteCarlo(name="mc", index=0, samples=2, seed=1, vary={})
    block = summary_block([mc], [{"group": "mc", "outcome": "NOT_RUN", "metrics": {}}] * 2)["mc"]
    assert block["yield"] is None and block["yield_ci95"] is None and block["not_run"] == 2


# ---------------------------------------------------------------- a real run and its report

@pytest.fixture(scope="module")
def real_summary(tmp_path_factory):
    """Four real lockstep cases (1 s each) judged so that some fail: the final angle error within 15 mrad."""
    folder = tmp_path_factory.mktemp("mc_real")
    path = mc_suite(folder, FRICTION + "\n" + SUPPLY, samples=4, seed=7,
                    extra='set = { duration = "1.0 s", "verdicts[0].min" = "-15 mrad" }')
    out = folder / "out"
    rc = subprocess.run([sys.executable, "-m", "hil.cli.main", "suite", str(path), "--out", str(out), "--no-live"],
                        capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert rc.returncode in (0, 1), rc.stderr[-2000:]
    return out / "summary.json", rc.stdout


@pytest.mark.slow
def test_report_of_a_real_monte_carlo_draws_distributions_and_scatters_with_failures_marked(real_summary, tmp_path,
                                                                                            capsys):
    path, printed = real_summary
    summary = load_summary(path)
    block = summary.montecarlo["mc"]
    assert block["judged"] == 4 and 0 < block["passed"] < 4, printed  # some of each, so both are drawn
    assert "montecarlo mc: yield" in printed
    out = tmp_path / "figs"
    assert main(["report", str(path), "--out", str(out)]) == 0
    assert "montecarlo mc: yield" in capsys.readouterr().out
    for name in ("mc_mc_final_angle_error_distribution.png", "mc_mc_final_angle_error_vs_screw_friction.png",
                 "mc_mc_final_angle_error_vs_supply_voltage.png", "mc_mc_final_force_distribution.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
    cases = entry_cases(summary, "mc")
    angle = next(j for j in judged_metrics(cases) if j.metric == "final_angle_error")
    assert angle.lo == pytest.approx(-0.015) and angle.hi == 0.5
    fig = scatter_figure("mc", cases, angle, "plant.supply_voltage", "V")
    labels = {c.get_label(): len(c.get_offsets()) for c in fig.axes[0].collections}
    assert labels == {f"PASS ({block['passed']})": block["passed"],
                      f"FAIL (final_angle_error) ({block['failed']})": block["failed"]}
    assert [ln.get_ydata()[0] for ln in fig.axes[0].lines] == pytest.approx([-0.015, 0.5])  # the limits
    assert fig.axes[0].get_ylim()[1] < 0.5  # the far one named, not squeezing the cases into a line
    assert "max 0.5, beyond the axis" in [ln.get_label() for ln in fig.axes[0].lines][1]
    hist = distribution_figure("mc", block, cases, angle)
    assert [ln.get_xdata()[0] for ln in hist.axes[0].lines] == pytest.approx([-0.015, 0.5])
    assert "yield" in hist.get_suptitle()


def test_the_documented_example_loads(tmp_path):
    text = (ROOT / "docs" / "suites.md").read_text().split("## Monte Carlo", 1)[1]
    example = text.split("```toml\n", 1)[1].split("```", 1)[0]
    path = tmp_path / "example.toml"  # its profile path is relative to suites/
    path.write_text(example.replace('"../bench_profiles/', f'"{ROOT}/bench_profiles/'))
    suite = load_suite(path)
    assert len(suite.cases) == 200 and set(suite.cases[0].params) == {
        "duration", "plant.screw_friction", "plant.supply_voltage", "ecu.smc.g", "controller"}
