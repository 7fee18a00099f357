"""`hil run` on bad profiles: exit 2 with one line naming file, line, key and what was expected."""

from __future__ import annotations

import textwrap
from pathlib import Path

import pytest

from hil.cli.main import main
from hil.errors import ProfileError
from hil.profile import load_profile

PROFILES = Path(__file__).resolve().parents[1] / "bench_profiles"

GOOD = """
[profile]
name = "t"
duration = "1 s"

[ecu]
controller = "smc"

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


@pytest.mark.parametrize("name", sorted(p.name for p in PROFILES.glob("*.toml")))
def test_every_shipped_profile_loads(name):
    prof = load_profile(PROFILES / name)
    assert prof.name == Path(name).stem
    assert prof.requests and prof.verdicts


def test_units_are_converted(tmp_path):
    p = load_profile(write(tmp_path, GOOD.replace('"492 rad"', '"90 deg"').replace('"1 s"', '"1500 ms"')))
    assert p.requests[0].target == pytest.approx(1.5707963)
    assert p.duration == pytest.approx(1.5)


@pytest.mark.parametrize(("old", "new", "key", "expected"), [
    ('controller = "smc"', 'controller = "smc"\nspeed = 3', "ecu.speed", "unknown key"),
    ('target = "492 rad"', "target = 492", "requests[0].target", "unit-less value 492"),
    ('target = "492 rad"', 'target = "492 N"', "requests[0].target", "is a force"),
    ('duration = "1 s"', "duration = true", "profile.duration", "expected a time"),
    ('controller = "smc"', 'controller = "pid9"', "ecu.controller", "one of"),
    ('metric = "final_angle_error"', 'metric = "accuracy"', "verdicts[0].metric", "unknown metric"),
    ('mode = "apply"', 'mode = "clamp"', "requests[0].mode", "one of off, apply, hold, release"),
    ('at = "0.1 s"', 'at = "5 s"', "requests[0].at", "after the end of the run"),
])
def test_bad_profile_is_exit_2_naming_file_key_and_expectation(tmp_path, capsys, old, new, key, expected):
    assert old in GOOD
    path = write(tmp_path, GOOD.replace(old, new))
    with pytest.raises(ProfileError) as ei:
        load_profile(path)
    assert key in str(ei.value) and expected in str(ei.value)
    rc = main(["run", str(path), "--out", str(tmp_path / "runs")])
    err = capsys.readouterr().err
    assert rc == 2
    assert str(path) in err and key in err and expected in err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert not (tmp_path / "runs").exists() or not any((tmp_path / "runs").iterdir())


def test_error_gives_the_line(tmp_path):
    path = write(tmp_path, GOOD.replace('controller = "smc"', 'controller = "smc"\nbogus = 1'))
    with pytest.raises(ProfileError) as ei:
        load_profile(path)
    line = next(i for i, t in enumerate(path.read_text().splitlines(), 1) if t.startswith("bogus"))
    assert f"p.toml:{line}" in str(ei.value)


def test_not_toml(tmp_path):
    path = write(tmp_path, "[profile\nname=")
    with pytest.raises(ProfileError, match="not valid TOML"):
        load_profile(path)


def test_missing_profile_file(tmp_path, capsys):
    assert main(["run", str(tmp_path / "nope.toml")]) == 2
    assert "profile not found" in capsys.readouterr().err


def test_unknown_plant_parameter(tmp_path):
    path = write(tmp_path, GOOD + '\n[plant]\nscrew_fricton = 0.3\n')
    with pytest.raises(ProfileError, match="plant.screw_fricton"):
        load_profile(path)


def test_plant_parameters_with_units(tmp_path):
    p = load_profile(write(tmp_path, GOOD + '\n[plant]\nscrew_friction = 0.4\nsupply_voltage = "9 V"\n'))
    assert p.plant.params == {"screw_friction": 0.4, "supply_voltage": 9.0}
    with pytest.raises(ProfileError, match="unit-less value 9"):
        load_profile(write(tmp_path, GOOD + '\n[plant]\nsupply_voltage = 9\n'))


def test_every_loader_table_rejects_an_unknown_key(tmp_path):
    """Meta-test: an unknown key in any table of a full profile is an error naming that table."""
    full = GOOD + textwrap.dedent("""
        [station]
        bitrate = "1 Mbit/s"
        [plant]
        frame_period = "1 ms"
        [sensors.shaft_angle]
        noise = "0.01 rad"
    """)
    load_profile(write(tmp_path, full))
    tables = {"profile": "[profile]", "station": "[station]", "plant": "[plant]", "ecu": "[ecu]",
              "sensors.shaft_angle": "[sensors.shaft_angle]", "requests[0]": "[[requests]]",
              "verdicts[0]": "[[verdicts]]"}
    for key, header in tables.items():
        text = full.replace(header, header + "\nzzz_unknown = 1", 1)
        with pytest.raises(ProfileError) as ei:
            load_profile(write(tmp_path, text))
        assert f"key '{key}.zzz_unknown': unknown key" in str(ei.value)


def test_hil_itself_never_imports_ecu_sim():
    """DESIGN.md: `hil` starts the ECU as a program by module name; it never imports it."""
    import subprocess
    import sys

    code = ("import sys, hil.cli.main, hil.bench.runner, hil.profile, hil.plant.process, hil.plant.__main__;"
            "hil.cli.main.build_parser();"
            "bad = [m for m in sys.modules if m == 'ecu_sim' or m.startswith('ecu_sim.')];"
            "print(bad); sys.exit(1 if bad else 0)")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stdout + res.stderr


@pytest.mark.slow
def test_bad_controller_gain_is_refused_by_the_ecu_program_with_exit_2(tmp_path, capsys):
    path = write(tmp_path, GOOD.replace('controller = "smc"', 'controller = "smc"\n[ecu.smc]\ngee = 0.03'))
    load_profile(path)  # the bench does not know the ECU's gains...
    rc = main(["run", str(path), "--out", str(tmp_path / "runs"), "--no-live"])
    err = capsys.readouterr().err
    assert rc == 2  # ...the ECU program refuses them before the run starts
    assert "gee" in err and "p.toml" in err
