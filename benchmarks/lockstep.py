"""Lockstep throughput: simulated seconds per wall second through the real bus path.

Three ways, side by side on the same profile (iepb_smc_492, 1.6 s, SMC to 492 rad):
- `hil run --lockstep` on the embedded bus: the bench, the plant and the ECU in three
  processes and python-can-remote's server in a fourth, every frame logged (the
  loop's figure, and the whole command's wall time including start-up);
- the same PlantProcess and EcuProcess loops in threads of one process on python-can's
  `virtual` bus, with the bench's request schedule and no logging: what the loop costs
  without a transport between processes;
- the IEPB paper suite (suites/iepb_paper.toml, 27 cases) end to end with --jobs 1 and 2.
"""

from __future__ import annotations

import itertools
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import can

from benchmarks.core import Result

NAME = "lockstep"
TITLE = "lockstep throughput: simulated / wall time on the embedded bus, in-process, and the IEPB paper suite"

ROOT = Path(__file__).resolve().parent.parent
PROFILE = ROOT / "bench_profiles" / "iepb_smc_492.toml"
SUITE = ROOT / "suites" / "iepb_paper.toml"
_channels = itertools.count()


class _Stop:
    """StopFlag's interface without signal handlers (threads cannot install them)."""

    def __init__(self) -> None:
        self.set = False

    def check_parent(self) -> bool:
        return self.set


def embedded_run(overrides: tuple[str, ...], chain_cpu: int | None = None) -> tuple[float, float, float]:
    """(simulated s, loop wall s, whole run wall s) of one lockstep run on the embedded bus (BenchRun, the processes
    engine: plant and ECU as child processes; suite_throughput measures the turns engine).

    chain_cpu as `hil run --chain-cpu`: None (auto) places the plant, ECU and bus on one CPU, -1 does not.
    """
    from hil.bench.runner import BenchRun, RunOptions
    from hil.profile import load_profile

    p = load_profile(PROFILE, overrides)
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        res = BenchRun(p, RunOptions(out_dir=Path(tmp), live=False, lockstep=True, chain_cpu=chain_cpu,
                                     engine="processes")).run()
        whole = time.perf_counter() - t0
    if res.error:
        raise RuntimeError(f"lockstep run failed: {res.error}")
    return res.sim_s or 0.0, res.wall_s or float("nan"), whole


def in_process_run(overrides: tuple[str, ...]) -> tuple[float, float]:
    """(simulated s, wall s) of the plant and ECU loops on python-can's virtual bus, in threads on one CPU
    (as `hil run --lockstep` places its chain: GIL hand-offs across CPUs cost as much as process wake-ups)."""
    import os

    before = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else None
    if before and len(before) > 1:
        os.sched_setaffinity(0, {max(before)})  # the threads started below inherit it
    try:
        return _in_process_run(overrides)
    finally:
        if before and len(before) > 1:
            os.sched_setaffinity(0, before)


def _in_process_run(overrides: tuple[str, ...]) -> tuple[float, float]:
    from ecu_sim.ecu import EcuProcess
    from hil.bench.runner import CTRL_LABEL, MODE_LABEL, TTYPE_LABEL
    from hil.can.codec import FrameCodec, enum_value, load_dbc
    from hil.can.e2e import AliveCounter
    from hil.lockstep import request_ticks, ticks
    from hil.plant.process import PlantProcess
    from hil.profile import load_profile

    p = load_profile(PROFILE, overrides)
    db = load_dbc(p.station.dbc)
    codec = FrameCodec(db, p.station.role_map(None))
    channel = f"hil-bench-lockstep-{next(_channels)}"
    buses = [can.Bus(interface="virtual", channel=channel) for _ in range(3)]
    plant_bus, ecu_bus, bench_bus = buses
    try:
        plant = PlantProcess(p.plant, p.run, plant_bus, codec, lockstep=True)
        ecu = EcuProcess(p.ecu, p.run, ecu_bus, codec, lockstep=True)
        stops = [_Stop(), _Stop()]
        threads = [threading.Thread(target=plant.run, args=(stops[0],), daemon=True),
                   threading.Thread(target=ecu.run, args=(stops[1],), daemon=True)]
        rq = codec["request"]
        sig = rq.spec.signals
        mode = {k: enum_value(db, rq.name, sig["mode"], v) for k, v in MODE_LABEL.items()}
        ttype = {k: enum_value(db, rq.name, sig["target_type"], v) for k, v in TTYPE_LABEL.items()}
        ctrl = {k: enum_value(db, rq.name, sig["controller"], v) for k, v in CTRL_LABEL.items()}
        counter = AliveCounter()
        pending = list(request_ticks(p.requests, p.duration, p.plant.frame_period))
        n = ticks(p.duration, p.plant.frame_period)
        cmd = codec["command"]

        def send_due(tick: int) -> None:
            while pending and pending[0].tick <= tick:
                r = pending.pop(0)
                bench_bus.send(rq.encode({"mode": mode[r.step.mode], "target": r.target,
                                          "target_type": ttype[r.step.target_type],
                                          "controller": ctrl[r.step.controller]}, counter.next()))

        for t in threads:
            t.start()
        t0 = time.perf_counter()
        tick = 0
        send_due(0)
        while tick < n:
            msg = bench_bus.recv(5.0)
            if msg is None:
                raise RuntimeError(f"in-process lockstep stalled at tick {tick}")
            if msg.arbitration_id == cmd.frame_id:
                tick += 1
                send_due(tick)
        wall = time.perf_counter() - t0
        for s in stops:
            s.set = True
        for t in threads:
            t.join(2.0)
        return tick * p.plant.frame_period, wall
    finally:
        for b in buses:
            b.shutdown()


_ROUND_TRIP = """
import os, select, socket, sys, time
a_cpu, b_cpu, n = int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3])
ls = socket.socket(); ls.bind(("127.0.0.1", 0)); ls.listen()
a = socket.create_connection(ls.getsockname()); b, _ = ls.accept(); ls.close()
for s in (a, b): s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
msg = bytes(25)  # a websocket frame of one CAN frame
pid = os.fork()
if pid == 0:
    os.sched_setaffinity(0, {b_cpu})
    for _ in range(n):
        select.select([b], [], [], 5); b.recv(64); b.send(msg)
    os._exit(0)
os.sched_setaffinity(0, {a_cpu})
t0, c0 = time.perf_counter(), time.process_time()
for _ in range(n):
    a.send(msg); select.select([a], [], [], 5); a.recv(64)
print((time.perf_counter() - t0) / n * 1e6, (time.process_time() - c0) / n * 1e6)
os.waitpid(pid, 0)
"""


def round_trip_us(same_cpu: bool, n: int = 5000) -> tuple[float, float] | None:
    """(wall, sender's CPU) us of a TCP loopback round trip between two processes, on one CPU or across
    two: what a lockstep tick pays per hop (None where this process may use fewer than 2 CPUs)."""
    import os

    cpus = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    if len(cpus) < 2:
        return None
    a, b = cpus[-1], cpus[-1] if same_cpu else cpus[0]
    out = subprocess.run([sys.executable, "-c", _ROUND_TRIP, str(a), str(b), str(n)], capture_output=True,
                         text=True, timeout=120, check=True).stdout.split()
    return float(out[0]), float(out[1])


def suite_run(suite: Path, jobs: int) -> tuple[int, float]:
    """(cases, wall s) of `hil suite SUITE --jobs N` as a user runs it."""
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        res = subprocess.run([sys.executable, "-m", "hil.cli.main", "suite", str(suite), "--jobs", str(jobs),
                              "--out", tmp], capture_output=True, text=True, timeout=900)
        wall = time.perf_counter() - t0
        if res.returncode not in (0, 1):
            raise RuntimeError(f"hil suite exited {res.returncode}: {res.stderr[-800:]}")
        import json

        cases = len(json.loads((Path(tmp) / "summary.json").read_text())["cases"])
    return cases, wall


def _smoke_suite(tmp: Path) -> Path:
    s = tmp / "smoke.toml"
    s.write_text(f'[suite]\nname = "smoke"\nset = {{ duration = "0.2 s" }}\n[[grids]]\nprofile = "{PROFILE}"\n'
                 '[grids.axes]\ncontroller = ["smc", "bangbang"]\n')
    return s


def run(size: str) -> Result:
    r = Result(NAME, TITLE, size)
    smoke = size == "smoke"
    over = ("duration=0.3",) if smoke else ()
    rounds = 1 if smoke else 5
    for same, label in ((True, "same_cpu"), (False, "cross_cpu")):
        rt = [round_trip_us(same, 500 if smoke else 5000) for _ in range(1 if smoke else 3)]
        if rt[0] is not None:
            wall, cpu = min(rt)
            r.add(f"round_trip_{label}_us", wall, "us", "TCP loopback round trip between two processes "
                  f"({'one CPU' if same else 'across CPUs'}), best of rounds")
            r.add(f"round_trip_{label}_cpu_us", cpu, "us", "the sender's CPU time per round trip")
    emb, off = [], []
    for _ in range(rounds):  # interleaved, so that both see the same machine
        emb.append(embedded_run(over))
        off.append(embedded_run(over, chain_cpu=-1))
    sim, loop, whole = max(emb, key=lambda e: e[0] / e[1])  # the best of the rounds: the machine is shared
    r.add("embedded_sim_s", sim, "s")
    r.add("embedded_speedup", sim / loop, "x", "simulated / wall time of the loop, best of rounds "
          "(plant, ECU and bus on one CPU: --chain-cpu auto)")
    r.add("embedded_speedup_median", statistics.median(e[0] / e[1] for e in emb), "x", "median of the rounds")
    r.add("embedded_whole_run_s", whole, "s", "the whole run incl. starting 3 processes and the bus")
    r.add("unplaced_speedup", max(e[0] / e[1] for e in off), "x", "the same with --chain-cpu off, best of rounds")
    r.add("unplaced_speedup_median", statistics.median(e[0] / e[1] for e in off), "x")
    inp = [in_process_run(over) for _ in range(rounds)]
    sim_i, wall_i = max(inp, key=lambda e: e[0] / e[1])
    r.add("in_process_speedup", sim_i / wall_i, "x", "plant + ECU loops in threads on python-can's virtual bus, "
          "one CPU")
    r.add("embedded_vs_in_process", (sim / loop) / (sim_i / wall_i), "x")
    r.target("embedded_speedup", ">=", 3.0, "x")
    with tempfile.TemporaryDirectory() as tmp:
        suite = _smoke_suite(Path(tmp)) if smoke else SUITE
        for jobs in (1, 2):
            cases, wall = suite_run(suite, jobs)
            r.add(f"suite_jobs{jobs}_wall_s", wall, "s", f"{cases} cases end to end")
            r.add(f"suite_jobs{jobs}_s_per_case", wall / cases, "s")
    r.add("suite_jobs2_gain", r.figure("suite_jobs1_wall_s").value / r.figure("suite_jobs2_wall_s").value, "x")
    r.notes.append("the embedded-bus loop is a relay plant -> server -> ECU -> server -> plant; a wake-up across "
                   "CPUs costs 55-70 us here, so the chain shares one CPU (hil.affinity); "
                   "a suite case is bound by starting 4 Python processes (bench, bus, plant, ECU)")
    return r
