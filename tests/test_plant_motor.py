"""DC motor: the exact discretisation against a fine reference, friction, steady states."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hil.plant.base import PlantInput
from hil.plant.iepb import IepbParams, IepbPlant
from hil.plant.motor import DcMotor, _expm2

TABLE1 = dict(resistance=0.465, inductance=1.0e-4, emf_constant=9.947e-3, torque_constant=9.947e-3,
              inertia=7.3e-6, viscous=4.7e-6, coulomb=1.0e-3, static=1.5e-3,
              stribeck_speed=10.0, stribeck_exponent=2.0)


def rk4_linear(m: DcMotor, i: float, w: float, volts: float, tq: float, h: float, n: int):
    """Reference: classical RK4 on [i, w, theta, charge] with many tiny steps."""
    def f(x):
        i_, w_ = x[0], x[1]
        return ((volts - m.resistance * i_ - m.emf_constant * w_) / m.inductance,
                (m.torque_constant * i_ - m.viscous * w_ - tq) / m.inertia, w_, i_)
    x = (i, w, 0.0, 0.0)
    dt = h / n
    for _ in range(n):
        k1 = f(x)
        k2 = f(tuple(a + 0.5 * dt * b for a, b in zip(x, k1)))
        k3 = f(tuple(a + 0.5 * dt * b for a, b in zip(x, k2)))
        k4 = f(tuple(a + dt * b for a, b in zip(x, k3)))
        x = tuple(a + dt / 6.0 * (b + 2 * c + 2 * d + e) for a, b, c, d, e in zip(x, k1, k2, k3, k4))
    return x


@pytest.mark.parametrize("h", [1.0e-5, 2.5e-4, 1.0e-3, 5.0e-3])
@pytest.mark.parametrize("x0", [(0.0, 0.0, 12.0, 0.0), (20.0, 300.0, 0.0, 0.1), (-5.0, -900.0, -12.0, -0.08)])
def test_zoh_is_exact_for_the_linear_part(h, x0):
    m = DcMotor(**TABLE1)
    i0, w0, volts, tq = x0
    z = m.zoh(h)
    i1 = z.ii * i0 + z.iw * w0 + z.iu * volts + z.it * tq
    w1 = z.wi * i0 + z.ww * w0 + z.wu * volts + z.wt * tq
    dth = z.ai * i0 + z.aw * w0 + z.au * volts + z.at * tq
    dq = z.qi * i0 + z.qw * w0 + z.qu * volts + z.qt * tq
    ref = rk4_linear(m, i0, w0, volts, tq, h, n=max(200, int(h / 2e-6)))
    assert i1 == pytest.approx(ref[0], abs=1e-7)
    assert w1 == pytest.approx(ref[1], abs=1e-6)
    assert dth == pytest.approx(ref[2], abs=1e-9)
    assert dq == pytest.approx(ref[3], abs=1e-10)


@given(a=st.floats(-1e4, -1.0), b=st.floats(-1e3, 1e3), c=st.floats(-1e3, 1e3), d=st.floats(-1e3, -1.0),
       h=st.floats(1e-6, 1e-2))
@settings(max_examples=200, deadline=None)
def test_expm2_matches_scaled_taylor_series(a, b, c, d, h):
    """Real, complex and repeated eigenvalues: closed form vs scaling-and-squaring Taylor."""
    s = 20
    m = [x * h / 2 ** s for x in (a, b, c, d)]
    # Taylor to 8th order of the tiny matrix, then square s times
    e = [1.0, 0.0, 0.0, 1.0]
    term = [1.0, 0.0, 0.0, 1.0]
    for k in range(1, 9):
        term = [(term[0] * m[0] + term[1] * m[2]) / k, (term[0] * m[1] + term[1] * m[3]) / k,
                (term[2] * m[0] + term[3] * m[2]) / k, (term[2] * m[1] + term[3] * m[3]) / k]
        e = [x + y for x, y in zip(e, term)]
    for _ in range(s):
        e = [e[0] * e[0] + e[1] * e[2], e[0] * e[1] + e[1] * e[3],
             e[2] * e[0] + e[3] * e[2], e[2] * e[1] + e[3] * e[3]]
    got = _expm2(a, b, c, d, h)
    scale = max(1.0, max(abs(x) for x in e))
    for g, r in zip(got, e):
        assert abs(g - r) <= 1e-6 * scale


def test_held_speed_current_and_its_crossing_time_agree():
    m = DcMotor(**TABLE1)
    t = m.time_to_current(0.0, 12.0, 0.0, 10.0)
    assert 0.0 < t < 5 * m.tau_e
    assert m.current_at(0.0, 12.0, 0.0, t) == pytest.approx(10.0, rel=1e-12)
    # beyond the asymptote U/Ra = 25.8 A, or in the wrong direction: never
    assert m.time_to_current(0.0, 12.0, 0.0, 30.0) == math.inf
    assert m.time_to_current(5.0, 12.0, 0.0, 1.0) == math.inf
    # back-EMF lowers the asymptote: (U - Kemf w) / Ra
    assert m.current_at(0.0, 12.0, 1000.0, 1.0) == pytest.approx((12.0 - 9.947) / 0.465)


def test_friction_is_static_at_rest_and_coulomb_at_speed():
    m = DcMotor(**TABLE1)
    assert m.friction(0.0, 1) == pytest.approx(1.5e-3)
    assert m.friction(0.0, -1) == pytest.approx(-1.5e-3)
    assert m.friction(100.0, 1) == pytest.approx(1.0e-3, rel=1e-9)
    assert m.friction(-100.0, -1) == pytest.approx(-1.0e-3, rel=1e-9)
    # Stribeck: monotone fall from static to Coulomb
    values = [m.friction(w, 1) for w in (0.0, 2.0, 5.0, 10.0, 20.0)]
    assert values == sorted(values, reverse=True)


def test_motor_rejects_nonphysical_constants():
    with pytest.raises(ValueError, match="resistance"):
        DcMotor(**{**TABLE1, "resistance": 0.0})
    with pytest.raises(ValueError, match="coulomb <= static"):
        DcMotor(**{**TABLE1, "coulomb": 2e-3, "static": 1e-3})


def no_gap_plant(**overrides) -> IepbPlant:
    """The IEPB with the clearance made endless: the motor runs unloaded."""
    return IepbPlant(IepbParams(gap_angle=1.0e7, **overrides))


def test_no_load_speed_plateau_at_12v_full_duty():
    plant = no_gap_plant()
    speeds = [plant.step(PlantInput(1.0, True), 1e-3).speed for _ in range(400)]
    plateau = speeds[-1]
    assert 1100.0 <= plateau <= 1200.0
    assert abs(speeds[-1] - speeds[-50]) < 0.5            # it is a plateau
    # steady state of La di/dt = 0, J dw/dt = 0: Km (U - Kemf w)/Ra = Tc + b w
    assert plateau == pytest.approx(plant.motor.no_load_speed(12.0), rel=1e-4)
    # and the no-load current is the friction's: (Tc + b w) / Km, about 0.65 A
    state = plant.state
    assert state.current == pytest.approx((1.0e-3 + plant.motor.viscous * plateau) / 9.947e-3, rel=1e-3)


def test_no_load_speed_scales_with_duty():
    half = no_gap_plant()
    for _ in range(400):
        s = half.step(PlantInput(0.5, True), 1e-3)
    assert s.speed == pytest.approx(half.motor.no_load_speed(6.0), rel=1e-4)
    assert 500.0 < s.speed < 600.0


def test_locked_rotor_draws_the_stall_current():
    """At the end stop the rotor cannot turn: i -> U/Ra = 25.8 A at full reverse duty."""
    plant = IepbPlant()
    for _ in range(50):
        s = plant.step(PlantInput(-1.0, True), 1e-3)
    assert s.shaft_angle == pytest.approx(plant.params.end_stop_angle)
    assert s.speed == 0.0
    assert s.current == pytest.approx(-12.0 / 0.465, rel=1e-6)
    assert plant.stall_current() == pytest.approx(25.806, abs=1e-3)


def test_stiction_holds_a_motor_below_breakaway_torque():
    """Km i below the static friction (1.5 mN m = 0.15 A) leaves the motor standing; just above it turns."""
    weak = no_gap_plant()
    duty_weak = 0.1 * 0.465 / 12.0      # 0.10 A at stall
    for _ in range(200):
        s = weak.step(PlantInput(duty_weak, True), 1e-3)
    assert s.shaft_angle == 0.0 and s.speed == 0.0
    assert s.current == pytest.approx(0.1, rel=1e-6)
    strong = no_gap_plant()
    duty_strong = 0.2 * 0.465 / 12.0    # 0.20 A at stall
    for _ in range(200):
        s = strong.step(PlantInput(duty_strong, True), 1e-3)
    assert s.speed > 0.5


def test_short_circuit_brakes_harder_than_an_open_bridge():
    """Duty 0 with enable shorts the motor (back-EMF braking, tau = J Ra / K^2 ~ 34 ms);
    an open bridge lets it coast on friction alone."""
    stops = {}
    for label, cmd in (("short", PlantInput(0.0, True)), ("open", PlantInput(0.0, False))):
        plant = no_gap_plant()
        for _ in range(400):
            plant.step(PlantInput(1.0, True), 1e-3)
        start = plant.state.shaft_angle
        w0 = plant.state.speed
        for _ in range(5000):
            s = plant.step(cmd, 1e-3)
            if s.speed == 0.0:
                break
        stops[label] = s.shaft_angle - start
    tau_short = 7.3e-6 * 0.465 / (9.947e-3 ** 2)
    # shorted: coasting distance ~ w0 tau (a little less: friction helps)
    assert 0.8 * w0 * tau_short < stops["short"] < w0 * tau_short
    assert stops["open"] > 10 * stops["short"]


def test_open_bridge_current_freewheels_to_zero_and_stays():
    plant = no_gap_plant()
    for _ in range(100):
        plant.step(PlantInput(1.0, True), 1e-3)
    s = plant.step(PlantInput(0.0, False), 1e-3)
    assert s.current == 0.0                       # decayed within one frame (tau_e 0.2 ms)
    assert s.voltage == pytest.approx(9.947e-3 * s.speed)   # terminals show the back-EMF
    for _ in range(10):
        s = plant.step(PlantInput(0.0, False), 1e-3)
        assert s.current == 0.0
