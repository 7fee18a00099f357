"""One real run per shipped fault profile: the fault in the log as an event at its time, the ECU's
reaction (ECU_Status.State FAULT, its code, the motor off) read from the log and held to the
profile's own deadlines, the bench surviving the fault (its verdicts, not an ERROR).

Frames, sensor and plant faults run in lockstep (deterministic, exact times); killing and
stalling a process and flooding the bus need the wall clock and run in real time, as does one
frame fault, to show the plant's real-time t0 (the bench's first request).

The run is the bench's own (`BenchRun`, in this process; the ECU and the plant are its child
processes on the embedded bus). A real-time run the machine spoiled ("the bench lost real time"; a
motor-off past its deadline by no more than the ECU's command stream stood still meanwhile; a plant cut
past its deadline by no more than the plant's latest wake-up; a failed verdict in a run whose own timing
figures show a stall of 2 ms or more: a stall of this shared machine, or the bench's own (issue 22), not
the code under test) is run again, up to three times, saying so; the last try is judged
whatever happened. The figures are read from the MCAP log with `RunLogReader`, independently of the
bench's own metrics: the fault's event on /bench/events, the first ECU_Status with State FAULT after
it, the ECU_MotorCommand frames from which the motor stays off.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import pytest
from hilrun import note_retry
from reliability_summary import record
from rich.console import Console

from hil.bench.runner import BenchRun, RunOptions, RunResult
from hil.bench.verdicts import FAIL, PASS
from hil.log.reader import RunLogReader
from hil.profile import Profile, load_profile

PROFILES = Path(__file__).resolve().parents[2] / "bench_profiles"
STATE_FAULT = 4
RETRIES = 3
#: a sensor-to-command latency p99 or a plant wake-up this late: the run's verdicts may be the stall's
STALL_S = 2e-3

pytestmark = pytest.mark.slow


@dataclass
class FromLog:
    """What the log shows of a fault run (times in seconds from the first fault's event)."""

    faults: list[dict] = field(default_factory=list)  # the kind "fault" events
    fault_time: float | None = None  # log time of the first fault [s]
    reaction: float | None = None  # -> first ECU_Status with State FAULT
    fault_code: int | None = None  # its FaultCode
    motor_off: float | None = None  # -> the first command of those at duty 0 / disabled to the end
    plant_cuts: list[dict] = field(default_factory=list)  # the plant_cut events
    frames: int = 0
    #: the longest gap between two ECU_MotorCommand frames from the fault to the motor off [s]: the ECU
    #: sends one every period whatever it decides, so a long gap is the ECU held off its CPU (or the bus)
    command_gap: float = 0.0


def read_log(path: Path) -> FromLog:
    out = FromLog()
    with RunLogReader(path) as r:
        events = [(t / 1e9, e) for t, e in r.iter_json("/bench/events")]
        out.faults = [e for _t, e in events if e["kind"] == "fault"]
        out.plant_cuts = [e for _t, e in events if e["kind"] == "plant_cut"]
        times = [t for t, e in events if e["kind"] == "fault"]
        if not times:
            return out
        t_f = out.fault_time = min(times)
        for t, st in r.iter_json("/can/ECU_Status"):
            if t / 1e9 >= t_f - 1e-9 and st["State"] == STATE_FAULT:
                out.reaction, out.fault_code = t / 1e9 - t_f, int(st["FaultCode"])
                break
        cmds = [(t / 1e9, c) for t, c in r.iter_json("/can/ECU_MotorCommand")]
        after = [(t, c) for t, c in cmds if t >= t_f - 1e-9]
        unsafe = [i for i, (_t, c) in enumerate(after) if c["MotorDuty"] != 0.0 and c["MotorEnable"]]
        if after:
            first = 0 if not unsafe else unsafe[-1] + 1
            if first < len(after):
                out.motor_off = after[first][0] - t_f
                stamps = [t for t, _c in after[:first + 1]]
                out.command_gap = max((b - a for a, b in zip(stamps, stamps[1:])), default=0.0)
        out.frames = r.topics().get("/can/frames", 0)
    return out


def limit(p: Profile, metric: str) -> float | None:
    """The profile's deadline (max) on a metric, if it states one."""
    return next((v.max for v in p.verdicts if v.metric == metric and v.max is not None), None)


def labels(p: Profile, metric: str) -> tuple[str, ...]:
    """The DBC labels a verdict requires the metric to equal (any one of them)."""
    return next((v.equals_labels for v in p.verdicts if v.metric == metric and v.equals_labels), ())


def run_profile(name: str, tmp: Path, *, lockstep: bool) -> tuple[Profile, RunResult, FromLog]:
    p = load_profile(PROFILES / f"{name}.toml")
    for attempt in range(RETRIES + 1):
        log = tmp / f"{name}_{'lockstep' if lockstep else 'realtime'}_{attempt}.mcap"
        opts = RunOptions(out_dir=tmp, live=False, lockstep=lockstep, log_path=log,
                          console=Console(stderr=True, quiet=True))
        res = BenchRun(p, opts).run()
        from_log = read_log(log)
        stalled = "" if lockstep else _stalled(p, res, from_log)
        if not stalled or attempt == RETRIES:
            return p, res, from_log
        note_retry(f"{name}: {stalled}")
    raise AssertionError("unreachable")


def _stalled(p: Profile, res: RunResult, log: FromLog) -> str:
    """Why a real-time run says nothing of the code ("" if it does): the bench lost real time; the motor
    went off late by no more than the ECU's command stream stood still meanwhile (the machine held the
    ECU off its CPU; an ECU late on its own keeps sending every period, and fails); the plant's own cut
    came late by no more than the plant's latest wake-up (the kernel woke it late, it did not dawdle)."""
    if res.error and "lost real time" in res.error:
        return res.error
    stall = max(res.metrics.get("latency_p99", 0.0), res.metrics.get("plant_loop_worst_wake_s", 0.0))
    if res.outcome == FAIL and stall >= STALL_S:
        failed = ", ".join(v.metric for v in res.verdicts if not v.passed)
        return f"FAIL ({failed}) with a stall of {stall * 1e3:.1f} ms in the run's own timing figures"
    deadline = limit(p, "motor_off_time")
    if deadline is not None and log.motor_off is not None and log.motor_off > deadline:
        late = log.motor_off - deadline
        if log.command_gap >= late:
            return (f"motor off {log.motor_off * 1e3:.1f} ms after the fault, {late * 1e3:.1f} ms late, while the "
                    f"ECU's commands stood still for {log.command_gap * 1e3:.1f} ms")
    deadline = limit(p, "plant_cut_time")
    if deadline is not None and log.plant_cuts and log.plant_cuts[0]["after_s"] > deadline:
        late = log.plant_cuts[0]["after_s"] - deadline
        woke = res.metrics.get("plant_loop_worst_wake_s", 0.0)  # the plant's own latest wake-up in the run
        if woke >= late:
            return (f"plant cut {late * 1e3:.1f} ms past its deadline, and the plant's loop woke up to "
                    f"{woke * 1e3:.1f} ms late in the run")
    return ""






#: profile -> its class in the summary table
LOCKSTEP = {
    "fault_crc_corrupt": "frames", "fault_frames_stop_sensors": "frames", "fault_frames_freeze_counter": "frames",
    "fault_frames_command_stop": "frames", "fault_frames_request_stop": "frames", "fault_frames_lossy": "frames",
    "fault_sensor_stuck": "sensor", "fault_sensor_current_offset": "sensor", "fault_sensor_spikes": "sensor",
    "fault_plant_friction_step": "plant", "fault_plant_supply_sag": "plant", "fault_plant_demagnetisation": "plant",
    # the same classes under bang-bang, NP and the FIXEWB cascade (tools/make_fault_profiles.py)
    **{f"fault_{k}_{c}": k for k in ("frames", "sensor", "plant") for c in ("bangbang", "np", "cascade")},
}
REALTIME = {
    "fault_kill_plant": "process", "fault_kill_ecu": "process", "fault_stall_plant": "process",
    "fault_stall_ecu": "process", "fault_bus_flood": "bus", "fault_crc_corrupt": "frames",
    **{f"fault_process_{c}": "process" for c in ("bangbang", "np", "cascade")},
}


def check(name: str, fault_class: str, tmp_path, lockstep: bool) -> None:
    p, res, log = run_profile(name, tmp_path, lockstep=lockstep)
    mode = "lockstep" if lockstep else "real time"
    survived = res.outcome == PASS
    # the fault is on /bench/events at its time, with what it is
    assert [e["fault"] for e in log.faults] == [f.kind for f in p.faults]
    for ev, f in zip(log.faults, p.faults):
        assert ev["target"] == f.target and ev["start"] == pytest.approx(f.start)
        if lockstep:
            assert ev["t"] == pytest.approx(f.start, abs=1e-9)
        else:  # when the bench's loop saw it due (a process fault: when it was signalled), never early
            assert f.start - 1e-9 <= ev["t"] <= f.start + 0.1
    reaction = None
    codes = labels(p, "ecu_fault_code")
    code = None
    if codes:  # the ECU must fault: FAULT on the bus within the profile's deadlines
        assert log.reaction is not None, f"{name}: no ECU_Status FAULT after the fault"
        assert res.metrics["ecu_fault_code"] == log.fault_code
        code = res.verdicts[[v.metric for v in res.verdicts].index("ecu_fault_code")].value_label
        assert code in codes, f"{name}: FAULT {code}, expected {' or '.join(codes)}"
        assert log.reaction <= limit(p, "fault_reaction_time") + 1e-9
        reaction = log.reaction
        if limit(p, "motor_off_time") is not None:
            assert log.motor_off is not None and log.motor_off <= limit(p, "motor_off_time") + 1e-9
        if lockstep:  # exact: the log's figures are the bench's metrics
            assert log.reaction == pytest.approx(res.metrics["fault_reaction_time"], abs=1e-6)
    if limit(p, "plant_cut_time") is not None:  # the plant's own safe state, reported and logged
        assert log.plant_cuts, f"{name}: no plant_cut event"
        assert log.plant_cuts[0]["after_s"] <= limit(p, "plant_cut_time") + 1e-9
        assert log.plant_cuts[0]["t"] >= log.faults[0]["t"]
        reaction = log.plant_cuts[0]["after_s"] if reaction is None else reaction
    assert survived, f"{name} ({mode}): {res.outcome} {res.error or ''} " + ", ".join(
        f"{v.metric}={v.value:.4g}" for v in res.verdicts if not v.passed)
    what = [f"ECU FAULT {code} after {log.reaction * 1e3:.1f} ms" if code else "",
            f"plant cut after {log.plant_cuts[0]['after_s'] * 1e3:.1f} ms" if log.plant_cuts else ""]
    record(fault_class, faults_injected=len(log.faults), reaction_s=reaction, survived=survived,
           note=f"{name} ({mode}): " + (", ".join(w for w in what if w) or "ridden through, no fault"))


@pytest.mark.parametrize("name", sorted(LOCKSTEP))
def test_fault_profile_in_lockstep(name, tmp_path):
    check(name, LOCKSTEP[name], tmp_path, lockstep=True)


@pytest.mark.parametrize("name", sorted(REALTIME))
def test_fault_profile_in_real_time(name, tmp_path):
    check(name, REALTIME[name], tmp_path, lockstep=False)