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
- bus load.
"""

from __future__ import annotations

import math
import os
import tempfile
import time
from pathlib import Path

import numpy as np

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
        server = start_embedded_bus_process(rt_priority=prio["bus"] if prio else 0)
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


def run(size: str) -> Result:
    from hil.can.bus import default_bus_spec

    r = Result(NAME, TITLE, size)
    duration = 0.6 if size == "smoke" else 60.0
    buses = ["embedded"]
    spec = default_bus_spec()
    if spec is not None and spec.interface == "socketcan":
        buses.append("vcan0")
    for bus in buses:
        f = one_run(duration, bus)
        if "error_text" in f:
            r.notes.append(f"{bus}: the run reported: {f.pop('error_text')}")
            f.pop("error", None)
        pre = "" if bus == "embedded" else "vcan0_"
        for k in ("plant_jitter_p50", "plant_jitter_p99", "plant_jitter_p99.9", "plant_jitter_max",
                  "ecu_jitter_p50", "ecu_jitter_p99", "ecu_jitter_p99.9", "ecu_jitter_max",
                  "plant_late_p99", "plant_late_max", "latency_p50", "latency_p99", "latency_max"):
            r.add(pre + k, f[k], "s")
        r.add(pre + "missed_cycles", f["missed_cycles"], "", f"of {f['cycles']:.0f} cycles")
        for k in ("plant_cpu", "ecu_cpu", "bench_cpu", "server_cpu"):
            if k in f:
                r.add(pre + k, f[k] * 100.0, "% of a core")
        r.add(pre + "bus_load", f["bus_load"], "%")
        r.target(pre + "plant_jitter_p99", "<=", 100e-6, "s")
        r.target(pre + "plant_jitter_max", "<=", 1e-3, "s")
        r.target(pre + "missed_cycles", "<=", 0)
        r.target(pre + "latency_p99", "<=", 1e-3, "s")
    if len(buses) == 1:
        r.notes.append("no vcan0 on this machine: the embedded bus only")
    # side by side: the same run with the processes left to the OS (--chain-cpu off), a third as long
    f = one_run(max(0.6, duration / 3), "embedded", chain_cpu=-1)
    if "error_text" in f:
        r.notes.append(f"unplaced: the run reported: {f.pop('error_text')}")
    for k in ("plant_jitter_p99", "plant_jitter_max", "latency_p50", "latency_p99", "latency_max"):
        r.add("unplaced_" + k, f[k], "s", "the same, --chain-cpu off")
    r.add("unplaced_missed_cycles", f["missed_cycles"], "", f"of {f['cycles']:.0f} cycles")
    r.notes.append("the 60 s run has the plant, the ECU and the bus server on one CPU and the bench on the other "
                   "(hil run's default, hil.affinity); unplaced_* is a 20 s run with --chain-cpu off")
    return r
