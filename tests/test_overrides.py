"""`--set KEY=VALUE` overrides: applied to the parsed profile before it is checked, so they
change what the bench, the plant and the ECU are built from, and are refused like the file."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from hil.cli.main import main
from hil.errors import ProfileError
from hil.plant.registry import make_plant
from hil.plant.sensors import build_sensors
from hil.profile import load_profile

PROFILES = Path(__file__).resolve().parents[1] / "bench_profiles"
IEPB = PROFILES / "iepb_smc_492.toml"
STEP = PROFILES / "fixewb_step_400.toml"
SQUARE = PROFILES / "fixewb_square_400.toml"
SINE = PROFILES / "fixewb_sine_800.toml"
MULTISTEP = PROFILES / "fixewb_validation_multistep.toml"


# ------------------------------------------------------------------ the keys the issue names

@pytest.mark.parametrize("value", ["450", "450rad", '"450 rad"', "450 rad", "450.0", "0.45e3 rad"])
def test_iepb_request_target_in_rad(value):
    p = load_profile(IEPB, [f"request.target={value}"])
    assert p.requests[0].target == pytest.approx(450.0)
    assert p.requests[0].target_type == "motor_angle"
    assert p.requests[0].target_at(1.0) == pytest.approx(450.0)


def test_iepb_request_target_converts_units():
    p = load_profile(IEPB, ["target=90 deg"])
    assert p.requests[0].target == pytest.approx(math.pi / 2)


def test_iepb_screw_friction_reaches_the_plant_model():
    base = load_profile(IEPB)
    p = load_profile(IEPB, ["plant.screw_friction=0.4"])
    assert p.plant.params["screw_friction"] == 0.4
    assert make_plant(p.actuator, p.plant.params).params.screw_friction == 0.4  # as the plant process builds it
    assert make_plant(base.actuator, base.plant.params).params.screw_friction == 0.25  # paper nominal


@pytest.mark.parametrize("value", ["9", "9.0", "9V", '"9 V"', "9000 mV"])
def test_iepb_supply_voltage(value):
    p = load_profile(IEPB, [f"plant.supply_voltage={value}"])
    assert make_plant(p.actuator, p.plant.params).params.supply_voltage == pytest.approx(9.0)


def test_fixewb_request_target_sets_a_step_demand_in_nm():
    base = load_profile(STEP)
    assert base.requests[0].signal.peak() == pytest.approx(400.0)
    p = load_profile(STEP, ["request.target=800"])
    rq = p.requests[0]
    assert rq.target_type == "brake_torque"
    assert rq.signal.shape == "step" and rq.signal.peak() == pytest.approx(800.0)
    assert rq.target_at(5.0) == pytest.approx(800.0)


def test_fixewb_request_target_scales_a_square_wave_keeping_its_shape():
    base = load_profile(SQUARE).requests[0].signal  # -400 .. 400 Nm, period 12 s
    sig = load_profile(SQUARE, ["request.target=800 Nm"]).requests[0].signal
    assert (sig.trough(), sig.peak()) == (pytest.approx(-800.0), pytest.approx(800.0))
    assert (sig.period, sig.phase, sig.end_value) == (base.period, base.phase, base.end_value)
    for t in (0.0, 3.0, 7.0, 11.0):
        assert sig.value(t) == pytest.approx(2.0 * base.value(t))


def test_fixewb_request_target_scales_a_sine_and_a_multistep():
    sig = load_profile(SINE, ["request.target=400"]).requests[0].signal  # was 0 .. 800 Nm
    assert sig.peak() == pytest.approx(400.0) and sig.trough() == pytest.approx(0.0)
    ms = load_profile(MULTISTEP).requests[0].signal
    scaled = load_profile(MULTISTEP, [f"request.target={ms.peak() / 2}"]).requests[0].signal
    assert scaled.levels == pytest.approx(tuple(x / 2 for x in ms.levels))


def test_fixewb_pad_friction_reaches_the_plant_model():
    p = load_profile(STEP, ["plant.pad_friction=0.35"])
    assert make_plant(p.actuator, p.plant.params).params.pad_friction == 0.35
    assert make_plant("fixewb", load_profile(STEP).plant.params).params.pad_friction == 0.25


# ------------------------------------------------------------------ the other keys

def test_controller_seed_duration_and_their_long_forms():
    p = load_profile(IEPB, ["controller=np", "seed=7", "duration=0.3"])
    q = load_profile(IEPB, ["ecu.controller=np", "profile.seed=7", "profile.duration=300 ms"])
    assert (p.ecu.controller, p.seed, p.duration) == ("np", 7, pytest.approx(0.3))
    assert (q.ecu.controller, q.seed, q.duration) == ("np", 7, pytest.approx(0.3))


def test_controller_also_replaces_a_controller_the_request_names():
    p = load_profile(STEP, ["controller=position"])
    assert p.ecu.controller == "position" and p.requests[0].controller == "position"


def test_sensor_ecu_and_indexed_keys():
    p = load_profile(IEPB, ["sensors.shaft_angle.noise=0.01 rad", "sensors.motor_current.lag=2ms",
                            "ecu.overcurrent=50 A", "ecu.smc.lam=20", "requests[0].at=0.2 s",
                            "verdicts[0].max=0.1"])
    assert p.plant.sensors["shaft_angle"].noise_std == pytest.approx(0.01)
    assert p.plant.sensors["motor_current"].lag == pytest.approx(2e-3)
    sensors = build_sensors(p.actuator, p.plant.sensors, np.random.default_rng(p.seed))  # as the plant does
    assert sensors["shaft_angle"].spec.noise_std == pytest.approx(0.01)
    assert p.ecu.overcurrent == 50.0 and p.ecu.controller_params["smc"] == {"lam": 20.0}
    assert p.requests[0].at == pytest.approx(0.2)
    assert p.verdicts[0].max == pytest.approx(0.1) and p.verdicts[0].min == pytest.approx(-0.5)


def test_a_later_override_wins_and_the_file_text_stays():
    items = ["request.target=300", "plant.screw_friction=0.3", "request.target=400"]
    p = load_profile(IEPB, items)
    assert p.requests[0].target == pytest.approx(400.0)
    assert p.overrides == tuple(items)
    assert p.text == IEPB.read_text()
    assert load_profile(IEPB).overrides == ()


def test_the_same_overrides_give_the_same_profile_in_every_process():
    """The bench and its children each call load_profile(path, the --set items): equal dataclasses."""
    items = ["request.target=450rad", "plant.screw_friction=0.4", "controller=bangbang", "seed=3"]
    a, b = load_profile(IEPB, items), load_profile(str(IEPB), list(items))
    assert a == b
    assert a != load_profile(IEPB, items[:-1])


# ------------------------------------------------------------------ refused like the file

@pytest.mark.parametrize(("item", "key", "says"), [
    ("plant.screw_fricton=0.4", "plant.screw_fricton", "expected one of"),
    ("plant.screw_friction=low", "plant.screw_friction", "expected a plain number"),
    ("plant.supply_voltage=9 A", "plant.supply_voltage", "is a current"),
    ("request.target=450 N", "requests[0].target", "is a force"),
    ("request.target=5000", "requests[0].target", "above the allowed maximum"),
    ("request.targte=450", "request.targte", "request.target"),
    ("controller=pid", "ecu.controller", "one of smc"),
    ("duration=true", "profile.duration", "expected a time"),
    ("seed=1.5", "profile.seed", "an integer"),
    ("sensors.shaft_angel.noise=0.1", "sensors.shaft_angel", "shaft_angle"),
    ("ecu.overcurent=50A", "ecu.overcurent", "overcurrent"),
    ("requests[5].at=1s", "requests[5].at", "an index 0..0"),
    ("verdicts[0].metirc=x", "verdicts[0].metirc", "unknown key"),
    ("bogus.key=1", "bogus", "expected one of"),
])
def test_a_bad_override_names_set_the_key_and_what_was_expected(item, key, says):
    with pytest.raises(ProfileError) as info:
        load_profile(IEPB, [item])
    text = str(info.value)
    assert text.startswith(f"{IEPB}: --set {item}:"), text
    assert info.value.key == key
    assert says in text


@pytest.mark.parametrize("item", ["plant.screw_friction", "=0.4", "plant..x=1", "plant screw=1"])
def test_a_malformed_item_is_a_profile_error(item):
    with pytest.raises(ProfileError, match="--set"):
        load_profile(IEPB, [item])


def test_request_target_on_a_fixewb_step_needs_a_torque():
    with pytest.raises(ProfileError, match=r"--set request.target=1.2 kN: key 'requests\[0\].signal'.*is a force"):
        load_profile(STEP, ["request.target=1.2 kN"])


def test_a_file_error_caused_by_an_override_keeps_its_line_and_names_the_override():
    with pytest.raises(ProfileError) as info:
        load_profile(IEPB, ["duration=0.05"])  # the apply request at 0.1 s is now after the end
    assert info.value.key == "requests[0].at" and info.value.line is not None
    assert "with --set duration=0.05" in str(info.value)


def test_hil_run_with_a_bad_override_exits_2_before_starting_anything(tmp_path, capsys):
    rc = main(["run", str(IEPB), "--set", "plant.screw_fricton=0.4", "--out", str(tmp_path)])
    err = capsys.readouterr().err
    assert rc == 2
    assert "--set plant.screw_fricton=0.4" in err and "screw_friction" in err
    assert not list(tmp_path.iterdir())


def test_replay_check_reads_the_overrides_from_the_log_metadata(tmp_path):
    from hil.bench.logged_run import logged_overrides as _logged_overrides
    from hil.errors import LogError

    assert _logged_overrides({"overrides": '["controller=np", "request.target=300"]'}, tmp_path) == \
        ["controller=np", "request.target=300"]
    assert _logged_overrides({}, tmp_path) == []
    with pytest.raises(LogError, match="overrides"):
        _logged_overrides({"overrides": "controller=np"}, tmp_path)


@pytest.mark.slow
def test_a_run_with_overrides_replays_against_the_ecu_it_ran_with(tmp_path):
    """replay_check rebuilds the ECU from the log's profile *with the logged overrides*: a lockstep run
    with --set controller=np re-runs without divergence; the same file without them (SMC) diverges."""
    from hil.log.replay import replay_against_ecu
    from tests.hilrun import hil

    log = tmp_path / "np.mcap"
    res = hil("run", str(IEPB), "--lockstep", "--no-live", "--set", "controller=np", "--set", "target=150",
              "--set", "duration=0.6", "--log", str(log), cwd=tmp_path, timeout=120)
    assert res.returncode == 1, res.stdout + res.stderr  # lockstep: 0.6 s is too short for the file's verdicts
    same = replay_against_ecu(log)
    assert same.commands >= 500 and not same.diverged and same.max_duty_diff_pct == 0.0
    other = replay_against_ecu(log, profile=IEPB)  # the profile as the file has it: SMC to 492 rad
    assert other.diverged
