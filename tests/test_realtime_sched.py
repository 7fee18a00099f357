"""Real-time scheduling of a real-time run (hil.rt, `hil run --rt auto|off`): what each process asks for and gets.

The runs are real (`hil run` in a subprocess); a process without permission is made by dropping
CAP_SYS_NICE with capsh and RLIMIT_RTPRIO 0 with prlimit (skipped where those tools are missing).
"""

from __future__ import annotations

import gc
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest
from hilrun import hil
from mcap.reader import make_reader

from hil import rt
from hil.bench.rt_run import bench_scheduling
from hil.bench.runner import BenchRun, RunOptions
from hil.bench.suite import SuiteOptions, SuiteRun, load_suite
from hil.errors import InputError
from hil.profile import load_profile

ROOT = Path(__file__).resolve().parents[1]
PROFILE = ROOT / "bench_profiles" / "iepb_smc_492.toml"
ROOT_WITH_NICE = hasattr(os, "sched_setscheduler") and rt._cap_sys_nice()
needs_fifo = pytest.mark.skipif(not ROOT_WITH_NICE, reason="SCHED_FIFO needs CAP_SYS_NICE (CI runs as root)")
no_nice = pytest.mark.skipif(not (shutil.which("capsh") and shutil.which("prlimit") and ROOT_WITH_NICE),
                             reason="capsh and prlimit (as root) make a process without CAP_SYS_NICE")


def _metadata(log: Path) -> dict[str, dict[str, str]]:
    with log.open("rb") as f:
        return {m.name: dict(m.metadata) for m in make_reader(f).iter_metadata()}


def _stops(log: Path) -> dict[str, dict]:
    with log.open("rb") as f:
        events = [json.loads(m.data) for _, _, m in make_reader(f).iter_messages(topics=["/bench/events"])]
    return {e["process"]: e["report"] for e in events if e["kind"] == "process_stop"}


def _fifo(text: str) -> int:
    """The priority in "SCHED_FIFO 80, mlockall, ..."; 0 for anything else."""
    head = text.split(",")[0].split()
    return int(head[1]) if head[0] == "SCHED_FIFO" and len(head) > 1 else 0


# ------------------------------------------------------------------ the plan, the policy objects

def test_off_and_lockstep_get_no_real_time_class():
    assert rt.plan(rt.OFF, lockstep=False) is None
    assert rt.plan(rt.AUTO, lockstep=True) is None


def test_auto_orders_bus_plant_ecu_over_the_bench():
    p = rt.plan(rt.AUTO, lockstep=False)
    assert p["bus"] > p["plant"] > p["ecu"] > p["bench"] >= 1


def test_a_bad_rt_mode_is_bad_input():
    with pytest.raises(InputError, match="--rt") as exc:
        rt.parse_mode("fifo")
    assert exc.value.exit_code == 2
    with pytest.raises(InputError, match="auto or off"):
        BenchRun(load_profile(PROFILE), RunOptions(rt="on", live=False))


def test_hil_run_rejects_a_bad_rt_value(tmp_path):
    res = hil("run", str(PROFILE), "--rt", "always", "--out", str(tmp_path), cwd=tmp_path, timeout=60)
    assert res.returncode == 2 and "--rt" in res.stderr


def test_loop_gc_collects_the_young_generation_only_in_slack_and_at_most_every_n_cycles():
    was = gc.isenabled()
    lg = rt.LoopGc(every=3, slack=1e-3)
    rt.hold_gc(lg)
    try:
        assert not gc.isenabled()
        for _ in range(5):
            rt.in_slack(0.5e-3)  # never enough slack: nothing collected
        assert lg.stats.collections == 0
        rt.in_slack(2e-3)  # enough slack, and 3 cycles since: one young collection
        assert lg.stats.collections == 1 and lg.stats.max_pause_s > 0
        rt.in_slack(2e-3)
        rt.in_slack(2e-3)
        assert lg.stats.collections == 1  # only 2 cycles since the last
    finally:
        rt.hold_gc(None)
    assert gc.isenabled() == was
    rt.in_slack(1.0)  # no loop collector held: a no-op
    assert lg.stats.collections == 1


def test_a_suite_hands_rt_off_to_its_real_time_cases_only(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text(f'[suite]\nname = "s"\n[[cases]]\nprofile = "{PROFILE}"\n')
    suite = load_suite(path)
    case = suite.cases[0]
    argv = SuiteRun(suite, SuiteOptions(out_dir=tmp_path / "a", lockstep=False, rt="off")).run_args(case, [])
    assert argv[argv.index("--rt") + 1] == "off"
    assert "--rt" not in SuiteRun(suite, SuiteOptions(out_dir=tmp_path / "b", lockstep=False)).run_args(case, [])
    assert "--rt" not in SuiteRun(suite, SuiteOptions(out_dir=tmp_path / "c", rt="off")).run_args(case, [])


# ------------------------------------------------------------------ the calls, in processes of their own

def _python(code: str, *wrap: str) -> str:
    res = subprocess.run([*wrap, sys.executable, "-c", code], capture_output=True, text=True, timeout=60,
                         env=dict(os.environ, PYTHONPATH=str(ROOT)))
    assert res.returncode == 0, res.stderr
    return res.stdout.strip()


@needs_fifo
def test_enter_gives_fifo_and_locked_memory_read_back_from_the_os():
    out = _python("import os; from hil import rt; ok, got = rt.enter(80); "
                  "print(ok, got, os.sched_getscheduler(0) == os.SCHED_FIFO, os.sched_getparam(0).sched_priority, "
                  "rt.describe_pid(os.getpid()))")
    assert out == "True ['SCHED_FIFO 80', 'mlockall'] True 80 SCHED_FIFO 80, mlockall"


@needs_fifo
def test_reset_on_fork_keeps_the_bench_children_and_threads_normal():
    out = _python("import os, threading, subprocess, sys; from hil import rt; rt.enter(70, reset_on_fork=True); "
                  "seen = []; t = threading.Thread(target=lambda: seen.append(os.sched_getscheduler(0))); t.start(); "
                  "t.join(); child = subprocess.run([sys.executable, '-c', 'import os; print(os.sched_getscheduler(0))'], "
                  "capture_output=True, text=True).stdout.strip(); "
                  "print(os.sched_getparam(0).sched_priority, seen[0] == os.SCHED_OTHER, child == str(os.SCHED_OTHER))")
    assert out == "70 True True"


@needs_fifo
def test_the_bench_thread_gets_its_scheduling_and_memory_back_after_the_run():
    before = os.sched_getscheduler(0), os.sched_getparam(0).sched_priority
    with bench_scheduling(70) as got:
        assert got == "SCHED_FIFO 70, mlockall"
        assert os.sched_getscheduler(0) & ~os.SCHED_RESET_ON_FORK == os.SCHED_FIFO
        assert rt.describe_pid(os.getpid()) == "SCHED_FIFO 70, mlockall"
    assert (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority) == before
    assert rt.describe_pid(os.getpid()) == "SCHED_OTHER"  # memory unlocked too
    with bench_scheduling(None) as got:
        assert got == "SCHED_OTHER" and os.sched_getscheduler(0) == before[0]


@needs_fifo
def test_a_process_about_to_be_killed_is_demoted_thread_by_thread():
    """hil.rt.demote_process, before the bench SIGKILLs a child on purpose: its teardown (6-8 ms of kernel time
    for a plant with its memory locked) must not run at SCHED_FIFO 80 above the ECU on their shared CPU."""
    code = ("import os, sys, threading, time; from hil import rt; rt.enter(80); "
            "threading.Thread(target=time.sleep, args=(30,), daemon=True).start(); "
            "print(os.getpid(), flush=True); sys.stdin.read()")
    proc = subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
                            env=dict(os.environ, PYTHONPATH=str(ROOT)))
    try:
        pid = int(proc.stdout.readline())
        tids = [int(t) for t in os.listdir(f"/proc/{pid}/task")]
        assert len(tids) >= 2 and all(os.sched_getscheduler(t) == os.SCHED_FIFO for t in tids)
        assert rt.demote_process(pid) == len(tids)
        assert all(os.sched_getscheduler(t) == os.SCHED_OTHER for t in tids)
    finally:
        proc.kill()
        proc.communicate(timeout=10)


@no_nice
def test_without_cap_sys_nice_fifo_is_refused_and_said_so():
    out = _python("from hil import rt; print(rt.ceiling(), rt.enter(80))",
                  "prlimit", "--rtprio=0", "capsh", "--drop=cap_sys_nice", "--", "-c", 'exec "$@"', "capsh")
    assert out == "0 (False, ['SCHED_OTHER (SCHED_FIFO 80 not permitted)'])"


def test_an_rtprio_limit_is_the_ceiling_and_keeps_the_order():
    """Unprivileged with RLIMIT_RTPRIO 10: every priority moves down below 10, the order kept."""
    if not (shutil.which("capsh") and ROOT_WITH_NICE):
        pytest.skip("capsh as root makes a process without CAP_SYS_NICE")
    try:
        subprocess.run(["prlimit", "--rtprio=10", "true"], check=True, capture_output=True)
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("RLIMIT_RTPRIO cannot be raised here (no CAP_SYS_RESOURCE)")
    out = _python("import json, os; from hil import rt; p = rt.plan('auto', False); ok, _ = rt.enter(p['plant']); "
                  "print(json.dumps([rt.ceiling(), p, ok, os.sched_getparam(0).sched_priority]))",
                  "prlimit", "--rtprio=10", "capsh", "--drop=cap_sys_nice", "--", "-c", 'exec "$@"', "capsh")
    top, p, ok, got = json.loads(out)
    assert top == 10 and p["bus"] == 10 and p["bus"] > p["plant"] > p["ecu"] > p["bench"] >= 1
    assert ok and got == p["plant"]


# ------------------------------------------------------------------ real runs

def _run(tmp_path: Path, *extra: str, duration: float = 1.0) -> tuple[subprocess.CompletedProcess[str], Path]:
    res = hil("run", str(PROFILE), "--out", str(tmp_path), "--no-live", "--set", f"duration={duration}", *extra,
              cwd=tmp_path, timeout=120)
    logs = sorted(tmp_path.glob("*.mcap"))
    assert len(logs) == 1, res.stdout + res.stderr
    return res, logs[0]


@pytest.mark.slow
def test_rt_off_runs_everything_at_normal_priority(tmp_path):
    res, log = _run(tmp_path, "--rt", "off")
    assert res.returncode == 0, res.stdout + res.stderr
    meta = _metadata(log)
    assert meta["hil"]["rt"] == "off"
    assert meta["rt"] == {"plant": "SCHED_OTHER", "ecu": "SCHED_OTHER", "bench": "SCHED_OTHER", "bus": "SCHED_OTHER"}
    stops = _stops(log)
    assert stops["plant"]["scheduling"] == stops["ecu"]["scheduling"] == "SCHED_OTHER"
    assert "gc_collections" not in stops["plant"]
    info = hil("info", str(log), cwd=tmp_path, timeout=60)
    assert "Metadata 'rt'" in info.stdout and "SCHED_OTHER" in info.stdout, info.stdout + info.stderr


@pytest.mark.slow
def test_lockstep_has_no_rt_record(tmp_path):
    res, log = _run(tmp_path, "--lockstep", "--engine", "processes", duration=0.3)
    assert res.returncode in (0, 1), res.stdout + res.stderr  # 1: a verdict needs more than 0.3 s
    meta = _metadata(log)
    assert "rt" not in meta and "rt" not in meta["hil"]


def _children(pid: int) -> dict[str, int]:
    """The bench's child processes by role, from /proc (plant, ecu, bus)."""
    out = {}
    try:
        kids = [int(k) for t in os.listdir(f"/proc/{pid}/task")
                for k in Path(f"/proc/{pid}/task/{t}/children").read_text().split()]
    except OSError:
        return out
    for k in kids:
        try:
            cmd = Path(f"/proc/{k}/cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        for role, module in (("plant", b"hil.plant"), ("ecu", b"ecu_sim"), ("bus", b"hil.can.embedded")):
            if module in cmd:
                out[role] = k
    return out


def _live_priorities(proc: subprocess.Popen, deadline: float) -> dict[str, int]:
    """The SCHED_FIFO priority of each child of the running bench, once all three have theirs."""
    while time.monotonic() < deadline and proc.poll() is None:
        kids = _children(proc.pid)
        try:
            prio = {r: os.sched_getparam(p).sched_priority for r, p in kids.items()
                    if os.sched_getscheduler(p) == os.SCHED_FIFO}
        except OSError:
            prio = {}
        if len(prio) == 3:
            threads = [int(Path(f"/proc/{proc.pid}/task/{t}/stat").read_text().rsplit(")", 1)[1].split()[37])
                       for t in os.listdir(f"/proc/{proc.pid}/task")]
            watchdog = rt.TOP + 1  # (hil.rt.FifoWatchdog, above the run's priorities)
            return {**prio, "bench": max(t for t in threads if t != watchdog)}
        time.sleep(0.02)  # polling for a state, with a deadline
    return {}


@needs_fifo
@pytest.mark.slow
def test_rt_auto_as_root_runs_fifo_in_order_read_back_live_and_from_the_log(tmp_path):
    proc = subprocess.Popen([sys.executable, "-m", "hil.cli.main", "run", str(PROFILE), "--out", str(tmp_path),
                             "--no-live", "--set", "duration=3"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, cwd=tmp_path)
    try:
        live = _live_priorities(proc, time.monotonic() + 60)
        out, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert live, "the children never all ran at SCHED_FIFO"
    assert live["bus"] > live["plant"] > live["ecu"] > live["bench"] > 0
    assert proc.returncode in (0, 3), out + err  # 3: the machine, not the scheduling, lost real time
    assert "scheduling: plant SCHED_FIFO 80, ecu SCHED_FIFO 79, bench SCHED_FIFO 70, bus SCHED_FIFO 81" in \
        " ".join(out.split())
    (log,) = tmp_path.glob("*.mcap")
    got = _metadata(log)["rt"]
    assert _fifo(got["bus"]) > _fifo(got["plant"]) > _fifo(got["ecu"]) > _fifo(got["bench"]) > 0
    assert got["plant"] == "SCHED_FIFO 80, mlockall, gc off in loop" and "logger thread SCHED_FIFO 70" in got["bench"]
    stops = _stops(log)
    assert stops["plant"]["scheduling"] == got["plant"] and stops["ecu"]["scheduling"] == got["ecu"]
    for role in ("plant", "ecu"):  # the loop's young collections: a handful, each far below a period
        assert stops[role]["gc_collections"] >= 1 and stops[role]["gc_max_pause_s"] < 1e-3


@no_nice
@pytest.mark.slow
def test_a_bench_without_permission_falls_back_says_so_and_passes(tmp_path):
    cmd = ["prlimit", "--rtprio=0", "capsh", "--drop=cap_sys_nice", "--", "-c", 'exec "$@"', "capsh",
           sys.executable, "-m", "hil.cli.main", "run", str(PROFILE), "--out", str(tmp_path), "--no-live",
           "--set", "duration=1"]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=120, cwd=tmp_path,
                         env=dict(os.environ, PYTHONPATH=str(ROOT)))
    assert res.returncode in (0, 3), res.stdout + res.stderr
    if res.returncode == 3:
        assert "lost real time" in res.stdout + res.stderr
    assert "real time:" in res.stderr and "not permitted" in res.stderr
    (log,) = tmp_path.glob("*.mcap")
    got = _metadata(log)["rt"]
    for role, prio in rt.PRIORITY.items():
        assert got[role].startswith(f"SCHED_OTHER (SCHED_FIFO {prio} not permitted)"), got


def _fifo_child(body: str) -> subprocess.CompletedProcess[str]:
    """`body` in a new interpreter whose main thread took SCHED_FIFO 10 (hil.rt.set_fifo) at time t."""
    if not sys.platform.startswith("linux") or rt.ceiling() <= 0:
        pytest.skip("SCHED_FIFO is not permitted here")
    code = "import os, time\nfrom hil import rt\nassert rt.set_fifo(10) is None\nt = time.monotonic()\n" + body
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    return res


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="SCHED_FIFO, /proc/self/task")
def test_a_fifo_thread_that_stops_sleeping_goes_back_to_normal_scheduling():
    """A loop too slow for its period must not hold a CPU at real-time priority: the watchdog demotes it."""
    res = _fifo_child(
        "while time.monotonic() - t < 3 and os.sched_getscheduler(0) == os.SCHED_FIFO:\n"
        "    pass\n"
        "print(os.sched_getscheduler(0) == os.SCHED_OTHER, round(time.monotonic() - t, 2))\n")
    demoted, after = res.stdout.split()
    assert demoted == "True" and float(after) < 2.0, res.stdout
    assert "used" in res.stderr and "normal scheduling now" in res.stderr


def test_a_fifo_thread_that_sleeps_most_of_its_period_is_left_alone():
    res = _fifo_child(
        "while time.monotonic() - t < 1.5:\n"
        "    s = time.perf_counter()\n"
        "    while time.perf_counter() - s < 0.0003:\n"  # 0.3 ms of work in each 1 ms
        "        pass\n"
        "    time.sleep(0.0007)\n"
        "print(os.sched_getscheduler(0) == os.SCHED_FIFO, len(rt.WATCHDOG.demoted))\n"
    )
    assert res.stdout.split() == ["True", "0"], res.stdout + res.stderr
