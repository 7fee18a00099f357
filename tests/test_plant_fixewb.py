"""The FIXEWB plant: G(s) against its closed form, the gap, the paper's 200 deg -> 400 N -> 30 N m,
the wedge load the motor feels, and 1 ms frames against fine steps."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from closed_loop import run_closed_loop

from ecu_sim.controllers.cascade import PositionController
from hil.errors import ProfileError
from hil.params import parameter_table
from hil.plant.base import PlantInput
from hil.plant.fixewb import ClampForceModel, FixewbParams, FixewbPlant
from hil.plant.registry import PLANTS, make_plant, parameter_dimensions
from hil.plant.screw_nut import Stage
from hil.plant.sensors import DEFAULT_SENSORS, FIXEWB_DEFAULT_SENSORS, build_sensors

DT = 1e-3
DEG = math.pi / 180.0
FULL = PlantInput(1.0, True)
OPEN = PlantInput(0.0, False)


# -- G(s) alone ---------------------------------------------------------------------------------
def g_paper() -> ClampForceModel:
    return ClampForceModel(1.508, 0.571, 0.7492)


def test_transfer_function_facts():
    g = g_paper()
    assert g.dc_gain == pytest.approx(2.013, abs=1e-3)             # N/deg
    assert g.natural_frequency == pytest.approx(0.8656, abs=1e-4)   # rad/s
    assert g.damping_ratio == pytest.approx(0.3298, abs=1e-4)
    overshoot = math.exp(-g.damping_ratio * math.pi / math.sqrt(1.0 - g.damping_ratio ** 2))
    assert overshoot == pytest.approx(0.333, abs=2e-3)              # ~33 % open-loop step overshoot


def test_discrete_step_response_is_the_analytic_one_at_1_ms():
    g = g_paper()
    u = 200.0
    worst = 0.0
    peak = 0.0
    for k in range(1, 40001):                                       # 40 s
        f = g.step(u, u, DT)
        worst = max(worst, abs(f - g.step_response(k * DT, u)))
        peak = max(peak, f)
    assert worst < 1e-9 * 402.6
    assert peak == pytest.approx(402.6 * 1.333, rel=2e-3)
    assert g.force == pytest.approx(402.6, rel=1e-4)                # settled to the DC gain


def test_first_order_hold_is_exact_for_a_ramp_and_steps_compose():
    coarse, fine = g_paper(), g_paper()
    rate = 100.0                                                    # deg/s
    for k in range(3000):
        coarse.step(rate * k * DT, rate * (k + 1) * DT, DT)
    h = DT / 50
    for k in range(3000 * 50):
        fine.step(rate * k * h, rate * (k + 1) * h, h)
    assert coarse.force == pytest.approx(fine.force, rel=1e-9)
    assert coarse.rate == pytest.approx(fine.rate, rel=1e-9)
    with pytest.raises(ValueError):
        ClampForceModel(1.508, 0.0, 0.7492)


# -- the plant --------------------------------------------------------------------------------------
def test_derived_geometry_and_motor_figures():
    p = FixewbParams()
    assert p.gap_slider_travel == pytest.approx(1.866e-3, abs=1e-6)
    assert p.gap_angle == pytest.approx(5.862, abs=1e-3)
    assert math.degrees(p.gap_angle) == pytest.approx(335.9, abs=0.1)
    assert p.force_per_degree == pytest.approx(2.013, abs=1e-3)
    plant = FixewbPlant()
    assert plant.no_load_shaft_speed() == pytest.approx(241.0, abs=1.0)
    assert plant.stall_current() == pytest.approx(48.0)


def test_no_force_until_the_gap_is_closed():
    plant = FixewbPlant()
    states = []
    while plant.state.shaft_angle < 15.0:
        states.append(plant.step(FULL, DT))
        assert plant.t < 1.0
    gap = plant.params.gap_angle
    assert all(s.clamp_force == 0.0 for s in states if s.shaft_angle <= gap)
    assert all(s.stage == Stage.GAP_TRAVEL for s in states if s.shaft_angle < gap and s.speed > 0.0)
    first = next(s for s in states if s.clamp_force > 0.0)
    assert gap < first.shaft_angle < gap + 0.3
    assert first.stage == Stage.CLAMPING
    assert states[-1].extra["pad_gap"] == 0.0
    assert states[0].extra["pad_gap"] == pytest.approx(0.5e-3, rel=0.01)


def _hold(angle: float, *, mu: float = 0.25, duration: float = 25.0):
    plant = FixewbPlant(FixewbParams(pad_friction=mu))
    res = run_closed_loop(PositionController(), angle, plant=plant, duration=duration,
                          sensors=FIXEWB_DEFAULT_SENSORS)
    return plant, res


@pytest.fixture(scope="module")
def held_200_deg():
    return _hold(FixewbParams().gap_angle + 200.0 * DEG)


def test_200_deg_past_contact_gives_about_400_newton_and_30_newton_metre(held_200_deg):
    plant, res = held_200_deg
    st = plant.state
    assert math.degrees(st.shaft_angle - plant.params.gap_angle) == pytest.approx(200.0, abs=0.2)
    assert st.clamp_force == pytest.approx(402.6, rel=0.005)
    assert st.extra["brake_torque"] == pytest.approx(30.2, abs=0.15)
    assert plant.brake_torque() == st.extra["brake_torque"]
    assert res.force.max() == pytest.approx(1.333 * 402.6, rel=0.02)   # G(s)'s own overshoot


def test_the_motor_feels_the_wedge_load_and_its_sign_follows_mu():
    # holding ~16 kN (1200 N m): mu 0.25 needs a push, mu 0.35 (> tan 15 deg) a pull
    target = FixewbParams().gap_angle + 139.0
    push_plant, push = _hold(target, mu=0.25, duration=15.0)
    pull_plant, pull = _hold(target, mu=0.35, duration=15.0)
    assert push_plant.state.clamp_force == pytest.approx(16e3, rel=0.03)
    assert push_plant.state.extra["load_torque"] > 0.0 > pull_plant.state.extra["load_torque"]
    assert np.mean(push.current[-2000:]) > 0.5 and np.mean(pull.current[-2000:]) < -5.0
    # power off (open bridge): below the critical point the brake lets go, above it the wedge runs in
    for _ in range(300):
        push_plant.step(OPEN, DT)
        pull_plant.step(OPEN, DT)
    assert push_plant.state.shaft_angle < target - 5.0
    assert pull_plant.state.shaft_angle > target + 5.0


def test_stages_through_apply_release_and_return():
    plant = FixewbPlant()
    seen = []
    for k in range(20000):
        u = FULL if k < 200 else PlantInput(-1.0, True) if k < 500 else PlantInput(0.0, True)
        s = plant.step(u, DT)
        if not seen or seen[-1] != s.stage:
            seen.append(s.stage)
    # G(s) lags: the force still rises after the shaft is back in the gap, then relaxes
    assert seen == [Stage.GAP_TRAVEL, Stage.CLAMPING, Stage.RELEASING, Stage.REST]
    assert plant.state.shaft_angle == pytest.approx(plant.params.end_stop_angle)   # reversed into the stop
    assert plant.state.clamp_force == 0.0 and plant.force_model.rate == 0.0        # pads off: state cleared
    plant.reset()
    seen = []
    for k in range(300):                                           # into the gap and back, no contact
        s = plant.step(PlantInput(0.3, True) if k < 10 else PlantInput(-0.3, True) if k < 60 else OPEN, DT)
        if not seen or seen[-1] != s.stage:
            seen.append(s.stage)
    assert seen == [Stage.GAP_TRAVEL, Stage.RETURN, Stage.REST]


def test_the_stage_in_contact_follows_the_clamp_force_not_the_shafts_direction():
    """G(s)'s force lags the shaft by seconds: the shaft runs back (as under the cascade, after overshooting)
    while the force still rises, and the brake is applying all that time: clamping, not releasing. Releasing
    is the force falling RELEASE_FRACTION (20 %) below its peak; it is clamping again once the force has risen
    as far above its low."""
    from hil.plant.fixewb import RELEASE_FRACTION

    plant = FixewbPlant()
    gap = plant.params.gap_angle
    frames = []
    for k in range(20000):
        u = FULL if k < 300 else PlantInput(-0.3, True) if k < 400 else PlantInput(0.0, True)
        s = plant.step(u, DT)
        frames.append((s.stage, s.shaft_angle, s.speed, s.clamp_force))
    back = [st for k, (st, th, w, f) in enumerate(frames[1:], 1) if th > gap and w < -1.0 and f > frames[k - 1][3]]
    assert len(back) > 30 and set(back) == {Stage.CLAMPING}  # running back, the force rising
    first = next(k for k, (st, th, _, _) in enumerate(frames) if st == Stage.RELEASING and th > gap)
    peak = max(f for _, _, _, f in frames[:first])
    assert frames[first][3] < (1 - RELEASE_FRACTION) * peak <= frames[first - 1][3]
    again = next(k for k in range(first, len(frames)) if frames[k][0] == Stage.CLAMPING)
    low = min(f for _, _, _, f in frames[first:again])
    assert frames[again][3] > (1 + RELEASE_FRACTION) * low >= frames[again - 1][3]


def _profile(dt: float, substep: float, mu: float) -> np.ndarray:
    plant = FixewbPlant(FixewbParams(max_substep=substep, pad_friction=mu))
    out = []
    every = int(round(1e-3 / dt))
    for k in range(int(round(2.5 / dt))):
        t = k * dt
        duty = 0.8 if t < 0.4 else 0.05 if t < 1.2 else -0.6 if t < 1.5 else 0.0 if t < 1.8 else 0.3
        s = plant.step(PlantInput(duty, t < 2.2), dt)
        if (k + 1) % every == 0:
            out.append((s.shaft_angle, s.clamp_force, s.current))
    return np.array(out)


@pytest.mark.parametrize("mu", [0.25, 0.35])
def test_1_ms_frames_converge_to_fine_steps(mu):
    ref = _profile(2e-5, 2e-5, mu)
    frames = _profile(1e-3, FixewbParams().max_substep, mu)
    err = np.abs(frames - ref).max(axis=0)
    assert err[0] < 0.02          # rad (of up to ~200)
    assert err[1] < 0.5           # N (of up to ~10 kN)
    assert err[2] < 0.05          # A


def test_reset_and_input_checks():
    plant = FixewbPlant()
    for _ in range(100):
        plant.step(FULL, DT)
    plant.step(PlantInput(3.0, True), DT)                    # clipped to full duty
    assert plant.state.voltage == 12.0
    with pytest.raises(ValueError):
        plant.step(FULL, 0.0)
    with pytest.raises(ValueError):
        plant.step(PlantInput(math.nan, True), DT)
    plant.reset()
    s = plant.state
    assert (s.t, s.shaft_angle, s.speed, s.clamp_force, s.stage) == (0.0, 0.0, 0.0, 0.0, Stage.REST)
    with pytest.raises(TypeError):
        FixewbPlant(object())  # type: ignore[arg-type]


@pytest.mark.parametrize("bad, match", [({"resistance": 0.0}, "resistance"),
                                        ({"pad_friction": -0.1}, "pad_friction"),
                                        ({"drive_efficiency": 1.2}, "drive_efficiency"),
                                        ({"wedge_angle": 2.0}, "wedge_angle"),
                                        ({"stroke_angle": 3.0}, "stroke_angle"),
                                        ({"supply_voltage": "12"}, "supply_voltage")])
def test_params_reject_nonphysical_values(bad, match):
    with pytest.raises(ValueError, match=match):
        FixewbParams(**bad)


def test_every_parameter_has_unit_source_and_a_row_in_the_docs():
    doc = (Path(__file__).resolve().parents[1] / "docs" / "fixewb.md").read_text()
    rows = parameter_table(FixewbParams)
    names = {r["name"] for r in rows}
    assert {"supply_voltage", "pad_friction", "wedge_angle", "effective_radius", "pad_gap"} <= names
    for row in rows:
        assert row["unit"] and row["source"] in ("paper", "derived", "calibrated", "assumed", "numerical")
        assert f"`{row['name']}`" in doc, row["name"]


# -- registry and sensors -----------------------------------------------------------------------------------
def test_registered_with_overrides_and_dimensions():
    assert PLANTS["fixewb"] is FixewbPlant
    plant = make_plant("fixewb", {"pad_friction": 0.35, "supply_voltage": 13})
    assert isinstance(plant, FixewbPlant) and plant.params.pad_friction == 0.35
    assert plant.params.supply_voltage == 13.0
    with pytest.raises(ProfileError) as info:
        make_plant("fixewb", {"pad_mu": 0.3})
    assert "pad_friction" in str(info.value)
    dims = parameter_dimensions("fixewb")
    assert dims["wedge_angle"] == "angle" and dims["pad_gap"] == "length" and dims["supply_voltage"] == "voltage"
    assert dims["pad_friction"] is None


def test_default_sensors_use_the_dbc_scaling():
    assert DEFAULT_SENSORS["fixewb"] is FIXEWB_DEFAULT_SENSORS
    sensors = build_sensors("fixewb")
    assert sensors["shaft_angle"].spec.resolution == 0.001
    assert sensors["clamp_force"].spec.resolution == 0.1
    assert sensors["motor_current"].spec.resolution == 0.01


def test_a_standing_shaft_with_the_current_still_negative_moves_when_driven_forward():
    """Standing clamped (the load back-drives it: the band's low edge above 0), the current still
    negative from a release command, then full forward voltage: the current must rise and the shaft
    move. The integrator once slipped it backward at once, reversed at once and made no progress,
    every substep: the shaft froze at full duty (seen as a 400 N m sawtooth stuck at ~100 N m)."""
    from hil.plant.base import PlantInput
    from hil.plant.registry import make_plant

    q = make_plant("fixewb", {})
    for _ in range(1500):
        q.step(PlantInput(0.3, True), 1e-3)
    for _ in range(300):
        q.step(PlantInput(0.0, True), 1e-3)  # stop and stand, bridge shorted
    force = q.force_model.force
    assert q._load(force, -1) - q._ts > 0.0  # the case: the clamp load alone would back-drive the shaft
    q._stuck, q._w, q._i, q._state = True, 0.0, -0.54, None
    a0 = q.state.shaft_angle
    for _ in range(20):
        st = q.step(PlantInput(1.0, True), 1e-3)
    assert st.current > 10.0
    assert st.shaft_angle - a0 > 0.5


# -- standing at the retracted end stop -----------------------------------------------------------------------
SHORT = PlantInput(0.0, True)
BACK = PlantInput(-1.0, True)


def _into_the_retracted_stop(fast_path: bool) -> FixewbPlant:
    """15 ms forward, 40 ms full reverse: back through the gap into the retracted stop, pressed against it."""
    plant = FixewbPlant()
    plant.fast_path = fast_path
    for _ in range(15):
        plant.step(FULL, DT)
    for _ in range(40):
        plant.step(BACK, DT)
    return plant


@pytest.mark.parametrize("fast_path", [True, False])
def test_a_bridge_short_at_the_retracted_stop_does_not_freeze_the_shaft(fast_path):
    """Pressed into the stop at full reverse, then 10 ms of bridge short, then full forward duty.
    The stop holds any torque into it, so the current follows its exponential while the shaft
    stands (to the stall current, then back to 0); forward it breaks away as from rest. The
    integrator once stopped the current exactly on the static band's low edge (-0.5833 A), where
    rounding put km * i 8.7e-19 N m below the edge: a time-to-edge of 0.0 and no progress in any
    substep, the shaft stuck at the stop for good, even at full forward duty."""
    plant = _into_the_retracted_stop(fast_path)
    stop = plant.params.end_stop_angle
    s = plant.state
    assert s.shaft_angle == stop and s.speed == 0.0
    assert s.current == pytest.approx(-plant.stall_current(), rel=1e-6)     # stalled against the stop
    for _ in range(10):
        s = plant.step(SHORT, DT)
    assert s.shaft_angle == stop and s.speed == 0.0
    assert abs(s.current) < 1e-4                       # the shorted standing motor's current dies out (tau_e 0.6 ms)
    fresh = FixewbPlant()                              # the same standing shaft, from rest at the stop
    fresh.fast_path = fast_path
    fresh._th = stop
    currents = []
    for _ in range(20):
        s = plant.step(FULL, DT)
        r = fresh.step(FULL, DT)
        currents.append(s.current)
    assert len(set(currents)) == len(currents)          # the current is not frozen
    assert s.speed > 50.0 and s.shaft_angle - stop > 1.0 and s.stage == Stage.GAP_TRAVEL
    assert s.shaft_angle == pytest.approx(r.shaft_angle, abs=1e-4)   # no memory of the stop or the short
    assert s.current == pytest.approx(r.current, abs=1e-3)


@pytest.mark.parametrize("fast_path", [True, False])
def test_the_standing_shaft_stays_while_the_torque_is_inside_the_static_band(fast_path):
    """Below breakaway (km U / Ra < motor_static) the shaft stands, at the stop and in the gap,
    while the current settles on U / Ra; just above it, it moves forward."""
    p = FixewbParams()
    edge_duty = p.motor_static / p.torque_constant * p.resistance / p.supply_voltage   # 1.2 %
    for start in ("stop", "gap"):
        plant = _into_the_retracted_stop(fast_path)
        for _ in range(10):
            plant.step(SHORT, DT)
        if start == "gap":                             # standing in the gap, no force, the current on the edge
            plant._th, plant._i, plant._state = 2.0, -p.motor_static / p.torque_constant, None
        a0 = plant.state.shaft_angle
        for duty in (0.0, 0.8 * edge_duty, -0.8 * edge_duty):
            for _ in range(10):
                s = plant.step(PlantInput(duty, True), DT)
            assert s.shaft_angle == a0 and s.speed == 0.0 and s.extra["standstill"] == 1.0, (start, duty)
            assert s.current == pytest.approx(duty * p.supply_voltage / p.resistance, abs=1e-5), (start, duty)
        if start == "stop":                            # pressed into the stop, beyond the band: still stays
            for _ in range(10):
                s = plant.step(PlantInput(-0.3, True), DT)
            assert s.shaft_angle == a0 and s.current == pytest.approx(-0.3 * plant.stall_current(), rel=1e-6)
        for _ in range(10):
            s = plant.step(PlantInput(1.2 * edge_duty, True), DT)
        assert s.shaft_angle > a0 and s.speed > 0.0, start
