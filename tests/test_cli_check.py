"""`hil check PROFILE`: golden files of its output (regenerate: `python -m tests.test_cli_check`)."""

from __future__ import annotations

import dataclasses
import re
import sys
from pathlib import Path

import pytest

from hil.can.roles import MessageRole
from hil.cli.check import check_lines
from hil.cli.main import main
from hil.profile import load_profile

ROOT = Path(__file__).resolve().parents[1]
GOLDEN = Path(__file__).parent / "golden"
BYO = Path(__file__).parent / "byo_ecu"
#: profile -> its golden file: a shipped fault profile, and the rest bus with FD, 29-bit IDs and its faults
CASES = {ROOT / "bench_profiles" / "fault_frames_stop_sensors.toml": GOLDEN / "check_fault_frames_stop_sensors.txt",
         ROOT / "tests" / "restbus" / "restbus_fd.toml": GOLDEN / "check_restbus_fd.txt"}


@pytest.mark.parametrize("profile", sorted(CASES), ids=lambda p: p.stem)
def test_hil_check_prints_what_the_golden_file_holds(profile, capsys):
    assert main(["check", str(profile)]) == 0
    assert capsys.readouterr().out == CASES[profile].read_text(encoding="utf-8")


def test_the_report_shows_the_rest_bus_fd_and_29_bit_ids_and_who_applies_each_fault():
    text = "\n".join(check_lines(load_profile(ROOT / "tests" / "restbus" / "restbus_fd.toml")))
    assert "CAN FD (every bus opened with fd)" in text
    assert "VCU_Vehicle          0x18FF0127 29-bit" in text and "FD BRS   12 B  5 ms (profile)" in text
    assert "stop of VCU_Vehicle from 0.2 s to 0.35 s, applied by the bench" in text


@pytest.mark.skipif("present" not in {f.name for f in dataclasses.fields(MessageRole)},
                    reason="the foreign ECU's profile needs optional roles ([roles.<role>] present = false)")
@pytest.mark.parametrize("name", ["profile.toml", "fault_feedback_stop.toml", "fault_vehicle_timeout.toml"])
def test_hil_check_of_the_foreign_ecus_profiles(name, capsys):
    assert main(["check", str(BYO / name)]) == 0
    text = capsys.readouterr().out
    assert "CAN FD (every bus opened with fd)" in text
    assert "restbus VCU_Vehicle    VCU_Vehicle          0x18FF0127 29-bit  classic   8 B  20 ms (DBC)" in text
    assert "ACT_Feedback" in text and "FD BRS   16 B" in text
    assert not re.search(r"^\s+force\s", text, re.M) and "ECU_Status" not in text  # absent roles: not listed
    assert "PLANT_Truth          0x300" in text  # the bench's own frame beside the foreign DBC


def regenerate() -> None:
    for profile, golden in CASES.items():
        golden.write_text("\n".join(check_lines(load_profile(profile))) + "\n", encoding="utf-8")


if __name__ == "__main__":
    regenerate()
    sys.exit(0)
