"""A foreign ECU closes the loop: `hil run --ecu external` against a separate program that knows
only the DBC (tests/foreign_ecu/ecu.py: python-can and cantools, its own controller and E2E), on
the embedded bus. The log and the verdicts are as complete as with the virtual ECU; an ECU that
never answers is exit 3 naming what was heard on the bus.

(An external ECU that goes silent mid-run, role maps naming a missing signal and bad role maps
are in test_foreign_ecu.py.)
"""

from __future__ import annotations

import ast
import math
import re
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from hilrun import hil, note_retry

from hil.can.embedded import start_embedded_bus_process
from hil.log.reader import RunLogReader

ROOT = Path(__file__).resolve().parents[1]
PROGRAM = ROOT / "tests" / "foreign_ecu" / "ecu.py"
FOREIGN_DBC = ROOT / "tests" / "foreign_ecu" / "foreign.dbc"
BENCH_PROFILE = ROOT / "bench_profiles" / "iepb_smc_492.toml"
FOREIGN_PROFILE = ROOT / "tests" / "foreign_ecu" / "profile.toml"
TARGET = 492.0  # rad, both profiles

#: the foreign ECU's sensor timeout here: this shared 2-core test machine stalls the bus for up to
#: ~100 ms under load (its default, 50 ms, is for a quiet machine)
ECU_TIMEOUT = ["--sensor-timeout", "0.15"]

#: case -> (profile, the ECU program's flags, hil run's flags, its command and status messages)
CASES = {
    "bench DBC": (BENCH_PROFILE, [], [], "ECU_MotorCommand", "ECU_Status"),
    "bench DBC, E2E off": (BENCH_PROFILE, ["--e2e", "off"], ["--e2e", "off"], "ECU_MotorCommand", "ECU_Status"),
    "its own DBC": (FOREIGN_PROFILE, ["--dbc", str(FOREIGN_DBC)], [], "MotCmd", "EcuStat"),
}


def test_the_program_imports_nothing_of_the_bench():
    """Its source imports only the standard library, python-can and cantools (the running program is
    checked with -X importtime in the loop tests below)."""
    tree = ast.parse(PROGRAM.read_text())
    top = {a.name.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    top |= {n.module.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module}
    assert top - set(sys.stdlib_module_names) == {"can", "cantools"}, top


def _imported(stderr: str) -> set[str]:
    """Top-level modules a `python -X importtime` run imported."""
    return {m.group(1).strip().split(".")[0] for m in re.finditer(r"^import time:.*\|\s*(\S+)\s*$", stderr, re.M)}


class ForeignEcu:
    """The program on a bus, as a child process; stopped (SIGINT, then killed) and reaped by PID."""

    def __init__(self, url: str, flags: list[str]):
        self.proc = subprocess.Popen([sys.executable, "-X", "importtime", str(PROGRAM), "-i", "remote", "-c", url,
                                      *flags], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                     stdin=subprocess.DEVNULL)
        self.out = self.err = ""

    def stop(self) -> tuple[str, str]:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
        try:
            self.out, self.err = self.proc.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.out, self.err = self.proc.communicate()
        return self.out, self.err


def _run_against_foreign_ecu(tmp_path: Path, case: str, attempt: int) -> tuple:
    profile, ecu_flags, run_flags, _, _ = CASES[case]
    log = tmp_path / f"external-{attempt}.mcap"
    with start_embedded_bus_process() as server:
        ecu = ForeignEcu(server.url, [*ECU_TIMEOUT, *ecu_flags])
        try:
            res = hil("run", str(profile), "--ecu", "external", "--bus", f"remote:{server.url}", *run_flags,
                      "--log", str(log), "--no-live", cwd=tmp_path, timeout=120)
        finally:
            out, err = ecu.stop()
    return res, log, out, err


def _record(log: Path) -> tuple[dict, dict[str, int], dict[str, list[dict]]]:
    with RunLogReader(log) as r:
        assert r.complete
        verdict = [o for _, o in r.iter_json("/bench/verdict")][-1]
        topics = r.topics()
        decoded = {t: [o for _, o in r.iter_json(t)] for t in topics if t.startswith(("/can/", "/plant/"))
                   and t != "/can/frames"}
    return verdict, topics, decoded


_virtual_names: dict[Path, set[str]] = {}
#: metrics of real time only: a lockstep run has none of them (hil.bench.runner: in simulated time
#: every frame of a tick has the tick's time), and the loop reports of the bench's own processes
REAL_TIME_ONLY = ("plant_jitter_", "latency_", "plant_loop_", "ecu_loop_")


def _virtual_metric_names(profile: Path, tmp_path: Path) -> set[str]:
    """The metric names of a virtual-ECU run of the same profile, but those of real time only.

    The run is a lockstep one: deterministic, so it reaches HOLD and has every metric that
    depends on what happens in a run, however loaded this shared machine is (a real-time run of
    the virtual ECU here was spoiled three times in a row by "the bench lost real time")."""
    if profile not in _virtual_names:
        log = tmp_path / "virtual-lockstep.mcap"
        res = hil("run", str(profile), "--lockstep", "--log", str(log), "--no-live", cwd=tmp_path, timeout=120)
        assert res.returncode == 0, res.stdout + res.stderr
        verdict, _, _ = _record(log)
        _virtual_names[profile] = {m["name"] for m in verdict["metrics"]}
    return {n for n in _virtual_names[profile] if not n.startswith(REAL_TIME_ONLY)}


@pytest.mark.slow
@pytest.mark.parametrize("case", list(CASES))
def test_a_foreign_ecu_closes_the_loop(tmp_path, case):
    profile, _, _, command, status = CASES[case]
    for attempt in range(2):
        res, log, out, err = _run_against_foreign_ecu(tmp_path, case, attempt)
        assert res.returncode in (0, 1), res.stdout + res.stderr + err[-2000:]
        verdict, topics, decoded = _record(log)
        if res.returncode == 0:
            break
        # a real-time loop through a Python ECU on this shared 2-core machine: a stall of the bus
        # while the motor runs at full duty overshoots (the plant holds the last command), a longer
        # one faults the ECU. Such a run is made once more, saying why; the loop must pass then.
        m = {x["name"]: x["value"] for x in verdict["metrics"]}
        note_retry(f"run {attempt} failed: {[v['metric'] for v in verdict['verdicts'] if not v['passed']]}, "
                   f"ECU states {[c['state'] for c in verdict['ecu_state_changes']]}, "
                   f"largest sensor gap {m.get('plant_jitter_max')} s over the period")
    # exit code as the verdicts say, and they pass
    passed = all(v["passed"] for v in verdict["verdicts"])
    assert res.returncode == (0 if passed else 1) and verdict["outcome"] == ("PASS" if passed else "FAIL")
    assert passed, verdict["verdicts"]
    assert "PASS" in res.stdout

    # the ECU's frames, decoded by the DBC: a command per control step (per sensor frame, or per
    # mailbox of them on a loaded machine), its status every 10 ms
    assert topics[f"/can/{command}"] > 300 and topics[f"/can/{status}"] > 50
    states = {o[next(k for k in o if "State" in k)] for o in decoded[f"/can/{status}"]}
    assert {1, 2} <= states  # APPLY, then HOLD
    duty_key = next(k for k in decoded[f"/can/{command}"][0] if "Duty" in k)
    duties = [o[duty_key] for o in decoded[f"/can/{command}"]]
    assert max(duties) > 0.5 * max(abs(d) for d in duties) > 0 and duties[-1] == 0  # applied, then the power cut
    # the bench accepted every counter and CRC the foreign ECU made, and the ECU every one of ours
    if "--e2e" not in CASES[case][1]:
        e2e = verdict["e2e_bench"]["status"]
        assert e2e["ok"] > 100 and e2e["crc_error"] == 0 and e2e["wrong_sequence"] == 0 and e2e["repeated"] == 0
    else:
        assert "status" not in verdict["e2e_bench"]  # nothing checked
    assert re.search(r"foreign-ecu: frames_sent=[1-9]\d* frames_received=[1-9]\d* rejected=0 ", out), out

    # as complete as with the virtual ECU: the same metrics, and the real-time ones (but the virtual
    # ECU process's own loop report, ecu_loop_*, which an external ECU does not give); the plant's truth
    names = {m["name"] for m in verdict["metrics"]}
    virtual = _virtual_metric_names(profile, tmp_path)
    judged = {n for n in names if not n.startswith(REAL_TIME_ONLY)}
    # the virtual ECU is asked for its DTCs on its own IDs; an external one only with a [diag] section
    virtual = virtual - {"dtcs"}
    assert judged == virtual, (sorted(judged - virtual), sorted(virtual - judged))
    assert {"plant_jitter_p99", "latency_p99", "plant_loop_cpu_s"} <= names
    assert not any(n.startswith("ecu_loop_") for n in names)
    metrics = {m["name"]: m["value"] for m in verdict["metrics"]}
    assert abs(metrics["final_angle_error"]) < 0.5 and metrics["ecu_faults"] == 0
    final_angle = decoded["/plant/truth"][-1]["TrueAngle"]
    assert math.isclose(final_angle, TARGET, abs_tol=0.5), final_angle

    # the program imported python-can, cantools and the remote interface, nothing of the bench
    mods = _imported(err)
    assert {"can", "cantools", "can_remote"} <= mods, sorted(mods)
    assert not mods & {"hil", "ecu_sim"}, sorted(mods & {"hil", "ecu_sim"})


@pytest.mark.slow
def test_a_foreign_ecu_that_never_answers_is_exit_3_with_what_was_heard(tmp_path):
    log = tmp_path / "silent.mcap"
    with start_embedded_bus_process() as server:
        ecu = ForeignEcu(server.url, ["--silent"])
        try:
            res = hil("run", str(BENCH_PROFILE), "--ecu", "external", "--bus", f"remote:{server.url}",
                      "--log", str(log), "--no-live", cwd=tmp_path, timeout=120)
        finally:
            out, _ = ecu.stop()
    text = res.stdout + res.stderr
    assert res.returncode == 3, text
    assert "no status frames within 10 s of start" in text
    heard = re.search(r"heard on the bus: ([^)]*)\)", text)
    assert heard and {"sensors", "force"} <= set(heard.group(1).replace(",", " ").split()), text
    assert "status" not in heard.group(1)
    assert "frames_sent=0 " in out  # it listened all along, and never sent
    with RunLogReader(log) as r:  # the log is written up to that point, and finished
        assert r.complete
        verdict = [o for _, o in r.iter_json("/bench/verdict")][-1]
        assert r.topics().get("/can/PLANT_Sensors", 0) > 100
    assert verdict["outcome"] == "ERROR" and "no status frames" in verdict["error"]
