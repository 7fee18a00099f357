"""Controllers: unit behaviour, registry, and the paper's closed-loop results through tests/closed_loop.py."""

from __future__ import annotations

import dataclasses
import math
import re
from pathlib import Path

import numpy as np
import pytest
from closed_loop import LoopResult, run_closed_loop

from ecu_sim.controllers import (
    CONTROLLERS,
    controller_param_names,
    make_controller,
    register_controller,
)
from ecu_sim.controllers.base import Controller, Measurement
from ecu_sim.controllers.nonlinear_p import NonlinearPController, NonlinearPParams
from ecu_sim.controllers.smc import SmcController, SmcParams
from ecu_sim.controllers.speed import SpeedEstimator
from hil.errors import ProfileError
from hil.params import SOURCES, limits_text
from hil.plant.base import PlantInput
from hil.plant.iepb import IepbParams, IepbPlant
from hil.plant.screw_nut import Stage
from hil.plant.sensors import IEPB_DEFAULT_SENSORS

DT = 1e-3


def meas(angle: float, current: float = 0.0, force: float = 0.0) -> Measurement:
    return Measurement(shaft_angle=angle, motor_current=current, clamp_force=force)


# -- speed estimate -------------------------------------------------------------------------------
def test_speed_estimate_from_quantised_angle_samples():
    est = SpeedEstimator(tau=1e-3)
    speeds = [est.update(round(800.0 * k * DT, 3), DT) for k in range(50)]
    assert speeds[0] == 0.0
    assert speeds[-1] == pytest.approx(800.0, abs=1.0)   # 0.001 rad grid at 1 ms: +-1 rad/s
    est.reset()
    assert est.update(5.0, DT) == 0.0
    with pytest.raises(ValueError):
        est.update(5.0, 0.0)


# -- unit behaviour -----------------------------------------------------------------------------------
def test_smc_surfaces_and_saturated_duty_far_from_target():
    smc = SmcController()
    smc.step(meas(100.0), 492.0, DT)
    out = smc.step(meas(100.5, current=10.0, force=1500.0), 492.0, DT)   # 500 rad/s
    p = smc.params
    s1 = (492.0 - 100.5) - p.g * 500.0
    assert out.internals["speed"] == pytest.approx(500.0, rel=0.5)      # filtered, still rising
    assert out.internals["s1"] == pytest.approx(391.5 - p.g * out.internals["speed"])
    assert out.internals["i_desired"] == pytest.approx(p.h1_clamp + out.internals["s1"] / p.h2_clamp)
    assert out.internals["s2"] == pytest.approx(out.internals["i_desired"] - 10.0)
    assert s1 > 0 and out.duty == 1.0 and out.enable and not out.done


def test_smc_stage_gains_follow_the_measured_force():
    smc = SmcController()
    gap = smc.step(meas(400.0, force=0.0), 400.5, DT)
    smc.reset()
    clamp = smc.step(meas(400.0, force=10e3), 400.5, DT)
    assert gap.internals["stage"] == 1.0 and clamp.internals["stage"] == 2.0
    assert gap.internals["i_desired"] == pytest.approx(3.0 + 0.5 / 0.05)
    assert clamp.internals["i_desired"] == pytest.approx(25.0 + 0.5 / 0.05)


def test_smc_brakes_when_the_speed_term_dominates_and_latches_done():
    smc = SmcController()
    smc.step(meas(480.0), 492.0, DT)
    out = smc.step(meas(480.9, current=15.0, force=13e3), 492.0, DT)   # fast: g w >> e
    assert out.internals["s1"] < 0 and out.duty == 0.0 and not out.done
    out = smc.step(meas(492.0, current=0.0, force=13.7e3), 492.0, DT)
    assert out.done and out.duty == 0.0 and out.enable
    out = smc.step(meas(480.0, force=13e3), 492.0, DT)                 # stays done until reset
    assert out.done and out.duty == 0.0
    smc.reset()
    assert not smc.step(meas(480.0), 492.0, DT).done


def test_bangbang_full_duty_then_cut_latched():
    bb = make_controller("bangbang", None)
    assert bb.step(meas(0.0), 300.0, DT).duty == 1.0
    assert bb.step(meas(299.999), 300.0, DT).duty == 1.0
    out = bb.step(meas(300.2), 300.0, DT)
    assert out.done and out.duty == 0.0 and out.enable
    assert bb.step(meas(250.0), 300.0, DT).duty == 0.0


def test_nonlinear_p_law_and_stall_cut():
    p = NonlinearPParams()
    np_ctrl = NonlinearPController(p)
    assert np_ctrl.step(meas(0.0), 492.0, DT).duty == 1.0
    out = np_ctrl.step(meas(490.0), 492.0, DT)                 # e = 2 rad
    assert out.duty == pytest.approx(max(p.u_min, p.kp * 2.0 ** p.alpha))
    assert out.duty < 1.0
    # the speed dies short of the target for stall_time: power cut
    # (the estimate first decays from the 490 rad jump; then stall_time below stall_speed)
    outs = [np_ctrl.step(meas(490.0), 492.0, DT) for _ in range(60)]
    first = next(k for k, o in enumerate(outs) if o.done)
    slow = next(k for k, o in enumerate(outs) if o.internals["speed"] <= p.stall_speed)
    assert first - slow == pytest.approx(p.stall_time / DT, abs=1)
    assert outs[-1].done and outs[-1].duty == 0.0
    fresh = NonlinearPController(p)                            # at rest before moving: no stall
    for _ in range(50):
        out = fresh.step(meas(0.0), 492.0, DT)
    assert not out.done and out.duty == 1.0


def test_release_drives_backwards_brakes_at_the_predicted_stop_and_is_done_once_standing():
    rel = make_controller("release", None)
    p = rel.params
    out = rel.step(meas(492.0, force=13e3), 0.0, DT)
    assert out.duty == -1.0 and not out.done
    # moving back at 1000 rad/s: brake (duty 0, bridge on) once the coasting distance covers the rest
    angle = 492.0
    while angle > 0.0:
        angle -= 1.0
        out = rel.step(meas(angle), 0.0, DT)
        if out.duty == 0.0:
            break
    assert angle == pytest.approx(p.tolerance + p.coast_time * 1000.0, abs=1.5)
    assert out.enable and not out.done                  # still moving: not done
    for _ in range(30):                                  # standing still near the target
        out = rel.step(meas(0.4), 0.0, DT)
    assert out.done and out.duty == 0.0


def test_release_drives_again_when_it_stopped_short():
    rel = make_controller("release", None)
    rel.step(meas(0.3), 0.0, DT)                          # at the target: brake ...
    assert rel.step(meas(0.3), 0.0, DT).done              # ... standing: done
    rel.reset()
    rel.step(meas(10.0), 0.0, DT)
    for _ in range(20):                                   # a shaft that does not move at all
        out = rel.step(meas(10.0), 0.0, DT)
    assert out.duty < 0.0 and not out.done                # 10 rad short: drive (slowly) again
    assert out.internals["speed_ref"] == pytest.approx(-rel.params.k_pos * 10.0)


# -- registry --------------------------------------------------------------------------------------------
def test_registry_names_and_overrides():
    assert set(CONTROLLERS) == {"smc", "bangbang", "np", "release", "cascade", "position", "relay"}
    for name, cls in CONTROLLERS.items():
        ctrl = make_controller(name, None)
        assert ctrl.name == name and isinstance(ctrl, cls)
    smc = make_controller("smc", {"g": 0.05, "h1_clamp": 20})
    assert isinstance(smc, SmcController)
    assert smc.params == dataclasses.replace(SmcParams(), g=0.05, h1_clamp=20.0)


def test_controller_param_names():
    assert controller_param_names("smc") == tuple(f.name for f in dataclasses.fields(SmcParams))
    assert "kp" in controller_param_names("np")
    with pytest.raises(ProfileError, match="release"):
        controller_param_names("mpc")


def test_registry_errors_list_the_valid_choices():
    with pytest.raises(ProfileError) as info:
        make_controller("pid", None)
    assert all(n in str(info.value) for n in ("smc", "bangbang", "np", "release"))
    with pytest.raises(ProfileError) as info:
        make_controller("smc", {"gain": 1.0})
    assert "gain" in str(info.value) and "h1_clamp" in str(info.value)
    with pytest.raises(ProfileError, match="g"):
        make_controller("smc", {"g": "fast"})
    with pytest.raises(ProfileError, match=r"key 'g': .*g must be > 0 s, got -1.0"):
        make_controller("smc", {"g": -1.0})
    with pytest.raises(ProfileError, match=r"key 'duty': .*duty must be in \(0, 1\], got 1.5"):
        make_controller("bangbang", {"duty": 1.5})
    with pytest.raises(ValueError, match="already registered"):
        register_controller(type("Dup", (SmcController,), {"name": "smc"}))


# -- the base: declared parameters, step -> _step ---------------------------------------------------
@pytest.mark.parametrize("name", sorted(CONTROLLERS))
def test_every_parameter_is_declared_and_its_limits_are_enforced_by_name_unit_and_limits(name):
    for f in dataclasses.fields(CONTROLLERS[name].params_type):
        meta = f.metadata
        assert meta.get("unit") and meta.get("source") in SOURCES and meta.get("note"), (name, f.name)
        lo = meta["minimum"]
        if lo == -math.inf:
            continue
        bad = lo if meta["strict"] else lo - 1.0
        with pytest.raises(ProfileError) as info:
            make_controller(name, {f.name: bad})
        text = str(info.value)
        assert info.value.key == f.name and limits_text(meta) in text, text
        assert meta["unit"] == "1" or f" {meta['unit']}, got" in text, text


@pytest.mark.parametrize("name", sorted(CONTROLLERS))
def test_step_checks_dt_and_target_and_books_time(name):
    c = make_controller(name, None)
    m = meas(10.0, 1.0, 100.0)
    for dt in (0.0, -DT, math.nan, math.inf):
        with pytest.raises(ValueError, match="dt"):
            c.step(m, 50.0, dt)
    for target in (math.nan, math.inf, -math.inf):
        with pytest.raises(ValueError, match="target"):
            c.step(m, target, DT)
    assert c.t == 0.0
    c.step(m, 50.0, DT)
    c.step(m, 50.0, 2 * DT)
    assert c.t == pytest.approx(3 * DT)
    c.reset()
    assert c.t == 0.0


def test_a_controller_needs_its_control_law_and_its_own_params():
    class NoLaw(Controller):
        name = "nolaw"

        def _reset(self) -> None:
            pass

    with pytest.raises(TypeError, match="_step"):
        NoLaw()  # type: ignore[abstract]
    with pytest.raises(TypeError, match="SmcParams"):
        SmcController(NonlinearPParams())  # type: ignore[arg-type]


def _doc_rows(params_type: type) -> dict[str, tuple[str, str, str]]:
    """field -> (default, unit, source) from the docs' table under the heading that names the class (or a base)."""
    docs = Path(__file__).resolve().parents[1] / "docs"
    text = (docs / "parameters.md").read_text() + "\n" + (docs / "fixewb.md").read_text()
    sections = re.split(r"^#+ ", text, flags=re.M)
    rows: dict[str, tuple[str, str, str]] = {}
    for cls in reversed(params_type.__mro__):
        for section in sections:
            if dataclasses.is_dataclass(cls) and f"`{cls.__name__}`" in section.split("\n", 1)[0]:
                for m in re.finditer(r"^\| `(\w+)` \| ([^|]+) \| ([^|]+) \| ([^|]+) \|", section, flags=re.M):
                    rows[m.group(1)] = (m.group(2).strip(), m.group(3).strip(), m.group(4).strip())
    return rows


@pytest.mark.parametrize("name", sorted(CONTROLLERS))
def test_every_controller_parameter_is_documented_as_declared(name):
    params_type = CONTROLLERS[name].params_type
    rows = _doc_rows(params_type)
    for f in dataclasses.fields(params_type):
        assert f.name in rows, (name, f.name)
        default, unit, source = rows[f.name]
        assert (float(default.split()[0]), unit, source) == (f.default, f.metadata["unit"], f.metadata["source"]), \
            (name, f.name)


# -- closed loop: the paper's Figures 6, 9, 12, 13 -------------------------------------------------------
_CACHE: dict[tuple, LoopResult] = {}


def loop(name: str, target: float, *, mu: float = 0.25, duration: float = 1.3, delay: int = 1) -> LoopResult:
    key = (name, target, mu, duration, delay)
    if key not in _CACHE:
        plant = IepbPlant(IepbParams(screw_friction=mu))
        _CACHE[key] = run_closed_loop(make_controller(name, None), target, plant=plant,
                                      duration=duration, command_delay=delay)
    return _CACHE[key]


def final_error(r: LoopResult, target: float) -> float:
    return r.final_angle - target


@pytest.mark.parametrize("target, mu, duration", [(492.0, 0.25, 1.3), (300.0, 0.25, 1.0), (492.0, 0.4, 1.6),
                                                  (400.0, 0.25, 1.2)])
def test_smc_reaches_the_target_within_half_a_radian(target, mu, duration):
    r = loop("smc", target, mu=mu, duration=duration)
    assert abs(final_error(r, target)) < 0.5            # notes: ~ -0.02 rad; measured |e| < 0.1
    assert r.done_time() is not None
    # the clamp force holds after the power is cut: nothing moves once stopped
    k = int(np.flatnonzero(r.done)[0])
    settled = k + 50
    assert np.all(r.duty[k + 2:] == 0.0)
    assert np.all(r.speed[settled:] == 0.0)
    assert np.ptp(r.force[settled:]) == 0.0 and r.final_force > 5e3


def test_smc_492_timing_and_force_as_in_figure_8():
    r = loop("smc", 492.0)
    assert 0.65 <= r.done_time() <= 0.85                # paper: settles at ~0.77 s
    assert r.final_force == pytest.approx(13.7e3, rel=0.03)
    assert 1000.0 < r.speed.max() < 1200.0
    # the duty chatters between 0 and 100 % while sliding (Fig. 8b), full before it
    sliding = (r.t > 0.6) & (r.t < r.done_time())
    assert np.all(r.duty[(r.t > 2 * DT) & (r.t < 0.5)] == 1.0)   # (first period: bridge still open)
    assert np.any(r.duty[sliding] == 0.0) and np.any(r.duty[sliding] == 1.0)
    assert r.internals["s1"][-1] == pytest.approx(0.0, abs=0.5)


def test_smc_is_indifferent_to_the_command_delay():
    r = loop("smc", 492.0, delay=0)
    assert abs(final_error(r, 492.0)) < 0.5


def test_bangbang_overshoots_and_more_at_the_lower_target():
    e492 = final_error(loop("bangbang", 492.0), 492.0)
    e300 = final_error(loop("bangbang", 300.0, duration=1.0), 300.0)
    assert 3.0 < e492 < 7.5                            # paper +5 rad
    assert 10.0 < e300 < 17.0                          # paper +13.6 rad
    e_mu = final_error(loop("bangbang", 492.0, mu=0.4, duration=1.6), 492.0)
    assert 0.0 < e_mu < 2.0                            # paper ~0.5: slower at the cut point
    assert e_mu < e492


def test_nonlinear_p_undershoots_at_492_and_overshoots_at_300():
    e492 = final_error(loop("np", 492.0), 492.0)
    e300 = final_error(loop("np", 300.0, duration=1.0), 300.0)
    e_mu = final_error(loop("np", 492.0, mu=0.4, duration=1.6), 492.0)
    assert -4.0 < e492 < 0.0                           # paper -2 rad: stalls short of the target
    assert 4.0 < e300 < 9.0                            # paper +6.2 (notes +7.1)
    assert -13.0 < e_mu < -6.0                         # paper ~ -9: poor robustness to friction


def test_smc_beats_both_baselines():
    for target, duration in ((492.0, 1.3), (300.0, 1.0)):
        e_smc = abs(final_error(loop("smc", target, duration=duration), target))
        for other in ("bangbang", "np"):
            assert e_smc < abs(final_error(loop(other, target, duration=duration), target))


@pytest.mark.parametrize("target, mu, apply_time", [(492.0, 0.25, 1.3), (300.0, 0.25, 1.0), (492.0, 0.4, 1.8)])
def test_release_after_clamping_returns_to_zero_via_i3_and_i4(target, mu, apply_time):
    plant = IepbPlant(IepbParams(screw_friction=mu))
    run_closed_loop(make_controller("smc", None), target, plant=plant, duration=apply_time)
    assert plant.state.clamp_force > 5e3
    r = run_closed_loop(make_controller("release", None), 0.0, plant=plant, duration=1.0)
    changes = [int(r.stage[0])] + [int(b) for a, b in zip(r.stage, r.stage[1:]) if a != b]
    # held (I2) for the first period until the command arrives, then I3, I4, at rest
    assert changes == [Stage.CLAMPING, Stage.RELEASING, Stage.RETURN, Stage.REST]
    assert abs(r.final_angle) < 2.0
    assert r.final_force == 0.0
    done = r.done_time()
    assert done is not None and done - (r.t[0] - DT) < 0.85      # 492 rad, mu 0.25: ~0.7 s
    # done means standing: the ECU then opens the bridge, and nothing moves any more
    k = int(np.flatnonzero(r.done)[0])
    assert r.speed[k] == 0.0 or abs(r.speed[k]) < 2.0
    for _ in range(300):
        s = plant.step(PlantInput(0.0, False), DT)
    assert abs(s.shaft_angle - r.final_angle) < 0.05
    assert s.shaft_angle > plant.params.end_stop_angle          # stopped by control, not by the stop


def test_smc_tolerates_sensor_noise_and_lag():
    """Angle noise 2 mrad, current 0.2 A with 0.2 ms lag, force 20 N with 1 ms lag (seeded)."""
    noisy = {"shaft_angle": dataclasses.replace(IEPB_DEFAULT_SENSORS["shaft_angle"], noise_std=0.002),
             "motor_current": dataclasses.replace(IEPB_DEFAULT_SENSORS["motor_current"], noise_std=0.2, lag=2e-4),
             "clamp_force": dataclasses.replace(IEPB_DEFAULT_SENSORS["clamp_force"], noise_std=20.0, lag=1e-3)}
    r = run_closed_loop(make_controller("smc", None), 492.0, duration=1.3, sensors=noisy,
                        rng=np.random.default_rng(2024))
    assert abs(r.final_angle - 492.0) < 0.5
