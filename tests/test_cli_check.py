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
from hil.units import parse_quantity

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
    # the bench's ECU_Internals, merged into the foreign DBC for its virtual ECU, is not expected of EPB-X7
    assert not re.search(r"^\s+internals\s+ECU_Internals", text, re.M)
    assert "(internals: none expected; parking_brake.dbc has no ECU_Internals" in text


def test_each_request_is_listed_with_its_target_and_unit(capsys):
    assert main(["check", str(ROOT / "bench_profiles" / "iepb_smc_492_release.toml")]) == 0
    text = capsys.readouterr().out
    assert "  [0] at 0.1 s  apply    motor_angle target 492 rad, controller smc (the [ecu] default)\n" in text
    assert "  [1] at 1.3 s  release\n" in text
    assert "note:" not in text
    assert main(["check", str(ROOT / "bench_profiles" / "fixewb_validation_step.toml")]) == 0
    text = capsys.readouterr().out  # the FIXEWB's shaft angle in the paper's deg: no note
    assert "shaft_angle step to 9.3527 rad (535.87 deg), controller position" in text and "note:" not in text


@pytest.mark.parametrize(("written", "si"), [("492 deg", "8.59"), ("78.3 rev", "492")])
def test_a_motor_angle_target_in_another_unit_than_rad_gets_a_note(tmp_path, capsys, written, si):
    """The paper's 492 rad written "492 deg" passes the loader (8.6 rad is a valid angle) and the run then
    fails on final_force 0 N: the check says so before anything runs, and still exits 0."""
    text = (ROOT / "bench_profiles" / "iepb_smc_492.toml").read_text().replace('target = "492 rad"',
                                                                             f'target = "{written}"')
    prof = tmp_path / "p.toml"
    prof.write_text(text)
    assert main(["check", str(prof)]) == 0
    out = capsys.readouterr().out
    number = written.split()[0]
    assert (f'note: requests[0].target "{written}" = {si} rad of motor angle; the IEPB\'s gap alone is ~47 rad '
            f'(did you mean "{number} rad"?)') in out
    assert f'motor_angle target {parse_quantity(written, "angle"):.6g} rad (written "{written}")' in out


def test_the_note_reads_the_gap_of_the_profiles_plant(tmp_path, capsys):
    text = (ROOT / "bench_profiles" / "iepb_smc_492.toml").read_text().replace('target = "492 rad"',
                                                                             'target = "492 deg"')
    prof = tmp_path / "p.toml"
    prof.write_text(text + '\n[plant]\ngap_angle = "30 rad"\n')
    assert main(["check", str(prof)]) == 0
    assert "the IEPB's gap alone is ~30 rad" in capsys.readouterr().out


def regenerate() -> None:
    for profile, golden in CASES.items():
        golden.write_text("\n".join(check_lines(load_profile(profile))) + "\n", encoding="utf-8")


if __name__ == "__main__":
    regenerate()
    sys.exit(0)
