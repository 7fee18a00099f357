"""Wedge statics and brake torque of the FIXEWB (paper 001, eq. 1-13)."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from hil.plant import wedge

ALPHA = math.radians(15.0)


def test_critical_angle_is_atan_mu():
    assert math.degrees(wedge.critical_angle(0.25)) == pytest.approx(14.036, abs=1e-3)   # paper: ~14.03 deg
    assert wedge.critical_angle(0.0) == 0.0
    with pytest.raises(ValueError):
        wedge.critical_angle(-0.1)


def test_self_reinforcement_sets_in_where_mu_crosses_tan_alpha():
    mu_star = wedge.self_reinforcement_friction(ALPHA)
    assert mu_star == pytest.approx(0.2679, abs=1e-4)                                    # paper: 0.267
    assert wedge.wedge_factor(ALPHA, 0.26) > 0.0 and not wedge.self_reinforcing(ALPHA, 0.26)
    assert wedge.wedge_factor(ALPHA, 0.28) < 0.0 and wedge.self_reinforcing(ALPHA, 0.28)
    assert wedge.actuator_force(46e3, ALPHA, mu_star) == pytest.approx(0.0, abs=1e-9)


def test_actuator_force_for_46_kN_changes_sign_over_the_pad_friction_range():
    # paper Fig. 3: ~1 kN at mu 0.25 (eq. 8 gives 0.83 kN), none at 0.267, negative above
    assert wedge.actuator_force(46e3, ALPHA, 0.25) == pytest.approx(825.6, abs=0.5)
    assert wedge.actuator_force(46e3, ALPHA, 0.35) == pytest.approx(46e3 * (math.tan(ALPHA) - 0.35))
    assert wedge.actuator_force(46e3, ALPHA, 0.35) < -3e3


def test_clamp_force_eq9_and_its_singularity():
    # paper Fig. 2: Fm = 500 N, mu 0.25 -> Fc grows without bound as alpha_w -> 14.04 deg
    fc = wedge.clamp_force(500.0, ALPHA, 0.25)
    assert fc == pytest.approx(500.0 / (math.tan(ALPHA) - 0.25))
    assert fc == pytest.approx(27.86e3, rel=1e-3)
    near = wedge.clamp_force(500.0, wedge.critical_angle(0.25) + 1e-4, 0.25)
    assert near > 1e6
    with pytest.raises(ValueError, match="critical"):
        wedge.clamp_force(500.0, math.atan(0.25), 0.25)


def test_reverse_rotation_drag_opposes_the_actuator():
    assert wedge.clamp_force(500.0, ALPHA, 0.25, rotation=-1) == pytest.approx(500.0 / (math.tan(ALPHA) + 0.25))
    assert not wedge.self_reinforcing(ALPHA, 0.35, rotation=-1)
    with pytest.raises(ValueError, match="rotation"):
        wedge.wedge_factor(ALPHA, 0.25, rotation=0)


@given(fm=st.floats(1.0, 5e3), mu=st.floats(0.0, 0.26), deg=st.floats(14.6, 40.0))
def test_clamp_and_actuator_force_are_inverse(fm, mu, deg):
    alpha = math.radians(deg)
    if abs(math.tan(alpha) - mu) < 1e-3:
        return
    fc = wedge.clamp_force(fm, alpha, mu)
    assert wedge.actuator_force(fc, alpha, mu) == pytest.approx(fm, rel=1e-9)
    assert wedge.slider_force(fc, alpha, mu) == pytest.approx(2.0 * fm, rel=1e-9)


def test_brake_torque_for_400_newton_is_30_newton_metre():
    # paper section 2.2: 200 deg -> ~400 N -> ~30 N m with mu 0.25, R_eff 150 mm
    assert wedge.brake_torque(400.0, 0.25, 0.15) == pytest.approx(30.0)
    assert wedge.brake_torque(402.6, 0.25, 0.15) == pytest.approx(30.2, abs=0.01)
    assert wedge.pad_friction_force(400.0, 0.25) == pytest.approx(100.0)
    for tb, fc in ((400.0, 5333.3), (800.0, 10666.7), (1200.0, 16000.0)):
        assert wedge.clamp_force_for_torque(tb, 0.25, 0.15) == pytest.approx(fc, abs=0.1)
    with pytest.raises(ValueError):
        wedge.brake_torque(400.0, 0.25, 0.0)
    with pytest.raises(ValueError):
        wedge.clamp_force_for_torque(30.0, 0.0, 0.15)


def test_gap_as_slider_travel():
    assert wedge.slider_travel_for_gap(0.5e-3, ALPHA) == pytest.approx(1.866e-3, abs=1e-6)
    with pytest.raises(ValueError):
        wedge.slider_travel_for_gap(0.5e-3, 0.0)
    with pytest.raises(ValueError):
        wedge.slider_travel_for_gap(-1.0, ALPHA)
