"""The physical wedge option of the FIXEWB: the clamp force from the wedge angle and the pad and calliper
stiffness, agreeing with G(s) at the paper's operating point; G(s) saying when it is driven past the
force it was identified at."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from closed_loop import run_closed_loop
from hilrun import hil
from test_plant_thermal import _plant_process

from ecu_sim.controllers.cascade import PositionController
from hil.log.reader import RunLogReader
from hil.plant import wedge
from hil.plant.fixewb import WEDGE_MODELS, ClampForceModel, FixewbParams, FixewbPlant
from hil.plant.sensors import FIXEWB_DEFAULT_SENSORS
from hil.sections import PlantSection, declared

DEG = math.pi / 180.0


def hold(model: str, past_contact_deg: float, duration: float = 20.0, **params: float) -> tuple[FixewbPlant, object]:
    plant = FixewbPlant(FixewbParams(**params), wedge_model=model)
    target = plant.params.gap_angle + past_contact_deg * DEG
    res = run_closed_loop(PositionController(), target, plant=plant, duration=duration,
                          sensors=FIXEWB_DEFAULT_SENSORS)
    return plant, res


def test_the_profile_key_offers_the_plants_models():
    key = next(k for k in declared(PlantSection) if k.name == "wedge_model")
    assert key.choices == WEDGE_MODELS and key.default == "gs"


def test_the_static_gain_is_g_of_s_at_the_papers_wedge():
    p = FixewbParams()
    clamp = wedge.WedgeClamp(p.pad_stiffness, p.calliper_stiffness, p.pad_damping, p.wedge_angle,
                             p.slider_travel_per_rad * DEG)
    assert clamp.dc_gain == pytest.approx(ClampForceModel(p.tf_gain, p.tf_a1, p.tf_a0).dc_gain, rel=1e-3)
    assert clamp.stiffness == pytest.approx(wedge.series_stiffness(1.39e6, 5e7))
    # 200 deg past contact: the pad 0.30 mm in, ~400 N
    assert clamp.pad_per_degree * 200.0 == pytest.approx(0.298e-3, rel=0.01)


def test_at_200_deg_both_models_hold_the_papers_400_newton_the_physical_one_without_g_s_lag():
    gs, gs_run = hold("gs", 200.0)
    ph, ph_run = hold("physical", 200.0)
    assert gs.state.clamp_force == pytest.approx(402.6, rel=0.005)
    assert ph.state.clamp_force == pytest.approx(gs.state.clamp_force, rel=0.005)
    assert gs_run.force.max() > 1.25 * 402.6            # G(s)'s 33 % overshoot to a held angle
    assert ph_run.force.max() < 1.05 * 402.6            # the spring follows the angle
    # G(s) takes seconds to get there, the spring as long as the shaft does
    t_gs = gs_run.t[(gs_run.force > 0.9 * 402.6).argmax()]
    t_ph = ph_run.t[(ph_run.force > 0.9 * 402.6).argmax()]
    assert t_ph < 0.5 * t_gs


@pytest.mark.parametrize("alpha_deg", [12.0, 20.0, 30.0])
def test_the_physical_force_per_degree_scales_with_the_wedge_angle_and_g_s_does_not(alpha_deg):
    a = alpha_deg * DEG
    ph, _ = hold("physical", 100.0, duration=4.0, wedge_angle=a)
    ratio = math.tan(a) / math.tan(15.0 * DEG)
    # below the critical angle (12 deg) the wedge pulls itself in and the position loop holds it 1 % short
    assert ph.state.clamp_force == pytest.approx(2.013 * 100.0 * ratio, rel=0.02)
    gs, _ = hold("gs", 100.0, duration=4.0, wedge_angle=a)
    assert gs.state.clamp_force == pytest.approx(gs.force_model.step_response(4.0, 100.0), rel=0.05)


def test_mu_sets_what_the_motor_pays_not_the_force_and_the_sign_turns_at_the_critical_angle():
    a = 15.0 * DEG
    push, _ = hold("physical", 200.0, duration=3.0, pad_friction=0.25)
    pull, _ = hold("physical", 200.0, duration=3.0, pad_friction=0.30)
    assert push.state.clamp_force == pytest.approx(pull.state.clamp_force, rel=0.005)
    assert push.state.extra["load_torque"] > 0.0 > pull.state.extra["load_torque"]
    assert math.degrees(wedge.critical_angle(0.25)) == pytest.approx(14.03, abs=0.01)
    assert wedge.self_reinforcement_friction(a) == pytest.approx(0.267, abs=1.5e-3)


def test_g_s_reports_being_driven_past_its_identified_force_and_the_physical_wedge_does_not():
    gs, run = hold("gs", 200.0, duration=6.0)  # the paper's validation step: 400 N, 537 N at G(s)'s overshoot
    assert run.force.max() > 500.0 and "model_range" not in gs.report()
    narrow = FixewbPlant(FixewbParams(tf_identified_force=500.0))
    run_closed_loop(PositionController(), narrow.params.gap_angle + 200 * DEG, plant=narrow, duration=6.0,
                    sensors=FIXEWB_DEFAULT_SENSORS)
    assert narrow.report()["model_range"]["peak_force"] == pytest.approx(run.force.max(), rel=1e-3)
    far, _ = hold("gs", 1000.0, duration=6.0)
    rng = far.report()["model_range"]
    assert rng["identified_force"] == 600.0 and rng["peak_force"] > 1500.0
    assert 0.0 < rng["t"] < 6.0 and rng["time_beyond"] > 1.0
    assert "extrapolated" in rng["detail"]
    ph, _ = hold("physical", 1000.0, duration=6.0)
    assert ph.report() == {"wedge_model": "physical"} and ph.state.clamp_force > 1500.0


@pytest.mark.slow
def test_the_bench_logs_the_thermal_truth_and_g_s_leaving_its_range(tmp_path):
    """Lockstep, 2 s of the current-limit profile: /plant/thermal carries the limit's chopping, and
    G(s) past 600 N is a plant_model_range event at its run time."""
    root = Path(__file__).resolve().parents[1]
    log = tmp_path / "run.mcap"
    res = hil("run", str(root / "bench_profiles" / "fixewb_current_limit_1200.toml"), "--lockstep", "--set",
              "duration=2", "--no-live", "--log", str(log), cwd=tmp_path)
    assert res.returncode in (0, 1), res.stdout + res.stderr
    with RunLogReader(log) as r:
        thermal = [o for _, o in r.iter_json("/plant/thermal")]
        events = [o for _, o in r.iter_json("/bench/events") if o.get("kind") == "plant_model_range"]
    assert len(thermal) == 200 and {o["WindingResistance"] for o in thermal} == {0.25}
    assert any(o["CurrentLimited"] == 1 for o in thermal)
    assert len(events) == 1 and 0.5 < events[0]["t"] < 2.0 and events[0]["identified_force"] == 600.0


def test_the_plant_process_runs_the_model_the_profile_names(tmp_path):
    for model in WEDGE_MODELS:
        proc, _bus = _plant_process(tmp_path, f'wedge_model = "{model}"', actuator="fixewb")
        assert isinstance(proc.plant, FixewbPlant) and proc.plant.wedge_model == model
