"""`hil suite`: suite files and grids expanded and checked before anything runs, cases run as
their own `hil run` process groups, failures kept apart, Ctrl-C, summary and JUnit files."""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from hil.bench.junit import junit_tree, write_junit
from hil.bench.suite import (
    SuiteError,
    load_suite,
    read_verdict,
    summary_csv,
    value_text,
)
from hil.cli.main import main
from hil.overrides import parse_override
from hil.profile import load_profile
from tests.hilrun import hil

ROOT = Path(__file__).resolve().parents[1]
PROFILES = ROOT / "bench_profiles"
IEPB = PROFILES / "iepb_smc_492.toml"


def write_suite(folder: Path, text: str, name: str = "s.toml") -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / name
    path.write_text(textwrap.dedent(text))
    return path


# ------------------------------------------------------------------ the file and its grids

def test_a_grid_expands_to_its_cartesian_product_with_unique_names_and_its_params(tmp_path, monkeypatch):
    (tmp_path / "profiles").mkdir()
    shutil.copy(IEPB, tmp_path / "profiles" / "smc.toml")
    suite = write_suite(tmp_path / "suites", """
        [suite]
        name = "sweep"
        [[grids]]
        profile = "../profiles/smc.toml"
        [grids.axes]
        "request.target" = [300, 350, 400, 450, 500]
        controller = ["smc", "bangbang", "np"]
        """)
    monkeypatch.chdir(tmp_path / "profiles")  # paths resolve against the suite's folder, not the working one
    s = load_suite(suite)
    assert s.name == "sweep" and len(s.cases) == 15
    assert len({c.name for c in s.cases}) == 15
    assert all(c.profile == (tmp_path / "profiles" / "smc.toml").resolve() for c in s.cases)
    points = {(c.params["request.target"], c.params["controller"]) for c in s.cases}
    assert points == {(t, k) for t in (300, 350, 400, 450, 500) for k in ("smc", "bangbang", "np")}
    first = s.cases[0]
    assert first.name == "smc-target=300-controller=smc"
    assert first.overrides == ("request.target=300", "controller=smc")
    assert (first.profile_name, first.actuator, first.duration) == ("iepb_smc_492", "iepb", pytest.approx(1.6))
    for c in s.cases:  # each case's profile is what `hil run --set ...` will load
        p = load_profile(c.profile, c.overrides)
        assert p.requests[0].target == pytest.approx(c.params["request.target"])
        assert p.ecu.controller == c.params["controller"]


def test_cases_grids_sets_and_the_order_of_overrides(tmp_path):
    suite = write_suite(tmp_path, f"""
        [suite]
        set = {{ duration = "0.5 s" }}
        [[cases]]
        profile = "{IEPB}"
        [[cases]]
        profile = "{IEPB}"
        name = "mu04"
        set = {{ "plant.screw_friction" = 0.4, "request.target" = "450 rad" }}
        [[grids]]
        profile = ["{IEPB}", "{PROFILES / 'iepb_np_492.toml'}"]
        set = {{ "plant.supply_voltage" = "11 V" }}
        [grids.axes]
        seed = [1, 2]
        """)
    s = load_suite(suite, ["request.target=480"])
    names = [c.name for c in s.cases]
    assert names == ["iepb_smc_492", "mu04",
                     "iepb_smc_492-supply_voltage=11V-seed=1", "iepb_smc_492-supply_voltage=11V-seed=2",
                     "iepb_np_492-supply_voltage=11V-seed=1", "iepb_np_492-supply_voltage=11V-seed=2"]
    mu04 = s.cases[1]
    assert mu04.params == {"plant.screw_friction": 0.4, "request.target": "450 rad"}
    # the suite's set, the case's, then the command line's: a later one wins
    assert mu04.overrides == ("duration=0.5 s", "plant.screw_friction=0.4", "request.target=450 rad",
                              "request.target=480")
    p = load_profile(mu04.profile, mu04.overrides)
    assert (p.duration, p.requests[0].target, p.plant.params["screw_friction"]) == (0.5, 480.0, 0.4)
    assert s.cases[4].params == {"plant.supply_voltage": "11 V", "seed": 1}
    assert load_profile(s.cases[5].profile, s.cases[5].overrides).seed == 2


def test_a_grid_without_axes_is_one_case_per_profile(tmp_path):
    s = load_suite(write_suite(tmp_path, f"""
        [[grids]]
        name = "all"
        profile = ["{IEPB}", "{PROFILES / 'iepb_np_492.toml'}"]
        """))
    assert [(c.name, c.profile_name, c.params) for c in s.cases] == [("all-iepb_smc_492", "iepb_smc_492", {}),
                                                                     ("all-iepb_np_492", "iepb_np_492", {})]


def test_generated_names_that_clash_get_a_number_and_given_ones_must_be_unique(tmp_path):
    s = load_suite(write_suite(tmp_path, f"""
        [[cases]]
        profile = "{IEPB}"
        [[cases]]
        profile = "{IEPB}"
        """))
    assert [c.name for c in s.cases] == ["iepb_smc_492", "iepb_smc_492-2"]
    with pytest.raises(SuiteError, match="taken"):
        load_suite(write_suite(tmp_path, f"""
            [[cases]]
            profile = "{IEPB}"
            name = "a"
            [[cases]]
            profile = "{IEPB}"
            name = "a"
            """))


@pytest.mark.parametrize("value", [300, 0.4, 1e-05, -2, "smc", "450 rad", "300", "true", True, "a=b", [1, 2]])
def test_suite_values_reach_load_profile_unchanged(value):
    assert parse_override("k=" + value_text(value))[1] == value


@pytest.mark.parametrize(("body", "says"), [
    ('[[grids]]\nprofile = "{p}"\n[grids.axes]\n"plant.screw_fricton" = [0.25, 0.4]',
     "case 'iepb_smc_492-screw_fricton=0.25' (grids[0] (plant.screw_fricton=0.25)):"),
    ('[[grids]]\nprofile = "{p}"\n[grids.axes]\n"request.target" = [300, "300 N"]', "--set request.target=300 N"),
    ('[[cases]]\nprofile = "missing.toml"', "profile not found"),
    ('[[cases]]\nprofile = "{p}"\nprofil = 1', "key 'cases[0].profil': unknown key"),
    ('[[grids]]\nprofile = "{p}"\n[grids.axes]\nseed = []', "key 'grids[0].axes.seed'"),
    ('[suite]\nname = "x"', "the suite has no cases"),
    ('[[cases]]\nprofile = "{p}"\nname = "a b"', "a file name"),
    ('[[cases]]\nprofile = "{p}"\nset = {{ seed = {{ a = 1 }} }}', "key 'cases[0].set.seed'"),
    ('[[cases]]\nprofile = "{p}"\nset = 3', "key 'cases[0].set': got int"),
    ('[[grids]]\nprofile = "{p}"\naxes = 3', "key 'grids[0].axes': got int"),
])
def test_bad_suites_are_refused_naming_the_file_the_case_and_the_key(tmp_path, body, says):
    suite = write_suite(tmp_path, body.format(p=IEPB) + "\n")
    with pytest.raises(SuiteError) as info:
        load_suite(suite)
    assert str(info.value).startswith(str(suite.resolve())), str(info.value)
    assert says in str(info.value)
    assert info.value.exit_code == 2


def test_hil_suite_on_bad_input_exits_2_and_runs_nothing(tmp_path, capsys):
    suite = write_suite(tmp_path, f'[[cases]]\nprofile = "{IEPB}"\nset = {{ "plant.screw_fricton" = 0.4 }}\n')
    out = tmp_path / "out"
    assert main(["suite", str(suite), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert str(suite.resolve()) in err and "plant.screw_fricton" in err and "screw_friction" in err
    assert not out.exists()
    good = write_suite(tmp_path, f'[[cases]]\nprofile = "{IEPB}"\n', "good.toml")
    assert main(["suite", str(good), "--jobs", "2", "--bus", "virtual:x", "--out", str(out)]) == 2
    assert "--jobs 2 with a bus given" in capsys.readouterr().err
    assert main(["suite", str(good), "--jobs", "0", "--out", str(out)]) == 2
    assert not out.exists()


def test_list_shows_the_cases_without_running_them(tmp_path, capsys):
    suite = write_suite(tmp_path, f'[[grids]]\nprofile = "{IEPB}"\n[grids.axes]\nseed = [1, 2, 3]\n')
    assert main(["suite", str(suite), "--list", "--out", str(tmp_path / "out")]) == 0
    out = capsys.readouterr().out
    assert "3 cases" in out and "iepb_smc_492-seed=3" in out
    assert not (tmp_path / "out").exists()


# ------------------------------------------------------------------ summary and JUnit from a summary

def _summary() -> dict:
    verdict_ok = {"metric": "final_angle_error", "name": "final_angle_error", "value": 0.01, "unit": "rad",
                  "min": -0.5, "max": 0.5, "passed": True, "description": ""}
    verdict_bad = dict(verdict_ok, value=3.2, passed=False)
    case = {"name": "a", "profile": str(IEPB), "profile_name": "iepb_smc_492", "actuator": "iepb",
            "params": {"request.target": 300}, "overrides": ["request.target=300"], "outcome": "PASS",
            "exit_code": 0, "error": None, "log": "cases/a.mcap", "wall_s": 2.5,
            "metrics": {"final_angle_error": 0.01, "bus_load": None}, "units": {"final_angle_error": "rad"},
            "verdicts": [verdict_ok]}
    return {"suite": "s<&>", "suite_path": "/x/s.toml", "mode": "lockstep", "started": "2025-01-01T00:00:00+00:00",
            "wall_s": 9.0, "interrupted": True, "cases": [
                case,
                dict(case, name="b", outcome="FAIL", exit_code=1, error="failed verdicts: final_angle_error = 3.2",
                     verdicts=[verdict_bad], params={"request.target": "350 rad", "seed": 2}),
                dict(case, name="c", outcome="ERROR", exit_code=3, error="the plant died\x00 (pid 12)"),
                dict(case, name="d", outcome="ABORTED", exit_code=130, error="interrupted (Ctrl-C)"),
                dict(case, name="e", outcome="NOT_RUN", exit_code=None, error="not run: the suite was interrupted",
                     log=None, wall_s=None, metrics={}, units={}, verdicts=[])]}


def test_junit_counts_and_elements_match_the_outcomes(tmp_path):
    path = write_junit(tmp_path / "ci" / "junit.xml", _summary())
    root = ET.parse(path).getroot()
    assert root.tag == "testsuites"
    (ts,) = root.findall("testsuite")
    assert {k: ts.get(k) for k in ("name", "tests", "failures", "errors", "skipped")} == \
        {"name": "s<&>", "tests": "5", "failures": "1", "errors": "2", "skipped": "1"}
    cases = {tc.get("name"): tc for tc in ts.findall("testcase")}
    assert list(cases) == ["a", "b", "c", "d", "e"]
    assert all(tc.get("classname") == "s<&>" for tc in cases.values())
    assert cases["a"].get("time") == "2.500" and cases["e"].get("time") == "0.000"
    assert cases["a"].find("failure") is None and cases["a"].find("error") is None
    failure = cases["b"].find("failure")
    assert "final_angle_error" in failure.get("message")
    assert "final_angle_error = 3.2 rad, limits -0.5 .. 0.5 rad" in failure.text  # (as hil run writes them)
    assert "the plant died" in cases["c"].find("error").get("message")
    assert cases["d"].find("error") is not None
    assert cases["e"].find("skipped") is not None
    props = {p.get("name"): p.get("value") for p in cases["b"].find("properties")}
    assert props["request.target"] == "350 rad" and props["seed"] == "2"
    suite_props = {p.get("name"): p.get("value") for p in ts.find("properties")}
    assert suite_props["mode"] == "lockstep" and suite_props["interrupted"] == "true"


def test_summary_csv_has_a_row_per_case_with_params_then_metrics(tmp_path):
    import csv
    import io

    rows = list(csv.reader(io.StringIO(summary_csv(_summary()))))
    assert rows[0][:7] == ["name", "profile_name", "outcome", "exit_code", "request.target", "seed",
                           "final_angle_error"]
    assert rows[0][7:] == ["bus_load", "error", "wall_s", "log"]
    assert [r[0] for r in rows[1:]] == ["a", "b", "c", "d", "e"]
    assert rows[2][4:6] == ["350 rad", "2"] and rows[1][6] == "0.01" and rows[1][7] == ""


def test_junit_tree_of_an_empty_suite():
    root = junit_tree({"suite": "x", "cases": []}).getroot()
    assert root.find("testsuite").get("tests") == "0"


# ------------------------------------------------------------------ real runs

def _three_cases(tmp_path: Path) -> Path:
    return write_suite(tmp_path, f"""
        [suite]
        name = "mixed"
        set = {{ seed = 2 }}
        [[cases]]
        name = "ok"
        profile = "{IEPB}"
        [[cases]]
        name = "impossible"
        profile = "{IEPB}"
        set = {{ duration = "0.3 s", "verdicts[0].max" = "-10 rad" }}
        [[cases]]
        name = "ecu_refuses"
        profile = "{IEPB}"
        set = {{ "ecu.smc.gee" = 0.03 }}
        """)


@pytest.mark.slow
def test_a_failing_case_does_not_stop_the_others_and_the_summary_says_why(tmp_path):
    suite = _three_cases(tmp_path)
    out = tmp_path / "out"
    res = hil("suite", str(suite), "--out", str(out), "--jobs", "2", "--junit", str(out / "junit.xml"),
              "--set", "plant.supply_voltage=12 V", "--no-live", cwd=tmp_path, timeout=180,
              retry_lost_real_time=False)
    summary = json.loads((out / "summary.json").read_text())
    by = {c["name"]: c for c in summary["cases"]}
    assert {n: c["outcome"] for n, c in by.items()} == {"ok": "PASS", "impossible": "FAIL",
                                                        "ecu_refuses": "ERROR"}, res.stdout + res.stderr
    assert res.returncode == 3  # an ERROR among the cases
    assert summary["mode"] == "lockstep" and summary["interrupted"] is False and summary["suite"] == "mixed"
    assert "final_angle_error" in by["impossible"]["error"] and "-10" in by["impossible"]["error"]
    assert by["impossible"]["exit_code"] == 1
    assert "gee" in by["ecu_refuses"]["error"] and by["ecu_refuses"]["exit_code"] == 2
    for c in by.values():  # every case has its log, its metrics and its verdicts
        assert (out / c["log"]).is_file()
        assert c["overrides"][0] == "seed=2" and c["overrides"][-1] == "plant.supply_voltage=12 V"
    assert by["ok"]["metrics"]["final_angle_error"] is not None and by["ok"]["units"]["final_angle_error"] == "rad"
    assert by["impossible"]["params"] == {"duration": "0.3 s", "verdicts[0].max": "-10 rad"}
    assert by["impossible"]["verdicts"][0]["passed"] is False
    assert (out / "summary.csv").read_text().count("\n") == 4
    ts = ET.parse(out / "junit.xml").getroot().find("testsuite")
    assert (ts.get("tests"), ts.get("failures"), ts.get("errors"), ts.get("skipped")) == ("3", "1", "1", "0")
    assert "impossible" in res.stdout and "FAIL" in res.stdout


def _descendants(root: int) -> dict[int, str]:
    """pid -> cmdline of every process below root (Linux /proc), whatever session it is in."""
    parent: dict[int, int] = {}
    for name in os.listdir("/proc"):
        if name.isdigit():
            with contextlib.suppress(OSError, IndexError, ValueError):
                parent[int(name)] = int(Path(f"/proc/{name}/stat").read_text().rsplit(")", 1)[1].split()[1])
    found, frontier = {}, [root]
    while frontier:
        p = frontier.pop()
        for child, pp in parent.items():
            if pp == p and child not in found:
                with contextlib.suppress(OSError):
                    found[child] = Path(f"/proc/{child}/cmdline").read_text()
                frontier.append(child)
    return found


def _alive(pid: int, cmdline: str) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
        return stat.rsplit(")", 1)[1].split()[0] != "Z" and Path(f"/proc/{pid}/cmdline").read_text() == cmdline
    except OSError:
        return False


def _wait_for_the_case(root: int, seen: dict[int, str], deadline: float) -> None:
    """Poll root's descendants into seen until the fork server and a case it forked run among them (fail at
    deadline). A lockstep case is one process: its plant and ECU run in it (the turns engine)."""
    while time.monotonic() < deadline:
        now = _descendants(root)
        seen.update(now)
        if sum("\0-m\0hil.cli.fork_server" in c for c in now.values()) >= 2:
            return
        time.sleep(0.02)
    pytest.fail(f"no case forked under the suite (pid {root}): {sorted(seen.values())}")


@pytest.mark.slow
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_ctrl_c_stops_cleanly_keeps_finished_cases_and_leaves_no_process(tmp_path):
    suite = write_suite(tmp_path, f'[[grids]]\nprofile = "{IEPB}"\n[grids.axes]\nseed = [1, 2, 3, 4]\n')
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "hil.cli.main", "suite", str(suite), "--out", str(out),
                             "--jobs", "1", "--no-live"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, cwd=tmp_path, start_new_session=True)
    seen: dict[int, str] = {}
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and proc.poll() is None:
            seen.update(_descendants(proc.pid))
            with contextlib.suppress(OSError, ValueError, KeyError):
                cases = json.loads((out / "summary.json").read_text())["cases"]
                if cases[0]["outcome"] != "NOT_RUN":
                    break
            time.sleep(0.05)
        assert proc.poll() is None, "the suite ended before the first case finished"
        second_log = out / "cases" / "iepb_smc_492-seed=2.mcap"
        while time.monotonic() < deadline and not second_log.exists():  # the second case's bench is up
            seen.update(_descendants(proc.pid))
            time.sleep(0.02)
        _wait_for_the_case(proc.pid, seen, deadline)  # forked by the suite's fork server
        os.kill(proc.pid, signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=90)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.communicate()
    assert proc.returncode == 130, stdout + stderr
    summary = json.loads((out / "summary.json").read_text())
    outcomes = [c["outcome"] for c in summary["cases"]]
    assert summary["interrupted"] is True
    assert outcomes[0] == "PASS" and (out / summary["cases"][0]["log"]).is_file()
    assert outcomes[1] in ("ABORTED", "PASS")  # it was running: it stopped (or had just finished)
    assert outcomes[2:] == ["NOT_RUN", "NOT_RUN"]
    assert summary["cases"][3]["error"] == "not run: the suite was interrupted"
    if outcomes[1] == "ABORTED":  # it finished its log: the verdict record says ABORTED
        second = summary["cases"][1]
        assert second["exit_code"] == 130 and second["error"] == "interrupted (Ctrl-C)"
        verdict, why = read_verdict(out / second["log"])
        assert verdict is not None, why
        assert verdict["outcome"] == "ABORTED"
    assert sum("hil.cli.fork_server" in c.replace("\0", " ") for c in seen.values()) >= 3  # server and two cases
    deadline = time.monotonic() + 5  # an orphaned embedded bus notices its parent gone within 0.2 s
    while time.monotonic() < deadline and any(_alive(p, c) for p, c in seen.items()):
        time.sleep(0.1)
    assert not [c for p, c in seen.items() if _alive(p, c)]


@pytest.mark.slow
def test_a_case_past_its_timeout_is_stopped_and_is_an_error(tmp_path):
    suite = write_suite(tmp_path, f'[[cases]]\nname = "slow"\nprofile = "{IEPB}"\nset = {{ duration = "60 s" }}\n')
    out = tmp_path / "out"
    t0 = time.monotonic()
    res = hil("suite", str(suite), "--out", str(out), "--case-timeout", "4", "--no-live", cwd=tmp_path,
              timeout=120, retry_lost_real_time=False)
    assert time.monotonic() - t0 < 40
    assert res.returncode == 3, res.stdout + res.stderr
    (case,) = json.loads((out / "summary.json").read_text())["cases"]
    assert case["outcome"] == "ERROR" and case["error"].startswith("timed out")


@pytest.mark.slow
def test_cases_running_at_once_on_buses_the_suite_hosts_get_one_bus_each(tmp_path):
    """Where vcan0 is the default, the suite starts an embedded bus per case (forced here)."""
    import io

    from rich.console import Console

    from hil.bench.suite import SuiteOptions, SuiteRun
    from hil.log.reader import RunLogReader

    suite = load_suite(write_suite(tmp_path, f"""
        [suite]
        set = {{ duration = "0.3 s" }}
        [[grids]]
        profile = "{IEPB}"
        [grids.axes]
        seed = [1, 2]
        """))
    result = SuiteRun(suite, SuiteOptions(out_dir=tmp_path / "out", jobs=2, own_buses=True, live=False,
                                          console=Console(file=io.StringIO()))).run()
    assert [r.outcome for r in result.results] == ["FAIL", "FAIL"], [r.error for r in result.results]
    buses = []
    for r in result.results:
        with RunLogReader(r.log) as reader:
            meta = reader.metadata["hil"]
        assert meta["embedded_bus"] == "false" and meta["bus"].startswith("remote:ws://127.0.0.1:")
        buses.append(meta["bus"])
    assert len(set(buses)) == 2
    assert result.exit_code == 1


@pytest.mark.slow
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG, /proc")
def test_a_killed_suite_leaves_no_run_behind(tmp_path):
    suite = write_suite(tmp_path, f'[[cases]]\nname = "long"\nprofile = "{IEPB}"\nset = {{ duration = "60 s" }}\n')
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "hil.cli.main", "suite", str(suite), "--out", str(out),
                             "--no-live"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=tmp_path,
                            start_new_session=True)
    seen: dict[int, str] = {}
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and not (out / "cases" / "long.mcap").exists():
            seen.update(_descendants(proc.pid))
            time.sleep(0.02)
        _wait_for_the_case(proc.pid, seen, deadline)
    finally:
        proc.kill()  # the suite alone, by its PID
        proc.wait(10)
    deadline = time.monotonic() + 20  # the run gets SIGINT from the kernel and finishes its log
    while time.monotonic() < deadline and any(_alive(p, c) for p, c in seen.items()):
        time.sleep(0.1)
    assert not [c for p, c in seen.items() if _alive(p, c)]
    verdict, why = read_verdict(out / "cases" / "long.mcap")
    assert verdict is not None and verdict["outcome"] == "ABORTED", why


def test_jobs_side_by_side_get_their_chains_on_different_cpus(tmp_path, monkeypatch):
    from hil import affinity
    from hil.bench.suite import SuiteOptions, SuiteRun

    monkeypatch.setattr(affinity, "allowed_cpus", lambda: [0, 1])
    s = load_suite(write_suite(tmp_path, f"""
        [suite]
        name = "two"
        [[cases]]
        profile = "{IEPB}"
        """))
    run = SuiteRun(s, SuiteOptions(out_dir=tmp_path / "out", jobs=2))
    case = s.cases[0]
    cpus = []
    for slot in (0, 1, 2):
        argv = run.run_args(case, [], slot)
        cpus.append(argv[argv.index("--chain-cpu") + 1])
    assert cpus == ["1", "0", "1"]
    monkeypatch.setattr(affinity, "allowed_cpus", lambda: [0])
    assert "--chain-cpu" not in run.run_args(case, [], 0)  # one CPU: nothing to place


@pytest.mark.slow
def test_a_warm_case_logs_the_same_bytes_first_or_after_others_and_as_a_cold_one(tmp_path):
    """Each case is a fresh fork of the suite's fork server: nothing of the cases before it is in it."""
    from tests.lockstep_golden import digest

    fixewb = PROFILES / "fixewb_step_400.toml"
    suite = write_suite(tmp_path, f"""
        [suite]
        set = {{ duration = "0.8 s" }}
        [[cases]]
        name = "first"
        profile = "{IEPB}"
        set = {{ seed = 3 }}
        [[cases]]
        name = "other"
        profile = "{fixewb}"
        [[cases]]
        name = "again"
        profile = "{IEPB}"
        set = {{ seed = 3 }}
        """)
    runs = {}
    for executor in ("local", "cold"):
        out = tmp_path / executor
        res = hil("suite", str(suite), "--out", str(out), "--jobs", "1", "--executor", executor, "--no-live",
                  cwd=tmp_path, timeout=300, retry_lost_real_time=False)
        assert res.returncode == 1, res.stdout + res.stderr  # 0.8 s is too short for their verdicts: FAIL, no ERROR
        runs[executor] = {n: digest(out / "cases" / f"{n}.mcap") for n in ("first", "other", "again")}
    warm, cold = runs["local"], runs["cold"]
    assert warm["first"] == warm["again"] == cold["first"] == cold["again"]
    assert warm["other"] == cold["other"] != warm["first"]


def test_the_live_bar_tallies_outcomes_and_shows_the_time_left(tmp_path):
    import io

    from rich.console import Console

    from hil.bench.suite import SuiteOptions, SuiteRun, suite_progress

    s = load_suite(write_suite(tmp_path, f'[[grids]]\nprofile = "{IEPB}"\n[grids.axes]\nseed = [1, 2, 3, 4]\n'))
    run = SuiteRun(s, SuiteOptions(out_dir=tmp_path / "out"))
    for r, outcome in zip(run.results.values(), ("PASS", "FAIL", "ERROR", "NOT_RUN")):
        r.outcome = outcome
    text = Console(file=io.StringIO(), width=200).render_str(run._counts_text()).plain
    assert text == "1 pass 1 fail 1 error"
    buf = io.StringIO()
    with suite_progress(Console(file=buf, force_terminal=True, width=200), disable=False) as bar:
        task = bar.add_task("s", total=4, running="seed=4", counts=run._counts_text())
        bar.update(task, completed=3)
    shown = buf.getvalue()
    assert "3/4" in shown and "1 pass" in shown and "eta" in shown and "seed=4" in shown
