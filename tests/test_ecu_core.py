"""The ECU state machine and safety monitors, bus-free (frames given already decoded)."""

from __future__ import annotations

import pytest

from ecu_sim.controllers.base import Controller, ControlOutput, Measurement
from ecu_sim.core import EcuCore
from hil.sections import EcuSection


class StepTo(Controller):
    """A deterministic test controller: full duty until the angle reaches the target, then done."""

    name = "stepto"

    def __init__(self, sign: float = 1.0):
        self.sign = sign
        super().__init__()

    def _reset(self) -> None:
        self.steps = 0

    def _step(self, meas: Measurement, target: float, dt: float) -> ControlOutput:
        self.steps += 1
        reached = meas.shaft_angle >= target if self.sign > 0 else meas.shaft_angle <= target
        return ControlOutput(duty=0.0 if reached else self.sign, done=reached, internals={"s1": target - meas.shaft_angle})


def make_core(**kw) -> EcuCore:
    s = EcuSection(**{"controller": "smc", **kw})
    return EcuCore(s, lambda name: StepTo(-1.0 if name == "release" else 1.0), 1e-3)


class Feed:
    """Alive counters for the three input streams, as a healthy plant and bench would send them."""

    def __init__(self, core: EcuCore):
        self.core = core
        self.c = {"sensors": 0, "force": 0, "request": 0}
        self.t = 0.0

    def _next(self, s):
        v = self.c[s]
        self.c[s] = (v + 1) % 15
        return v

    def request(self, mode, target=0.0, controller="DEFAULT"):
        self.core.on_request({"target": target}, self._next("request"), True, self.t, mode, controller, "MOTOR_ANGLE")

    def cycle(self, angle, current=1.0, force=0.0, dt=1e-3):
        self.t += dt
        self.core.on_force({"force": force}, self._next("force"), True, self.t)
        return self.core.on_sensors({"angle": angle, "current": current}, self._next("sensors"), True, self.t)


def test_idle_apply_hold_release_idle():
    core = make_core()
    f = Feed(core)
    assert f.cycle(0.0).enable is False and core.state == "IDLE"
    f.request("APPLY", 10.0, "SMC")
    assert core.state == "APPLY" and core.controller_name == "SMC"
    cmd = f.cycle(5.0)
    assert cmd.duty == 1.0 and cmd.enable
    cmd = f.cycle(10.0)
    assert core.state == "HOLD" and cmd.duty == 0.0 and cmd.enable  # power cut, bridge shorted
    f.request("APPLY", 10.0, "SMC")  # the periodic repeat does not restart the apply
    assert core.state == "HOLD"
    f.request("RELEASE")
    assert core.state == "RELEASE"
    assert f.cycle(5.0).duty == -1.0
    f.cycle(0.0)
    assert core.state == "IDLE" and core.command.enable is False


def test_sensor_timeout_puts_the_ecu_in_fault_with_motor_off():
    core = make_core(sensor_timeout=3e-3)
    f = Feed(core)
    f.request("APPLY", 100.0)
    f.cycle(1.0)
    core.tick(f.t + 2.5e-3)
    assert core.state == "APPLY"
    core.tick(f.t + 3.5e-3)
    assert core.state == "FAULT" and core.fault == "SENSOR_TIMEOUT"
    assert core.command.duty == 0.0 and core.command.enable is False


def test_corrupt_and_repeated_frames_are_rejected_and_counted():
    core = make_core(max_e2e_errors=3)
    f = Feed(core)
    f.request("APPLY", 100.0)
    f.cycle(1.0)
    assert core.on_sensors({"angle": 50.0, "current": 0.0}, 5, False, f.t) is None  # bad CRC
    assert core.on_sensors({"angle": 50.0, "current": 0.0}, 0, True, f.t) is None  # repeated counter
    assert core.rejected == 2 and core.state == "APPLY"
    assert core.last_meas.shaft_angle == 1.0  # the rejected values were not used
    for _ in range(3):
        core.on_sensors({"angle": 50.0, "current": 0.0}, 0, True, f.t)
    assert core.state == "FAULT" and core.fault == "E2E_ERRORS"


def test_fault_latches_until_off_request_with_healthy_inputs():
    core = make_core(overcurrent=30.0, overcurrent_time=2e-3)
    f = Feed(core)
    f.request("APPLY", 100.0)
    for _ in range(4):
        f.cycle(1.0, current=35.0)
    assert core.state == "FAULT" and core.fault == "OVERCURRENT"
    f.request("APPLY", 100.0)
    assert core.state == "FAULT"
    f.cycle(1.0)
    f.request("OFF")
    assert core.state == "IDLE" and core.fault == "NONE"


def test_target_out_of_range_is_refused():
    core = make_core(max_target=1000.0)
    f = Feed(core)
    f.request("APPLY", 5000.0)
    assert core.state == "FAULT" and core.fault == "TARGET_OUT_OF_RANGE"


def test_request_timeout_is_armed_by_the_first_request():
    core = make_core(request_timeout=0.05)
    f = Feed(core)
    for _ in range(100):
        f.cycle(0.0)
    assert core.state == "IDLE"  # no request yet: nothing to time out
    f.request("APPLY", 100.0)
    for _ in range(60):
        f.cycle(1.0)
    assert core.state == "FAULT" and core.fault == "REQUEST_TIMEOUT"


@pytest.mark.parametrize("label", ["DEFAULT", "BANGBANG", "NONLINEAR_P"])
def test_controller_chosen_by_the_request(label):
    built = []
    core = EcuCore(EcuSection(controller="smc"), lambda n: built.append(n) or StepTo(), 1e-3)
    f = Feed(core)
    f.request("APPLY", 10.0, label)
    assert built == [{"DEFAULT": "smc", "BANGBANG": "bangbang", "NONLINEAR_P": "np"}[label]]
