"""Bring your own ECU, end to end: `hil run PROFILE --ecu external` against EPB-X7
(tests/byo_ecu/ecu.py: python-can, cantools and can-isotp only; 29-bit IDs, Motorola signals, a CAN FD
feedback frame, no status frame, no force sensor, its own request values, a rest-bus frame it needs,
faults as UDS DTCs), served from its profile and DBC alone, on the embedded bus.

- the apply profile closes the loop and passes its verdicts, including "no DTC stored" read over UDS;
- the fault profiles stop the feedback frames mid-apply (DTC C1110-87) or the rest-bus frame (U1100-87): the
  ECU's DTC is read over UDS and judged;
- the log holds the feedback frames as FD (with their bit-rate switch) and the rest-bus frame at its cycle.
"""

from __future__ import annotations

import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hilrun import hil

from hil.can.embedded import start_embedded_bus_process
from hil.log.reader import RunLogReader

ROOT = Path(__file__).resolve().parents[1]
HERE = ROOT / "tests" / "byo_ecu"
PROGRAM = HERE / "ecu.py"
FEEDBACK_ID = 0x0CFF3011  # ACT_Feedback (CAN FD, 16 bytes) in parking_brake.dbc
VEHICLE_ID = 0x18FF0127  # VCU_Vehicle (20 ms)

pytestmark = pytest.mark.slow


class Epb:
    """The foreign ECU as a child process on the embedded bus; stopped by SIGINT (then killed) and reaped."""

    def __init__(self, url: str, *flags: str):
        self.proc = subprocess.Popen([sys.executable, str(PROGRAM), "-i", "remote", "-c", url, "--fd", *flags],
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                     stdin=subprocess.DEVNULL)

    def stop(self) -> str:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
        try:
            out, err = self.proc.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            out, err = self.proc.communicate()
        return out + err


def _run(tmp_path: Path, profile: str) -> tuple[subprocess.CompletedProcess[str], Path, str]:
    log = tmp_path / f"{Path(profile).stem}.mcap"
    with start_embedded_bus_process() as server:
        epb = Epb(server.url)
        try:
            res = hil("run", str(HERE / profile), "--ecu", "external", "--bus", f"remote:{server.url}",
                      "--log", str(log), "--no-live", cwd=tmp_path, timeout=120, logs=tmp_path)
        finally:
            ecu_out = epb.stop()
    return res, log, ecu_out


def _verdict(log: Path) -> dict:
    with RunLogReader(log) as r:
        return [v for _t, v in r.iter_json("/bench/verdict")][-1]


def _frames(log: Path, arbitration_id: int) -> list[tuple[float, dict]]:
    with RunLogReader(log) as r:
        return [(t, f) for t, f in r.iter_json("/can/frames") if f["id"] == arbitration_id]


def test_it_closes_the_loop_from_its_profile_and_dbc_alone(tmp_path):
    res, log, ecu_out = _run(tmp_path, "profile.toml")
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-2000:] + ecu_out
    verdict = _verdict(log)
    assert verdict["outcome"] == "PASS"
    judged = {v["metric"]: v["passed"] for v in verdict["verdicts"]}
    assert judged.get("dtcs") is True and judged.get("final_angle_error") is True, judged
    feedback = _frames(log, FEEDBACK_ID)
    assert feedback and all(f["is_fd"] and f["is_extended"] and f["dlc"] == 16 for _t, f in feedback)
    assert all(f.get("bitrate_switch") for _t, f in feedback)
    vehicle = [t for t, _f in _frames(log, VEHICLE_ID)]
    assert len(vehicle) > 50
    period = float(np.median(np.diff(vehicle))) / 1e9  # log times in ns
    assert period == pytest.approx(0.020, abs=0.002)


@pytest.mark.parametrize("profile, dtc", [("fault_feedback_stop.toml", 0x511087),  # C1110-87 feedback missing
                                          ("fault_vehicle_timeout.toml", 0xD10087)])  # U1100-87 vehicle frame
def test_a_stopped_stream_ends_with_its_dtc_read_and_judged(tmp_path, profile, dtc):
    res, log, ecu_out = _run(tmp_path, profile)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-2000:] + ecu_out
    verdict = _verdict(log)
    dtcs = next(m for m in verdict["metrics"] if m["name"] == "dtcs")
    assert dtc in dtcs["value"], dtcs
    with RunLogReader(log) as r:
        read = [o for _t, o in r.iter_json("/diag/dtcs")]
    assert read, "the DTC readout is logged on /diag/dtcs"


def test_one_ecu_process_serves_run_after_run(tmp_path):
    """A real ECU stays up between runs and keeps the DTCs the last run's end left (its streams timed out
    when the bench stopped): the bench clears them once the loop runs ([diag] clear_at_start), so each
    run's verdicts judge that run's DTCs."""
    with start_embedded_bus_process() as server:
        epb = Epb(server.url)
        try:
            for i, profile in enumerate(("fault_feedback_stop.toml", "profile.toml")):
                log = tmp_path / f"{i}.mcap"
                res = hil("run", str(HERE / profile), "--ecu", "external", "--bus", f"remote:{server.url}",
                          "--log", str(log), "--no-live", cwd=tmp_path, timeout=120, logs=tmp_path)
                assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-2000:]
                with RunLogReader(log) as r:
                    kinds = [e["kind"] for _t, e in r.iter_json("/bench/events")]
                assert "dtcs_cleared" in kinds
        finally:
            out = epb.stop()
    assert "uds_requests=" in out and "uds_requests=0" not in out
