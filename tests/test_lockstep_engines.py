"""The two lockstep engines give the same log: the parties as processes on a bus, or in the bench on a TurnBus.

The golden test (test_lockstep_golden.py) runs every shipped profile on the default engine, the
turns engine, against digests made on the processes engine; here both engines run side by side on
profiles that exercise each part of the protocol (plain, frame faults with sync frames, plant and
sensor faults, the FIXEWB cascade, a rest bus and UDS), and the engine's choice is checked.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from hil.bench.runner import BenchRun, RunOptions
from hil.can.bus import BusSpec
from hil.errors import InputError
from hil.profile import load_profile
from tests.hilrun import hil
from tests.lockstep_golden import PROFILES, ROOT, run_profile

SIDE_BY_SIDE = [PROFILES / "iepb_smc_492.toml", PROFILES / "fault_frames_lossy.toml",
                PROFILES / "fault_frames_stop_sensors.toml", PROFILES / "fault_sensor_spikes.toml",
                PROFILES / "fixewb_square_400.toml", ROOT / "tests" / "restbus" / "restbus.toml"]


@pytest.mark.slow
@pytest.mark.parametrize("profile", SIDE_BY_SIDE, ids=lambda p: p.stem)
def test_both_engines_log_the_same_bytes(profile, tmp_path):
    (tmp_path / "t").mkdir()
    (tmp_path / "p").mkdir()
    short = ("--set", "duration=2 s") if profile.stem.startswith("fixewb") else ()  # (its first square periods)
    rc_t, tail_t, turns = run_profile(profile, tmp_path / "t", "--engine", "turns", *short)
    rc_p, tail_p, procs = run_profile(profile, tmp_path / "p", "--engine", "processes", *short)
    assert turns is not None and procs is not None, tail_t + tail_p
    assert (rc_t, turns) == (rc_p, procs), tail_t + tail_p


def test_the_turns_engine_is_the_lockstep_default_without_a_bus():
    p = load_profile(PROFILES / "iepb_smc_492.toml")
    assert BenchRun(p, RunOptions(lockstep=True)).hub is not None
    assert BenchRun(p, RunOptions(lockstep=True, engine="processes")).hub is None
    assert BenchRun(p, RunOptions(lockstep=True, bus=BusSpec("virtual", "x"))).hub is None
    assert BenchRun(p, RunOptions(lockstep=False)).hub is None


@pytest.mark.parametrize("opts, says", [
    (dict(lockstep=False, engine="turns"), "a real-time run"),
    (dict(lockstep=True, engine="turns", bus=BusSpec("virtual", "x")), "a bus given"),
    (dict(lockstep=True, engine="threads"), "unknown engine"),
])
def test_an_engine_that_cannot_be_is_bad_input(opts, says):
    with pytest.raises(InputError, match=says) as exc:
        BenchRun(load_profile(PROFILES / "iepb_smc_492.toml"), RunOptions(**opts))
    assert exc.value.exit_code == 2


def test_hil_run_refuses_the_turns_engine_in_real_time(tmp_path):
    res = hil("run", str(PROFILES / "iepb_smc_492.toml"), "--engine", "turns", "--out", str(tmp_path), cwd=ROOT,
              timeout=60, retry_lost_real_time=False)
    assert res.returncode == 2 and "--engine turns" in res.stderr and "real-time run" in res.stderr, res.stderr
    assert not list(Path(tmp_path).glob("*.mcap"))  # refused before anything was written


def test_a_run_interrupted_before_its_parties_began_ends_aborted_with_its_log(tmp_path, monkeypatch):
    """Ctrl-C while the turns engine builds its parties (a suite stopping a case that just started)."""
    from hil.bench import turn_parties
    from hil.log.reader import RunLogReader

    real = turn_parties.loop_class

    def interrupted(role: str) -> type:
        cls = real(role)
        if role != "ecu":
            return cls

        class Interrupted(cls):  # the plant has begun; the ECU is built, Ctrl-C before its first turn
            def lockstep_begin(self) -> None:
                raise KeyboardInterrupt

        return Interrupted

    monkeypatch.setattr(turn_parties, "loop_class", interrupted)
    log = tmp_path / "x.mcap"
    res = BenchRun(load_profile(PROFILES / "iepb_smc_492.toml"),
                   RunOptions(lockstep=True, live=False, log_path=log)).run()
    assert res.outcome == "ABORTED" and res.exit_code == 130, res.error
    with RunLogReader(log) as r:
        assert r.complete and [v for _t, v in r.iter_json("/bench/verdict")][-1]["outcome"] == "ABORTED"
