"""The pytest plugin (`hil_bench` fixture, `--hil-bus`, `--hil-out`) as a user's test suite meets it.

The user's tests run in a pytester session: in this process where nothing is started,
in a subprocess (the plugin loaded by its installed `pytest11` entry point) where
real runs start the embedded bus, the plant and the ECU.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
from hilrun import note_retry

# imported before any in-process pytester session: such a session removes the modules it imported
# when it ends, and numpy cannot be imported twice in one process
from hil.bench.runner import RunResult
from hil.bench.verdicts import VerdictResult
from hil.pytest_plugin import BenchResult, HilBench, MetricNotFound

pytest_plugins = ["pytester"]

ROOT = Path(__file__).resolve().parents[1]
PROFILE = ROOT / "bench_profiles" / "iepb_smc_492.toml"


def _alive(pid: int) -> bool:
    """A process with this PID exists (a zombie counts: it was not reaped)."""
    return os.path.exists(f"/proc/{pid}")


def _user_project(pytester: pytest.Pytester) -> None:
    """A user's project: a profile in its own folder (found relative to the rootdir)."""
    (pytester.path / "profiles").mkdir()
    shutil.copy(PROFILE, pytester.path / "profiles" / PROFILE.name)
    pytester.makeini("[pytest]\n")  # the rootdir: the profile path in the tests is relative to it


def _run_inner(pytester: pytest.Pytester, *args: str) -> pytest.RunResult:
    """Run the user's suite in a subprocess; once more if the shared machine stalled a real-time run."""
    res = pytester.runpytest_subprocess("-p", "no:cacheprovider", *args, timeout=240)
    if "lost real time" in res.stdout.str():
        note_retry("the user's suite (pytester): a run lost real time")
        res = pytester.runpytest_subprocess("-p", "no:cacheprovider", *args, timeout=240)
    return res


# ---------------------------------------------------------------- no process started

def test_importing_the_plugin_imports_nothing_of_the_bench():
    code = ("import sys, hil.pytest_plugin; "
            "print(sorted(m for m in ('can', 'cantools', 'numpy', 'mcap', 'rich', 'hil.bench', 'hil.can.bus') "
            "if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_options_and_fixture_are_offered(pytester: pytest.Pytester):
    res = pytester.runpytest("--help")
    out = res.stdout.str()
    assert "--hil-bus=INTERFACE:CHANNEL" in out and "--hil-out=DIR" in out and "--hil-bus-config=FILE" in out
    assert "hil_bus (string)" in out
    res = pytester.runpytest("--fixtures")
    res.stdout.fnmatch_lines(["hil_bench*", "*Run bench profiles from a test*"])


def test_a_malformed_hil_bus_is_a_usage_error(pytester: pytest.Pytester):
    pytester.makepyfile("def test_x(): pass\n")
    res = pytester.runpytest("--hil-bus", "vcan0")
    assert res.ret == pytest.ExitCode.USAGE_ERROR
    res.stderr.fnmatch_lines(["*--hil-bus*bad bus 'vcan0'*INTERFACE:CHANNEL*"])


def test_the_ini_option_names_the_bus_and_the_command_line_wins(pytester: pytest.Pytester):
    pytester.makeini("[pytest]\nhil_bus = virtual:from_ini\n")
    pytester.makepyfile("""
        def test_bus(hil_bench, pytestconfig):
            assert str(hil_bench.bus) == pytestconfig.getoption("expect")
        """)
    pytester.makeconftest("def pytest_addoption(parser): parser.addoption('--expect')\n")
    pytester.runpytest("--expect", "virtual:from_ini").assert_outcomes(passed=1)
    pytester.runpytest("--expect", "remote:ws://127.0.0.1:1/",
                       "--hil-bus", "remote:ws://127.0.0.1:1/").assert_outcomes(passed=1)
    # a python-can config file, as can.logger reads one
    (pytester.path / "can.ini").write_text("[default]\ninterface = virtual\nchannel = from_file\nbitrate = 500000\n")
    pytester.runpytest("--expect", "virtual:from_file", "--hil-bus-config", "can.ini").assert_outcomes(passed=1)
    res = pytester.runpytest("--hil-bus", "virtual:a", "--hil-bus-config", "can.ini")
    assert res.ret == pytest.ExitCode.USAGE_ERROR
    res.stderr.fnmatch_lines(["*--hil-bus virtual:a conflicts with --hil-bus-config can.ini*"])


def test_a_bus_that_does_not_exist_fails_with_the_bench_error(pytester: pytest.Pytester):
    """--hil-bus socketcan:vcan9: the run does not start (no process, no log); the test fails saying why."""
    _user_project(pytester)
    pytester.makepyfile("""
        def test_run(hil_bench):
            hil_bench.run("profiles/iepb_smc_492.toml", lockstep=False)
        """)
    res = pytester.runpytest_subprocess("-p", "no:cacheprovider", "--hil-bus", "socketcan:vcan9", "--hil-out", "logs",
                                        timeout=120)
    res.assert_outcomes(failed=1)
    out = res.stdout.str()
    assert "hil bench error (BusNotFoundError, hil exit 2)" in out
    assert "ip link add dev vcan9 type vcan" in out
    assert "at " in out and "test_a_bus_that_does_not_exist_fails_with_the_bench_error.py:2" in out
    assert "runner.py" not in out  # the bench's own frames are left out: the error says it all
    assert not list((pytester.path / "logs").rglob("*.mcap"))


def test_result_helpers_read_well():
    run = RunResult(outcome="FAIL", exit_code=1, log_path=Path("/x/run.mcap"),
                    metrics={"final_angle_error": 3.25, "overshoot": 0.0},
                    verdicts=[VerdictResult("final_angle_error", 3.25, "rad", -0.5, 0.5, False),
                              VerdictResult("overshoot", 0.0, "rad", None, 1.0, True)])
    res = BenchResult(run, "p", {"ecu": 1})
    assert not res.passed and res.exit_code == 1
    assert res.metric("overshoot") == 0.0
    assert [v.metric for v in res.failed_verdicts] == ["final_angle_error"]
    assert res.verdict("overshoot").passed
    with pytest.raises(KeyError) as err:
        res.metric("final_angel_error")
    assert isinstance(err.value, MetricNotFound)
    assert str(err.value) == ("the run of p has no metric 'final_angel_error'; it has: final_angle_error, "
                              "overshoot")
    summary = res.summary()
    assert "FAIL final_angle_error = 3.25 rad (expected >= -0.5 and <= 0.5)" in summary
    assert "log: /x/run.mcap" in summary
    with pytest.raises(AssertionError, match="p: FAIL"):
        res.assert_passed()
    assert "failed=[final_angle_error]" in repr(res)
    with pytest.raises(ValueError, match="external"):
        HilBench(Path("."), None, Path("."), None, [], None).run("x.toml", ecu="real")


# ---------------------------------------------------------------- real runs

USER_TESTS = """
    import json, os

    PIDS = []

    def _keep(result):
        PIDS.append(result.pids)
        with open("pids.json", "w") as f:
            json.dump(PIDS, f)

    def test_smc_reaches_the_target(hil_bench):
        result = hil_bench.run("profiles/iepb_smc_492.toml", lockstep=False)
        _keep(result)
        assert result.passed, result.summary()
        assert abs(result.metric("final_angle_error")) < 0.5
        assert result.metric("final_force") > 10e3
        assert result.log_path.is_file()
        for pid in result.pids.values():  # the bench stopped and reaped what it started
            assert not os.path.exists(f"/proc/{pid}"), pid

    def test_an_impossible_metric(hil_bench):
        result = hil_bench.run("profiles/iepb_smc_492.toml", lockstep=False)
        _keep(result)
        assert result.metric("final_angle_error") > 1000
    """


@pytest.mark.slow
def test_user_tests_run_profiles_and_a_failure_reads_well(pytester: pytest.Pytester):
    _user_project(pytester)
    pytester.makepyfile(test_user=USER_TESTS)
    res = _run_inner(pytester, "--hil-out", "logs", "--junitxml", "junit.xml")
    res.assert_outcomes(passed=1, failed=1)
    out = res.stdout.str()
    # the failed assertion names the metric and its value; the report holds the run's record
    res.stdout.fnmatch_lines(["*assert * > 1000*", "*where * = metric('final_angle_error')*",
                              "*hil bench runs (call)*", "iepb_smc_492: PASS (exit 0)*",
                              "*PASS final_angle_error = * rad (expected >= -0.5 and <= 0.5)*",
                              "*log: *test_an_impossible_metric*.mcap", "*processes (stopped): ecu *, plant *"])
    assert "test_smc_reaches_the_target" not in out.split("FAILURES")[1].split("short test summary")[0]
    # --hil-out: one folder per test, the logs in it
    logs = pytester.path / "logs"
    assert len(list(logs.glob("test_user.py_test_smc_reaches_the_target/*.mcap"))) == 1
    assert len(list(logs.glob("test_user.py_test_an_impossible_metric/*.mcap"))) == 1
    # the JUnit file carries each run's record as a property
    cases = {c.get("name"): c for c in ET.parse(pytester.path / "junit.xml").getroot().iter("testcase")}
    props = [p.get("value") for p in cases["test_an_impossible_metric"].iter("property") if p.get("name") == "hil_run"]
    assert len(props) == 1 and props[0].startswith("iepb_smc_492: PASS (exit 0), log ") and ".mcap" in props[0]
    # no process the runs started is left, the failing test's included
    pids = json.loads((pytester.path / "pids.json").read_text())
    assert len(pids) == 2 and all({"ecu", "plant"} <= set(p) for p in pids)
    leftover = [pid for p in pids for pid in p.values() if _alive(pid)]
    assert not leftover


@pytest.mark.slow
def test_a_failed_verdict_is_reported_with_its_limits(pytester: pytest.Pytester):
    """A profile whose verdict cannot hold: result.passed is False, the summary names the verdict."""
    _user_project(pytester)
    strict = (pytester.path / "profiles" / PROFILE.name).read_text().replace('max = "0.5 rad"', 'max = "-0.4 rad"')
    (pytester.path / "profiles" / "strict.toml").write_text(strict.replace('name = "iepb_smc_492"',
                                                                           'name = "strict"'))
    pytester.makepyfile(test_user="""
        def test_strict(hil_bench):
            result = hil_bench.run("profiles/strict.toml", lockstep=False)
            result.assert_passed()
        """)
    res = _run_inner(pytester)
    res.assert_outcomes(failed=1)
    res.stdout.fnmatch_lines(["*AssertionError: strict: FAIL (exit 1)*",
                              "*FAIL final_angle_error = * rad (expected >= -0.5 and <= -0.4)*"])


@pytest.mark.slow
def test_overrides_reach_the_profile(pytester: pytest.Pytester):
    _user_project(pytester)
    pytester.makepyfile(test_user="""
        def test_target(hil_bench):
            result = hil_bench.run("profiles/iepb_smc_492.toml", set=["request.target=400rad"], lockstep=False)
            assert result.passed, result.summary()
            assert abs(result.metric("final_angle_error")) < 0.5
            # 400 rad is well short of 492 rad: less clamp force than the file's target gives
            assert result.metric("final_force") < 12e3
        """)
    _run_inner(pytester).assert_outcomes(passed=1)


@pytest.mark.slow
def test_lockstep_runs_are_deterministic_through_the_fixture(pytester: pytest.Pytester):
    _user_project(pytester)
    pytester.makepyfile(test_user="""
        from hil.log.reader import RunLogReader

        def test_lockstep(hil_bench):
            a = hil_bench.run("profiles/iepb_smc_492.toml")  # lockstep is the fixture's default
            b = hil_bench.run("profiles/iepb_smc_492.toml", lockstep=True)
            assert a.passed, a.summary()
            with RunLogReader(a.log_path) as log:
                assert log.metadata["hil"]["mode"] == "lockstep"
            physics = {v.metric for v in a.verdicts} | {"overshoot", "peak_current", "time_to_contact"}
            assert {k: a.metric(k) for k in physics} == {k: b.metric(k) for k in physics}
        """)
    _run_inner(pytester).assert_outcomes(passed=1)


def test_metric_returns_the_value_as_the_run_computed_it():
    """metric() hands back the run's number as is (SI, ratios as fractions), nan included."""
    res = BenchResult(RunResult("PASS", 0, Path("x.mcap"), metrics={"bus_load": 0.31, "overshoot": math.nan}),
                      "p", {})
    assert res.metric("bus_load") == 0.31 and math.isnan(res.metric("overshoot"))


def _processes_naming(text: str) -> list[int]:
    """PIDs of the processes whose command line contains text (Linux /proc)."""
    pids = []
    for name in os.listdir("/proc"):
        if name.isdigit():
            try:
                with open(f"/proc/{name}/cmdline", "rb") as f:
                    if text.encode() in f.read():
                        pids.append(int(name))
            except OSError:
                pass
    return pids


@pytest.mark.slow
def test_ctrl_c_during_a_run_stops_the_session_and_its_processes(pytester: pytest.Pytester):
    import signal
    import time

    _user_project(pytester)
    pytester.makepyfile(test_user="""
        def test_run(hil_bench):
            hil_bench.run("profiles/iepb_smc_492.toml", lockstep=False)

        def test_after():
            pass
        """)
    profile = str(pytester.path / "profiles")  # in the plant's and the ECU's command lines
    logs = pytester.path / "logs"
    proc = subprocess.Popen([sys.executable, "-m", "pytest", "-v", "-p", "no:cacheprovider", "--hil-out", str(logs),
                             str(pytester.path)],
                            cwd=pytester.path, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.monotonic() + 60
        # plant and ECU are up, and the bench has begun its log: the run is under way
        while ((len(_processes_naming(profile)) < 2 or not list(logs.rglob("*.mcap")))
               and time.monotonic() < deadline):
            time.sleep(0.05)
        assert len(_processes_naming(profile)) >= 2 and list(logs.rglob("*.mcap"))
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == pytest.ExitCode.INTERRUPTED, out
    assert "KeyboardInterrupt" in out and "test_after" not in out and "passed" not in out
    assert not _processes_naming(profile)
