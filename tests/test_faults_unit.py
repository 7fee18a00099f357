"""Fault injection, bus-free: every applier on real frames (the real DBC through FrameCodec), every
sensor fault's output, every plant fault's physics, the ECU's reactions, the profile's [[faults]]
validation and path confinement, and the fault metrics."""

from __future__ import annotations

import ast
import math
import os
import textwrap
from pathlib import Path

import can
import numpy as np
import pytest

from ecu_sim.controllers.base import Controller, ControlOutput, Measurement
from ecu_sim.core import EcuCore
from hil.bench.metrics import compute_metrics
from hil.bench.record import RunRecord
from hil.bench.verdicts import evaluate
from hil.can.codec import DEFAULT_DBC, FrameCodec
from hil.can.e2e import E2EReceiver, E2EStatus
from hil.errors import ProfileError
from hil.faults import (
    KINDS,
    FaultSpec,
    Flood,
    FrameGate,
    PlantFault,
    SensorChain,
    frame_counter,
    frame_gate,
)
from hil.plant.base import PlantInput
from hil.plant.fixewb import FixewbPlant
from hil.plant.iepb import IepbPlant
from hil.profile import load_profile
from hil.sections import EcuSection

ROOT = Path(__file__).resolve().parents[1]
CODEC = FrameCodec.from_file()


def spec(kind: str, target: str, start: float = 0.0, stop: float | None = None, **params) -> FaultSpec:
    return FaultSpec(index=0, kind=kind, target=target, start=start, stop=stop, params=params)


def sensor_frames(n: int, t0: float = 0.0, dt: float = 1e-3) -> list[tuple[float, can.Message]]:
    rc = CODEC["sensors"]
    return [(t0 + k * dt, rc.encode({"angle": float(k), "current": 1.0}, k % 15)) for k in range(n)]


def through(gate: FrameGate, frames, tail: float = 1.0) -> list[tuple[float, can.Message]]:
    """(time sent, frame) of what comes out of the gate, asking for due frames every 0.1 ms between pushes."""
    out = []
    t = frames[0][0]
    for t_msg, msg in frames:
        while t + 1e-4 < t_msg - 1e-9:
            t += 1e-4
            out += [(t, m) for m in gate.due(t)]
        t = t_msg
        out += [(t, m) for m in gate.push(msg, t)]
    end = t + tail
    while t < end:
        t += 1e-4
        out += [(t, m) for m in gate.due(t)]
    return out


def receive(role: str, frames) -> list[E2EStatus]:
    """What the receiver's E2E check makes of the frames."""
    rc = CODEC[role]
    rx = E2EReceiver(role, 0.02)
    statuses = []
    for t, m in frames:
        d = rc.decode(m)
        statuses.append(rx.check(d.counter, d.crc_ok, t))
    return statuses


# ---------------------------------------------------------------- frame faults

def gate(kind: str, target: str = "sensors", start=0.0, stop=None, seed=1, **params) -> FrameGate:
    return frame_gate([spec(kind, target, start, stop, **params)], target, CODEC[target], seed)


def test_drop_rate_drops_that_share_at_random_but_the_same_every_run():
    frames = sensor_frames(2000)
    out1 = through(gate("drop", rate=0.2), frames)
    out2 = through(gate("drop", rate=0.2), frames)
    assert len(out1) == pytest.approx(1600, abs=60)
    assert [bytes(m.data) for _, m in out1] == [bytes(m.data) for _, m in out2]
    st = receive("sensors", out1)
    assert E2EStatus.OK_SOME_LOST in st  # the receiver sees lost frames, never a corrupt one
    assert E2EStatus.CRC_ERROR not in st


def test_drop_burst_drops_exactly_that_many_in_a_row_from_the_start():
    frames = sensor_frames(20)
    out = through(gate("drop", start=5e-3, burst=3), frames)
    assert [frame_counter(CODEC["sensors"], m.data) for _, m in out] == [0, 1, 2, 3, 4, 8, 9, 10, 11, 12, 13, 14,
                                                                          0, 1, 2, 3, 4]
    assert receive("sensors", out)[5] == E2EStatus.WRONG_SEQUENCE  # a step of 4: beyond max_delta 3
    out = through(gate("drop", start=5e-3, burst=2), frames)
    assert receive("sensors", out)[5] == E2EStatus.OK_SOME_LOST  # 2 lost: still accepted


def test_stop_sends_nothing_in_its_window_and_the_receiver_resyncs_after():
    frames = sensor_frames(40)
    out = through(gate("stop", start=10e-3, stop=30e-3), frames)
    times = [t for t, _ in out]
    assert len(out) == 20 and not any(10e-3 - 1e-9 <= t < 30e-3 - 1e-9 for t in times)
    st = receive("sensors", out)
    assert st[10] == E2EStatus.WRONG_SEQUENCE  # a jump of 20 frames: re-synchronises, not accepted


def test_delay_sends_every_frame_later_and_keeps_their_order():
    frames = sensor_frames(10)
    g = gate("delay", delay=2.5e-3)
    out = through(g, frames)
    assert len(out) == 10
    for (t, m), (t_in, m_in) in zip(out, frames):
        assert bytes(m.data) == bytes(m_in.data)
        assert t - t_in == pytest.approx(2.5e-3, abs=1.5e-4)
    assert all(s.accepted for s in receive("sensors", out))


def test_delay_ends_with_the_window_the_held_frames_still_come_out():
    frames = sensor_frames(10)
    out = through(gate("delay", stop=5e-3, delay=3e-3), frames)
    assert len(out) == 10
    assert sorted(frame_counter(CODEC["sensors"], m.data) for _, m in out) == list(range(10))


def test_duplicate_is_seen_as_repeated_frames_by_the_receiver():
    out = through(gate("duplicate", copies=2), sensor_frames(5))
    assert len(out) == 15
    st = receive("sensors", out)
    assert st.count(E2EStatus.REPEATED) == 10 and sum(s.accepted for s in st) == 5


def test_reorder_swaps_pairs_and_the_receiver_rejects_the_stale_one():
    out = through(gate("reorder"), sensor_frames(6))
    assert [frame_counter(CODEC["sensors"], m.data) for _, m in out] == [1, 0, 3, 2, 5, 4]
    st = receive("sensors", out)
    assert E2EStatus.WRONG_SEQUENCE in st


def test_reorder_releases_a_held_frame_when_its_window_ends():
    out = through(gate("reorder", stop=2.5e-3), sensor_frames(5))
    assert sorted(frame_counter(CODEC["sensors"], m.data) for _, m in out) == [0, 1, 2, 3, 4]


def test_corrupt_byte_makes_the_crc_check_fail():
    out = through(gate("corrupt_byte", byte=3), sensor_frames(5))
    assert all(s == E2EStatus.CRC_ERROR for s in receive("sensors", out))
    clean = sensor_frames(1)[0][1]
    assert bytes(out[0][1].data)[3] == clean.data[3] ^ 0xFF


def test_corrupt_crc_makes_the_crc_check_fail_and_changes_only_the_crc():
    frames = sensor_frames(5)
    out = through(gate("corrupt_crc"), frames)
    assert all(s == E2EStatus.CRC_ERROR for s in receive("sensors", out))
    crc = CODEC["sensors"].crc_byte
    for (_, a), (_, b) in zip(out, frames):
        assert a.data[crc] == b.data[crc] ^ 0xFF
        assert bytes(a.data[:crc] + a.data[crc + 1:]) == bytes(b.data[:crc] + b.data[crc + 1:])


def test_corrupt_crc_at_a_rate_hits_that_share():
    st = receive("sensors", through(gate("corrupt_crc", rate=0.3), sensor_frames(1000)))
    assert st.count(E2EStatus.CRC_ERROR) == pytest.approx(300, abs=50)


def test_freeze_counter_keeps_a_valid_crc_and_the_receiver_counts_repeats():
    out = through(gate("freeze_counter", start=2e-3), sensor_frames(8))
    assert [frame_counter(CODEC["sensors"], m.data) for _, m in out] == [0, 1, 2, 2, 2, 2, 2, 2]
    rc = CODEC["sensors"]
    assert all(rc.decode(m).crc_ok for _, m in out)  # the CRC is valid: only the counter is wrong
    assert [rc.decode(m).values["angle"] for _, m in out] == [float(k) for k in range(8)]  # the data goes on
    st = receive("sensors", out)
    assert st.count(E2EStatus.REPEATED) == 5


def test_faults_on_commands_and_requests_work_on_their_frames():
    cmd = CODEC["command"]
    frames = [(k * 1e-3, cmd.encode({"duty": 50.0, "enable": 1}, k % 15)) for k in range(5)]
    assert all(s == E2EStatus.CRC_ERROR for s in receive("command", through(gate("corrupt_crc", "command"), frames)))
    req = CODEC["request"]
    frames = [(k * 1e-2, req.encode({"mode": 1, "target": 492.0}, k % 15)) for k in range(5)]
    assert [t for t, _ in through(gate("stop", "request", start=0.015), frames)] == [0.0, 0.01]


def test_faults_outside_their_window_leave_frames_alone():
    frames = sensor_frames(10)
    out = through(gate("corrupt_crc", start=1.0), frames)
    assert [bytes(m.data) for _, m in out] == [bytes(m.data) for _, m in frames]


def test_a_chain_applies_in_profile_order():
    specs = [spec("duplicate", "sensors"), FaultSpec(1, "corrupt_crc", "sensors", 0.0, None, {"rate": 1.0})]
    g = frame_gate(specs, "sensors", CODEC["sensors"], 1)
    out = through(g, sensor_frames(3))
    assert len(out) == 6 and all(s == E2EStatus.CRC_ERROR for s in receive("sensors", out))


def test_flood_sends_its_rate_from_its_start_to_its_stop():
    f = Flood(spec("flood", "bus", start=0.1, stop=0.3, rate=1000.0, id=0, dlc=8))
    sent = []
    t = 0.0
    while t < 0.5:
        sent += f.due(t)
        t += 0.0013
    assert len(sent) == pytest.approx(200, abs=2)
    assert all(m.arbitration_id == 0 and len(m.data) == 8 for m in sent)
    assert CODEC.lookup(sent[0]) is None  # an ID no role uses


# ---------------------------------------------------------------- sensor faults

def chain(kind: str, target: str = "shaft_angle", start=0.1, stop=0.2, **params) -> SensorChain:
    return SensorChain([spec(kind, target, start, stop, **params)], seed=3, frame_period=1e-3)


def series(c: SensorChain, target: str = "shaft_angle", f=lambda t: 100.0 * t) -> tuple[np.ndarray, np.ndarray]:
    t = np.arange(300) * 1e-3
    return t, np.array([c.apply(target, f(x), x) for x in t])


def inside(t):
    return (t >= 0.1 - 1e-9) & (t < 0.2 - 1e-9)


def test_stuck_holds_the_value_at_its_start_then_follows_again():
    t, y = series(chain("stuck"))
    assert np.all(y[inside(t)] == pytest.approx(10.0))
    assert y[-1] == pytest.approx(29.9) and y[50] == pytest.approx(5.0)


def test_stuck_at_a_given_value():
    t, y = series(chain("stuck", value=-3.0))
    assert np.all(y[inside(t)] == -3.0)


def test_offset_gain_dropout_saturation():
    t, y = series(chain("offset", offset=2.5))
    assert np.allclose(y[inside(t)] - 100.0 * t[inside(t)], 2.5)
    t, y = series(chain("gain", gain=1.2))
    assert np.allclose(y[inside(t)], 120.0 * t[inside(t)])
    t, y = series(chain("dropout", "motor_current", value=0.0), "motor_current", lambda x: 12.0)
    assert np.all(y[inside(t)] == 0.0) and y[0] == 12.0
    t, y = series(chain("saturation", "clamp_force", max=5000.0), "clamp_force", lambda x: 1e5 * x)
    assert y[inside(t)].max() == 5000.0 and y[-1] == pytest.approx(29900.0)


def test_noise_has_its_standard_deviation():
    t, y = series(chain("noise", stop=None, std=0.5), f=lambda x: 0.0)
    sel = t >= 0.1
    assert y[sel].std() == pytest.approx(0.5, rel=0.2) and abs(y[sel].mean()) < 0.15


def test_spikes_at_their_rate_and_amplitude():
    c = SensorChain([spec("spikes", "clamp_force", 0.0, None, amplitude=3000.0, rate=100.0)], 3, 1e-3)
    y = np.array([c.apply("clamp_force", 1000.0, k * 1e-3) for k in range(10000)])
    spikes = y != 1000.0
    assert spikes.sum() == pytest.approx(1000, rel=0.15)  # 100 /s over 10 s
    assert set(np.unique(y[spikes])) == {-2000.0, 4000.0}


# ---------------------------------------------------------------- plant faults: physics

def run_plant(plant, duty: float, t: float, dt: float = 1e-3, fault: PlantFault | None = None, t0: float = 0.0):
    state = plant.state
    for k in range(int(round(t / dt))):
        if fault is not None:
            ch = fault.changes(plant.params, t0 + k * dt)
            if ch:
                plant.set_params(**ch)
        state = plant.step(PlantInput(duty=duty, enable=True), dt)
    return state


def test_set_params_keeps_the_state_and_recomputes_what_derives_from_it():
    p = IepbPlant()
    run_plant(p, 1.0, 0.02)
    before = p.state
    p.set_params(screw_friction=0.4)
    after = p.state
    assert (after.shaft_angle, after.speed, after.current) == (before.shaft_angle, before.speed, before.current)
    assert p.screw.friction == 0.4 and p.params.screw_friction == 0.4
    with pytest.raises(ValueError, match="supply_voltage"):
        p.set_params(supply_voltage=-1.0)


def free_running() -> IepbPlant:
    """An IEPB whose clearance is so wide the motor reaches its no-load speed before any contact."""
    from hil.plant.iepb import IepbParams

    return IepbPlant(IepbParams(gap_angle=1e5))


def test_supply_sag_lowers_the_no_load_speed_in_proportion():
    p = free_running()
    w12 = run_plant(p, 1.0, 0.5).speed
    assert w12 == pytest.approx(p.motor.no_load_speed(12.0), rel=0.01)
    q = free_running()
    run_plant(q, 1.0, 0.5)
    sag = PlantFault(spec("supply_sag", "plant", 0.5, None, voltage=9.0), "iepb")
    w9 = run_plant(q, 1.0, 0.5, fault=sag, t0=0.5).speed  # the sag mid-run, from the 12 V plateau
    assert w9 == pytest.approx(q.motor.no_load_speed(9.0), rel=0.01)
    assert w9 / w12 == pytest.approx(0.75, abs=0.01)  # proportional but for the small Coulomb friction


def test_supply_sag_with_a_ramp_and_its_end():
    f = PlantFault(spec("supply_sag", "plant", 0.1, 0.5, voltage=9.0, ramp=0.2), "iepb")
    p = IepbPlant()
    volts = []
    for k in range(700):
        ch = f.changes(p.params, k * 1e-3)
        if ch:
            p.set_params(**ch)
        volts.append(p.params.supply_voltage)
    assert volts[50] == 12.0 and volts[200] == pytest.approx(10.5, abs=0.02) and volts[400] == 9.0
    assert volts[-1] == 12.0  # the step is over: back to the nominal supply


def stall(plant, duty: float = 0.4, fault: PlantFault | None = None):
    """Drive at a fixed duty until the screw stalls against the clamp (self-locked, current U/R)."""
    state = run_plant(plant, duty, 8.0, fault=fault)
    assert abs(state.speed) < 0.5
    return state


def final_force(plant, duty: float) -> float:
    """Where the stall sits: motor torque at the stall current = screw load + static friction."""
    p = plant.params
    return (p.torque_constant * duty * p.supply_voltage / p.resistance - p.motor_static) / plant.screw.torque_per_newton_fwd


def test_higher_screw_friction_lowers_the_final_force_for_the_same_current():
    p25 = IepbPlant()
    s25 = stall(p25)
    p40 = IepbPlant()
    s40 = stall(p40, fault=PlantFault(spec("screw_friction", "plant", 0.0, None, value=0.4), "iepb"))
    assert p40.params.screw_friction == 0.4
    assert s25.current == pytest.approx(s40.current, rel=1e-3)  # stalled: the same current, U/R
    assert s25.clamp_force == pytest.approx(final_force(p25, 0.4), rel=0.02)
    assert s40.clamp_force == pytest.approx(final_force(p40, 0.4), rel=0.02)
    ratio = p25.screw.torque_per_newton_fwd / p40.screw.torque_per_newton_fwd
    assert s40.clamp_force < s25.clamp_force and s40.clamp_force / s25.clamp_force == pytest.approx(ratio, rel=0.03)


def test_screw_friction_drift_is_linear_and_stays():
    f = PlantFault(spec("screw_friction", "plant", 0.0, 1.0, drift=0.1), "iepb")
    p = IepbPlant()
    mus = []
    for k in range(1500):
        ch = f.changes(p.params, k * 1e-3)
        if ch:
            p.set_params(**ch)
        mus.append(p.params.screw_friction)
    assert mus[500] == pytest.approx(0.30, abs=1e-3) and mus[-1] == pytest.approx(0.35, abs=1e-9)


def test_demagnetisation_raises_the_no_load_speed_and_lowers_the_stall_force():
    p = free_running()
    w = run_plant(p, 1.0, 0.5).speed
    q = free_running()
    wq = run_plant(q, 1.0, 0.5, fault=PlantFault(spec("demagnetisation", "plant", 0.0, None, kt_drop=0.2), "iepb")).speed
    assert q.params.torque_constant == pytest.approx(0.8 * 9.947e-3)
    assert q.params.emf_constant == pytest.approx(0.8 * 9.947e-3)
    assert wq == pytest.approx(q.motor.no_load_speed(12.0), rel=0.01) and wq > w  # less back-EMF per rad/s
    r = IepbPlant()
    weak = stall(r, fault=PlantFault(spec("demagnetisation", "plant", 0.0, None, kt_drop=0.2), "iepb"))
    nominal = stall(IepbPlant())
    assert weak.clamp_force == pytest.approx(final_force(r, 0.4), rel=0.02)
    assert weak.clamp_force < 0.82 * nominal.clamp_force  # 20 % less torque for the same current


def test_gap_change_moves_the_contact_angle():
    p = IepbPlant()
    PlantFault(spec("gap_change", "plant", 0.0, None, delta=10.0), "iepb")
    f = PlantFault(spec("gap_change", "plant", 0.0, None, delta=10.0), "iepb")
    p.set_params(**f.changes(p.params, 0.0))
    assert p.params.gap_angle == 57.0
    state = run_plant(p, 1.0, 0.05)
    assert state.clamp_force == 0.0 or state.shaft_angle > 57.0
    q = FixewbPlant()
    g = PlantFault(spec("gap_change", "plant", 0.0, None, delta=0.2e-3), "fixewb")
    gap0 = q.params.gap_angle
    q.set_params(**g.changes(q.params, 0.0))
    assert q.params.pad_gap == pytest.approx(0.7e-3) and q.params.gap_angle == pytest.approx(gap0 * 0.7 / 0.5)
    assert q._gap == pytest.approx(q.params.gap_angle)


def test_pad_fade_lowers_the_brake_torque_per_newton_and_keeps_the_force():
    q = FixewbPlant()
    run_plant(q, 0.5, 0.3)
    force = q.clamp_force
    tb = q.brake_torque()
    f = PlantFault(spec("pad_fade", "plant", 0.0, None, drop=0.2), "fixewb")
    q.set_params(**f.changes(q.params, 0.0))
    assert q.clamp_force == force  # the clamp-force model keeps its state through the change
    assert q.brake_torque() == pytest.approx(0.8 * tb)
    assert q.params.pad_friction == pytest.approx(0.2)


# ---------------------------------------------------------------- the ECU's reactions

class Drive(Controller):
    """Full duty forward, never done."""

    name = "drive"

    def _reset(self) -> None:
        pass

    def _step(self, meas: Measurement, target: float, dt: float) -> ControlOutput:
        return ControlOutput(duty=1.0)


class Feed:
    def __init__(self, core: EcuCore):
        self.core, self.t = core, 0.0
        self.c = {"sensors": 0, "force": 0, "request": 0}

    def next(self, s: str) -> int:
        v = self.c[s]
        self.c[s] = (v + 1) % 15
        return v

    def request(self, mode: str, target: float = 500.0) -> None:
        self.core.on_request({"target": target}, self.next("request"), True, self.t, mode, "DEFAULT", "MOTOR_ANGLE")

    def cycle(self, angle: float, current: float = 5.0, force: float = 0.0, sensor_crc: bool = True) -> None:
        self.t += 1e-3
        self.core.on_force({"force": force}, self.next("force"), True, self.t)
        self.core.on_sensors({"angle": angle, "current": current}, self.next("sensors"), sensor_crc, self.t)


def ecu(**kw) -> tuple[EcuCore, Feed]:
    core = EcuCore(EcuSection(**{"request_timeout": 100.0, **kw}), lambda name: Drive(), 1e-3)
    f = Feed(core)
    f.request("APPLY")
    return core, f


def test_plausibility_angle_frozen_while_driven():
    core, f = ecu()
    for k in range(100):
        f.cycle(0.5 * k if k < 20 else 10.0)  # the angle sticks at 10 rad while the motor is driven
        if core.state == "FAULT":
            break
    assert core.state == "FAULT" and core.fault == "IMPLAUSIBLE_SENSORS" and core.implausible == "angle"
    assert f.t == pytest.approx(0.020 + 0.050, abs=2e-3)  # a full window after it stuck
    assert core.command.duty == 0.0 and not core.command.enable


def test_plausibility_current_absent_while_driven():
    core, f = ecu()
    for k in range(100):
        f.cycle(0.5 * k, current=0.0)
    assert core.fault == "IMPLAUSIBLE_SENSORS" and core.implausible == "current"


def test_plausibility_force_rising_without_travel():
    core, f = ecu()
    core.on_request({"target": 500.0}, f.next("request"), True, f.t, "HOLD", "DEFAULT", "MOTOR_ANGLE")
    for k in range(100):
        f.cycle(100.0, force=100.0 * k)  # 100 N per ms at a standing angle
    assert core.fault == "IMPLAUSIBLE_SENSORS" and core.implausible == "force"


def test_plausibility_is_quiet_on_a_moving_motor_and_a_standing_held_one():
    core, f = ecu()
    for k in range(300):
        f.cycle(0.5 * k, force=30.0 * max(0.0, 0.5 * k - 47.0))
    assert core.state == "APPLY"
    core.on_request({"target": 500.0}, f.next("request"), True, f.t, "HOLD", "DEFAULT", "MOTOR_ANGLE")
    for _ in range(300):
        f.cycle(150.0, current=0.0, force=3090.0)
    assert core.state == "HOLD"


def test_implausible_sensors_latch_other_faults_clear_on_off():
    core, f = ecu()
    for k in range(100):
        f.cycle(10.0)
    assert core.fault == "IMPLAUSIBLE_SENSORS"
    f.request("OFF")
    f.cycle(10.0)
    f.request("OFF")
    assert core.state == "FAULT"  # latched until a restart
    core, f = ecu(overcurrent=30.0, overcurrent_time=2e-3)
    for k in range(5):
        f.cycle(float(k), current=35.0)
    assert core.fault == "OVERCURRENT"
    f.request("OFF")
    assert core.state == "IDLE"


def test_e2e_threshold_counts_each_stream_on_its_own():
    """Good force frames between corrupt sensor frames do not hide the sensor stream's errors."""
    core, f = ecu(max_e2e_errors=10)
    for k in range(5):
        f.cycle(float(k))
    n = 0
    while core.state != "FAULT" and n < 50:
        f.cycle(5.0 + n, sensor_crc=False)
        n += 1
    assert core.fault == "E2E_ERRORS" and n == 11


# ---------------------------------------------------------------- the fault metrics

def test_fault_metrics_from_a_record():
    codec = CODEC
    rec = RunRecord()
    rec.t0 = 0.0
    c = {"command": 0, "status": 0}

    def add(role, t, vals):
        msg = codec[role].encode(vals, c[role])
        c[role] = (c[role] + 1) % 15
        rec.add(t, msg.arbitration_id, bytes(msg.data), False, codec[role].name, codec.decode(msg))

    for k in range(500):
        t = k * 1e-3
        faulted = t >= 0.323
        if t < 0.3 or faulted:  # no commands between the fault and the ECU's reaction (a dead plant)
            add("command", t, {"duty": 0.0 if faulted else 80.0, "enable": 0 if faulted else 1})
        if k % 10 == 0:
            add("status", t, {"state": 4 if faulted else 1, "fault_code": 1 if faulted else 0})
    m = compute_metrics(rec, [(0.1, "apply", 492.0, "motor_angle")], start=0.0, end=0.5, bitrate=1e6,
                        frame_period=1e-3, faults=[(0.3, None)], plant_cuts=[(0.321, 0.0205), (0.9, 0.02)])
    assert m["fault_reaction_time"] == pytest.approx(0.030, abs=1e-9)  # the first FAULT status, at 0.33 s
    assert m["motor_off_time"] == pytest.approx(0.023, abs=1e-9)
    assert m["safe_state_time"] == pytest.approx(0.030, abs=1e-9)
    assert m["ecu_fault_code"] == 1.0 and m["faults_injected"] == 1.0
    assert m["plant_cut_time"] == pytest.approx(0.0205) and m["plant_duty_cuts"] == 1.0


def test_a_verdict_requires_a_fault_code_by_its_dbc_label(tmp_path):
    p = tmp_path / "p.toml"
    p.write_text(GOOD + '\n[[verdicts]]\nmetric = "ecu_fault_code"\nequals = "SENSOR_TIMEOUT"\n')
    prof = load_profile(p)
    v = prof.verdicts[-1]
    assert (v.equals, v.equals_labels) == ((1.0,), ("SENSOR_TIMEOUT",))
    labels = {"ecu_fault_code": {1: "SENSOR_TIMEOUT", 4: "E2E_ERRORS"}}
    ok, = evaluate((v,), {"ecu_fault_code": 1.0}, labels)
    bad, = evaluate((v,), {"ecu_fault_code": 4.0}, labels)
    none, = evaluate((v,), {"ecu_fault_code": math.nan}, labels)
    assert ok.passed and not bad.passed and not none.passed
    assert bad.value_label == "E2E_ERRORS" and bad.limits_text() == "= SENSOR_TIMEOUT"
    p.write_text(GOOD + '\n[[verdicts]]\nmetric = "ecu_fault_code"\nequals = ["SENSOR_TIMEOUT", "FORCE_TIMEOUT"]\n')
    either = load_profile(p).verdicts[-1]
    assert either.equals == (1.0, 2.0)
    for code, passed in ((1.0, True), (2.0, True), (4.0, False)):
        r, = evaluate((either,), {"ecu_fault_code": code}, labels)
        assert r.passed == passed and r.limits_text() == "= SENSOR_TIMEOUT or FORCE_TIMEOUT"


# ---------------------------------------------------------------- the profile's [[faults]]

GOOD = """
[profile]
name = "t"
duration = "1 s"

[[requests]]
at = "0.1 s"
mode = "apply"
target = "492 rad"

[[verdicts]]
metric = "ecu_faults"
max = 0
"""


def with_fault(tmp_path: Path, fault: str, base: str = GOOD) -> Path:
    p = tmp_path / "p.toml"
    p.write_text(base + "\n[[faults]]\n" + textwrap.dedent(fault))
    return p


def test_faults_load_with_units_windows_and_triggers(tmp_path):
    prof = load_profile(with_fault(tmp_path, """
        kind = "stop"
        target = "sensors"
        when = "apply"
        start = "200 ms"
        duration = "50 ms"
        [[faults]]
        kind = "offset"
        target = "motor_current"
        offset = "30 A"
        start = "0.5 s"
        stop = "0.8 s"
        [[faults]]
        kind = "kill"
        target = "plant"
        start = "0.4 s"
    """))
    a, b, c = prof.faults
    assert (a.kind, a.target, a.start, a.stop, a.when) == ("stop", "sensors", 0.3, 0.35, "apply")
    assert b.params == {"offset": 30.0} and (b.start, b.stop) == (0.5, 0.8) and b.units == {"offset": "A"}
    assert (c.kind, c.stop, c.applied_by) == ("kill", None, "bench")
    ev = b.event()
    assert ev["kind"] == "fault" and ev["fault"] == "offset" and ev["applied_by"] == "plant"


def test_every_kind_has_a_loadable_example(tmp_path):
    examples = {
        "drop": 'target = "force"\nrate = "20 %"', "delay": 'target = "sensors"\ndelay = "3 ms"',
        "duplicate": 'target = "command"', "reorder": 'target = "request"', "stop": 'target = "sensors"',
        "corrupt_byte": 'target = "sensors"\nbyte = 3', "corrupt_crc": 'target = "force"',
        "freeze_counter": 'target = "command"', "flood": 'rate = "1 kHz"', "stuck": 'target = "shaft_angle"',
        "offset": 'target = "clamp_force"\noffset = "1 kN"', "gain": 'target = "motor_current"\ngain = 1.5',
        "noise": 'target = "shaft_angle"\nstd = "0.1 rad"',
        "spikes": 'target = "clamp_force"\namplitude = "2 kN"\nrate = "5 Hz"',
        "dropout": 'target = "motor_current"', "saturation": 'target = "clamp_force"\nmax = "5 kN"',
        "screw_friction": "value = 0.4", "supply_sag": 'voltage = "9 V"\nramp = "50 ms"',
        "demagnetisation": 'kt_drop = "20 %"', "gap_change": 'delta = "5 rad"', "kill": 'target = "ecu"',
        "stall": 'target = "plant"\nduration = "50 ms"',
    }
    assert set(examples) | {"pad_fade"} == set(KINDS)
    for kind, body in examples.items():
        prof = load_profile(with_fault(tmp_path, f'kind = "{kind}"\nstart = "0.3 s"\n{body}\n'))
        assert prof.faults[0].kind == kind
    fix = GOOD.replace('duration = "1 s"', 'duration = "1 s"\nactuator = "fixewb"')
    assert load_profile(with_fault(tmp_path, 'kind = "pad_fade"\nstart = "0 s"\ndrop = "20 %"\n',
                                   fix)).faults[0].params == {"drop": pytest.approx(0.2)}
    flood = load_profile(with_fault(tmp_path, 'kind = "flood"\nstart = "0 s"\nrate = "1 kHz"\n')).faults[0]
    assert flood.params["id"] == 0  # the lowest ID the DBC does not use: the highest priority


@pytest.mark.parametrize(("fault", "key", "expected"), [
    ('kind = "explode"\nstart = "0 s"', "faults[0].kind", "one of drop"),
    ('kind = "stop"\ntarget = "truth"\nstart = "0 s"', "faults[0].target", "one of sensors, force, command, request"),
    ('kind = "stop"\ntarget = "sensors"\nstart = "0 s"\nrate = "5 %"', "faults[0].rate", "unknown key"),
    ('kind = "drop"\ntarget = "sensors"\nstart = "0 s"', "faults[0].rate", "exactly one of rate, burst"),
    ('kind = "drop"\ntarget = "sensors"\nstart = "0 s"\nrate = 0.2', "faults[0].rate", "unit-less value"),
    ('kind = "offset"\ntarget = "shaft_angle"\nstart = "0 s"\noffset = "3 A"', "faults[0].offset", "an angle"),
    ('kind = "stop"\ntarget = "sensors"', "faults[0].start", "missing"),
    ('kind = "stop"\ntarget = "sensors"\nstart = "2 s"', "faults[0].start", "within the run"),
    ('kind = "stop"\ntarget = "sensors"\nstart = "0.5 s"\nstop = "0.4 s"', "faults[0].stop", "stop > start"),
    ('kind = "stop"\ntarget = "sensors"\nstart = "0.5 s"\nstop = "0.6 s"\nduration = "1 ms"', "faults[0].duration",
     "one of them"),
    ('kind = "kill"\ntarget = "plant"\nstart = "0.5 s"\nduration = "1 ms"', "faults[0].duration", "no stop"),
    ('kind = "stall"\ntarget = "ecu"\nstart = "0.5 s"', "faults[0].duration", "a stall ends"),
    ('kind = "pad_fade"\nstart = "0 s"\nmu = 0.2', "faults[0].kind", "fixewb"),
    ('kind = "supply_sag"\nstart = "0 s"\nvoltage = "6 V"', "faults[0].voltage", "at least 9"),
    ('kind = "corrupt_byte"\ntarget = "command"\nstart = "0 s"\nbyte = 4', "faults[0].byte", "0..3"),
    ('kind = "flood"\nstart = "0 s"\nrate = "1 kHz"\nid = 288', "faults[0].id", "an ID the DBC does not use"),
    ('kind = "stop"\ntarget = "sensors"\nstart = "0 s"\nwhen = "release"', "faults[0].when", "no release request"),
])
def test_bad_faults_name_file_line_key_and_expectation(tmp_path, fault, key, expected):
    path = with_fault(tmp_path, fault + "\n")
    with pytest.raises(ProfileError) as ei:
        load_profile(path)
    msg = str(ei.value)
    assert key in msg and expected in msg and str(path) in msg
    assert f"{path}:" in msg  # with its line


def test_faults_take_set_overrides(tmp_path):
    path = with_fault(tmp_path, 'kind = "stop"\ntarget = "sensors"\nstart = "0.3 s"\n')
    assert load_profile(path, ["faults[0].start=0.5"]).faults[0].start == 0.5
    with pytest.raises(ProfileError, match="faults"):
        load_profile(path, ["faults[0].strat=0.5"])


def test_the_bench_refuses_realtime_faults_in_lockstep(tmp_path):
    from hil.bench.runner import BenchRun, RunOptions
    from hil.errors import InputError

    prof = load_profile(with_fault(tmp_path, 'kind = "kill"\ntarget = "plant"\nstart = "0.3 s"\n'))
    with pytest.raises(InputError, match="needs real time"):
        BenchRun(prof, RunOptions(lockstep=True, out_dir=tmp_path))
    prof = load_profile(with_fault(tmp_path, 'kind = "stuck"\ntarget = "shaft_angle"\nstart = "0.3 s"\n'))
    with pytest.raises(InputError, match="plant is external"):
        BenchRun(prof, RunOptions(plant="external", out_dir=tmp_path))


# ---------------------------------------------------------------- profiles are data; paths are confined

def test_profile_and_fault_code_never_evaluate_or_import_what_a_profile_says():
    """No eval/exec/compile/__import__/import_module/getattr-on-a-module (nor pickle, yaml, marshal, importlib)
    in the modules that read profiles: a profile's values select from fixed tables, they never run."""
    builtins_banned = {"eval", "exec", "compile", "__import__", "breakpoint", "input"}
    attrs_banned = {"import_module", "load_module", "exec_module", "system", "popen"}
    for mod in ("hil/profile.py", "hil/sections.py", "hil/overrides.py", "hil/toml_in.py", "hil/faults.py"):
        tree = ast.parse((ROOT / mod).read_text(), mod)
        for node in ast.walk(tree):
            if isinstance(node, ast.Call):
                fn = node.func
                if isinstance(fn, ast.Name):
                    assert fn.id not in builtins_banned, f"{mod}:{node.lineno} calls {fn.id}"
                if isinstance(fn, ast.Attribute):
                    assert fn.attr not in attrs_banned, f"{mod}:{node.lineno} calls .{fn.attr}"
            if isinstance(node, (ast.Import, ast.ImportFrom)):
                names = [a.name for a in node.names] + [getattr(node, "module", "") or ""]
                assert not any(n.split(".")[0] in ("pickle", "yaml", "importlib", "marshal") for n in names), \
                    f"{mod}:{node.lineno} imports {names}"


def test_a_dbc_outside_the_profiles_folder_is_refused_unless_allowed(tmp_path):
    outside = tmp_path / "elsewhere"
    outside.mkdir()
    (outside / "x.dbc").write_text(DEFAULT_DBC.read_text())
    folder = tmp_path / "profiles"
    folder.mkdir()
    p = folder / "p.toml"
    p.write_text(GOOD + '\n[station]\ndbc = "../elsewhere/x.dbc"\n')
    with pytest.raises(ProfileError) as ei:
        load_profile(p)
    assert "station.dbc" in str(ei.value) and "outside the profile's folder" in str(ei.value)
    assert load_profile(p, allow_outside_paths=True).station.dbc == (outside / "x.dbc").resolve()
    p.write_text(GOOD + f'\n[station]\ndbc = "{outside / "x.dbc"}"\n')  # absolute: the same rule
    with pytest.raises(ProfileError, match="outside the profile's folder"):
        load_profile(p)
    os.symlink(outside / "x.dbc", folder / "link.dbc")  # a link out of the folder is outside too
    p.write_text(GOOD + '\n[station]\ndbc = "link.dbc"\n')
    with pytest.raises(ProfileError, match="outside the profile's folder"):
        load_profile(p)
    (folder / "mine.dbc").write_text(DEFAULT_DBC.read_text())
    p.write_text(GOOD + '\n[station]\ndbc = "mine.dbc"\n')
    assert load_profile(p).station.dbc == (folder / "mine.dbc").resolve()


def test_the_benchs_own_dbc_is_always_allowed(tmp_path):
    p = tmp_path / "p.toml"
    p.write_text(GOOD + f'\n[station]\ndbc = "{DEFAULT_DBC}"\n')
    assert load_profile(p).station.dbc == DEFAULT_DBC
    rel = os.path.relpath(DEFAULT_DBC, tmp_path)
    p.write_text(GOOD + f'\n[station]\ndbc = "{rel}"\n')
    assert load_profile(p).station.dbc == DEFAULT_DBC


def test_plausibility_rejects_angle_spikes_and_faults_on_a_run_of_them():
    core, f = ecu()
    for k in range(30):
        f.cycle(0.5 * k + (50.0 if k == 20 else 0.0))  # one spike: rejected, not controlled on
    assert core.state == "APPLY" and core.implausible_samples == 1
    assert core.last_meas.shaft_angle == pytest.approx(14.5)
    for k in range(30, 40):
        f.cycle(500.0)  # a jump that stays: a broken sensor, not motion
        if core.state == "FAULT":
            break
    assert core.fault == "IMPLAUSIBLE_SENSORS" and core.implausible == "spikes"
    assert core.implausible_samples == 1 + 4  # FAULT at the 4th in a row (plausibility_samples = 3)


def test_plausibility_allows_the_steps_of_a_plant_catching_up():
    """After a stall the plant steps several periods per frame (its counter says how many) and a
    backlog reaches the ECU at one instant: a large step that is motion, not a spike."""
    core, f = ecu()
    for k in range(10):
        f.cycle(1.0 * k)
    t = f.t
    for step in range(3):  # three frames at the same ECU time, each 3 periods (5 rad/period: 5000 rad/s)
        c = (f.c["sensors"] + 2) % 15
        f.c["sensors"] = (c + 1) % 15
        core.on_sensors({"angle": 9.0 + 14.0 * (step + 1), "current": 5.0}, c, True, t)
    assert core.implausible_samples == 0 and core.state == "APPLY"
