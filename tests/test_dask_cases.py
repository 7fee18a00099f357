"""`hil suite --executor dask`: the cases as tasks of a Dask cluster (a scheduler and two workers on
127.0.0.1, started and stopped here), each run whole on its worker, its files carried there and back."""

from __future__ import annotations

import contextlib
import io
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import textwrap
import time
import uuid
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest
from rich.console import Console

from hil.bench.case_launch import LAUNCHERS, CaseFiles
from hil.bench.dask_cases import DaskCase, case_job, rebuild
from hil.bench.suite import SuiteOptions, SuiteRun, load_suite, read_verdict
from hil.cli.main import main
from hil.profile import load_profile
from tests.hilrun import hil

ROOT = Path(__file__).resolve().parents[1]
IEPB = ROOT / "bench_profiles" / "iepb_smc_492.toml"
DASK = Path(sys.executable).with_name("dask")


# ------------------------------------------------------------------ a cluster on 127.0.0.1

@dataclass
class Cluster:
    address: str
    folder: Path  # the workers' temporary folder (TMPDIR): their cases' folders are below it
    scheduler: subprocess.Popen
    workers: list[subprocess.Popen] = field(default_factory=list)


def _stop(proc: subprocess.Popen) -> None:
    """By its PID: SIGTERM, then SIGKILL; reaped."""
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
    proc.wait(10)


def _until(what: str, ready, timeout: float = 60.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        got = ready()
        if got:
            return got
        time.sleep(0.1)
    raise AssertionError(f"timed out waiting for {what}")


@contextlib.contextmanager
def local_cluster(folder: Path, n_workers: int = 2) -> Iterator[Cluster]:
    """`dask scheduler` and `dask worker --no-nanny --nthreads 1` subprocesses, stopped by PID whatever happens."""
    distributed = pytest.importorskip("distributed")
    if not DASK.exists():
        pytest.skip(f"no dask command beside {sys.executable}")
    folder.mkdir(parents=True, exist_ok=True)
    sfile = folder / "scheduler.json"
    log = open(folder / "cluster.log", "wb")
    env = dict(os.environ, TMPDIR=str(folder))  # the workers' case folders (a killed worker's stay here)
    procs: list[subprocess.Popen] = []
    try:
        procs.append(subprocess.Popen([str(DASK), "scheduler", "--host", "127.0.0.1", "--port", "0",
                                       "--scheduler-file", str(sfile), "--no-dashboard"],
                                      stdout=log, stderr=log, stdin=subprocess.DEVNULL))
        address = _until("the scheduler's file", lambda: sfile.exists() and json.loads(sfile.read_text() or "{}")
                         .get("address"))
        for i in range(n_workers):
            procs.append(subprocess.Popen([str(DASK), "worker", "--no-nanny", "--nthreads", "1", "--host",
                                           "127.0.0.1", "--no-dashboard", "--name", f"w{i}", "--local-directory",
                                           str(folder / f"w{i}"), "--scheduler-file", str(sfile)],
                                          stdout=log, stderr=log, stdin=subprocess.DEVNULL, env=env))
        with distributed.Client(address, timeout=30, set_as_default=False) as client:
            _until("the workers", lambda: len(client.scheduler_info()["workers"]) == n_workers)
        yield Cluster(address=address, folder=folder, scheduler=procs[0], workers=procs[1:])
    finally:
        for proc in reversed(procs):
            _stop(proc)
        log.close()


@pytest.fixture(scope="module")
def cluster(tmp_path_factory) -> Iterator[Cluster]:
    with local_cluster(tmp_path_factory.mktemp("cluster")) as c:
        yield c


def write_suite(folder: Path, text: str) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "s.toml"
    path.write_text(textwrap.dedent(text))
    return path


def _profile_with_its_own_dbc(folder: Path) -> Path:
    """The SMC profile in a folder of its own that names a DBC below it (a copy of the bench's)."""
    (folder / "dbc").mkdir(parents=True)
    shutil.copy(ROOT / "dbc" / "brake_hil.dbc", folder / "dbc" / "bench.dbc")
    profile = folder / "smc.toml"
    profile.write_text(IEPB.read_text() + '\n[station]\ndbc = "dbc/bench.dbc"\n')
    return profile


def _cases(summary: dict) -> dict[str, dict]:
    keys = ("outcome", "exit_code", "params", "overrides", "metrics", "units", "verdicts", "error")
    return {c["name"]: {k: c[k] for k in keys} for c in summary["cases"]}


# ------------------------------------------------------------------ the case's files travel

def test_a_job_carries_the_profile_and_the_files_it_names_in_their_layout(tmp_path):
    profile = _profile_with_its_own_dbc(tmp_path / "here" / "profiles")
    run_args = [str(profile), "--no-live", "--lockstep", "--chain-cpu", "1", "--set", "seed=3",
                "--set", "plant.supply_voltage=12 V"]
    job = case_job("c", run_args, timeout=10.0, kill_wait=5.0, topic="t")
    assert set(job.files) == {"smc.toml", "dbc/bench.dbc"} and job.profile == "smc.toml"
    assert job.args == ("--no-live", "--lockstep", "--set", "seed=3", "--set", "plant.supply_voltage=12 V")
    assert job.timeout > 10.0  # the worker's own limit comes after the suite's stages
    there = rebuild(tmp_path / "there", job)
    loaded = load_profile(there, ["seed=3"])  # relative paths resolve on the other side
    assert loaded.station.dbc == (tmp_path / "there" / "dbc" / "bench.dbc").resolve()
    assert there.read_bytes() == profile.read_bytes()


def test_a_job_of_a_profile_with_the_bench_dbc_carries_the_profile_alone(tmp_path):
    job = case_job("c", [str(IEPB), "--lockstep"], timeout=10.0, kill_wait=5.0, topic="t")
    assert list(job.files) == ["iepb_smc_492.toml"]


def test_a_job_file_outside_its_folder_is_refused_on_the_worker(tmp_path):
    job = case_job("c", [str(IEPB)], timeout=10.0, kill_wait=5.0, topic="t")
    bad = type(job)(**{**job.__dict__, "files": {"../evil.toml": b""}})
    with pytest.raises(ValueError, match="below its folder"):
        rebuild(tmp_path / "there", bad)
    assert not (tmp_path / "evil.toml").exists()


# ------------------------------------------------------------------ rows of tasks that did not run a case

class _Future:
    def __init__(self, status: str, exc: BaseException | None = None):
        self.status, self.exc = status, exc

    def done(self) -> bool:
        return self.status != "pending"

    def exception(self, timeout=None):
        return self.exc

    def release(self) -> None:
        pass


class _FakeCluster:
    """A launcher whose tasks end as told, to see what rows the suite makes of them."""

    def __init__(self, status: str, exc: BaseException | None = None):
        self.status, self.exc, self.cancelled = status, exc, []
        self.started: dict[str, tuple[float, str]] = {}

    def start(self, case, run_args, files, timeout, slot=0):
        files.clear()
        return DaskCase(self, case, files, timeout, slot, _Future(self.status, self.exc), key=case.name)

    def cancel(self, future) -> None:
        self.cancelled.append(future)
        future.status = "cancelled"

    def close(self) -> None:
        pass


def _suite_on(tmp_path: Path, monkeypatch, launcher) -> list:
    monkeypatch.setitem(LAUNCHERS, "fake", lambda opts: launcher)
    suite = load_suite(write_suite(tmp_path, f'[[cases]]\nname = "one"\nprofile = "{IEPB}"\n'))
    run = SuiteRun(suite, SuiteOptions(out_dir=tmp_path / "out", executor="fake", live=False,
                                       console=Console(file=io.StringIO())))
    return run.run().results


def test_a_task_that_raises_is_an_error_row_with_the_reason(tmp_path, monkeypatch):
    (res,) = _suite_on(tmp_path, monkeypatch, _FakeCluster("error", RuntimeError("the worker ran out of disk")))
    assert res.outcome == "ERROR" and res.exit_code == 3
    assert res.error.startswith("hil suite: error: the case's task failed on the cluster: RuntimeError: the worker "
                                "ran out of disk")


def test_a_case_cancelled_before_it_started_is_not_run(tmp_path, monkeypatch):
    fake = _FakeCluster("pending")
    case = load_suite(write_suite(tmp_path, f'[[cases]]\nname = "one"\nprofile = "{IEPB}"\n')).cases[0]
    files = CaseFiles(tmp_path / "one.mcap", tmp_path / "one.out", tmp_path / "one.err")
    running = fake.start(case, [str(IEPB)], files, 10.0)
    running.interrupted = True
    running.signal_group(signal.SIGINT)  # Ctrl-C: queued, so cancelled
    assert fake.cancelled and running.exited()
    assert running.not_run == "not run: the suite was interrupted"


# ------------------------------------------------------------------ bad input (exit 2, quickly)

def test_dask_without_a_scheduler_is_bad_input(tmp_path, capsys):
    suite = write_suite(tmp_path, f'[[cases]]\nprofile = "{IEPB}"\n')
    assert main(["suite", str(suite), "--executor", "dask", "--out", str(tmp_path / "out")]) == 2
    assert "--scheduler tcp://HOST:PORT" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_dask_without_the_package_names_the_extra(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "distributed", None)  # (import distributed: ImportError)
    suite = write_suite(tmp_path, f'[[cases]]\nprofile = "{IEPB}"\n')
    assert main(["suite", str(suite), "--executor", "dask", "--scheduler", "tcp://127.0.0.1:1",
                 "--out", str(tmp_path / "out")]) == 2
    assert "pip install 'brake-hil[cluster]'" in capsys.readouterr().err


def test_dask_with_a_bus_given_is_bad_input(tmp_path, capsys):
    pytest.importorskip("distributed")
    suite = write_suite(tmp_path, f'[[cases]]\nprofile = "{IEPB}"\n')
    assert main(["suite", str(suite), "--executor", "dask", "--scheduler", "tcp://127.0.0.1:1",
                 "--bus", "socketcan:vcan9", "--out", str(tmp_path / "out")]) == 2
    assert "no bus flags with --executor dask" in capsys.readouterr().err


def test_an_unreachable_scheduler_is_bad_input_within_seconds(tmp_path, capsys):
    pytest.importorskip("distributed")
    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    suite = write_suite(tmp_path, f'[[cases]]\nprofile = "{IEPB}"\n')
    t0 = time.monotonic()
    assert main(["suite", str(suite), "--executor", "dask", "--scheduler", f"tcp://127.0.0.1:{port}",
                 "--out", str(tmp_path / "out")]) == 2
    assert time.monotonic() - t0 < 15
    err = capsys.readouterr().err
    assert f"cannot connect to the Dask scheduler at tcp://127.0.0.1:{port}" in err and "key '--scheduler'" in err
    assert not (tmp_path / "out").exists()


# ------------------------------------------------------------------ on the cluster

@pytest.mark.slow
def test_a_suite_on_the_cluster_gives_the_summary_a_local_run_gives(tmp_path, cluster):
    profile = _profile_with_its_own_dbc(tmp_path / "profiles")
    suite = write_suite(tmp_path / "suites", f"""
        [suite]
        name = "small"
        set = {{ duration = "0.3 s" }}
        [[cases]]
        name = "ecu_refuses"
        profile = "../profiles/{profile.name}"
        set = {{ "ecu.smc.gee" = 0.03 }}
        [[grids]]
        profile = "../profiles/{profile.name}"
        [grids.axes]
        seed = [1, 2]
        "plant.screw_friction" = [0.25]
        """)
    runs = {}
    for executor, extra in (("local", ["--jobs", "2"]), ("dask", ["--scheduler", cluster.address])):
        out = tmp_path / executor
        res = hil("suite", str(suite), "--out", str(out), "--executor", executor, *extra, "--no-live",
                  cwd=tmp_path, timeout=240, retry_lost_real_time=False)
        assert res.returncode == 3, res.stdout + res.stderr  # an ERROR among the cases
        runs[executor] = json.loads((out / "summary.json").read_text())
        for c in runs[executor]["cases"]:
            assert (out / c["log"]).is_file() and (out / "cases" / f"{c['name']}.stderr.txt").is_file()
    assert runs["dask"]["counts"] == runs["local"]["counts"]
    assert _cases(runs["dask"]) == _cases(runs["local"])  # identical metrics: lockstep
    assert [c["outcome"] for c in runs["dask"]["cases"]] == ["ERROR", "FAIL", "FAIL"]
    assert "gee" in runs["dask"]["cases"][0]["error"]


def _children(pid: int) -> list[tuple[int, str]]:
    """(pid, cmdline) of the processes whose parent is pid (Linux /proc)."""
    out = []
    for name in os.listdir("/proc"):
        if name.isdigit():
            with contextlib.suppress(OSError, IndexError, ValueError):
                with open(f"/proc/{name}/stat") as f:
                    if int(f.read().rsplit(")", 1)[1].split()[1]) == pid:
                        out.append((int(name), Path(f"/proc/{name}/cmdline").read_text().replace("\0", " ")))
    return out


def _gone(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] == "Z"
    except OSError:
        return True


@pytest.mark.slow
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="/proc, PR_SET_PDEATHSIG")
def test_a_worker_killed_mid_case_has_its_case_run_again_elsewhere(tmp_path):
    distributed = pytest.importorskip("distributed")
    suite = write_suite(tmp_path / "suites", f"""
        [suite]
        set = {{ duration = "1.6 s" }}
        [[grids]]
        profile = "{IEPB}"
        [grids.axes]
        seed = [1, 2]
        """)
    out = tmp_path / "out"
    with local_cluster(tmp_path / "cluster") as c, \
            distributed.Client(c.address, timeout=30, set_as_default=False) as client:
        proc = subprocess.Popen([sys.executable, "-m", "hil.cli.main", "suite", str(suite), "--out", str(out),
                                 "--executor", "dask", "--scheduler", c.address, "--no-live"],
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, cwd=tmp_path, text=True)
        try:
            pids = client.run(os.getpid)  # worker address -> its PID, as the cluster knows it
            ours = {w.pid for w in c.workers}
            assert set(pids.values()) == ours

            def a_worker_running_a_case():
                for addr, keys in client.processing().items():
                    runs = [p for p, cmd in _children(pids[addr]) if "hil.cli.main run" in cmd]
                    if keys and runs:
                        return pids[addr], runs
                return None

            victim, orphans = _until("a case running on a worker", a_worker_running_a_case, timeout=120)
            os.kill(victim, signal.SIGKILL)  # mid-case, by its PID
            text, _ = proc.communicate(timeout=300)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.communicate()
        survivor = next(w for w in c.workers if w.pid != victim)
        assert survivor.poll() is None
    assert proc.returncode == 0, text
    summary = json.loads((out / "summary.json").read_text())
    assert [x["outcome"] for x in summary["cases"]] == ["PASS", "PASS"], text
    assert all((out / x["log"]).is_file() for x in summary["cases"])
    _until("the killed worker's case to stop (PR_SET_PDEATHSIG)", lambda: all(_gone(p) for p in orphans), 30)


@pytest.mark.slow
def test_a_case_past_its_timeout_on_the_cluster_is_stopped_there_and_is_an_error(tmp_path, cluster):
    name = f"slow-{uuid.uuid4().hex[:8]}"
    suite = write_suite(tmp_path, f'[[cases]]\nname = "{name}"\nprofile = "{IEPB}"\nset = {{ duration = "60 s" }}\n')
    out = tmp_path / "out"
    res = hil("suite", str(suite), "--out", str(out), "--case-timeout", "4", "--executor", "dask", "--scheduler",
              cluster.address, "--no-live", cwd=tmp_path, timeout=180, retry_lost_real_time=False)
    assert res.returncode == 3, res.stdout + res.stderr
    (case,) = json.loads((out / "summary.json").read_text())["cases"]
    assert case["outcome"] == "ERROR" and case["error"].startswith("timed out"), case

    def left_on_the_workers():
        return [p for w in cluster.workers for p, cmd in _children(w.pid) if name in cmd]
    _until("the worker's subprocess to be gone", lambda: not left_on_the_workers(), 30)


@pytest.mark.slow
def test_ctrl_c_cancels_the_queued_cases_and_the_running_ones_finish_their_logs(tmp_path, cluster):
    tag = uuid.uuid4().hex[:8]
    suite = write_suite(tmp_path, f"""
        [suite]
        set = {{ duration = "60 s" }}
        [[grids]]
        profile = "{IEPB}"
        name = "{tag}"
        [grids.axes]
        seed = [1, 2, 3, 4]
        """)
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "hil.cli.main", "suite", str(suite), "--out", str(out),
                             "--executor", "dask", "--scheduler", cluster.address, "--no-live"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, cwd=tmp_path, text=True)
    try:  # two cases logging on the two workers (their logs begun), two queued
        _until("two cases running", lambda: len(list(cluster.folder.glob(f"hil-case-*/out/{tag}-*.mcap"))) == 2,
               timeout=120)
        proc.send_signal(signal.SIGINT)
        text, _ = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 130, text
    cases = json.loads((out / "summary.json").read_text())["cases"]
    assert sorted(c["outcome"] for c in cases) == ["ABORTED", "ABORTED", "NOT_RUN", "NOT_RUN"], text
    for c in cases:
        if c["outcome"] == "ABORTED":
            # 130; in about one run of ten here -2, a SIGINT at the very end of its exit (not traced yet): the
            # log is finished and says ABORTED either way, which is what the suite reports (asserted below)
            assert (out / c["log"]).is_file() and c["exit_code"] in (130, -signal.SIGINT)
            assert read_verdict(out / c["log"])[0]["outcome"] == "ABORTED"
        else:
            assert c["error"] == "not run: the suite was interrupted" and c["log"] is None
    _until("the workers' subprocesses to be gone",
           lambda: not [p for w in cluster.workers for p, cmd in _children(w.pid) if tag in cmd], 30)
