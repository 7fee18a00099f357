"""FIXEWB controllers bus-free through tests/closed_loop.py: the torque cascade's steps, the gap
hold, the relay experiment and Ziegler-Nichols; relay_oscillation on synthetic signals."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from closed_loop import LoopResult, run_closed_loop

from ecu_sim.controllers import CONTROLLERS, make_controller
from ecu_sim.controllers.base import Controller, ControlOutput, Measurement
from ecu_sim.controllers.cascade import (
    PAPER_TABLE1_GAINS,
    CascadeController,
    CascadeParams,
    PositionController,
    PositionParams,
    RelayController,
    RelayParams,
)
from hil.bench.tuning import (
    ZN_RULES,
    relay_oscillation,
    ultimate_gain,
    zn_gains_from_relay,
)
from hil.errors import ProfileError
from hil.plant.fixewb import FixewbParams, FixewbPlant
from hil.plant.sensors import FIXEWB_DEFAULT_SENSORS

DT = 1e-3
TB_PER_N = 0.075      # 2 mu R_eff


class Scheduled(Controller):
    """A controller whose target is a function of time (the ECU updates a tracking controller's target)."""

    name = "scheduled"

    def __init__(self, inner: Controller, demand: Callable[[float], float]) -> None:
        self.inner, self.demand = inner, demand
        super().__init__()

    def _reset(self) -> None:
        self.inner.reset()

    def _step(self, meas: Measurement, target: float, dt: float) -> ControlOutput:
        return self.inner.step(meas, self.demand(self.t), dt)


def loop(controller: Controller, target: float, duration: float, **plant_params: float) -> LoopResult:
    return run_closed_loop(controller, target, plant=FixewbPlant(FixewbParams(**plant_params)),
                           duration=duration, sensors=FIXEWB_DEFAULT_SENSORS)


def step_figures(t: np.ndarray, y: np.ndarray, target: float) -> tuple[float, float, float]:
    """(overshoot [%], rise 10-90 % [s], 2 % settling time [s])."""
    overshoot = (y.max() - target) / target * 100.0
    rise = t[np.flatnonzero(y >= 0.9 * target)[0]] - t[np.flatnonzero(y >= 0.1 * target)[0]]
    outside = np.flatnonzero(np.abs(y - target) > 0.02 * target)
    assert outside[-1] < len(t) - 1, "not settled"
    return float(overshoot), float(rise), float(t[outside[-1] + 1])


_STEPS: dict[float, LoopResult] = {}


def step(target: float) -> LoopResult:
    if target not in _STEPS:
        _STEPS[target] = loop(CascadeController(), target, 10.0)
    return _STEPS[target]


# -- registry and parameters ----------------------------------------------------------------------
def test_registered_tracking_controllers():
    for name, cls in (("cascade", CascadeController), ("position", PositionController), ("relay", RelayController)):
        assert CONTROLLERS[name] is cls and cls.tracking is True
    for name in ("smc", "bangbang", "np", "release"):
        assert CONTROLLERS[name].tracking is False
    c = make_controller("cascade", PAPER_TABLE1_GAINS)
    assert c.params.torque_kp == pytest.approx(0.5411 * math.pi / 180.0)
    assert c.params.position_kp == 30.0 and c.params.torque_b == 1.0
    with pytest.raises(ProfileError) as info:
        make_controller("cascade", {"torque_gain": 1.0})
    assert "torque_kp" in str(info.value)
    with pytest.raises(ProfileError, match="torque_kp"):
        make_controller("cascade", {"torque_kp": -1.0})
    with pytest.raises(ValueError, match="duty_limit"):
        PositionParams(duty_limit=1.5)
    with pytest.raises(ValueError, match="gap_hold_angle"):
        CascadeParams(gap_hold_angle=-1.0)
    with pytest.raises(ValueError, match="amplitude"):
        RelayParams(amplitude=0.0)


def test_every_fixewb_controller_parameter_is_documented():
    doc = (Path(__file__).resolve().parents[1] / "docs" / "fixewb.md").read_text()
    for cls in (PositionParams, CascadeParams, RelayParams):
        assert f"`{cls.__name__}`" in doc
        for f in dataclasses.fields(cls):
            assert f"`{f.name}`" in doc, (cls.__name__, f.name)


def test_brake_torque_from_measured_force_and_never_done():
    c = CascadeController()
    assert c.brake_torque(400.0) == pytest.approx(30.0)
    assert c.brake_torque(-5.0) == 0.0
    out = c.step(Measurement(0.0, 0.0, 0.0), 400.0, DT)
    assert not out.done and out.enable
    assert out.internals["torque_error"] == 400.0 and out.internals["mode"] == 1.0


# -- the torque cascade: steps of the paper's Fig. 14 -----------------------------------------------------
@pytest.mark.parametrize("target, max_settle", [(400.0, 3.2), (800.0, 3.6), (1200.0, 4.0)])
def test_step_demands_settle_better_than_the_paper(target, max_settle):
    res = step(target)
    overshoot, rise, settle = step_figures(res.t, res.force * TB_PER_N, target)
    # paper (simulation): 5 % overshoot, 2 % settling 4.8 s
    assert overshoot < 3.0
    assert settle < max_settle
    assert 1.2 < rise < 2.3
    assert not res.done.any()
    assert res.internals["brake_torque"][-1] == pytest.approx(target, rel=0.01)


def test_bumpless_entry_into_torque_control():
    c = CascadeController()
    p = c.params
    hold = c.step(Measurement(0.0, 0.0, 0.0), 0.0, DT)
    assert hold.internals["mode"] == 0.0 and hold.internals["angle_ref"] == p.gap_hold_angle
    first = c.step(Measurement(0.0, 0.0, 0.0), 400.0, DT)
    # no jump from the switch itself: only the new demand's weighted P (and one sample of I)
    expected = p.gap_hold_angle + p.torque_kp * p.torque_b * 400.0 + p.torque_ki * 400.0 * DT
    assert first.internals["angle_ref"] == pytest.approx(expected)


def test_zero_demand_holds_the_pad_gap_and_release_returns_to_it():
    res = loop(CascadeController(), 0.0, 2.0)
    assert np.abs(res.angle).max() < 0.01 and res.force.max() == 0.0
    res = loop(Scheduled(CascadeController(), lambda t: 400.0 if t < 6.0 else 0.0), 0.0, 14.0)
    after = res.t > 7.0
    assert np.abs(res.angle[after]).max() < 0.1                      # back at the gap hold angle
    assert res.force[-1] == 0.0                                       # G(s) relaxed, pads off
    assert (res.internals["mode"][after] == 0.0).all()


def test_position_controller_tracks_shaft_angle_steps():
    target = 50.0
    res = loop(PositionController(), target, 1.0)
    inside = np.flatnonzero(np.abs(res.angle - target) > 0.05)
    assert res.t[inside[-1]] < 0.5
    assert res.angle.max() < target + 0.5


def test_paper_table1_gains_are_lightly_damped_on_g_s():
    res = loop(CascadeController(CascadeParams(**PAPER_TABLE1_GAINS)), 800.0, 20.0)
    tb = res.force * TB_PER_N
    assert (tb.max() - 800.0) / 800.0 > 0.4                          # ~50 % overshoot
    late = tb[res.t > 12.0]
    assert late.max() - late.min() > 0.5 * 800.0                     # still swinging after 12 s


# -- relay auto-tuning -----------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def relay_run() -> LoopResult:
    return loop(RelayController(), 400.0, 36.0)


def test_relay_experiment_sustains_an_oscillation_and_gives_zn_gains(relay_run):
    res = relay_run
    tb = res.force * TB_PER_N
    d = RelayParams().amplitude
    a, tu = relay_oscillation(res.t, tb, start=16.0)
    a2, tu2 = relay_oscillation(res.t, tb, start=26.0, cycles=3)
    assert 1.0 < a < 4.0 and 1.5 < tu < 3.5
    assert a2 == pytest.approx(a, rel=0.05) and tu2 == pytest.approx(tu, rel=0.05)   # sustained, not decaying
    assert np.mean(tb[res.t > 16.0]) == pytest.approx(400.0, rel=0.01)             # centred on the demand
    ku = ultimate_gain(d, a)
    assert ku == pytest.approx(4.0 * d / (math.pi * a))
    for rule in ZN_RULES:
        gains = zn_gains_from_relay(d, a, tu, rule)
        assert all(math.isfinite(g) and g > 0.0 for g in gains)
    assert np.abs(res.speed).max() < RelayParams().speed_limit                    # inner loops stay linear


# -- tuning helpers on synthetic signals ---------------------------------------------------------------------
def test_relay_oscillation_recovers_a_noisy_sine():
    rng = np.random.default_rng(3)
    t = np.arange(0.0, 30.0, DT)
    y = 400.0 + 2.5 * np.sin(2.0 * math.pi * t / 2.3 + 0.4) + rng.normal(0.0, 0.3, t.size)
    y[t < 5.0] += 50.0 * np.exp(-t[t < 5.0])                         # a transient before
    a, tu = relay_oscillation(t, y)
    assert a == pytest.approx(2.5, rel=0.02)
    assert tu == pytest.approx(2.3, rel=0.02)


def test_relay_oscillation_of_a_relay_shaped_wave():
    t = np.arange(0.0, 20.0, DT)
    y = np.sign(np.sin(2.0 * math.pi * t / 1.7))                     # first harmonic 4/pi
    a, tu = relay_oscillation(t, y)
    assert tu == pytest.approx(1.7, rel=0.01)
    assert a == pytest.approx(4.0 / math.pi, rel=0.02)


def test_relay_oscillation_refuses_a_record_without_one():
    t = np.arange(0.0, 10.0, DT)
    with pytest.raises(ValueError, match="no sustained oscillation"):
        relay_oscillation(t, 1.0 - np.exp(-t))
    with pytest.raises(ValueError):
        relay_oscillation(t, t[:-1])


def test_ziegler_nichols_rules():
    ku = 4.0 * 2.0 / (math.pi * 1.0)
    kp, ki, kd = zn_gains_from_relay(2.0, 1.0, 2.0, "classic")
    assert (kp, ki, kd) == pytest.approx((0.6 * ku, 0.6 * ku / 1.0, 0.6 * ku * 0.25))
    kp, ki, kd = zn_gains_from_relay(2.0, 1.0, 2.0, "no-overshoot")
    assert (kp, ki, kd) == pytest.approx((0.2 * ku, 0.2 * ku / 1.0, 0.2 * ku * 2.0 / 3.0))
    assert zn_gains_from_relay(2.0, 1.0, 2.0, "some-overshoot")[0] == pytest.approx(0.33 * ku)
    with pytest.raises(ValueError, match="rule"):
        zn_gains_from_relay(2.0, 1.0, 2.0, "tyreus-luyben")
    with pytest.raises(ValueError):
        zn_gains_from_relay(2.0, 0.0, 2.0)
