"""The plain PID: limits, conditional-integration anti-windup, filtered derivative on measurement,
setpoint weight, bumpless transfer."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from ecu_sim.controllers.pid import Pid

DT = 1e-3


def test_proportional_integral_and_limits():
    pid = Pid(2.0, 0.0, 0.0)
    assert pid(1.0, 0.25, DT) == pytest.approx(1.5)
    pid = Pid(0.0, 10.0, 0.0)
    for _ in range(100):
        out = pid(1.0, 0.0, DT)
    assert out == pytest.approx(1.0) and pid.integral == pytest.approx(1.0)    # ki e t
    pid = Pid(100.0, output_limits=(-1.0, 2.0))
    assert pid(1.0, 0.0, DT) == 2.0 and pid.saturated == 1
    assert pid(-1.0, 0.0, DT) == -1.0 and pid.saturated == -1
    assert pid(0.0, 0.0, DT) == 0.0 and pid.saturated == 0


def test_anti_windup_keeps_the_integral_bounded_and_leaves_saturation_at_once():
    pid = Pid(1.0, 5.0, output_limits=(-1.0, 1.0))
    naive_integral = 0.0
    for _ in range(20000):                       # 20 s of an error the output cannot remove
        out = pid(10.0, 0.0, DT)
        naive_integral += 5.0 * 10.0 * DT
        assert out == 1.0
        assert abs(pid.integral) <= 1.0
    assert naive_integral == pytest.approx(1000.0)
    # the error reverses: the output comes off the limit on the next sample, not after unwinding
    out = pid(-0.5, 0.0, DT)
    assert out < 1.0
    assert out == pytest.approx(-0.5 + pid.integral)
    outs = [pid(-0.5, 0.0, DT) for _ in range(700)]
    assert outs[200] < 0.0                       # reverses sign within 0.2 s (a naive integral: ~400 s)
    assert outs[-1] == pytest.approx(-1.0, abs=0.01)   # and reaches the other limit within 0.7 s


def test_conditional_integration_still_integrates_out_of_saturation():
    pid = Pid(1.0, 5.0, output_limits=(0.0, 1.0))
    for _ in range(1000):
        pid(2.0, 0.0, DT)                       # P alone saturates: I must not grow
    assert pid.integral == pytest.approx(0.0, abs=1e-12)
    for _ in range(100):
        pid(0.5, 0.2, DT)                       # unsaturated: integrates again
    assert pid.integral == pytest.approx(5.0 * 0.3 * 0.1, rel=1e-9)


def test_frozen_integral_on_request():
    pid = Pid(0.0, 1.0)
    for _ in range(10):
        pid(1.0, 0.0, DT, integrate=False)
    assert pid.integral == 0.0


def test_derivative_on_measurement_no_setpoint_kick_and_first_order_filter():
    pid = Pid(0.0, 0.0, 2.0, tau=0.01)
    pid(0.0, 0.0, DT)
    assert pid(100.0, 0.0, DT) == 0.0           # setpoint step: no derivative kick
    # measurement ramp of 3 units/s: D -> -kd * 3 with time constant tau
    outs = [pid(0.0, 3.0 * k * DT, DT) for k in range(1, 101)]
    a = math.exp(-DT / 0.01)
    assert outs[0] == pytest.approx(-2.0 * 3.0 * (1.0 - a), rel=1e-9)
    assert outs[9] == pytest.approx(-6.0 * (1.0 - a ** 10), rel=1e-9)
    assert outs[-1] == pytest.approx(-6.0, rel=1e-4)
    raw = Pid(0.0, 0.0, 2.0)
    raw(0.0, 0.0, DT)
    assert raw(0.0, 0.003, DT) == pytest.approx(-6.0)


def test_setpoint_weight_scales_only_the_setpoint_in_p():
    pid = Pid(2.0, 0.0, 0.0, setpoint_weight=0.5)
    assert pid(10.0, 1.0, DT) == pytest.approx(2.0 * (0.5 * 10.0 - 1.0))
    assert pid.components == pytest.approx((8.0, 0.0, 0.0))


def test_bumpless_reset_and_mode_switch():
    pid = Pid(2.0, 1.0, 0.5, tau=0.01, output_limits=(-10.0, 10.0))
    pid.reset(output=3.0)
    assert pid(5.0, 1.0, DT) == pytest.approx(3.0)          # whatever the error: starts at u0
    assert abs(pid(5.0, 1.0, DT) - 3.0) < 0.01              # then moves smoothly (ki e dt)
    # as if it had been holding u0 at r = 0: a new setpoint acts through kp * b only
    pid = Pid(2.0, 1.0, 0.5, setpoint_weight=0.4, output_limits=(0.0, 10.0))
    pid.reset(output=1.0, measurement=0.0, setpoint=0.0)
    assert pid(2.0, 0.0, DT) == pytest.approx(1.0 + 2.0 * 0.4 * 2.0 + 1.0 * 2.0 * DT)
    with pytest.raises(ValueError):
        pid.reset(output=1.0, setpoint=0.0)
    # manual mode holds its output and tracks the measurement; back to auto without a bump
    pid = Pid(1.0, 1.0, 1.0, output_limits=(-5.0, 5.0))
    for _ in range(10):
        pid(1.0, 0.0, DT)
    pid.set_auto(False, output=2.5)
    assert not pid.auto_mode
    assert pid(4.0, 3.0, DT) == 2.5 and pid(4.0, 3.0, DT) == 2.5
    pid.set_auto(True)
    assert pid(4.0, 3.0, DT) == pytest.approx(2.5)
    assert pid.auto_mode


def test_checks():
    with pytest.raises(ValueError):
        Pid(math.nan)
    with pytest.raises(ValueError):
        Pid(1.0, tau=-1.0)
    with pytest.raises(ValueError):
        Pid(1.0, output_limits=(1.0, 1.0))
    with pytest.raises(ValueError):
        Pid(1.0)(0.0, 0.0, 0.0)
    pid = Pid(1.0, output_limits=(None, 2.0))
    assert pid.output_limits == (-math.inf, 2.0)


@given(st.lists(st.tuples(st.floats(-1e3, 1e3), st.floats(-1e3, 1e3)), min_size=1, max_size=60),
       st.floats(0.0, 10.0), st.floats(0.0, 50.0), st.floats(0.0, 1.0), st.floats(0.0, 1.0))
def test_output_stays_within_limits(samples, kp, ki, kd, b):
    pid = Pid(kp, ki, kd, tau=0.005, output_limits=(-3.0, 7.0), setpoint_weight=b)
    for r, y in samples:
        out = pid(r, y, DT)
        assert -3.0 <= out <= 7.0
        assert math.isfinite(pid.integral)
