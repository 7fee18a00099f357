"""`hil replay --against-ecu internal`: no divergence on a log of the same ECU, the divergence of a
changed gain reported (first time, max and RMS duty difference, exit 1).

A lockstep log is compared exactly. A real-time log is not: which inputs each logged command
answered is found by the re-run (ecu_sim.replay_check). Here both: a lockstep log as it is; the
same log re-stamped as a loaded machine's bus would have stamped it (commands crossing the next
sensor frame, a burst of late commands, a request logged before a command that had not seen it),
which must not make a false divergence nor hide a changed gain; and real-time runs.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from hilrun import hil

from hil.can.codec import load_dbc
from hil.cli.main import main
from hil.log.reader import RunLogReader
from hil.log.replay import replay_against_ecu
from hil.log.writer import RunLogWriter

ROOT = Path(__file__).resolve().parents[1]
PROFILE = ROOT / "bench_profiles" / "iepb_smc_492.toml"
GAIN = "ecu.smc.h1_clamp=5"  # the SMC's switching current gain while clamping (default 25 A)

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def lockstep_log(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("lockstep")
    log = out / "smc492.mcap"
    res = hil("run", str(PROFILE), "--lockstep", "--log", str(log), "--no-live", cwd=out, timeout=120)
    assert res.returncode == 0, res.stdout + res.stderr
    return log


def test_a_lockstep_log_of_the_same_ecu_gives_exactly_no_divergence(lockstep_log, capsys):
    d = replay_against_ecu(lockstep_log)
    assert d.mode == "lockstep" and d.commands == 1600  # 1.6 s, one command per 1 ms sensor frame
    assert not d.diverged and d.first_divergence_s is None and d.first_difference_s is None
    assert d.max_duty_diff_pct == 0.0 and d.rms_duty_diff_pct == 0.0 and d.enable_mismatches == 0
    assert d.reordered_commands == 0 and d.late_inputs == 0  # exact: nothing searched
    assert main(["replay", str(lockstep_log), "--against-ecu", "internal"]) == 0
    out = capsys.readouterr().out
    assert "no divergence" in out and "lockstep" in out


def test_a_changed_gain_on_the_same_lockstep_log_is_reported(lockstep_log, capsys):
    d = replay_against_ecu(lockstep_log, overrides=[GAIN])
    assert d.diverged and d.overrides == (GAIN,)
    # the gain acts once the pads clamp and the SMC approaches 492 rad (the apply request is at 0.1 s)
    assert 0.3 < d.first_divergence_s < 1.6
    assert d.first_difference_s <= d.first_divergence_s
    assert d.max_duty_diff_pct > 50.0 and d.rms_duty_diff_pct > 5.0
    assert main(["replay", str(lockstep_log), "--against-ecu", "internal", "--set", GAIN]) == 1
    out = capsys.readouterr().out
    assert "DIVERGED" in out and f"{d.first_divergence_s:.3f} s" in out
    assert f"{d.max_duty_diff_pct:.3f} %" in out and f"{d.rms_duty_diff_pct:.3f} %" in out


def test_a_bad_override_is_exit_2_naming_the_key(lockstep_log, capsys):
    assert main(["replay", str(lockstep_log), "--against-ecu", "internal", "--set", "ecu.smc.h1_clmp=5"]) == 2
    err = capsys.readouterr().err
    assert "h1_clmp" in err and "h1_clamp" in err and "hil-replay-" not in err  # names the key, not a temp file
    assert main(["replay", str(lockstep_log), "--bus", "virtual:x", "--set", GAIN]) == 2  # --set is for the re-run


# ------------------------------------------------------------------ a loaded machine's stamps

def _restamp(src: Path, dst: Path, kind: str) -> int:
    """Write `src` (a lockstep log) as a real-time log whose frames a loaded bus stamped otherwise.

    Lockstep stamps every frame of a tick with the tick's time; here each frame gets 10 µs more
    than the one before it within its tick, then, by `kind`:
    - "crossing": every 7th command is logged after the next tick's sensor frame (it reached the
      bus late, the plant had sent the next one meanwhile);
    - "burst": commands k..k+3 of every 50 ticks are logged together after tick k+4's sensor frame;
    - "request": each request is logged before the command of the tick before (the bench stamps a
      frame when it sends it; the bus relayed it after the ECU had computed that command).
    Returns the number of frames moved.
    """
    with RunLogReader(src) as r:
        frames = list(r.iter_frames())
        meta = dict(r.metadata["hil"])
        attachments = list(r.attachments)
    ticks: dict[float, list[int]] = {}
    for i, (m, _) in enumerate(frames):
        ticks.setdefault(m.timestamp, []).append(i)
    t = [0.0] * len(frames)
    for base, idx in ticks.items():
        for k, i in enumerate(idx):
            t[i] = base + k * 10e-6
    cmd_id = load_dbc().get_message_by_name("ECU_MotorCommand").frame_id
    sens_id = load_dbc().get_message_by_name("PLANT_Sensors").frame_id
    req_id = load_dbc().get_message_by_name("BENCH_BrakeRequest").frame_id
    commands = [i for i, (m, s) in enumerate(frames) if m.arbitration_id == cmd_id]
    sensors = [i for i, (m, s) in enumerate(frames) if m.arbitration_id == sens_id]
    moved = 0
    if kind == "crossing":
        for n, i in enumerate(commands[:-1]):
            if n % 7 == 3:
                t[i] = t[sensors[n + 1]] + 5e-6
                moved += 1
    elif kind == "burst":
        for n in range(20, len(commands) - 5, 50):
            for k in range(4):
                t[commands[n + k]] = t[sensors[n + 4]] + (k + 1) * 2e-6
                moved += 1
    elif kind == "request":
        for i, (m, _) in enumerate(frames):
            if m.arbitration_id == req_id:
                before = [c for c in commands if c < i]
                if before:
                    t[i] = t[before[-1]] - 5e-6
                    moved += 1
    meta["mode"] = "realtime"
    with RunLogWriter(dst, load_dbc(), metadata=meta, attachments=attachments) as w:
        for (m, sender), ts in sorted(zip(frames, t, strict=True), key=lambda x: x[1]):
            m.timestamp = ts
            w.write_frame(m, sender)
    return moved


@pytest.mark.parametrize("kind", ["crossing", "burst", "request"])
def test_a_loaded_bus_order_makes_no_false_divergence_and_hides_no_changed_gain(lockstep_log, tmp_path, kind):
    log = tmp_path / f"{kind}.mcap"
    assert _restamp(lockstep_log, log, kind) > 10
    same = replay_against_ecu(log)
    assert same.mode == "realtime" and same.commands == 1600
    assert not same.diverged, same
    assert same.max_duty_diff_pct == 0.0 and same.enable_mismatches == 0
    assert same.reordered_commands > 0  # the search placed the moved commands
    changed = replay_against_ecu(log, overrides=[GAIN])
    exact = replay_against_ecu(lockstep_log, overrides=[GAIN])
    assert changed.diverged and changed.first_divergence_s == pytest.approx(exact.first_divergence_s, abs=0.005)
    # the search may explain a few of the changed commands by the moved frames, not the divergence
    assert changed.max_duty_diff_pct > 50.0 and changed.rms_duty_diff_pct > 0.5 * exact.rms_duty_diff_pct


# ------------------------------------------------------------------ real-time runs

def test_real_time_logs_of_the_same_ecu_give_no_false_divergence(tmp_path):
    """Three real-time runs of iepb_smc_492 (before the fix, about one in four diverged on this machine;
    0 of 8 after it: docs/hil-and-replay.md)."""
    results = []
    for n in range(3):
        log = tmp_path / f"rt{n}.mcap"
        # a run the machine stalled (exit 3, "the bench lost real time": the ECU faulted on a sensor
        # timeout) is still a log of the ECU's behaviour to reproduce, so it is kept (no retry); exit
        # 3 for any other reason is a broken bench
        res = hil("run", str(PROFILE), "--log", str(log), "--no-live", cwd=tmp_path, timeout=120,
                  retry_lost_real_time=False)
        text = res.stdout + res.stderr
        assert res.returncode in (0, 1) or (res.returncode == 3 and "lost real time" in text), text
        same = replay_against_ecu(log)
        with RunLogReader(log) as r:
            verdict = [o for _, o in r.iter_json("/bench/verdict")][-1]
        held = any(c["state"] == "HOLD" for c in verdict["ecu_state_changes"])
        results.append((res.returncode, same, held, log))
    report = [(rc, s.commands, s.first_divergence_s, s.max_duty_diff_pct, s.enable_mismatches,
               s.reordered_commands, s.late_inputs) for rc, s, _, _ in results]
    print("exit, commands, first divergence, max diff, enable mismatches, reordered, late inputs:", report)
    for _rc, same, _, _ in results:
        assert same.mode == "realtime" and same.commands > 300
        assert not same.diverged and same.max_duty_diff_pct == 0.0 and same.enable_mismatches == 0, report
    # and the search does not hide a changed gain: every run that reached the target diverges with it
    for _, _, held, log in results:
        if held:
            changed = replay_against_ecu(log, overrides=[GAIN])
            assert changed.diverged and changed.max_duty_diff_pct > 50.0, (log, changed)


@pytest.fixture(scope="module")
def cascade_lockstep_log(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("cascade")
    log = out / "fixewb.mcap"
    res = hil("run", str(ROOT / "bench_profiles" / "fixewb_step_400.toml"), "--lockstep", "--log", str(log),
              "--no-live", cwd=out, timeout=180)
    assert res.returncode == 0, res.stdout + res.stderr
    return log


@pytest.mark.parametrize("kind", ["crossing", "burst"])
def test_a_loaded_bus_order_of_the_cascade_pid_gives_no_false_divergence(cascade_lockstep_log, tmp_path, kind):
    """A continuous controller with integrators: a mailbox placed wrong while its output is
    saturated leaves its state off, and that shows seconds later. The log is a lockstep one,
    re-stamped as a loaded bus would have (one of the bursts falls in the saturated apply, at
    0.5 s): deterministic, unlike the real-time runs this test was first written on (1 of 4 of
    those diverged on a loaded machine, the search's 8-command reach; it was an xfail that passed
    either way)."""
    log = tmp_path / f"{kind}.mcap"
    assert _restamp(cascade_lockstep_log, log, kind) > 100
    same = replay_against_ecu(log, timeout=300)
    assert same.mode == "realtime" and same.commands == 10000  # 10 s, one command per 1 ms sensor frame
    assert same.reordered_commands > 100  # the search placed the moved commands
    assert not same.diverged and same.max_duty_diff_pct == 0.0 and same.enable_mismatches == 0, same
