"""The plants' inlined fast paths give bit-identical results to their general segment loops.

Two plants get the same commands, one with `fast_path = False`; after every step
every state field, `extra` and the integrator's internals must be equal to the
last bit (float.hex, so -0.0 and 0.0 differ too). The sequences cross every stage
and every event: breakaway, contact, a stop inside a frame the fast path began,
self-locking, release, the end stop, an open bridge, odd frame lengths and
parameter changes mid-run.
"""

from __future__ import annotations

import dataclasses
import math
import random
from operator import attrgetter

import pytest
from closed_loop import run_closed_loop

from benchmarks.plant_speed import FIXEWB_SCHEDULE, IEPB_SCHEDULE
from ecu_sim.controllers import make_controller
from hil.params import flat_ratio
from hil.plant.base import PlantInput, PlantState
from hil.plant.fixewb import FixewbParams, FixewbPlant
from hil.plant.iepb import IepbParams, IepbPlant
from hil.plant.screw_nut import Stage
from hil.plant.sensors import FIXEWB_DEFAULT_SENSORS

FULL, SHORT, OPEN, BACK = PlantInput(1.0, True), PlantInput(0.0, True), PlantInput(0.0, False), PlantInput(-1.0, True)
STATE_FIELDS = [f.name for f in dataclasses.fields(PlantState) if f.name != "extra"]
IEPB_INTERNALS = ("_i", "_w", "_th", "_stuck", "_dir", "_stage", "_voltage", "_energy", "_t")
SEEDS = 8  # random sequences per parameter set
FIXEWB_INTERNALS = ("_i", "_w", "_th", "_stuck", "_dir", "_stage", "_voltage", "_t", "force_model.force",
                    "force_model.rate")


def bits(x: object) -> object:
    return x.hex() if isinstance(x, float) else x


def snapshot(plant, internals) -> list:
    s = plant.state
    return ([bits(getattr(s, f)) for f in STATE_FIELDS] + sorted((k, bits(v)) for k, v in s.extra.items())
            + [bits(attrgetter(a)(plant)) for a in internals])


class Pair:
    """A fast-path plant and a general-path one stepped together, compared after every step."""

    def __init__(self, make, internals) -> None:
        self.fast, self.slow = make(), make()
        self.slow.fast_path = False
        self.internals = internals
        self.frames = 0
        self.stages: set[int] = set()
        self.fast_runs: list[tuple[int, int]] = []  # (substeps done, substeps in the frame) per fast-path call
        inner = self.fast._fast_substeps

        def counted(n, *args):
            k = inner(n, *args)
            self.fast_runs.append((k, n))
            return k

        self.fast._fast_substeps = counted  # the instance attribute shadows the method

    @property
    def state(self):
        return self.fast.state

    @property
    def params(self):
        return self.fast.params

    def step(self, u: PlantInput, dt: float):
        s = self.fast.step(u, dt)
        r = self.slow.step(u, dt)
        a, b = snapshot(self.fast, self.internals), snapshot(self.slow, self.internals)
        assert a == b, f"frame {self.frames}: " + ", ".join(
            f"{x} != {y}" for x, y in zip(a, b) if x != y)
        assert [bits(getattr(s, f)) for f in STATE_FIELDS] == [bits(getattr(r, f)) for f in STATE_FIELDS]
        self.frames += 1
        self.stages.add(s.stage)
        return s

    def set_params(self, **changes: float) -> None:
        self.fast.set_params(**changes)
        self.slow.set_params(**changes)

    def run(self, u: PlantInput, frames: int, dt: float = 1e-3) -> None:
        for _ in range(frames):
            self.step(u, dt)


def iepb_pair(**params: float) -> Pair:
    return Pair(lambda: IepbPlant(IepbParams(**params)), IEPB_INTERNALS)


def fixewb_pair(**params: float) -> Pair:
    return Pair(lambda: FixewbPlant(FixewbParams(**params)), FIXEWB_INTERNALS)


def test_iepb_apply_hold_release_end_stop_and_open_bridge():
    p = iepb_pair()
    p.run(FULL, 600)                       # breakaway, gap travel, contact, clamping
    p.run(SHORT, 50)                       # bridge braking: stops inside a frame, self-locks
    assert p.fast.state.speed == 0.0 and p.fast.state.stage == Stage.CLAMPING
    p.run(PlantInput(0.3, True), 100)      # too weak to move against the screw: stays locked
    p.run(BACK, 700)                       # releasing, return, then the end stop
    assert p.fast.state.shaft_angle == p.params.end_stop_angle
    p.run(FULL, 40)
    p.run(OPEN, 60)                        # freewheeling current, then coasting to a stop
    p.run(FULL, 30)
    p.run(BACK, 30)                        # reverses while moving fast: the stop falls inside a frame
    p.run(PlantInput(-0.4, True), 20)
    p.run(PlantInput(0.05, True), 20)      # below breakaway
    assert p.stages == {int(s) for s in Stage}
    runs = p.fast_runs
    assert sum(k == n for k, n in runs) > 0.6 * p.frames            # the fast path carries most frames
    assert any(0 < k < n for k, n in runs)                         # and hands over mid-frame at a stop


@pytest.mark.parametrize("name, target, mu", [("smc", 492.0, 0.25), ("bangbang", 300.0, 0.4), ("np", 492.0, 0.25)])
def test_iepb_closed_loop_with_the_ecu_controllers(name, target, mu):
    p = iepb_pair(screw_friction=mu)
    run_closed_loop(make_controller(name, None), target, plant=p, duration=1.2)
    run_closed_loop(make_controller("release", None), 0.0, plant=p, duration=0.8)
    assert p.stages == {int(s) for s in Stage}


@pytest.mark.parametrize("params", [{}, {"stribeck_exponent": 1.5}, {"motor_coulomb": 0.0},
                                    {"screw_friction": 0.05}, {"max_substep": 1e-4}, {"motor_coulomb": 1.5e-3}])
def test_iepb_random_commands_frame_lengths_and_parameters(params):
    stages: set[int] = set()
    handovers = 0
    for seed in range(SEEDS):
        rng = random.Random(seed)
        p = iepb_pair(**params)
        for _ in range(40):
            duty = rng.choice([1.0, -1.0, 0.0, 1.3, rng.uniform(-1.0, 1.0), rng.uniform(-0.1, 0.1)])
            dt = 1e-3 if rng.random() < 0.8 else rng.choice([2e-3, 0.7e-3, 1e-4, rng.uniform(1e-4, 5e-3)])
            if rng.random() < 0.1:
                p.set_params(**rng.choice([{"screw_friction": 0.3}, {"supply_voltage": 10.5},
                                           {"max_substep": 2e-4}]))
            p.run(PlantInput(duty, rng.random() < 0.8), rng.randint(1, 120), dt)
        stages |= p.stages
        handovers += sum(0 < k < n for k, n in p.fast_runs)
    assert stages == {int(s) for s in Stage} and handovers > 0



def test_iepb_a_current_the_drive_pulls_back_into_the_band():
    """Standing with the current beyond the static band while the duty pulls it back: braking into
    the retracted stop, and a reverse pulse that stops the shaft in the clamp; the sequences that once
    froze the current (the slip from rest reversed at once, with no progress)."""
    p = iepb_pair()
    p.run(FULL, 20)
    p.run(BACK, 20)
    p.run(PlantInput(-0.12, True), 100)     # runs into the stop with a braking current, stands there
    assert p.fast.state.shaft_angle == p.params.end_stop_angle and p.fast._stuck
    p.run(FULL, 30)
    assert p.fast.state.speed > 500.0
    q = iepb_pair()
    q.run(FULL, 300)
    q.run(BACK, 149, 1e-4)                  # a 14.9 ms pulse: stops at 287 rad with the current below the band
    q.run(PlantInput(-0.03, True), 10)
    assert q.fast.state.speed == 0.0 and q.fast._stuck and q.fast.state.stage == Stage.CLAMPING
    q.run(FULL, 10)
    assert q.fast.state.speed > 50.0
    for pair in (p, q):
        assert any(k == n for k, n in pair.fast_runs) and any(0 < k < n for k, n in pair.fast_runs)

def test_fixewb_apply_hold_reverse_end_stops_and_open_bridge():
    p = fixewb_pair()
    p.run(FULL, 15)                        # breakaway, gap travel
    p.run(BACK, 40)                        # reverses in the gap: a stop inside a frame, return, the retracted stop
    assert p.fast.state.shaft_angle == p.params.end_stop_angle and p.fast.state.stage == Stage.REST
    p.run(FULL, 300)                       # contact at 5.86 rad, G(s) rising
    p.run(SHORT, 100)                      # bridge braking: stops
    p.run(PlantInput(0.1, True), 50)       # held by the static band while G(s) still moves
    p.run(BACK, 700)                       # releasing, back through the gap (G(s) relaxing), to the stop
    p.run(FULL, 30)
    p.run(OPEN, 80)                        # freewheeling, then coasting
    p.run(PlantInput(0.6, True), 40)
    p.run(PlantInput(-0.6, True), 40)      # reverses while moving: the stop falls inside a frame
    assert p.stages == {int(s) for s in Stage}
    runs = p.fast_runs
    assert sum(k == n for k, n in runs) > 0.5 * p.frames             # the rest stands still
    assert any(0 < k < n for k, n in runs)


def test_fixewb_a_bridge_short_at_the_retracted_stop_then_full_duty():
    """Pressed into the stop (the current rising to stall), shorted (it dies out), then forward:
    the sequence that once froze the shaft on the static band's edge."""
    p = fixewb_pair()
    p.run(FULL, 15)
    p.run(BACK, 40)
    p.run(SHORT, 10)
    assert p.fast.state.shaft_angle == p.params.end_stop_angle and p.fast._stuck
    p.run(FULL, 30)
    assert p.fast.state.shaft_angle > p.params.end_stop_angle + 1.0
    assert any(k == n for k, n in p.fast_runs)


@pytest.mark.parametrize("plant", ["iepb", "fixewb"])
def test_the_benchmark_profiles(plant):
    """The duty schedules `python -m benchmarks plant_speed` times (FIXEWB: +100/+30/0/-60/+50 %)."""
    p = iepb_pair() if plant == "iepb" else fixewb_pair()
    schedule = IEPB_SCHEDULE if plant == "iepb" else FIXEWB_SCHEDULE
    for k in range(1200):
        _t, duty, enable = [s for s in schedule if s[0] <= k * 1e-3 + 1e-12][-1]
        p.step(PlantInput(duty, enable), 1e-3)
    assert sum(k == n for k, n in p.fast_runs) > 0.9 * p.frames


def test_fixewb_self_reinforcing_wedge_runs_into_the_stroke_stop():
    p = fixewb_pair(pad_friction=0.35)
    p.run(FULL, 2500)
    assert p.fast.state.shaft_angle == p.params.stroke_angle
    p.run(OPEN, 100)
    p.run(BACK, 200)
    assert any(0 < k < n for k, n in p.fast_runs)


@pytest.mark.parametrize("name, target", [("position", 40.0), ("cascade", 400.0), ("relay", 300.0)])
def test_fixewb_closed_loop_with_the_ecu_controllers(name, target):
    p = fixewb_pair()
    run_closed_loop(make_controller(name, None), target, plant=p, duration=2.0, sensors=FIXEWB_DEFAULT_SENSORS)
    assert len(p.stages) >= 3 and any(k == n for k, n in p.fast_runs)


@pytest.mark.parametrize("params", [{}, {"pad_friction": 0.35}, {"stribeck_exponent": 1.5}, {"motor_coulomb": 0.0},
                                    {"max_substep": 5e-4}])
def test_fixewb_random_commands_frame_lengths_and_parameters(params):
    stages: set[int] = set()
    handovers = 0
    for seed in range(SEEDS):
        rng = random.Random(seed)
        p = fixewb_pair(**params)
        for _ in range(40):
            duty = rng.choice([1.0, -1.0, 0.0, 1.3, rng.uniform(-1.0, 1.0), rng.uniform(-0.1, 0.1)])
            dt = 1e-3 if rng.random() < 0.8 else rng.choice([2e-3, 0.7e-3, 1e-4, rng.uniform(1e-4, 5e-3)])
            if rng.random() < 0.1:
                p.set_params(**rng.choice([{"pad_friction": 0.3}, {"supply_voltage": 10.5}, {"tf_gain": 1.2},
                                           {"max_substep": 2e-4}]))
            p.run(PlantInput(duty, rng.random() < 0.8), rng.randint(1, 120), dt)
        stages |= p.stages
        handovers += sum(0 < k < n for k, n in p.fast_runs)
    assert stages >= {Stage.GAP_TRAVEL, Stage.CLAMPING, Stage.RELEASING} and handovers > 0


@pytest.mark.parametrize("tc, ts, dl", [(1e-3, 1.5e-3, 2.0), (1e-3, 1.5e-3, 1.5), (2e-4, 9e-3, 3.0),
                                        (1e-3, 1e-3, 2.0), (0.0, 1.5e-3, 2.0)])
def test_the_friction_shortcut_is_exact_above_its_threshold(tc, ts, dl):
    """Above flat_ratio the Stribeck term no longer changes T_C by a bit, so skipping the exp is exact."""
    x0 = flat_ratio(tc, ts, dl)
    if tc == 0.0:
        assert x0 == math.inf
        return
    for k in range(2000):
        x = x0 * (1.0 + k * 1e-3) if k else x0
        decay = math.exp(-x * x) if dl == 2.0 else math.exp(-(x ** dl))
        assert tc + (ts - tc) * decay == tc


@pytest.mark.parametrize("make, keys", [
    (IepbPlant, {"nut_travel", "compression", "electrical_energy", "standstill"}),
    (FixewbPlant, {"brake_torque", "motor_speed", "slider_travel", "pad_gap", "slider_force", "load_torque",
                   "force_rate", "standstill"})])
def test_the_lazy_state_is_a_frozen_plant_state_with_the_same_fields(make, keys):
    plant = make()
    for _ in range(100):
        s = plant.step(FULL, 1e-3)
    assert isinstance(s, PlantState)
    eager = PlantState(**{f: getattr(s, f) for f in STATE_FIELDS}, extra=dict(s.extra))
    assert s == eager and eager == s
    assert s.extra is s.extra and set(s.extra) == keys
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.shaft_angle = 0.0  # type: ignore[misc]
    moved = dataclasses.replace(s, shaft_angle=1.0)
    assert moved.shaft_angle == 1.0 and moved.extra == s.extra and moved.clamp_force == s.clamp_force
    # a snapshot: later steps do not change it
    before = s.extra["standstill"], s.speed
    for _ in range(50):
        plant.step(SHORT, 1e-3)
    assert (s.extra["standstill"], s.speed) == before != (plant.state.extra["standstill"], plant.state.speed)
