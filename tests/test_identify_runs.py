"""`hil identify` on the bench's own runs: lockstep (in the bench's process, the turns engine: no bus, no
parties as processes), with sensor noise on, made with values the identification is not told.

- A FIXEWB run of the paper's multistep input with a G(s) off eq. 10, exported to a candump log and
  imported back (a rig's log as the bench reads it): G(s) comes back within 5 %.
- An IEPB run (SMC to 492 rad) with the motor's inertia and the screw's friction off their defaults:
  the physical fit gets both back within 5 %.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from hil.cli.main import main
from hil.log.reader import RunLogReader

ROOT = Path(__file__).resolve().parents[1]
PROFILES = ROOT / "bench_profiles"
NOISE = ("--set", "sensors.clamp_force.noise=5N", "--set", "sensors.shaft_angle.noise=0.002rad")
#: G(s) the plant runs here: not eq. 10 (1.508, 0.571, 0.7492), so the answer is not the plant's default
GS = {"tf_gain": 1.2, "tf_a1": 0.9, "tf_a0": 1.1}
IEPB = {"motor_inertia": 8.5e-6, "screw_friction": 0.3}  # the defaults: 7.3e-6, 0.25
CONTACT = "5.8623"  # rad: FixewbParams().gap_angle, where the pads touch


def _hil(capsys, *args) -> tuple[int, str]:
    rc = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return rc, out + err


def _lockstep(capsys, profile: Path, log: Path, *sets: str) -> None:
    rc, text = _hil(capsys, "run", profile, "--lockstep", "--no-live", "--log", log, *sets)
    assert rc in (0, 1) and log.exists(), text  # (a verdict of the profile may fail on the changed plant)


def test_a_known_gs_from_a_noisy_imported_log(tmp_path, capsys):
    """The multistep shortened to 6 s steps (100, 200, 300 deg past contact), 5 N and 0.002 rad of noise."""
    log = tmp_path / "run.mcap"
    sets = [x for k, v in GS.items() for x in ("--set", f"plant.{k}={v}")]
    _lockstep(capsys, PROFILES / "fixewb_validation_multistep.toml", log, *NOISE, *sets,
              "--set", "requests[0].signal.step_time=6s", "--set", "duration=18.5s")
    dump = tmp_path / "rig.log"
    assert _hil(capsys, "export", log, "--format", "log", "-o", dump)[0] == 0
    imported = tmp_path / "imported.mcap"
    assert _hil(capsys, "import", dump, "-o", imported)[0] == 0
    with RunLogReader(imported) as r:
        assert r.metadata["hil"]["mode"] == "imported" and not [a for a in r.attachments if a[0].endswith(".toml")]
    rc, text = _hil(capsys, "identify", imported, "--input", "PLANT_Sensors.ShaftAngle", "--output",
                    "PLANT_ClampForce.ClampForce", "--poles", 2, "--zeros", 0, "--dead-zone", CONTACT,
                    "--actuator", "fixewb", "--json")
    assert rc == 0, text
    got = json.loads(text)
    for k, v in GS.items():
        assert got["fixewb"][k] == pytest.approx(v, rel=0.05), (k, got["fixewb"])
    assert got["den"] == pytest.approx([1.0, GS["tf_a1"], GS["tf_a0"]], rel=0.05)
    assert got["fit_percent"] > 90.0


def test_iepb_parameters_from_a_lockstep_log(tmp_path, capsys):
    log = tmp_path / "iepb.mcap"
    sets = [x for k, v in IEPB.items() for x in ("--set", f"plant.{k}={v}")]
    _lockstep(capsys, PROFILES / "iepb_smc_492.toml", log, *sets, "--set", "sensors.motor_current.noise=0.05A",
              "--set", "sensors.shaft_angle.noise=0.002rad")
    out = tmp_path / "identified.toml"
    rc, text = _hil(capsys, "identify", log, "--actuator", "iepb", "--fit", ",".join(IEPB), "--write", out, "--json")
    assert rc == 0, text
    got = json.loads(text)
    for k, v in IEPB.items():
        assert got["params"][k]["value"] == pytest.approx(v, rel=0.05), (k, got["params"])
        assert got["params"][k]["start"] != pytest.approx(v, rel=0.05)  # it started elsewhere
    assert min(got["fit_percent"].values()) > 95.0
    rc, text = _hil(capsys, "check", out)  # the log's own profile with the fitted values: the bench takes it
    assert rc == 0, text
