"""Suite throughput: a lockstep case's whole process, its loop, and a suite, before (cold processes) and now.

Side by side, interleaved round by round so that both see the same machine:
- `hil run iepb_smc_492 --lockstep` as a user runs it (a new process, wall time to its exit), on the turns
  engine (plant and ECU in the bench's process, the default) and on the processes engine (plant and ECU
  as child processes on the embedded bus, as before); simulated over wall time of the whole process.
- the lockstep loop of the same runs: simulated over the loop's wall time, from the log's verdict
  (`run.sim_s / run.wall_s`).
- `hil suite suites/example.toml --jobs 1` (five 1.6 s cases) warm (the fork server, the default) and cold
  (a new interpreter per case, each case's plant and ECU as processes: the suite as it was), and with
  `--jobs 2`: simulated seconds of all cases per wall second.
- the cost of a case in a warm suite: (suite wall - its start) / cases.
"""

from __future__ import annotations

import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchmarks.core import Result
from hil.log.reader import RunLogReader

NAME = "suite_throughput"
TITLE = "suite throughput: hil run --lockstep as a whole process, its loop, hil suite warm and cold"

ROOT = Path(__file__).resolve().parent.parent
PROFILE = ROOT / "bench_profiles" / "iepb_smc_492.toml"
SUITE = ROOT / "suites" / "example.toml"


def hil_run(engine: str, log: Path, overrides: tuple[str, ...] = ()) -> tuple[float, float, float]:
    """(simulated s, loop wall s, whole process wall s) of one `hil run PROFILE --lockstep --engine ENGINE`."""
    sets = [a for o in overrides for a in ("--set", o)]
    t0 = time.perf_counter()
    res = subprocess.run([sys.executable, "-m", "hil.cli.main", "run", str(PROFILE), "--lockstep", "--engine",
                          engine, "--no-live", "--log", str(log), *sets], capture_output=True, text=True,
                         timeout=300, cwd=ROOT)
    whole = time.perf_counter() - t0
    if res.returncode not in (0, 1):  # a FAIL verdict (a smoke run's short duration) still timed the run
        raise RuntimeError(f"hil run --engine {engine} exited {res.returncode}: {res.stderr[-600:]}")
    with RunLogReader(log) as r:
        run = [v for _t, v in r.iter_json("/bench/verdict")][-1]["run"]
    return float(run["sim_s"]), float(run["wall_s"]), whole


def hil_suite(suite: Path, out: Path, *flags: str) -> tuple[float, float, int]:
    """(simulated s of all cases, wall s, cases) of `hil suite SUITE FLAGS` as a user runs it."""
    t0 = time.perf_counter()
    res = subprocess.run([sys.executable, "-m", "hil.cli.main", "suite", str(suite), "--out", str(out),
                          "--overwrite", "--no-live", *flags], capture_output=True, text=True, timeout=900, cwd=ROOT)
    wall = time.perf_counter() - t0
    if res.returncode not in (0, 1):
        raise RuntimeError(f"hil suite {' '.join(flags)} exited {res.returncode}: {res.stderr[-800:]}")
    cases = json.loads((out / "summary.json").read_text())["cases"]
    sim = 0.0
    for c in cases:
        with RunLogReader(out / c["log"]) as r:
            sim += float([v for _t, v in r.iter_json("/bench/verdict")][-1]["run"]["sim_s"])
    return sim, wall, len(cases)


def _smoke_suite(tmp: Path) -> Path:
    s = tmp / "smoke.toml"
    s.write_text(f'[suite]\nname = "smoke"\nset = {{ duration = "0.3 s" }}\n[[grids]]\nprofile = "{PROFILE}"\n'
                 '[grids.axes]\ncontroller = ["smc", "bangbang"]\n')
    return s


def _runs(r: Result, rounds: int, over: tuple[str, ...], tmp: Path) -> None:
    got: dict[str, list[tuple[float, float, float]]] = {"turns": [], "processes": []}
    for i in range(rounds):  # A B A B
        for engine in got:
            got[engine].append(hil_run(engine, tmp / f"{engine}{i}.mcap", over))
    for engine, label in (("turns", "now"), ("processes", "before")):
        rs = got[engine]
        r.add(f"run_{engine}_whole_rtf", max(s / w for s, _l, w in rs), "x",
              f"{label}: simulated / wall of the whole `hil run --lockstep --engine {engine}` process, best of "
              f"{rounds}; median {statistics.median(s / w for s, _l, w in rs):.2f}x, "
              f"best whole {min(w for _s, _l, w in rs):.3f} s")
        r.add(f"run_{engine}_loop_rtf", max(s / lp for s, lp, _w in rs), "x",
              f"{label}: simulated / wall of the loop, best of {rounds}; median "
              f"{statistics.median(s / lp for s, lp, _w in rs):.2f}x")
    r.add("run_whole_gain", r.figure("run_turns_whole_rtf").value / r.figure("run_processes_whole_rtf").value, "x",
          "turns / processes, whole process")
    r.add("run_loop_gain", r.figure("run_turns_loop_rtf").value / r.figure("run_processes_loop_rtf").value, "x",
          "turns / processes, loop")


def _suites(r: Result, rounds: int, suite: Path, tmp: Path) -> None:
    variants = {"warm_jobs1": ("--jobs", "1"), "cold_jobs1": ("--jobs", "1", "--executor", "cold", "--engine",
                                                              "processes"),
                "warm_jobs2": ("--jobs", "2")}
    got: dict[str, list[tuple[float, float, int]]] = {k: [] for k in variants}
    for _ in range(rounds):
        for k, flags in variants.items():
            got[k].append(hil_suite(suite, tmp / k, *flags))
    for k, rs in got.items():
        sim, wall, cases = min(rs, key=lambda x: x[1])
        label = "before: a new interpreter and 3 processes per case" if k.startswith("cold") else "now"
        r.add(f"suite_{k}_rtf", sim / wall, "x", f"{label}: {cases} cases, {sim:.1f} s simulated in {wall:.2f} s "
              f"wall (best of {rounds}; median {statistics.median(x[1] for x in rs):.2f} s)")
        r.add(f"suite_{k}_s_per_case", wall / cases, "s")
    r.add("suite_jobs1_gain", r.figure("suite_warm_jobs1_rtf").value / r.figure("suite_cold_jobs1_rtf").value, "x",
          "warm / cold, --jobs 1")


def run(size: str) -> Result:
    r = Result(NAME, TITLE, size)
    smoke = size == "smoke"
    over = ("duration=0.3",) if smoke else ()
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        _runs(r, 1 if smoke else 5, over, tmp)
        _suites(r, 1 if smoke else 3, _smoke_suite(tmp) if smoke else SUITE, tmp)
    r.target("run_turns_whole_rtf", ">=", 2.0, "x")
    r.target("run_turns_loop_rtf", ">=", 10.0, "x")
    r.target("suite_warm_jobs1_rtf", ">=", 3.0, "x")
    r.notes.append("turns: the plant and ECU step in the bench's thread on an in-process bus (hil.can.turn_bus), the "
                   "log written by a forked process; warm: each case forked from a process that imported the "
                   "bench once (hil.cli.fork_server); byte-identical logs either way (tests/test_lockstep_engines.py, "
                   "tests/test_suite.py)")
    return r
