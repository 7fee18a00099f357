"""`hil identify` on run logs: the JSON it prints, the profile it writes, and one line (exit 2 or 1) for
every bad input. The logs here are written through the real DBC and MCAP writer (bus-free); the runs
of the bench's own plants are in test_identify_runs.py."""

from __future__ import annotations

import json
import math
import tomllib

import numpy as np
import pytest
from scipy import signal

import hil.identify.physical as physical
import hil.identify.tf as tfmod
from hil.can.codec import FrameCodec, load_dbc
from hil.cli.main import main
from hil.log.writer import RunLogWriter
from hil.plant.base import PlantInput
from hil.plant.registry import make_plant
from hil.profile import load_profile

IN, OUT = "PLANT_Sensors.ShaftAngle", "PLANT_ClampForce.ClampForce"
CONTACT = 5.862  # rad: the FIXEWB's pads touch there
H = 0.01  # s between logged frames


def _steps(t):
    """The drive shaft: at rest (0 rad) until 0.5 s, then past contact by 100, 200, 300, 150 deg."""
    past = np.select([t < 8.0, t < 16.0, t < 24.0], [100.0, 200.0, 300.0], 150.0)
    return np.where(t < 0.5, 0.0, CONTACT + np.radians(past))


def _write(path, rows):
    """rows: (t, {role: values}) -> an MCAP run log through the DBC, as the bench logs frames."""
    codec = FrameCodec.from_file()
    with RunLogWriter(path, load_dbc()) as w:
        for k, (t, frames) in enumerate(rows):
            for role, values in frames.items():
                w.write_frame(codec[role].encode(values, k % 15, timestamp=1.8e9 + t),
                              "ecu" if role == "command" else "plant")
    return path


@pytest.fixture(scope="module")
def wedge_log(tmp_path_factory):
    """30 s of a FIXEWB-like log: the shaft angle steps, the force is eq. 10's G(s) of the angle past contact."""
    t = np.arange(0.0, 30.0, H)
    angle = _steps(t)
    past_deg = np.degrees(np.maximum(angle - CONTACT, 0.0))
    _, force, _ = signal.lsim(([1.508], [1.0, 0.571, 0.7492]), past_deg, t, interp=False)
    force += np.random.default_rng(1).normal(0.0, 2.0, len(t))
    rows = [(tk, {"sensors": {"angle": a, "current": 0.0}, "force": {"force": f}}) for tk, a, f in zip(t, angle, force)]
    return _write(tmp_path_factory.mktemp("wedge") / "wedge.mcap", rows)


@pytest.fixture(scope="module")
def iepb_log(tmp_path_factory):
    """1.2 s of the IEPB plant on a duty profile (motor_inertia 9e-6), commands and sensors on 1 ms ticks."""
    plant = make_plant("iepb", {"motor_inertia": 9e-6})
    rows, s = [], plant.state
    for k in range(1200):
        t = k * 1e-3
        duty = 1.0 if 0.05 <= t < 0.5 else (-0.6 if 0.8 <= t < 1.0 else 0.0)
        rows.append((t, {"sensors": {"angle": s.shaft_angle, "current": s.current}, "force": {"force": s.clamp_force},
                         "command": {"duty": 100.0 * duty, "enable": 1}}))
        s = plant.step(PlantInput(duty=duty, enable=True), 1e-3)
    return _write(tmp_path_factory.mktemp("iepb") / "iepb.mcap", rows)


def _identify(capsys, *args):
    rc = main(["identify", *map(str, args)])
    out, err = capsys.readouterr()
    return rc, out, err


def _one_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def test_json_is_the_fitted_transfer_function(wedge_log, capsys):
    rc, out, err = _identify(capsys, wedge_log, "--input", IN, "--output", OUT, "--poles", 2, "--zeros", 0,
                             "--from", 1, "--json")
    assert rc == 0, err
    got = json.loads(out)
    per_rad = 1.508 * 180.0 / math.pi  # the log's angle is in rad
    assert got["num"] == pytest.approx([per_rad], rel=0.01)
    assert got["den"][0] == 1.0 and got["den"] == pytest.approx([1.0, 0.571, 0.7492], rel=0.01)
    assert got["dc_gain"] == pytest.approx(per_rad / 0.7492, rel=0.01)
    assert 95.0 < got["fit_percent"] < 100.0
    assert got["offset"] == pytest.approx(-per_rad / 0.7492 * CONTACT, rel=0.01)
    assert got["input"] == {"signal": IN, "unit": "rad"} and got["output"] == {"signal": OUT, "unit": "N"}
    assert got["window"][0] >= 1.0 and got["samples"] == 2900


def test_the_fixewb_form_goes_into_a_profile_the_bench_loads(wedge_log, tmp_path, capsys):
    out_toml = tmp_path / "fitted.toml"
    rc, out, err = _identify(capsys, wedge_log, "--input", IN, "--output", OUT, "--poles", 2, "--from", 1,
                             "--actuator", "fixewb", "--write", out_toml, "--plot", tmp_path / "figs" / "fit.png",
                             "--validate", wedge_log)
    assert rc == 0, err
    assert "tf_gain = 1.5" in out and f"profile: {out_toml}" in out and "validation on" in out
    plant = tomllib.loads(out_toml.read_text())["plant"]
    assert plant["tf_gain"] == pytest.approx(1.508, rel=0.01) and plant["tf_a0"] == pytest.approx(0.7492, rel=0.01)
    p = load_profile(out_toml, allow_outside_paths=True)
    assert p.actuator == "fixewb" and p.plant.params["tf_a1"] == pytest.approx(0.571, rel=0.01)
    figs = tmp_path / "figs"  # a folder that was not there: made, as --out folders are
    assert (figs / "fit.png").stat().st_size > 10_000 and (figs / "fit_validation1.png").exists()


def test_write_refuses_an_existing_file_before_fitting(wedge_log, tmp_path, capsys):
    """Issue 21, item 1: no command replaces a file without --overwrite."""
    taken = tmp_path / "mine.toml"
    taken.write_text("# somebody's profile\n")
    args = (wedge_log, "--input", IN, "--output", OUT, "--poles", 2, "--from", 1, "--actuator", "fixewb",
            "--write", taken)
    rc, _, err = _identify(capsys, *args)
    assert rc == 2 and taken.read_text() == "# somebody's profile\n"
    assert "key '--write': already exists" in _one_line(err) and "--overwrite" in err
    rc, _, err = _identify(capsys, *args, "--overwrite")
    assert rc == 0, err
    assert "tf_gain" in tomllib.loads(taken.read_text())["plant"]


def test_physical_json(iepb_log, capsys):
    rc, out, err = _identify(capsys, iepb_log, "--actuator", "iepb", "--fit", "motor_inertia", "--json")
    assert rc == 0, err
    got = json.loads(out)
    assert got["params"]["motor_inertia"]["value"] == pytest.approx(9e-6, rel=0.01)
    assert got["params"]["motor_inertia"]["stderr"] > 0.0
    assert set(got["fit_percent"]) == {IN, "PLANT_Sensors.MotorCurrent", OUT}
    assert min(got["fit_percent"].values()) > 99.0


# -- bad input: one line, exit 2 (or 1 for a fit that does not converge) -----------------------------
@pytest.mark.parametrize("output, says", [
    ("PLANT_Nothing.Force", "no message PLANT_Nothing in the log"),
    ("PLANT_ClampForce.Nothing", "message PLANT_ClampForce has no signal Nothing"),
    ("ClampForce", "is not a signal name"),
])
def test_a_signal_not_in_the_log(wedge_log, capsys, output, says):
    rc, _out, err = _identify(capsys, wedge_log, "--input", IN, "--output", output, "--poles", 2)
    assert rc == 2 and says in _one_line(err)


def test_too_few_samples(wedge_log, capsys):
    rc, _out, err = _identify(capsys, wedge_log, "--input", IN, "--output", OUT, "--poles", 2, "--from", 29.9)
    assert rc == 2 and "too few" in _one_line(err) and "--output" in err


def test_an_input_that_never_moves(wedge_log, capsys):
    rc, _out, err = _identify(capsys, wedge_log, "--input", IN, "--output", OUT, "--poles", 2, "--to", 0.45)
    assert rc == 2 and "never moves" in _one_line(err) and "nothing to identify" in err


def test_a_transfer_function_fit_that_does_not_converge(wedge_log, capsys, monkeypatch):
    monkeypatch.setattr(tfmod, "_MAX_NFEV", 2)
    rc, _out, err = _identify(capsys, wedge_log, "--input", IN, "--output", OUT, "--poles", 2, "--from", 1)
    assert rc == 1 and "did not converge" in _one_line(err)


def test_a_physical_fit_that_does_not_converge(iepb_log, capsys, monkeypatch):
    monkeypatch.setattr(physical, "_MAX_NFEV", 2)
    rc, _out, err = _identify(capsys, iepb_log, "--actuator", "iepb", "--fit", "motor_inertia,screw_friction")
    assert rc == 1 and "did not converge" in _one_line(err)


def test_a_physical_fit_of_a_log_whose_commands_never_move(wedge_log, tmp_path, capsys):
    still = _write(tmp_path / "still.mcap", [(k * 1e-3, {"sensors": {"angle": 0.0, "current": 0.0},
                                                         "command": {"duty": 0.0, "enable": 1}}) for k in range(200)])
    rc, _out, err = _identify(capsys, still, "--actuator", "iepb", "--fit", "motor_inertia")
    assert rc == 2 and "never moves" in _one_line(err)
    rc, _out, err = _identify(capsys, wedge_log, "--actuator", "iepb", "--fit", "motor_inertia")
    assert rc == 2 and "no message ECU_MotorCommand" in _one_line(err)  # a log without commands


def test_too_few_samples_for_a_physical_fit(iepb_log, capsys):
    rc, _out, err = _identify(capsys, iepb_log, "--actuator", "iepb", "--fit", "motor_inertia", "--from", 1.19)
    assert rc == 2 and "too few" in _one_line(err)


@pytest.mark.parametrize("args, says", [
    (("--actuator", "iepb", "--fit", "motor_inertial"), "no parameter 'motor_inertial'"),
    (("--actuator", "iepb", "--fit", " , "), "no parameter named"),
    (("--actuator", "iepb", "--fit", "motor_inertia", "--input", IN), "one of the two"),
    (("--actuator", "nosuch", "--fit", "x"), "no physical model to fit"),
    (("--input", IN, "--output", OUT), "nothing to identify"),
    (("--input", IN, "--output", OUT, "--poles", 2, "--zeros", 2), "fewer zeros than poles"),
    (("--input", IN, "--output", OUT, "--poles", 2, "--write", "x.toml"), "--actuator fixewb"),
    (("--input", IN, "--output", OUT, "--poles", 2, "--from", 5, "--to", 4), "is not after --from"),
    (("--actuator", "iepb", "--fit", "motor_inertia", "--set", "plant.x=1"), "--profile"),
])
def test_flags_that_do_not_go_together(iepb_log, capsys, args, says):
    rc, _out, err = _identify(capsys, iepb_log, *args)
    assert rc == 2 and says in _one_line(err)


def test_a_log_that_is_not_there(tmp_path, capsys):
    rc, _out, err = _identify(capsys, tmp_path / "none.mcap", "--input", IN, "--output", OUT, "--poles", 2)
    assert rc == 2 and "none.mcap" in _one_line(err)
