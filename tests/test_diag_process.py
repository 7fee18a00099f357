"""`hil diag` against a real virtual-ECU process (`python -m ecu_sim`) on the embedded bus, after a fault."""

from __future__ import annotations

import os
import select
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from hilrun import hil

from hil.can.bus import open_bus
from hil.can.codec import FrameCodec, enum_value
from hil.can.embedded import start_embedded_bus_process
from hil.proc import READY_PREFIX, parse_report_lines

ROOT = Path(__file__).resolve().parents[1]
PROFILE = ROOT / "bench_profiles" / "iepb_smc_492.toml"
IDS = ["--request-id", "0x18DA10F1", "--response-id", "0x18DAF110"]

pytestmark = pytest.mark.slow


def _wait_ready(proc: subprocess.Popen, timeout: float = 20.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        ready, _, _ = select.select([proc.stdout], [], [], 0.2)
        if ready:
            line = proc.stdout.readline()
            if line.startswith(READY_PREFIX):
                return
            if not line and proc.poll() is not None:
                break
    raise AssertionError(f"the ECU did not start: {proc.stderr.read() if proc.poll() is not None else 'no READY'}")


def _fault_code_heard(bus, codec: FrameCodec, label: str, timeout: float = 10.0) -> bool:
    """Wait for an ECU_Status frame whose FaultCode is LABEL."""
    status = codec["status"]
    want = enum_value(codec.db, status.name, status.spec.signals["fault_code"], label)
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        msg = bus.recv(0.1)
        d = codec.decode(msg) if msg is not None else None
        if d is not None and d.role == "status" and int(d.values["fault_code"]) == want:
            return True
    return False


def test_hil_diag_reads_the_dtc_of_a_fault_from_a_running_ecu(tmp_path):
    codec = FrameCodec.from_file()
    with start_embedded_bus_process() as server:
        bus_args = server.spec.to_argv()
        ecu = subprocess.Popen([sys.executable, "-m", "ecu_sim", "--profile", str(PROFILE), *bus_args],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            _wait_ready(ecu)
            with open_bus(server.spec) as bus:
                # one request frame, then none: the ECU's request stream times out (FAULT REQUEST_TIMEOUT)
                bus.send(codec["request"].encode({"mode": 0, "target": 0.0, "target_type": 0, "controller": 0}, 0))
                assert _fault_code_heard(bus, codec, "REQUEST_TIMEOUT")
            res = hil("diag", "dtcs", *bus_args, *IDS, cwd=tmp_path, timeout=60)
            assert res.returncode == 0, res.stdout + res.stderr
            assert "C1102-87" in res.stdout and "0x2F" in res.stdout and "confirmedDTC" in res.stdout
            assert "C1100-87" not in res.stdout  # no sensor frame ever came: that monitor never failed
            res = hil("diag", "clear", *bus_args, *IDS, cwd=tmp_path, timeout=60)
            assert res.returncode == 0 and "DTCs cleared" in res.stdout, res.stdout + res.stderr
            res = hil("diag", "dtcs", *bus_args, *IDS, cwd=tmp_path, timeout=60)
            assert res.returncode == 0 and "C1102-87" in res.stdout  # still in FAULT: its test fails again
            res = hil("diag", "dtcs", *bus_args, "--request-id", "0x18DA11F1", "--response-id", "0x18DAF111",
                      "--timeout", "0.5", cwd=tmp_path, timeout=60)
            assert res.returncode == 3 and "no UDS response in 0.5 s" in res.stderr, res.stdout + res.stderr
            assert "0x18da11f1" in res.stderr and "0x18daf111" in res.stderr
        finally:
            if ecu.poll() is None:
                os.kill(ecu.pid, signal.SIGTERM)
            out, err = ecu.communicate(timeout=20)
    assert ecu.returncode == 0, err
    report = parse_report_lines(out)[-1]
    # its own UDS frames went to its UDS port; the one request to another ECU's ID is unknown to it
    assert report["frames_unknown"] == 1, report
