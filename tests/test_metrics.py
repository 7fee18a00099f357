"""Metrics against responses whose figures are known in closed form."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hil.bench.metrics import compute_metrics, tracking_metrics
from hil.bench.record import RunRecord
from hil.can.codec import FrameCodec
from hil.demand import DemandSignal


def second_order_step(t, zeta, wn):
    wd = wn * math.sqrt(1 - zeta ** 2)
    phi = math.acos(zeta)
    return 1 - np.exp(-zeta * wn * t) * np.sin(wd * t + phi) / math.sqrt(1 - zeta ** 2)


def test_step_figures_of_a_second_order_response():
    zeta, wn, amp, t_step = 0.5, 4.0, 400.0, 1.0
    t = np.arange(0.0, 10.0, 1e-3)
    y = np.where(t >= t_step, amp * second_order_step(np.clip(t - t_step, 0, None), zeta, wn), 0.0)
    dt = np.arange(0.0, 10.0, 0.01)
    dv = np.where(dt >= t_step, amp, 0.0)
    m = tracking_metrics(t, y, dt, dv, "torque")
    assert m["torque_steps"] == 1
    assert m["torque_overshoot"] == pytest.approx(math.exp(-math.pi * zeta / math.sqrt(1 - zeta ** 2)), rel=0.01)
    t_peak_first = (math.pi - math.acos(zeta)) / (wn * math.sqrt(1 - zeta ** 2))  # first crossing of 100 %
    assert m["torque_time_to_target"] == pytest.approx(t_peak_first, abs=0.02)
    assert 0.2 < m["torque_rise_time"] < t_peak_first
    assert m["torque_settling_time"] == pytest.approx(4 / (zeta * wn), rel=0.25)  # the 2 % rule of thumb
    assert abs(m["torque_steady_state_error"]) < 1.0
    assert m["torque_max_error"] == pytest.approx(amp, rel=0.01)  # at the instant of the step


def test_square_demand_has_one_rising_edge_per_period():
    sig = DemandSignal("square", amplitude=200.0, offset=200.0, period=4.0, duration=16.0)
    dt = np.arange(0.0, 16.0, 0.01)
    dv = np.array([sig.value(x) for x in dt])
    t = np.arange(0.0, 16.0, 1e-3)
    y = np.array([sig.value(max(0.0, x - 0.05)) for x in t])  # a pure 50 ms delay: no overshoot
    m = tracking_metrics(t, y, dt, dv, "torque")
    assert m["torque_steps"] == 3  # the first level is the start, not an edge
    assert m["torque_overshoot"] == pytest.approx(0.0, abs=1e-9)
    assert m["torque_time_to_target"] == pytest.approx(0.05, abs=0.002)


@pytest.mark.parametrize(("shape", "t", "expected"), [
    ("sine", 0.0, 0.0), ("sine", 1.0, 200.0), ("sine", 2.0, 400.0), ("square", 1.0, 400.0), ("square", 3.0, 0.0),
    ("sawtooth", 0.0, 0.0), ("sawtooth", 2.0, 200.0), ("sawtooth", 3.999, 399.8),
])
def test_demand_shapes_from_zero_to_amplitude(shape, t, expected):
    phase = -math.pi / 2 if shape == "sine" else 0.0
    sig = DemandSignal(shape, amplitude=200.0, offset=200.0, period=4.0, phase=phase)
    assert sig.value(t) == pytest.approx(expected, abs=0.5)


def test_multistep_and_end_value():
    sig = DemandSignal("multistep", levels=(1.0, 2.0, 3.0), step_time=2.0, duration=7.0, end_value=0.5)
    assert [sig.value(x) for x in (0.0, 2.5, 5.0, 6.9, 7.0)] == [1.0, 2.0, 3.0, 3.0, 0.5]


def test_compute_metrics_angle_sign_and_hold_drift():
    codec = FrameCodec.from_file()
    rec = RunRecord()
    rec.t0 = 0.0
    c = {"sensors": 0, "force": 0, "status": 0}

    def add(role, t, vals):
        msg = codec[role].encode(vals, c[role])
        c[role] = (c[role] + 1) % 15
        rec.add(t, msg.arbitration_id, bytes(msg.data), False, codec[role].name, codec.decode(msg))

    for k in range(1000):
        t = k * 1e-3
        angle = min(500.0, 1000.0 * t)  # reaches 500 rad at 0.5 s, holds: 8 rad past a 492 target
        add("force", t, {"force": max(0.0, 30.0 * (angle - 47.0))})
        add("sensors", t, {"angle": angle, "current": 5.0})
        if k % 10 == 0:
            add("status", t, {"state": 2 if t >= 0.5 else 1})
    m = compute_metrics(rec, [(0.0, "apply", 492.0, "motor_angle")], start=0.0, end=1.0, bitrate=1e6,
                        frame_period=1e-3)
    assert m["final_angle_error"] == pytest.approx(8.0, abs=1e-3)
    assert m["overshoot"] == pytest.approx(8.0, abs=1e-3)
    assert m["power_cut_time"] == pytest.approx(0.5, abs=1e-3)
    assert m["force_hold_drift"] == pytest.approx(0.0, abs=0.2)
    assert m["time_to_contact"] == pytest.approx(0.049, abs=2e-3)
    assert m["plant_jitter_max"] < 1e-6 and m["sensor_frames"] == 1000


def test_duty_phases_full_power_end_and_first_braking_run():
    from hil.bench.metrics import duty_phases
    tc = np.arange(0.0, 1.0, 1e-3)
    # full duty until 0.31 s, zero until 0.34 s, chatter 0.5 / 0 after, all zero from 0.8 s
    duty = np.where(tc < 0.31, 1.0, np.where(tc < 0.34, 0.0, np.where(tc < 0.8, 0.5 * (np.arange(tc.size) % 2), 0.0)))
    m = duty_phases(tc, duty, 0.0, 1.0)
    assert m["full_duty_time"] == pytest.approx(0.31, abs=1.5e-3)
    assert m["first_brake_span"] == pytest.approx(0.03, abs=1.5e-3)
    assert duty_phases(tc, np.ones(tc.size), 0.0, 1.0) == {}  # never left full duty: no landmark
    assert duty_phases(tc, np.zeros(tc.size), 0.0, 1.0) == {}  # never driven
    m = duty_phases(tc, np.where(tc < 0.5, 1.0, 0.0), 0.0, 1.0)  # a plain power cut: braking to the end
    assert m["full_duty_time"] == pytest.approx(0.5, abs=1.5e-3) and m["first_brake_span"] == pytest.approx(0.5, abs=2e-3)
