"""Past the papers, the motor: a winding that heats with I^2 R and cools to ambient, Ra(T) of copper,
and the H-bridge's current limit; for both actuators, off by default (the papers' cases unchanged)."""

from __future__ import annotations

import math
import textwrap

import pytest

from hil.can.codec import FrameCodec, load_station_dbc
from hil.errors import ProfileError
from hil.plant.base import PlantInput
from hil.plant.process import PlantProcess
from hil.plant.registry import make_plant
from hil.plant.thermal import ALPHA_CU, Winding, copper_resistance
from hil.profile import load_profile

DT = 1e-3
FULL = PlantInput(1.0, True)
REVERSE = PlantInput(-1.0, True)
IDLE = PlantInput(0.0, False)


def run(plant, u: PlantInput, seconds: float) -> float:
    """Step `seconds` of u; the largest |current| seen [A]."""
    peak = 0.0
    for _ in range(round(seconds / DT)):
        peak = max(peak, abs(plant.step(u, DT).current))
    return peak


def test_copper_resistance_follows_the_coefficient():
    assert copper_resistance(0.465, 25.0) == 0.465
    assert copper_resistance(0.465, 120.0) == pytest.approx(0.465 * (1 + 0.00393 * 95.0), rel=1e-12)
    assert copper_resistance(1.0, -15.0) == pytest.approx(1.0 - 40 * ALPHA_CU)


def test_a_steady_current_heats_the_winding_as_the_lumped_model_solves():
    # tau T' = R_th Ra25 (1 + a (T - 25)) I^2 - (T - Ta): linear in T, closed form
    ra, r_th, tau, ta, i = 0.465, 6.0, 120.0, 25.0, 10.0
    w = Winding(ra, r_th, tau, ta, ta)
    for _ in range(60_000):  # 60 s at 10 A
        w.advance(i, i, DT)
    b = r_th * ra * ALPHA_CU * i * i - 1.0
    a = r_th * ra * (1.0 - ALPHA_CU * 25.0) * i * i + ta
    t_inf = -a / b
    expect = t_inf + (ta - t_inf) * math.exp(b * 60.0 / tau)
    assert w.temperature == pytest.approx(expect, abs=0.01)
    assert w.temperature > ta + 50.0 and w.peak == w.temperature
    assert w.resistance == pytest.approx(copper_resistance(ra, w.temperature))


def test_without_current_the_winding_cools_to_ambient_with_its_time_constant():
    w = Winding(0.25, 4.0, 120.0, 25.0, 125.0)
    for _ in range(120_000):
        w.advance(0.0, 0.0, DT)
    assert w.temperature - 25.0 == pytest.approx(100.0 * math.exp(-1.0), rel=1e-6)
    assert w.peak == 125.0


@pytest.mark.parametrize("name", ["iepb", "fixewb"])
def test_the_defaults_leave_the_resistance_at_its_parameter_and_nothing_stepped(name):
    plant = make_plant(name)
    run(plant, FULL, 0.3)
    assert plant.winding.idle and plant.winding.temperature == 25.0
    assert plant.motor.resistance == plant.params.resistance
    assert plant.report().get("winding_temperature") is None


@pytest.mark.parametrize("name", ["iepb", "fixewb"])
def test_the_plants_winding_heats_with_the_stall_current_and_raises_ra(name):
    plant = make_plant(name, {"thermal_resistance": 5.0, "thermal_time_constant": 60.0})
    ra25 = plant.params.resistance
    run(plant, FULL, 3.0)  # clamps, then stands at the stall current
    rep = plant.report()
    # 3 s of ~U^2/Ra into C = tau / R_th: tens of kelvin
    c = 60.0 / 5.0
    bound = 12.0 ** 2 / ra25 * 3.0 / c
    assert 0.3 * bound < rep["winding_temperature"] - 25.0 < bound
    assert plant.motor.resistance == pytest.approx(copper_resistance(ra25, plant.winding.temperature), rel=2e-4)


def test_a_120_c_winding_lowers_the_iepbs_peak_current_by_the_copper_ratio():
    cold = run(make_plant("iepb"), FULL, 1.0)
    hot = run(make_plant("iepb", {"winding_temperature": 120.0, "ambient_temperature": 120.0}), FULL, 1.0)
    ratio = 1.0 / (1.0 + ALPHA_CU * 95.0)  # 0.728
    assert hot / cold == pytest.approx(ratio, rel=0.10)
    assert cold == pytest.approx(25.8, rel=0.05)


def test_the_temperature_survives_a_parameter_change_and_goes_back_on_reset():
    plant = make_plant("iepb", {"winding_temperature": 90.0})
    run(plant, IDLE, 0.1)
    t = plant.winding.temperature
    plant.set_params(supply_voltage=9.0)  # a fault mid-run
    assert plant.winding.temperature == t and plant.winding.peak == 90.0
    assert plant.motor.resistance == pytest.approx(copper_resistance(0.465, t))
    plant.reset()
    assert plant.winding.temperature == 90.0


@pytest.mark.parametrize(("name", "limit"), [("iepb", 10.0), ("fixewb", 20.0)])
def test_the_current_limit_holds_the_current_both_ways(name, limit):
    free = make_plant(name)
    assert run(free, FULL, 0.5) > 1.5 * limit
    plant = make_plant(name, {"current_limit": limit})
    peak = run(plant, FULL, 0.5)
    peak = max(peak, run(plant, REVERSE, 0.3))  # reversing at speed: the braking current is limited too
    assert limit * 0.9 < peak <= limit * 1.01
    rep = plant.report()
    assert rep["current_limit"] == limit and rep["current_limited_s"] > 0.05


def test_the_iepb_with_a_low_limit_stalls_short_of_the_force_the_free_motor_reaches():
    free = make_plant("iepb")
    run(free, FULL, 3.0)
    limited = make_plant("iepb", {"current_limit": 12.0})
    run(limited, FULL, 3.0)
    assert free.state.clamp_force == pytest.approx(24.0e3, rel=0.03)  # the stall force at 25.8 A
    assert limited.state.clamp_force < 0.65 * free.state.clamp_force
    assert limited.state.speed == 0.0 and limited.state.current == pytest.approx(12.0, rel=0.01)


PROFILE = """
[profile]
duration = "1 s"
actuator = "{actuator}"

[plant]
{plant}

[[requests]]
at = "0.1 s"
mode = "apply"
target = "100 rad"
"""


def load(tmp_path, actuator="iepb", plant=""):
    p = tmp_path / "p.toml"
    p.write_text(textwrap.dedent(PROFILE.format(actuator=actuator, plant=plant)))
    return load_profile(p)


def test_the_profile_keys_reach_the_plant(tmp_path):
    prof = load(tmp_path, "iepb", 'winding_temperature = 120\nambient_temperature = 40\n'
                                  'thermal_resistance = 6.0\ncurrent_limit = "15 A"')
    assert prof.plant.params == {"winding_temperature": 120.0, "ambient_temperature": 40.0,
                                 "thermal_resistance": 6.0, "current_limit": 15.0}
    prof = load(tmp_path, "fixewb", 'wedge_model = "physical"')
    assert prof.plant.wedge_model == "physical"


@pytest.mark.parametrize(("actuator", "plant", "says"), [
    ("iepb", "winding_temperature = 250", "winding_temperature must be in [-40, 200] degC, got 250.0"),
    ("fixewb", "ambient_temperature = -60", "ambient_temperature must be in [-40, 150] degC, got -60.0"),
    ("iepb", "thermal_resistance = -1", "thermal_resistance must be >= 0 K/W, got -1.0"),
    ("iepb", "thermal_time_constant = \"0 s\"", "thermal_time_constant must be > 0 s, got 0.0"),
    ("fixewb", 'current_limit = "-5 A"', "current_limit must be >= 0 A, got -5.0"),
])
def test_bad_values_of_the_new_parameters_are_refused_naming_the_key(tmp_path, actuator, plant, says):
    prof = load(tmp_path, actuator, plant)  # model parameters are checked against the model's declaration
    with pytest.raises(ProfileError) as ei:
        make_plant(actuator, prof.plant.params)
    assert says in str(ei.value) and ei.value.key == plant.split(" ")[0]


@pytest.mark.parametrize(("actuator", "plant", "says"), [
    ("fixewb", 'wedge_model = "fem"', "gs, physical"),
    ("iepb", 'wedge_model = "physical"', "the iepb plant has no wedge"),
])
def test_a_wedge_model_the_plant_cannot_run_is_refused_by_the_loader(tmp_path, actuator, plant, says):
    with pytest.raises(ProfileError, match=says) as ei:
        load(tmp_path, actuator, plant)
    assert "plant.wedge_model" in str(ei.value)


class _Sent:
    """A bus that keeps what is sent."""

    def __init__(self) -> None:
        self.frames: list = []

    def send(self, msg, timeout=None) -> None:
        self.frames.append(msg)


def _plant_process(tmp_path, plant: str, actuator: str = "iepb"):
    prof = load(tmp_path, actuator, plant)
    roles = prof.station.role_map()
    bus = _Sent()
    proc = PlantProcess(prof.plant, prof.run, bus, FrameCodec(load_station_dbc(prof.station.dbc, roles), roles))
    return proc, bus


def test_the_papers_motor_sends_no_thermal_frame(tmp_path):
    proc, bus = _plant_process(tmp_path, "")
    proc.send_truth()
    assert [m.arbitration_id for m in bus.frames] == [0x300]  # PLANT_Truth alone: the logs stay as they were


def test_the_winding_temperature_goes_out_with_the_truth(tmp_path):
    proc, bus = _plant_process(tmp_path, 'winding_temperature = 120\nambient_temperature = 120\ncurrent_limit = "5 A"')
    for _ in range(20):
        proc.plant.step(FULL, DT)
    proc.send_truth()
    assert [m.arbitration_id for m in bus.frames] == [0x300, 0x301]  # PLANT_Truth, PLANT_Thermal
    d = proc.codec["thermal"].decode(bus.frames[1]).values
    assert d["temperature"] == pytest.approx(120.0, abs=0.01)
    assert d["resistance"] == pytest.approx(copper_resistance(0.465, 120.0), abs=1e-4)
    assert d["limited"] == 1
