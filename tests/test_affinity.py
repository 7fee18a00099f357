"""Lockstep CPU placement (hil.affinity): the chain on one CPU, the bench's logger on the others."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from hil import affinity
from hil.errors import InputError

linux_affinity = pytest.mark.skipif(not hasattr(os, "sched_setaffinity"), reason="needs os.sched_setaffinity")


def test_plan_puts_the_chain_on_one_cpu_and_the_bench_on_the_rest(monkeypatch):
    monkeypatch.setattr(affinity, "allowed_cpus", lambda: [0, 1, 2, 3])
    p = affinity.plan()
    assert p.chain == {3} and p.bench == {0, 1, 2}
    # a suite's jobs side by side get chains on different CPUs
    assert [next(iter(affinity.plan(slot=s).chain)) for s in range(5)] == [3, 2, 1, 0, 3]
    assert affinity.plan(chain_cpu=1).chain == {1}
    assert affinity.plan(chain_cpu=-1) is None
    assert "CPU 3" in p.describe() and "CPU 0,1,2" in p.describe()


def test_plan_leaves_one_cpu_alone_unless_told(monkeypatch):
    monkeypatch.setattr(affinity, "allowed_cpus", lambda: [5])
    assert affinity.plan() is None
    p = affinity.plan(chain_cpu=5)
    assert p.chain == {5} and p.bench == {5}


def test_chain_cpu_option(monkeypatch):
    monkeypatch.setattr(affinity, "allowed_cpus", lambda: [0, 1])
    assert affinity.parse_chain_cpu("auto") is None
    assert affinity.parse_chain_cpu("off") == -1
    assert affinity.parse_chain_cpu("1") == 1
    for bad in ("2", "-3", "one", ""):
        with pytest.raises(InputError, match="--chain-cpu") as err:
            affinity.parse_chain_cpu(bad)
        assert "[0, 1]" in str(err.value)


@linux_affinity
def test_place_process_moves_every_thread_of_a_child():
    cpu = affinity.allowed_cpus()[-1]
    code = "import threading, time; threading.Thread(target=time.sleep, args=(30,)).start(); print('up', flush=True); time.sleep(30)"
    child = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout.readline().strip() == "up"
        assert affinity.place_process(child.pid, frozenset({cpu}))
        tids = os.listdir(f"/proc/{child.pid}/task")
        assert len(tids) == 2
        for tid in tids:
            assert os.sched_getaffinity(int(tid)) == {cpu}
    finally:
        child.kill()
        child.wait(5)
    assert not affinity.place_process(child.pid, frozenset({cpu}))  # gone: False, no exception


@linux_affinity
def test_place_this_thread_moves_only_the_calling_thread():
    import threading

    before = os.sched_getaffinity(0)
    cpu = affinity.allowed_cpus()[0]
    seen = {}

    def worker():
        affinity.place_this_thread(frozenset({cpu}))
        seen["worker"] = os.sched_getaffinity(0)

    t = threading.Thread(target=worker)
    t.start()
    t.join()
    assert seen["worker"] == {cpu}
    assert os.sched_getaffinity(0) == before


@linux_affinity
@pytest.mark.slow
@pytest.mark.parametrize("chain_cpu", [None, -1], ids=["auto", "off"])
def test_a_lockstep_run_places_its_chain_and_says_so_in_the_log(tmp_path, chain_cpu):
    from pathlib import Path

    from hil.bench.runner import BenchRun, RunOptions
    from hil.log.reader import RunLogReader
    from hil.profile import load_profile

    if len(affinity.allowed_cpus()) < 2:
        pytest.skip("one CPU: nothing to place")
    root = Path(__file__).resolve().parents[1]
    p = load_profile(root / "bench_profiles" / "iepb_smc_492.toml", ("duration=0.2 s",))
    run = BenchRun(p, RunOptions(out_dir=tmp_path, live=False, lockstep=True, chain_cpu=chain_cpu,
                                 engine="processes"))  # (the turns engine has one process: nothing to place)
    res = run.run()
    assert res.error is None, res.error
    with RunLogReader(res.log_path) as r:
        meta = r.metadata["hil"]
    if chain_cpu is None:
        chain = affinity.allowed_cpus()[-1]
        assert run.placement.chain == {chain}
        assert meta["cpu_placement"].startswith(f"plant, ECU and embedded bus on CPU {chain},")
        assert res.reports["plant"]["cpus"] == [chain] and res.reports["ecu"]["cpus"] == [chain]
    else:
        assert run.placement is None and "cpu_placement" not in meta
        assert res.reports["plant"]["cpus"] == affinity.allowed_cpus()
