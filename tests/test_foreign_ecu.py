"""A foreign ECU: its own DBC and role map in the profile, checked at start; E2E off; an ECU
that goes silent mid-run is reported (exit 3), not hung on."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import can
import pytest
from hilrun import hil

from hil.can.bus import open_bus
from hil.can.codec import FrameCodec, load_dbc
from hil.can.embedded import start_embedded_bus_process
from hil.errors import DbcError, ProfileError
from hil.log.reader import RunLogReader
from hil.profile import load_profile

ROOT = Path(__file__).resolve().parents[1]

#: a foreign ECU's command frame (duty as a signed fraction, no counter or CRC), added to the bench's DBC
FOREIGN_COMMAND = """
BO_ 80 MotCmd: 2 ECU
 SG_ PwmDuty : 0|12@1- (0.001,0) [-1|1] "" PLANT
 SG_ MotEn : 12|1@1+ (1,0) [0|1] "" PLANT
"""


def foreign_profile(tmp_path: Path, roles: str) -> Path:
    (tmp_path / "foreign.dbc").write_text((ROOT / "dbc" / "brake_hil.dbc").read_text() + FOREIGN_COMMAND)
    p = tmp_path / "p.toml"
    p.write_text(textwrap.dedent("""
        [profile]
        duration = "1 s"
        [station]
        dbc = "foreign.dbc"
        e2e = true
        [[requests]]
        at = "0 s"
        mode = "apply"
        target = "100 rad"
    """) + textwrap.dedent(roles))
    return p


def test_a_foreign_command_message_with_its_own_scaling(tmp_path):
    p = load_profile(foreign_profile(tmp_path, """
        [roles.command]
        message = "MotCmd"
        e2e = false
        [roles.command.signals]
        duty = "PwmDuty"
        enable = "MotEn"
        [roles.command.scale]
        duty = 100.0
    """))
    codec = FrameCodec(load_dbc(p.station.dbc), p.station.role_map())
    rc = codec["command"]
    assert rc.name == "MotCmd" and not rc.e2e
    msg = rc.encode({"duty": 50.0, "enable": 1})
    assert rc.dbc_message.decode(msg.data)["PwmDuty"] == pytest.approx(0.5)  # the ECU's unit: a fraction
    assert rc.decode(msg).values["duty"] == pytest.approx(50.0)  # the bench's unit: %
    assert codec["sensors"].e2e  # the other roles keep the bench's defaults


def test_a_role_map_naming_a_missing_signal_fails_at_start(tmp_path):
    p = load_profile(foreign_profile(tmp_path, """
        [roles.command]
        message = "MotCmd"
        e2e = false
        [roles.command.signals]
        duty = "Duty"
        enable = "MotEn"
    """))
    with pytest.raises(DbcError, match=r"MotCmd\.Duty"):
        FrameCodec(load_dbc(p.station.dbc), p.station.role_map())


@pytest.mark.parametrize(("roles", "message"), [
    ("[roles.brakes]\nmessage = 'X'\n", "unknown role"),
    ("[roles.command]\nmessage = 'MotCmd'\n[roles.command.signals]\nspeed = 'PwmDuty'\n", "unknown field"),
    ("[roles.command]\nmessage = 'MotCmd'\ne2e = true\n[roles.command.signals]\nduty = 'PwmDuty'\n",
     "needs the counter and crc"),
])
def test_bad_role_maps_are_profile_errors(tmp_path, roles, message):
    with pytest.raises(ProfileError, match=message):
        load_profile(foreign_profile(tmp_path, roles))


@pytest.mark.slow
def test_e2e_off_runs_without_counters_or_crcs(tmp_path):
    """In lockstep: deterministic, so the run must pass (in real time the SMC's precision on a loaded
    machine could fail a verdict, and a stalled bench exit 3, whatever E2E does)."""
    res = hil("run", str(ROOT / "bench_profiles" / "iepb_smc_300.toml"), "--e2e", "off", "--lockstep",
              "--out", str(tmp_path), "--no-live", cwd=tmp_path, timeout=90)
    assert res.returncode == 0, res.stdout + res.stderr
    assert "PASS" in res.stdout
    with RunLogReader(next(tmp_path.glob("*.mcap"))) as r:
        sensors = [o for _, o in r.iter_json("/can/PLANT_Sensors")]
        commands = [o for _, o in r.iter_json("/can/ECU_MotorCommand")]
        verdict = [o for _, o in r.iter_json("/bench/verdict")][-1]
    assert len(sensors) > 500 and len(commands) > 500
    assert {o["Crc8"] for o in sensors} == {0} and {o["AliveCounter"] for o in commands} == {0}
    assert verdict["outcome"] == "PASS" and all(v["passed"] for v in verdict["verdicts"])


def _wait_for_frame(bus: can.BusABC, name: str, timeout: float) -> None:
    """Return when a frame of the bench DBC's message `name` is on the bus; fail after timeout seconds."""
    frame_id = load_dbc().get_message_by_name(name).frame_id
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        msg = bus.recv(timeout=0.5)
        if msg is not None and msg.arbitration_id == frame_id:
            return
    pytest.fail(f"no {name} frame on the bus within {timeout} s")


@pytest.mark.slow
def test_an_external_ecu_that_goes_silent_is_reported_not_hung_on(tmp_path):
    profile = tmp_path / "long.toml"
    profile.write_text((ROOT / "bench_profiles" / "iepb_smc_492.toml").read_text()
                       .replace('duration = "1.6 s"', 'duration = "8 s"'))
    with start_embedded_bus_process() as server, open_bus(server.spec) as bus:
        ecu = subprocess.Popen([sys.executable, "-m", "ecu_sim", "--profile", str(profile), *server.spec.to_argv()],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            run = subprocess.Popen([sys.executable, "-m", "hil.cli.main", "run", str(profile), "--ecu", "external",
                                    *server.spec.to_argv(), "--out", str(tmp_path), "--no-live"],
                                   stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path)
            try:
                _wait_for_frame(bus, "BENCH_BrakeRequest", 30)  # the run is under way: the ECU was heard
                os.kill(ecu.pid, signal.SIGKILL)  # the "real" ECU dies mid-run
                out, err = run.communicate(timeout=60)
            finally:
                if run.poll() is None:
                    run.kill()
                    run.communicate()
        finally:
            if ecu.poll() is None:
                ecu.kill()
            ecu.communicate()
    assert run.returncode == 3, out + err
    assert "went silent" in out + err
    with RunLogReader(next(tmp_path.glob("*.mcap"))) as r:
        assert r.complete
        assert any(o["kind"] == "endpoint_silent" for _, o in r.iter_json("/bench/events"))
