"""The IEPB plant against the paper's described behaviour and against physics."""

from __future__ import annotations

import copy
import dataclasses
import math
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hil.errors import ProfileError
from hil.params import parameter_table
from hil.plant.base import PlantInput
from hil.plant.iepb import IepbParams, IepbPlant
from hil.plant.registry import PLANTS, make_plant, parameter_dimensions, register_plant
from hil.plant.screw_nut import Stage

FULL = PlantInput(1.0, True)
SHORT = PlantInput(0.0, True)
OPEN = PlantInput(0.0, False)
DT = 1e-3


def drive_to(plant: IepbPlant, angle: float, cmd: PlantInput = FULL, limit: float = 2.0):
    """Step at 1 ms until the true angle reaches `angle`; return the states on the way."""
    states = []
    while plant.state.shaft_angle < angle:
        states.append(plant.step(cmd, DT))
        if plant.t > limit:
            raise AssertionError(f"never reached {angle} rad")
    return states


# -- apply at full duty: the paper's Figure 6-8 landmarks ------------------------------------
@pytest.fixture(scope="module")
def full_duty_run():
    plant = IepbPlant()
    return plant, drive_to(plant, 492.0)


def test_gap_travel_has_no_force_until_47_rad_cleared_about_60_ms(full_duty_run):
    _plant, states = full_duty_run
    first_contact = next(s for s in states if s.clamp_force > 0.0)
    assert all(s.stage == Stage.GAP_TRAVEL for s in states if s.shaft_angle < 47.0 and s.speed > 0)
    assert all(s.clamp_force == 0.0 for s in states if s.shaft_angle <= 47.0)
    assert 47.0 < first_contact.shaft_angle < 49.0
    assert 0.05 <= first_contact.t <= 0.08            # paper: ~0.06 s
    assert first_contact.stage == Stage.CLAMPING


def test_speed_peaks_near_the_no_load_plateau_then_falls_with_the_load(full_duty_run):
    _plant, states = full_duty_run
    peak = max(states, key=lambda s: s.speed)
    assert 1000.0 < peak.speed < 1200.0               # Fig. 7: ~1100-1200 rad/s
    assert peak.clamp_force < 3000.0                  # the peak is early in I2
    assert 400.0 < states[-1].speed < 700.0           # loaded by ~14 kN at 492 rad


def test_full_duty_reaches_492_rad_with_order_1e4_newton(full_duty_run):
    _plant, states = full_duty_run
    last = states[-1]
    assert 0.55 <= last.t <= 0.7                      # bang-bang's cut point; SMC settles ~0.75 s
    assert last.clamp_force == pytest.approx(13.7e3, rel=0.03)   # calibrated, notes: 13.7 kN


def test_force_follows_the_angle_with_the_calibrated_stiffness():
    """F = k_brake d4 with d4 = (theta - 47) p / (2 pi N): 7.8 kN at 300 rad, ~31 N/rad."""
    plant = IepbPlant()
    drive_to(plant, 300.0)
    s300 = plant.state
    expected = 1.45e7 * (s300.shaft_angle - 47.0) * 2e-3 / (2 * math.pi * 150)
    assert s300.clamp_force == pytest.approx(expected, rel=0.002)   # + b_brake d4': a few N
    assert s300.clamp_force == pytest.approx(7.8e3, rel=0.03)
    assert plant.screw.force_per_rad == pytest.approx(30.8, abs=0.1)
    assert s300.extra["nut_travel"] == pytest.approx(s300.shaft_angle * 2e-3 / (2 * math.pi * 150))


def test_lead_angle_and_load_torques_are_the_papers():
    screw = IepbPlant().screw
    assert math.degrees(screw.lead_angle) == pytest.approx(3.64, abs=0.01)
    assert math.degrees(screw.friction_angle) == pytest.approx(14.04, abs=0.01)
    assert screw.self_locking
    f = 10e3
    assert screw.load_torque(f, +1) == pytest.approx(f * 5e-3 * math.tan(screw.lead_angle + screw.friction_angle) / 150)
    assert screw.load_torque(f, -1) == pytest.approx(f * 5e-3 * math.tan(screw.lead_angle - screw.friction_angle) / 150)
    assert screw.load_torque(f, -1) < 0.0


def test_stall_steady_state_current_is_u_over_ra():
    """Held at full duty, the motor creeps into its stall where the forward screw torque
    (plus static friction) equals Km U/Ra: speed -> 0, current -> U/Ra = 25.8 A."""
    plant = IepbPlant()
    for _ in range(5000):
        s = plant.step(FULL, DT)
    assert 0.0 <= s.speed < 1.0
    assert s.current == pytest.approx(12.0 / 0.465, rel=1e-3)
    stall_torque = 9.947e-3 * 12.0 / 0.465
    force_limit = (stall_torque - 1.5e-3) / plant.screw.torque_per_newton_fwd
    assert s.clamp_force == pytest.approx(force_limit, rel=1e-3)     # ~24 kN
    assert s.stage == Stage.CLAMPING


# -- self-locking and the holding band --------------------------------------------------------
@pytest.mark.parametrize("cut", [OPEN, SHORT], ids=["open-bridge", "duty-0-braking"])
def test_self_locking_holds_angle_and_force_for_seconds_with_the_motor_off(cut):
    plant = IepbPlant()
    drive_to(plant, 492.0)
    for _ in range(100):                                 # let it stop
        plant.step(cut, DT)
    held = plant.state
    assert held.speed == 0.0 and held.clamp_force > 13e3
    for _ in range(3000):
        s = plant.step(cut, DT)
    assert s.shaft_angle == held.shaft_angle
    assert s.clamp_force == held.clamp_force
    assert s.current == 0.0
    assert s.stage == Stage.CLAMPING


def test_a_screw_with_friction_below_the_lead_angle_is_back_driven():
    """mu < tan(alpha) = 0.064: not self-locking, the clamp spring pushes the nut back."""
    plant = IepbPlant(IepbParams(screw_friction=0.03))
    assert not plant.screw.self_locking
    drive_to(plant, 300.0)
    for _ in range(3000):
        s = plant.step(OPEN, DT)
    assert s.clamp_force == 0.0
    assert s.shaft_angle < 47.5


@pytest.mark.parametrize("duty, moves", [(0.5, 0), (0.65, +1), (-0.3, 0), (-0.4, -1)])
def test_holding_band_of_the_screw(duty, moves):
    """At ~13.7 kN the screw holds any motor torque between F r tan(a-phi)/N - Ts (-8.5 A)
    and F r tan(a+phi)/N + Ts (+14.8 A): duty 0.5 (12.9 A) and -0.3 (-7.7 A) hold."""
    plant = IepbPlant()
    drive_to(plant, 492.0)
    for _ in range(100):
        plant.step(SHORT, DT)
    start = plant.state
    lo, hi = plant.screw.holding_band(start.clamp_force)
    assert -0.1 < lo < -0.07 and 0.14 < hi < 0.16
    for _ in range(50):
        s = plant.step(PlantInput(duty, True), DT)
    moved = s.shaft_angle - start.shaft_angle
    if moves == 0:
        assert moved == 0.0
    else:
        assert moved * moves > 1.0


# -- release -------------------------------------------------------------------------------------
def test_release_goes_through_i3_and_i4_to_the_end_stop():
    plant = IepbPlant()
    drive_to(plant, 492.0)
    for _ in range(50):
        plant.step(SHORT, DT)
    stages = []
    for _ in range(1500):
        s = plant.step(PlantInput(-1.0, True), DT)
        if not stages or stages[-1] != s.stage:
            stages.append(s.stage)
        if s.stage == Stage.RELEASING:
            assert s.clamp_force > 0.0 and s.speed < 0.0
        if s.stage == Stage.RETURN:
            assert s.clamp_force == 0.0 and s.shaft_angle <= 47.0
    assert stages[:2] == [Stage.RELEASING, Stage.RETURN]
    assert s.shaft_angle == plant.params.end_stop_angle       # cannot run away
    assert s.speed == 0.0 and s.stage == Stage.REST
    assert s.current == pytest.approx(-12.0 / 0.465, rel=1e-6)


# -- energy ------------------------------------------------------------------------------------------
def test_energy_balance_electrical_in_equals_losses_plus_stored():
    """U i in = Ra i^2 + friction (motor, thread, screw) + kinetic + spring energy, within 1 %."""
    plant = IepbPlant()
    p, m, screw = plant.params, plant.motor, plant.screw
    dt = 2e-5
    losses = 0.0
    prev = plant.state
    def power(s):
        w = s.speed
        direction = 1 if w >= 0 else -1
        coulomb = m.friction(w, direction) * w if w != 0 else 0.0
        viscous = m.viscous * w * w
        screw_loss = s.clamp_force * (screw.torque_per_newton_fwd - screw.travel_per_rad) * w if w > 0 else 0.0
        damper = p.brake_damping * (screw.travel_per_rad * w) ** 2 if s.clamp_force > 0 else 0.0
        return p.resistance * s.current ** 2 + coulomb + viscous + screw_loss + damper
    schedule = [(FULL, 0.5), (SHORT, 0.1), (OPEN, 0.05)]
    for cmd, duration in schedule:
        for _ in range(int(round(duration / dt))):
            s = plant.step(cmd, dt)
            losses += 0.5 * (power(prev) + power(s)) * dt
            prev = s
    e_in = s.extra["electrical_energy"]
    stored = 0.5 * m.inertia * s.speed ** 2 + screw.spring_energy(s.shaft_angle)
    assert e_in > 20.0
    assert screw.spring_energy(s.shaft_angle) > 4.0
    assert e_in == pytest.approx(losses + stored, rel=1e-3)


# -- numerics ---------------------------------------------------------------------------------------
def _scenario(t: float) -> PlantInput:
    for end, cmd in ((0.5, FULL), (0.6, SHORT), (0.7, OPEN), (0.75, PlantInput(0.4, True)),
                     (0.8, PlantInput(0.4, False)), (0.95, PlantInput(0.3, True)),
                     (1.5, PlantInput(-1.0, True))):
        if t < end - 1e-9:
            return cmd
    return SHORT


def _trace(frame_substeps: int, duration: float = 1.6, params: IepbParams | None = None):
    plant = IepbPlant(params)
    out = []
    for k in range(int(round(duration / DT))):
        cmd = _scenario(k * DT)
        for _ in range(frame_substeps):
            s = plant.step(cmd, DT / frame_substeps)
        out.append(s)
    return out


@pytest.fixture(scope="module")
def reference_trace():
    return _trace(100)          # 10 us total steps


def test_one_ms_frames_match_a_10_us_reference(reference_trace):
    """Apply, short, open, partial duty (stuck), full release onto the end stop: the plant
    stepped once per 1 ms frame stays within 1 mrad (angle quantum of the bus) of the same
    model stepped at 10 us."""
    coarse = _trace(1)
    assert {s.stage for s in reference_trace} >= {0, 1, 2, 3, 4}
    angle_err = max(abs(a.shaft_angle - b.shaft_angle) for a, b in zip(coarse, reference_trace))
    force_err = max(abs(a.clamp_force - b.clamp_force) for a, b in zip(coarse, reference_trace))
    current_err = max(abs(a.current - b.current) for a, b in zip(coarse, reference_trace))
    assert angle_err < 1e-3
    assert force_err < 0.1
    assert current_err < 0.01
    assert [a.stage for a in coarse] == [b.stage for b in reference_trace]


def test_the_reference_itself_has_converged(reference_trace):
    """Halving the reference step changes it by far less than the tolerance above."""
    finer = _trace(200, duration=0.8)
    err = max(abs(a.shaft_angle - b.shaft_angle) for a, b in zip(finer, reference_trace))
    assert err < 1e-4


def test_a_single_1ms_substep_would_not_do_without_the_exact_electrical_step():
    """Sanity of the comparison: explicit Euler at 1 ms on the same equations diverges
    (tau_e = 0.2 ms), so the agreement above is the discretisation's merit."""
    p = IepbParams()
    i = w = 0.0
    for _ in range(20):
        di = (p.supply_voltage - p.resistance * i - p.emf_constant * w) / p.inductance
        dw = (p.torque_constant * i) / p.motor_inertia
        i, w = i + DT * di, w + DT * dw
    assert not abs(i) < 1e6


# -- interface ------------------------------------------------------------------------------------------
def test_state_contract_and_reset():
    plant = IepbPlant()
    s0 = plant.state
    assert (s0.t, s0.shaft_angle, s0.speed, s0.current, s0.clamp_force, s0.stage) == (0, 0, 0, 0, 0, Stage.REST)
    s = plant.step(FULL, DT)
    assert s.t == pytest.approx(DT) and s.stage == Stage.GAP_TRAVEL and s.voltage == 12.0
    assert set(s.extra) >= {"nut_travel", "compression", "electrical_energy"}
    plant.step(PlantInput(5.0, True), DT)          # clipped to full duty
    assert plant.state.voltage == 12.0
    with pytest.raises(ValueError):
        plant.step(FULL, 0.0)
    with pytest.raises(ValueError):
        plant.step(PlantInput(math.nan, True), DT)
    plant.reset()
    assert plant.state.shaft_angle == 0.0 and plant.t == 0.0


def test_every_parameter_has_unit_source_and_a_row_in_the_docs():
    doc = (Path(__file__).resolve().parents[1] / "docs" / "parameters.md").read_text()
    rows = parameter_table(IepbParams)
    assert {r["name"] for r in rows} >= {"supply_voltage", "screw_friction"}
    for row in rows:
        assert row["unit"] and row["source"] in ("paper", "derived", "calibrated", "assumed", "numerical")
        assert f"`{row['name']}`" in doc, row["name"]


@pytest.mark.parametrize("bad, match", [({"resistance": 0.0}, "resistance"),
                                        ({"screw_friction": -0.1}, "screw_friction"),
                                        ({"supply_voltage": "12"}, "supply_voltage"),
                                        ({"motor_static": 1e-4}, "motor_static")])
def test_params_reject_nonphysical_values(bad, match):
    with pytest.raises(ValueError, match=match):
        IepbParams(**bad)


# -- registry -------------------------------------------------------------------------------------------
def test_make_plant_with_overrides():
    plant = make_plant("iepb", {"screw_friction": 0.4, "supply_voltage": 13})
    assert isinstance(plant, IepbPlant) and plant.name == "iepb"
    assert plant.params.screw_friction == 0.4 and plant.params.supply_voltage == 13.0
    assert make_plant("iepb", None).params == IepbParams()


def test_make_plant_names_the_bad_key_and_lists_the_valid_ones():
    with pytest.raises(ProfileError) as info:
        make_plant("iepb", {"screw_fricton": 0.4})
    text = str(info.value)
    assert "screw_fricton" in text and "screw_friction" in text and "supply_voltage" in text
    with pytest.raises(ProfileError, match="supply_voltage"):
        make_plant("iepb", {"supply_voltage": "twelve"})
    with pytest.raises(ProfileError, match="iepb"):
        make_plant("iepbb", None)


def test_parameter_dimensions_for_profiles():
    dims = parameter_dimensions("iepb")
    assert set(dims) == {f.name for f in dataclasses.fields(IepbParams)}
    assert dims["supply_voltage"] == "voltage" and dims["gap_angle"] == "angle"
    assert dims["screw_friction"] is None and dims["brake_stiffness"] is None   # plain SI numbers
    with pytest.raises(ProfileError, match="iepb"):
        parameter_dimensions("nope")


def test_duplicate_plant_registration_raises():
    @dataclasses.dataclass(frozen=True)
    class P:
        x: float = 1.0

    class Other(IepbPlant):
        name = "iepb"
        params_type = P

    with pytest.raises(ValueError, match="already registered"):
        register_plant(Other)
    assert PLANTS["iepb"] is IepbPlant


# -- properties over random command schedules -------------------------------------------------------------
_segment = st.tuples(st.floats(-1.0, 1.0), st.booleans(), st.integers(1, 150))


@given(schedule=st.lists(_segment, min_size=1, max_size=8))
@settings(max_examples=40, deadline=None)
def test_invariants_under_random_commands(schedule):
    """Force >= 0 and only in contact, the stop holds, stages match contact, and the
    plant never delivers more energy than it was given (passivity)."""
    plant = IepbPlant()
    p, screw = plant.params, plant.screw
    for duty, enable, frames in [(0.8, True, 300)] + schedule:   # start from a clamped state
        for _ in range(frames):
            s = plant.step(PlantInput(duty, enable), DT)
            assert all(map(math.isfinite, (s.shaft_angle, s.speed, s.current, s.clamp_force)))
            assert s.clamp_force >= 0.0
            if s.shaft_angle <= p.gap_angle:
                assert s.clamp_force == 0.0 and s.stage in (Stage.REST, Stage.GAP_TRAVEL, Stage.RETURN)
            else:
                assert s.stage in (Stage.CLAMPING, Stage.RELEASING)
            assert s.shaft_angle >= p.end_stop_angle
            i_max = (p.supply_voltage + 2 * p.diode_drop + p.emf_constant * abs(s.speed)) / p.resistance
            assert abs(s.current) <= i_max + 1e-9
            stored = 0.5 * plant.motor.inertia * s.speed ** 2 + screw.spring_energy(s.shaft_angle)
            assert s.extra["electrical_energy"] >= stored - 1e-9


@given(schedule=st.lists(_segment, min_size=1, max_size=5))
@settings(max_examples=6, deadline=None)
def test_random_schedules_converge_at_1ms(schedule):
    coarse, fine = IepbPlant(), IepbPlant()
    worst = 0.0
    for duty, enable, frames in [(1.0, True, 200)] + schedule:
        u = PlantInput(duty, enable)
        for _ in range(frames):
            a = coarse.step(u, DT)
            for _ in range(50):
                b = fine.step(u, DT / 50)
            worst = max(worst, abs(a.shaft_angle - b.shaft_angle))
    assert worst < 2e-3


# -- standing: the band's edges, the retracted stop, a current the drive pulls back -------------------------
BACK = PlantInput(-1.0, True)


def _standing(th: float, i: float, fast_path: bool, *, stuck: bool = True, d: int = 1) -> IepbPlant:
    plant = IepbPlant()
    plant.fast_path = fast_path
    plant._th, plant._i, plant._w, plant._stuck, plant._dir, plant._state = th, i, 0.0, stuck, d, None
    return plant


def _edge(plant: IepbPlant, side: int) -> float:
    """The current on the static band's edge on side `side` (+1 forward, -1 backward) [A], as the plant aims at it."""
    force = plant.screw.force_per_rad * (plant.state.shaft_angle - plant.params.gap_angle)
    tq = force * plant.screw.torque_per_newton_fwd + plant.params.motor_static if side > 0 else \
        force * plant.screw.torque_per_newton_bwd - plant.params.motor_static
    return tq / plant.params.torque_constant


@pytest.mark.parametrize("fast_path", [True, False])
@pytest.mark.parametrize("stuck", [True, False], ids=["standing", "just-unstuck"])
@pytest.mark.parametrize("th, side, duty", [(300.0, -1, 0.1), (300.0, -1, -0.1), (353.5, 1, 0.3), (353.5, 1, 0.0)])
def test_a_current_on_the_band_edge_is_inside_the_band(th, side, duty, stuck, fast_path):
    """Clamped and standing, the current exactly on an edge of the holding band, the drive pulling it
    inwards: the shaft stays, the current follows its exponential and the electrical energy is its
    integral. Compared as torques, km * (edge / km) rounds beyond the edge (6.9e-18 N m below the
    -4.94 A edge at 300 rad, 1.4e-17 above the +10.2 A one at 353.5 rad): the current counted as
    beyond the band, and each slip from rest reversed at once with no progress. Standing, the 16-segment
    guard stepped the current but booked no energy (4-7 % of it lost); just unstuck (as the stuck
    segment leaves it at an edge crossing), the current stayed frozen on the edge, 0 J booked."""
    plant = _standing(th, 0.0, fast_path)
    i0 = _edge(plant, side)
    plant = _standing(th, i0, fast_path, stuck=stuck, d=side)
    p, m = plant.params, plant.motor
    u = duty * p.supply_voltage
    for k in range(1, 6):
        s = plant.step(PlantInput(duty, True), DT)
        assert s.shaft_angle == th and s.speed == 0.0 and s.extra["standstill"] == 1.0
        assert s.current == pytest.approx(m.current_at(i0, u, 0.0, k * DT), rel=1e-9, abs=1e-12)
    i_inf, t = u / p.resistance, 5 * DT
    energy = u * (i_inf * t + (i0 - i_inf) * m.tau_e * (1.0 - math.exp(-t / m.tau_e)))
    assert s.extra["electrical_energy"] == pytest.approx(energy, rel=1e-9, abs=1e-15)


@pytest.mark.parametrize("fast_path", [True, False])
def test_braking_into_the_retracted_stop_the_current_goes_on_to_u_over_ra(fast_path):
    """Released at full reverse duty, then a weak reverse duty (-12 %): the shaft runs into the stop
    at 155 rad/s with a braking current of +0.23 A, beyond breakaway (+0.15 A) but pulled back to
    -3.1 A. Standing at the stop the current follows its exponential there; forward duty then breaks
    it away. A slip off the stop would reverse within microseconds, and the integrator once found that
    reversal at 0 s in every segment: the current frozen at +0.22 A for good, U / Ra never reached."""
    plant = IepbPlant()
    plant.fast_path = fast_path
    p, stop = plant.params, plant.params.end_stop_angle
    for _ in range(20):
        plant.step(FULL, DT)
    for _ in range(20):
        plant.step(BACK, DT)
    weak = PlantInput(-0.12, True)
    at_stop, arriving = [], None
    for _ in range(100):
        s = plant.step(weak, DT)
        if s.shaft_angle == stop:
            at_stop.append(s.current)
        else:
            arriving = s
    assert len(at_stop) > 30 and arriving.speed < -100.0            # it got there fast, still braking:
    assert arriving.current > p.motor_static / p.torque_constant    # the torque beyond breakaway
    assert s.speed == 0.0 and s.current == pytest.approx(-0.12 * p.supply_voltage / p.resistance, rel=1e-6)
    assert len(set(at_stop[:10])) == 10                             # not frozen
    for _ in range(10):
        s = plant.step(FULL, DT)
    assert s.shaft_angle > stop + 1.0 and s.speed > 100.0


@pytest.fixture(scope="module")
def clamped_then_reversing():
    """300 ms at full duty (~287 rad, ~7.3 kN), then 14 ms of full reverse: still moving forward."""
    plant = IepbPlant()
    for _ in range(300):
        plant.step(FULL, DT)
    for _ in range(140):
        plant.step(BACK, DT / 10)
    assert plant.state.speed > 0.0
    return plant


@pytest.mark.parametrize("fast_path", [True, False])
@pytest.mark.parametrize("pulse, duty", [(148, -0.12), (149, -0.01), (149, -0.03), (150, -0.03)])
def test_a_reverse_pulse_that_stops_the_shaft_does_not_freeze_it(clamped_then_reversing, pulse, duty, fast_path):
    """A full reverse pulse of 14.8-15 ms, then a weak reverse duty: the shaft stops in the clamp with
    the current still below the band's low edge (e.g. -6.3 A < -4.9 A at 287 rad) while the duty
    pulls it back (to -0.8 A). It holds (the screw self-locks), the current settles on U / Ra, and
    full duty then drives the shaft on. The integrator once froze it there for good: the current at
    -6.31 A, the shaft standing even at full forward duty."""
    plant = copy.deepcopy(clamped_then_reversing)
    plant.fast_path = fast_path
    p = plant.params
    for _ in range(pulse - 140):
        plant.step(BACK, DT / 10)
    for _ in range(10):
        s0 = plant.step(PlantInput(duty, True), DT)
    assert s0.speed == 0.0 and s0.stage == Stage.CLAMPING
    assert s0.current == pytest.approx(duty * p.supply_voltage / p.resistance, rel=1e-6)
    currents = []
    for _ in range(10):
        s = plant.step(FULL, DT)
        currents.append(s.current)
    assert len(set(currents)) == len(currents)
    assert s.shaft_angle - s0.shaft_angle > 0.5 and s.speed > 50.0


@pytest.mark.parametrize("fast_path", [True, False])
def test_full_reverse_into_the_stop_then_a_short_then_full_duty(fast_path):
    """Pressed into the retracted stop at full reverse (the stop takes any torque into it: the current
    goes on to the stall current), shorted (it dies out), then full forward: standing, the current
    follows its exponential frame by frame, it is never frozen, and the shaft breaks away within the
    frame the torque passes breakaway (0.15 A), then moves as from rest."""
    plant = IepbPlant()
    plant.fast_path = fast_path
    p, m, stop = plant.params, plant.motor, plant.params.end_stop_angle
    for _ in range(30):
        plant.step(FULL, DT)
    s = plant.state
    for cmd, frames in ((BACK, 80), (SHORT, 10)):
        u = cmd.duty * p.supply_voltage
        for _ in range(frames):
            i_prev, standing = s.current, s.shaft_angle == stop
            s = plant.step(cmd, DT)
            if standing:
                assert s.shaft_angle == stop and s.speed == 0.0
                assert s.current == pytest.approx(m.current_at(i_prev, u, 0.0, DT), rel=1e-9, abs=1e-12)
                assert s.current != i_prev or abs(s.current - u / p.resistance) < 1e-12
        assert s.shaft_angle == stop
        if cmd is BACK:
            assert s.current == pytest.approx(-plant.stall_current(), rel=1e-9)
    assert abs(s.current) < 1e-12
    fresh = IepbPlant()                                 # the same shaft from rest at the stop
    fresh.fast_path = fast_path
    fresh._th = stop
    for _ in range(20):
        s, r = plant.step(FULL, DT), fresh.step(FULL, DT)
    assert s.shaft_angle > stop + 5.0 and s.stage == Stage.GAP_TRAVEL
    assert s.shaft_angle == pytest.approx(r.shaft_angle, abs=1e-6)   # no memory of the stop or the short
    assert s.current == pytest.approx(r.current, abs=1e-6)


@pytest.mark.parametrize("fast_path", [True, False])
@pytest.mark.parametrize("start", ["stop", "gap"])
def test_the_standing_shaft_stays_while_the_torque_is_inside_the_static_band(start, fast_path):
    """Unloaded (at the stop, in the gap) the shaft stands while km U / Ra < motor_static (0.58 % duty),
    the current settling on U / Ra; pressed into the stop, any reverse duty holds it; just above
    breakaway it moves forward."""
    p = IepbParams()
    edge_duty = p.motor_static / p.torque_constant * p.resistance / p.supply_voltage
    th = p.end_stop_angle if start == "stop" else 20.0
    plant = _standing(th, 0.0, fast_path)
    duties = [0.0, 0.8 * edge_duty, -0.8 * edge_duty] + ([-0.3, -1.0] if start == "stop" else [])
    for duty in duties:
        for _ in range(10):
            s = plant.step(PlantInput(duty, True), DT)
        assert s.shaft_angle == th and s.speed == 0.0 and s.extra["standstill"] == 1.0, duty
        assert s.current == pytest.approx(duty * p.supply_voltage / p.resistance, rel=1e-6, abs=1e-9), duty
    for _ in range(10):
        plant.step(SHORT, DT)
    for _ in range(10):
        s = plant.step(PlantInput(1.2 * edge_duty, True), DT)
    assert s.shaft_angle > th and s.speed > 0.0
