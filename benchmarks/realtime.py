"""Real-time loop quality: a 60 s IEPB run at a 1 ms frame period, as a user runs it.

`hil run bench_profiles/iepb_smc_492.toml --set duration=60` on the embedded bus (and on
vcan0 where it exists): the apply, then 58 s of holding with the loop closed. Figures:

- cycle period jitter, |interval - 1 ms| of consecutive frames on the bus, of the plant
  (PLANT_Sensors) and of the ECU (ECU_MotorCommand), p50/p99/p99.9/max; the bus
  timestamps are the embedded bus server's (or the kernel's on vcan0), so they include
  the transport's own jitter;
- the plant loop's own lateness at its deadlines (its clock's figures) and missed cycles;
- sensor-to-command latency: a sensor frame on the bus -> the next command on the bus;
- CPU of each process (plant, ECU, bench, bus server) as a share of one core;
- bus load;
- the machine's own limit in the same run: cyclictest (rt-tests) at the bench's scheduling class
  and period, just before each bench run, and the bench's jitter as a ratio to it (issue 15: p99
  and max <= 2x cyclictest's); the same with `--rt off` against cyclictest at normal scheduling.
"""

from __future__ import annotations

import math
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from benchmarks import cyclictest
from benchmarks.core import Result

NAME = "realtime"
TITLE = "real-time loop quality: 60 s IEPB run at 1 ms on the embedded bus (and vcan0)"

ROOT = Path(__file__).resolve().parent.parent
PROFILE = ROOT / "bench_profiles" / "iepb_smc_492.toml"


def _cpu_s(pid: int) -> float:
    """utime + stime of a process from /proc (Linux), in s."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return math.nan


def _series(log: Path, name: str) -> np.ndarray:
    from hil.log.reader import RunLogReader

    with RunLogReader(log) as r:
        ts = [t for t, _ in r.iter_json(f"/can/{name}")]
    return np.asarray(ts, dtype=float) / 1e9


def _pct(a: np.ndarray, q: float) -> float:
    return float(np.percentile(a, q)) if a.size else math.nan


def one_run(duration: float, bus: str, chain_cpu: int | None = None, rt: str = "auto") -> dict[str, float]:
    """One real-time run; chain_cpu as `hil run --chain-cpu` (None: auto, -1: off), rt as `hil run --rt`."""
    from hil import rt as hil_rt
    from hil.affinity import place_process, plan
    from hil.bench.runner import BenchRun, RunOptions
    from hil.can.bus import BusSpec
    from hil.can.embedded import start_embedded_bus_process
    from hil.profile import load_profile

    p = load_profile(PROFILE, (f"duration={duration}",))
    period = p.plant.frame_period
    server = None
    if bus == "embedded":
        prio = hil_rt.plan(rt, lockstep=False)  # as hil run schedules the embedded bus it starts itself
        server = start_embedded_bus_process(rt_priority=hil_rt.priority(prio, "bus"))
        spec = server.spec
        placement = plan(chain_cpu)
        if placement is not None:  # as hil run places the embedded bus it starts itself
            place_process(server.pid, placement.chain)
    else:
        spec = BusSpec("socketcan", "vcan0")
    out: dict[str, float] = {}
    try:
        with tempfile.TemporaryDirectory() as tmp:
            log = Path(tmp) / "run.mcap"
            cpu0, wall0 = time.process_time(), time.perf_counter()
            srv0 = _cpu_s(server.pid) if server else math.nan
            res = BenchRun(p, RunOptions(out_dir=Path(tmp), log_path=log, live=False, bus=spec,
                                         chain_cpu=chain_cpu, rt=rt)).run()
            wall = time.perf_counter() - wall0
            out["bench_cpu"] = (time.process_time() - cpu0) / wall
            if server is not None:
                out["server_cpu"] = (_cpu_s(server.pid) - srv0) / wall
            if res.error:
                out["error"] = math.nan
                out["error_text"] = res.error  # type: ignore[assignment]
            sens = _series(log, "PLANT_Sensors")
            cmd = _series(log, "ECU_MotorCommand")
    finally:
        if server is not None:
            server.stop()
    t_start = sens[0] + 0.2 if sens.size else 0.0  # from the closed loop on (start-up excluded)
    s = sens[sens >= t_start]
    c = cmd[cmd >= t_start]
    js = np.abs(np.diff(s) - period)
    jc = np.abs(np.diff(c) - period)
    for tag, j in (("plant", js), ("ecu", jc)):
        for q in (50, 99, 99.9):
            out[f"{tag}_jitter_p{q:g}"] = _pct(j, q)
        out[f"{tag}_jitter_max"] = float(j.max()) if j.size else math.nan
    idx = np.searchsorted(c, s, side="right")
    ok = idx < c.size
    lat = c[idx[ok]] - s[ok]
    out["latency_p50"], out["latency_p99"] = _pct(lat, 50), _pct(lat, 99)
    out["latency_max"] = float(lat.max()) if lat.size else math.nan
    plant, ecu = res.reports.get("plant", {}), res.reports.get("ecu", {})
    out["plant_late_p99"] = float(plant.get("late_p99_s", math.nan))
    out["plant_late_max"] = float(plant.get("late_max_s", math.nan))
    out["missed_cycles"] = float(plant.get("missed_cycles", math.nan))
    out["cycles"] = float(s.size)
    for tag, rep in (("plant", plant), ("ecu", ecu)):
        w = float(rep.get("wall_s", math.nan))
        out[f"{tag}_cpu"] = float(rep.get("cpu_s", math.nan)) / w if w else math.nan
    out["bus_load"] = res.metrics.get("bus_load", math.nan) * 100.0
    return out


def _bench_fifo(rt: str) -> int | None:
    """The plant's SCHED_FIFO priority in a real-time run at `--rt rt` here (None: normal scheduling)."""
    from hil import rt as hil_rt

    prio = hil_rt.plan(rt, lockstep=False)
    return prio["plant"] if prio and hil_rt.ceiling() > 0 else None


def _limit(r: Result, pre: str, period: float, duration: float, fifo: int | None) -> cyclictest.Latency | None:
    """cyclictest at the bench's class and period, just before the bench's run; its figures under `pre`."""
    if cyclictest.available() is None:
        return None
    lat = cyclictest.measure(period, duration, fifo)
    note = f"cyclictest {lat.policy}, {period * 1e3:g} ms, {lat.cycles} wake-ups"
    for key, v in (("p50", lat.p50), ("p99", lat.p99), ("p99.9", lat.p999), ("max", lat.max)):
        r.add(f"{pre}cyclictest_{key}", v, "s", note)
    return lat


def _judged(r: Result, pre: str, f: dict[str, float], lat: cyclictest.Latency | None) -> None:
    """The bench against the machine's limit measured just before it: ratios, and the issue's targets."""
    if lat is not None:
        r.add(f"{pre}plant_jitter_p99_over_cyclictest", f["plant_jitter_p99"] / lat.p99 if lat.p99 else math.nan,
              "x", "plant period jitter p99 / cyclictest p99, same class and period")
        r.add(f"{pre}plant_jitter_max_over_cyclictest", f["plant_jitter_max"] / lat.max if lat.max else math.nan,
              "x", "plant period jitter max / cyclictest max")
        r.target(f"{pre}plant_jitter_p99_over_cyclictest", "<=", 2.0, "x")
        r.target(f"{pre}plant_jitter_max_over_cyclictest", "<=", 2.0, "x")
    r.target(f"{pre}missed_cycles", "<=", 0)
    r.target(f"{pre}latency_p99", "<=", 0.5e-3, "s")


def _add_run(r: Result, pre: str, f: dict[str, float], what: str) -> None:
    if "error_text" in f:
        r.notes.append(f"{what}: the run reported: {f.pop('error_text')}")
        f.pop("error", None)
    for k in ("plant_jitter_p50", "plant_jitter_p99", "plant_jitter_p99.9", "plant_jitter_max",
              "ecu_jitter_p50", "ecu_jitter_p99", "ecu_jitter_p99.9", "ecu_jitter_max",
              "plant_late_p99", "plant_late_max", "latency_p50", "latency_p99", "latency_max"):
        r.add(pre + k, f[k], "s")
    r.add(pre + "missed_cycles", f["missed_cycles"], "", f"of {f['cycles']:.0f} cycles")
    for k in ("plant_cpu", "ecu_cpu", "bench_cpu", "server_cpu"):
        if k in f:
            r.add(pre + k, f[k] * 100.0, "% of a core")
    r.add(pre + "bus_load", f["bus_load"], "%")


def run(size: str) -> Result:
    from hil.can.bus import default_bus_spec
    from hil.profile import load_profile

    r = Result(NAME, TITLE, size)
    duration = 0.6 if size == "smoke" else 60.0
    period = load_profile(PROFILE).plant.frame_period
    if cyclictest.available() is None:
        r.notes.append(cyclictest.INSTALL)
    buses = ["embedded"]
    spec = default_bus_spec()
    if spec is not None and spec.interface == "socketcan":
        buses.append("vcan0")
    fifo = _bench_fifo("auto")
    for bus in buses:
        pre = "" if bus == "embedded" else "vcan0_"
        lat = _limit(r, pre, period, duration, fifo)  # the machine's limit, then the bench: same class, period
        f = one_run(duration, bus)
        _add_run(r, pre, f, bus)
        _judged(r, pre, f, lat)
    if len(buses) == 1:
        r.notes.append("no vcan0 on this machine: the embedded bus only")
    # side by side: normal scheduling (--rt off), a third as long, against cyclictest at normal scheduling
    short = max(0.6, duration / 3)
    lat = _limit(r, "rt_off_", period, short, None)
    f = one_run(short, "embedded", rt="off")
    _add_run(r, "rt_off_", f, "--rt off")
    if lat is not None:
        r.add("rt_off_plant_jitter_p99_over_cyclictest", f["plant_jitter_p99"] / lat.p99 if lat.p99 else math.nan,
              "x")
        r.add("rt_off_plant_jitter_max_over_cyclictest", f["plant_jitter_max"] / lat.max if lat.max else math.nan,
              "x")
    r.notes.append(f"the {duration:g} s run at `hil run`'s defaults: --rt auto ("
                   + (f"the plant at SCHED_FIFO {fifo}" if fifo else "normal scheduling: not permitted here")
                   + "), the plant, the ECU and the bus server on one CPU and the bench on the other (hil.affinity); "
                   f"rt_off_* is a {short:g} s run with --rt off. Each run follows a cyclictest of the same length, "
                   "class and period (cyclictest_*): the bench's plant period jitter |interval - period| of its "
                   "frames' bus timestamps is judged as a ratio to cyclictest's wake-up latency")
    return r
