"""Physical identification (hil.identify.physical, .targets) on runs simulated here, bus-free, with known values."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hil.errors import InputError
from hil.identify.fitting import FitError
from hil.identify.physical import Commands, Run, fit_physical, plant_steps, replay
from hil.identify.signals import Signal
from hil.identify.targets import BuiltinTarget, builtin_target, chosen, target_for
from hil.plant.base import PlantInput
from hil.plant.registry import make_plant
from hil.sections import PlantSection

DT = 1e-3
TRUE = {"motor_inertia": 9.1e-6, "screw_friction": 0.31}  # the IEPB's defaults are 7.3e-6 and 0.25


def _duty(t: float) -> float:
    """Apply at full duty, hold on a shorted bridge, release at 60 %: gap travel, clamping, self-locking."""
    return 1.0 if 0.05 <= t < 0.55 else (-0.6 if 0.85 <= t < 1.05 else 0.0)


def _run(values: dict, seconds: float = 1.3, noise: dict | None = None, seed: int = 0) -> Run:
    """A lockstep-like log of the IEPB plant: commands and sensor frames on the same 1 ms ticks (the command
    of tick k answers the sensors of tick k and drives the step to tick k + 1), quantised as the DBC."""
    rng = np.random.default_rng(seed)
    plant = make_plant("iepb", values)
    n = int(round(seconds / DT)) + 1
    grid = np.arange(n) * DT
    duty = np.array([_duty(t) for t in grid])
    rows = [(0.0, 0.0, 0.0)]
    for k in range(1, n):
        s = plant.step(PlantInput(duty=float(duty[k - 1]), enable=True), DT)
        rows.append((s.shaft_angle, s.current, s.clamp_force))
    arr = np.asarray(rows)
    sensors = {}
    for i, (q, res) in enumerate((("angle", 1e-3), ("current", 1e-2), ("force", 0.1))):
        y = arr[:, i] + rng.normal(0.0, (noise or {}).get(q, 0.0), n)
        sensors[q] = Signal(q, grid, np.round(y / res) * res, "")
    cmd = Commands(t=grid, duty=duty, enable=np.ones(n, dtype=bool))
    return Run(grid=grid, steps=plant_steps(grid, cmd, 20e-3), sensors=sensors)


def test_the_replay_of_a_run_with_its_own_values_is_the_run():
    run = _run(TRUE)
    target = BuiltinTarget("iepb")
    sim = replay(target, TRUE, run)
    for q, sig in run.sensors.items():
        assert np.abs(sim[q] - sig.y).max() <= 0.51 * {"angle": 1e-3, "current": 1e-2, "force": 0.1}[q]
    other = replay(target, {}, run)  # the defaults: another motor
    assert np.abs(other["angle"] - run.sensors["angle"].y).max() > 1.0


def test_recovers_inertia_and_screw_friction_it_was_not_told():
    run = _run(TRUE)
    target = BuiltinTarget("iepb")
    fit = fit_physical(target, chosen(target, ["motor_inertia", "screw_friction"]), run)
    for name, value in TRUE.items():
        assert fit.values[name] == pytest.approx(value, rel=0.01)
        assert 0.0 < fit.stderr[name] < 0.01 * value
    assert min(fit.fit_percent.values()) > 99.0 and not fit.at_bound
    assert fit.evaluations < 60


def test_recovers_them_through_sensor_noise():
    run = _run(TRUE, noise={"angle": 0.002, "current": 0.05, "force": 5.0}, seed=3)
    target = BuiltinTarget("iepb")
    fit = fit_physical(target, chosen(target, ["motor_inertia", "screw_friction"]), run)
    for name, value in TRUE.items():
        assert fit.values[name] == pytest.approx(value, rel=0.05)
        assert abs(fit.values[name] - value) < 6.0 * fit.stderr[name]


def test_the_window_limits_what_is_compared():
    """Only the release (from 0.8 s): the apply's acceleration, which shows the inertia best, is left out,
    so the inertia is known less well than from the whole run."""
    run = _run(TRUE)
    target = BuiltinTarget("iepb")
    params = chosen(target, ["motor_inertia"])
    whole = fit_physical(target, params, run)
    late = fit_physical(target, params, run, start=0.8)
    assert late.stderr["motor_inertia"] > whole.stderr["motor_inertia"]


def test_the_command_in_force_is_the_newest_before_the_frame_and_times_out():
    grid = np.arange(8) * DT
    cmd = Commands(t=np.array([0.0, 1e-3, 1.5e-3]), duty=np.array([0.1, 0.2, 0.3]), enable=np.ones(3, dtype=bool))
    steps = plant_steps(grid, cmd, timeout=3e-3)
    duties = [u.duty if u.enable else None for u, _dt in steps]
    # the step to 1 ms: the 0 ms command; to 2 ms: the 1.5 ms one (newer than 1 ms's); to 5 ms: 3.5 ms
    # after the last command, past the 3 ms timeout: the bridge open
    assert duties == [0.1, 0.3, 0.3, 0.3, None, None, None]
    assert all(dt == pytest.approx(DT) for _u, dt in steps)
    assert plant_steps(grid, Commands(np.array([5e-3]), np.array([1.0]), np.array([True])), 1.0)[0][0] == \
        PlantInput(duty=0.0, enable=False)  # before the first command: off


def test_the_bounds_are_the_declared_limits():
    params = BuiltinTarget("iepb").parameters()
    inertia, friction, stop = params["motor_inertia"], params["screw_friction"], params["end_stop_angle"]
    assert 0.0 < inertia.lower < 1e-14 and inertia.upper == math.inf and inertia.unit == "kg m^2"
    assert friction.lower == 0.0  # >= 0 (a friction may be zero)
    assert stop.lower == -math.inf
    assert params["winding_temperature"].lower == -40.0 and params["winding_temperature"].upper == 200.0
    assert inertia.start == 7.3e-6


def test_the_start_values_are_the_held_section():
    target = builtin_target(PlantSection(actuator="fixewb", params={"pad_friction": 0.3}))
    assert target.parameters()["pad_friction"].start == 0.3
    assert target.build({"tf_gain": 2.0}).params.tf_gain == 2.0
    assert target.build({}).params.pad_friction == 0.3


def test_unknown_parameters_and_actuators_are_bad_input():
    with pytest.raises(InputError, match="no parameter 'motor_inertial'") as exc:
        chosen(BuiltinTarget("iepb"), ["motor_inertial"])
    assert exc.value.exit_code == 2 and "screw_friction" in str(exc.value)
    with pytest.raises(InputError, match="named twice"):
        chosen(BuiltinTarget("iepb"), ["motor_inertia", "motor_inertia"])
    with pytest.raises(InputError, match="no physical model"):
        target_for(PlantSection(actuator="fmu-x"))


def test_values_the_model_refuses_end_the_fit_as_a_fit_error():
    """Static friction held at 1.5 mN m, Coulomb fitted from there: the solver's first finite-difference
    step goes past the static friction, which the IEPB's parameter checks refuse."""
    run = _run({"motor_coulomb": 1.4e-3, "motor_static": 1.5e-3})
    target = BuiltinTarget("iepb", fixed={"motor_static": 1.5e-3, "motor_coulomb": 1.5e-3})
    with pytest.raises(FitError, match="refuses") as exc:
        fit_physical(target, chosen(target, ["motor_coulomb"]), run)
    assert exc.value.exit_code == 1
