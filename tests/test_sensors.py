"""Sensors: lag -> noise -> saturation -> quantisation, with seeded noise."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from hil.errors import ProfileError
from hil.plant.base import PlantState
from hil.plant.sensors import (
    IEPB_DEFAULT_SENSORS,
    Sensor,
    SensorSet,
    SensorSpec,
    build_sensors,
)

DT = 1e-3


def test_defaults_are_ideal_but_quantised_to_the_dbc_scaling():
    assert IEPB_DEFAULT_SENSORS["shaft_angle"].resolution == 0.001
    assert IEPB_DEFAULT_SENSORS["motor_current"].resolution == 0.01
    assert IEPB_DEFAULT_SENSORS["clamp_force"].resolution == 0.1
    for spec in IEPB_DEFAULT_SENSORS.values():
        assert spec.noise_std == 0.0 and spec.lag == 0.0
    angle = Sensor(IEPB_DEFAULT_SENSORS["shaft_angle"])
    assert angle.measure(491.98869, DT) == pytest.approx(491.989, abs=1e-9)
    assert angle.measure(-0.0004, DT) == pytest.approx(0.0, abs=1e-12)
    assert angle.measure(-0.0006, DT) == pytest.approx(-0.001, abs=1e-12)
    force = Sensor(IEPB_DEFAULT_SENSORS["clamp_force"])
    assert force.measure(13692.64, DT) == pytest.approx(13692.6, abs=1e-9)


@given(x=st.floats(-2e6, 2e6, allow_nan=False), res=st.sampled_from([0.001, 0.01, 0.1, 0.5]))
def test_ideal_sensor_is_the_clipped_value_rounded_to_its_grid(x, res):
    spec = SensorSpec(resolution=res, range_min=-1e6, range_max=1e6)
    y = Sensor(spec).measure(x, DT)
    clipped = min(1e6, max(-1e6, x))
    assert abs(y - clipped) <= res / 2 + 1e-9 * max(1.0, abs(x))
    assert -1e6 - 1e-6 <= y <= 1e6 + 1e-6
    assert abs(y / res - round(y / res)) < 1e-6


def test_saturation_clips_to_the_range():
    s = Sensor(SensorSpec(resolution=0.01, range_min=-320.0, range_max=320.0))
    assert s.measure(1000.0, DT) == pytest.approx(320.0)
    assert s.measure(-1000.0, DT) == pytest.approx(-320.0)


def test_first_order_lag_step_response():
    """tau y' = x - y: after one tau of a unit step, 1 - 1/e; discretised exactly at any dt."""
    tau = 0.01
    s = Sensor(SensorSpec(lag=tau))
    assert s.measure(0.0, DT) == 0.0               # starts at the true value
    ys = [s.measure(1.0, DT) for _ in range(10)]
    assert ys[-1] == pytest.approx(1.0 - math.exp(-1.0), rel=1e-12)
    coarse = Sensor(SensorSpec(lag=tau))
    coarse.measure(0.0, DT)
    assert coarse.measure(1.0, 10 * DT) == pytest.approx(ys[-1], rel=1e-12)
    s.reset()
    assert s.measure(5.0, DT) == 5.0


def test_noise_is_seeded_reproducible_and_of_the_given_std():
    spec = SensorSpec(noise_std=0.5)
    a = Sensor(spec, np.random.default_rng(7))
    b = Sensor(spec, np.random.default_rng(7))
    xs = [a.measure(10.0, DT) for _ in range(20000)]
    assert xs[:50] == [b.measure(10.0, DT) for _ in range(50)]
    assert np.mean(xs) == pytest.approx(10.0, abs=0.02)
    assert np.std(xs) == pytest.approx(0.5, rel=0.03)
    with pytest.raises(ValueError, match="Generator"):
        Sensor(spec)


def test_noise_is_added_after_the_lag_and_before_quantisation():
    """A slow transducer does not filter the electrical noise; the ADC grid applies to it."""
    spec = SensorSpec(lag=1.0, noise_std=0.2, resolution=0.1)
    s = Sensor(spec, np.random.default_rng(1))
    ys = np.array([s.measure(3.0, DT) for _ in range(5000)])
    assert np.std(ys) == pytest.approx(0.2, rel=0.1)    # would be ~0.004 if filtered by the lag
    assert np.allclose(ys / 0.1, np.round(ys / 0.1), atol=1e-6)


def test_spec_validation():
    with pytest.raises(ValueError, match="resolution"):
        SensorSpec(resolution=-0.1)
    with pytest.raises(ValueError, match="lag"):
        SensorSpec(lag=math.inf)
    with pytest.raises(ValueError, match="range_min"):
        SensorSpec(range_min=1.0, range_max=1.0)


def test_sensor_set_measures_a_plant_state():
    state = PlantState(t=0.1, shaft_angle=123.45678, speed=900.0, current=12.3456, clamp_force=2345.678, stage=2)
    values = SensorSet().measure(state, DT)
    assert values == pytest.approx({"shaft_angle": 123.457, "motor_current": 12.35, "clamp_force": 2345.7})
    with pytest.raises(ValueError, match="no source"):
        SensorSet({"torque": SensorSpec()})


def test_build_sensors_applies_profile_overrides_over_the_defaults():
    from types import SimpleNamespace

    cfg = SimpleNamespace(resolution=None, range_min=None, range_max=None, noise_std=0.5, lag=2e-3)
    sensors = build_sensors("iepb", {"motor_current": cfg}, np.random.default_rng(3))
    assert set(sensors) == {"shaft_angle", "motor_current", "clamp_force"}
    spec = sensors["motor_current"].spec
    assert (spec.resolution, spec.range_max, spec.noise_std, spec.lag) == (0.01, 320.0, 0.5, 2e-3)
    assert sensors["shaft_angle"].spec == IEPB_DEFAULT_SENSORS["shaft_angle"]
    with pytest.raises(ProfileError, match="torque"):
        build_sensors("iepb", {"torque": cfg})
    with pytest.raises(ProfileError, match="iepb"):
        build_sensors("wedge", None)
    with pytest.raises(ProfileError, match="lag"):
        build_sensors("iepb", {"clamp_force": SimpleNamespace(resolution=None, range_min=None, range_max=None,
                                                             noise_std=0.0, lag=-1.0)})
