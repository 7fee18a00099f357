"""The profile as one declared schema: the sections, the loader, the errors and the reference agree."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from hil.errors import ProfileError
from hil.profile import load_profile
from hil.profile_reference import REFERENCE, reference
from hil.sections import (
    SIGNAL_KEYS,
    TARGET_LIMITS,
    EcuSection,
    PlantSection,
    ProfileHead,
    RequestStep,
    SensorSection,
    StationSection,
    VerdictSpec,
    declared,
)

MINIMAL = """
[profile]
duration = "1 s"

[[requests]]
at = "0.1 s"
mode = "apply"
target = "492 rad"

[[verdicts]]
metric = "final_angle_error"
max = "0.5 rad"
"""


def write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "p.toml"
    p.write_text(textwrap.dedent(text))
    return p


def test_the_committed_reference_is_what_the_declarations_give():
    """docs/profile-reference.md is generated: edit the declarations and run python -m hil.profile_reference."""
    assert REFERENCE.read_text(encoding="utf-8") == reference()


@pytest.mark.parametrize("section", [ProfileHead, StationSection, PlantSection, SensorSection, EcuSection,
                                     RequestStep, VerdictSpec])
def test_the_reference_lists_every_declared_key(section):
    text = reference()
    keys = [k for k in declared(section) if k.kind != "tables"]
    assert keys
    for k in keys:
        assert f"| `{k.name}` |" in text, k.name


def test_the_reference_lists_signal_keys_and_each_actuators_parameters():
    text = reference()
    for k in SIGNAL_KEYS:
        assert f"| `{k.name}` |" in text
    assert '### actuator = "iepb"' in text and '### actuator = "fixewb"' in text
    assert "| `screw_friction` |" in text and "| `pad_friction` |" in text


def test_a_profile_without_sections_gets_the_declared_defaults(tmp_path):
    p = load_profile(write(tmp_path, MINIMAL))
    assert p.ecu == EcuSection()
    assert p.plant == PlantSection()
    assert p.station == StationSection()
    assert p.name == "p" and p.seed == ProfileHead().seed


def test_the_ecus_target_limits_are_the_profiles():
    assert EcuSection().max_target == TARGET_LIMITS["motor_angle"]
    assert EcuSection().max_torque == TARGET_LIMITS["brake_torque"]


def test_an_unknown_key_lists_every_declared_key_of_its_table(tmp_path):
    with pytest.raises(ProfileError) as ei:
        load_profile(write(tmp_path, MINIMAL + "\n[ecu]\nplausibility_sample = 3\n"))
    msg = str(ei.value)
    assert "key 'ecu.plausibility_sample': unknown key" in msg
    for name in ("plausibility_samples", "sensor_timeout", "smc", "release"):
        assert name in msg
    assert "controller_params" not in msg  # a field of the section, not a key of the profile


@pytest.mark.parametrize(("item", "says"), [
    ("plant.max_catch_up=0", "at least 1 period"),
    ("ecu.plausibility_samples=-1", "0 or more frames"),
    ("ecu.sensor_timeout=0.0001", "at least 0.001"),  # a limit that names another key: plant.frame_period
    ("plant.truth_period=0.0005", "at least 0.001"),
    ("station.bitrate=1", "at least 10000"),
])
def test_declared_limits_are_enforced(tmp_path, item, says):
    with pytest.raises(ProfileError, match=says):
        load_profile(write(tmp_path, MINIMAL), [item])


def test_plant_and_ecu_import_no_profile_loader():
    """hil/plant and ecu_sim get their sections from hil.sections; the loader sits above them (their
    entries, `python -m hil.plant` and `python -m ecu_sim`, load the profile through hil/endpoint_main.py
    and hand each its section: a package's __main__ is a program, not a part of the library)."""
    code = ("import sys, hil.sections, hil.plant, hil.plant.process, ecu_sim, ecu_sim.core, ecu_sim.ecu, "
            "hil.lockstep;"
            "bad = [m for m in ('hil.profile', 'hil.overrides', 'hil.toml_in') if m in sys.modules];"
            "print(bad); sys.exit(1 if bad else 0)")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stdout + res.stderr


def test_the_sections_module_is_low():
    code = ("import sys, hil.sections;"
            "bad = [m for m in sys.modules if m.split('.')[0] == 'ecu_sim' or m.startswith('hil.plant')"
            " or m in ('hil.profile', 'hil.bench')];"
            "print(bad); sys.exit(1 if bad else 0)")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stdout + res.stderr
