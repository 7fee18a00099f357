"""The plant and ECU process loops' frame handling, driven in-process over python-can's
`virtual` bus (a real python-can bus; no sockets, no child processes): E2E rejection,
the plant's command timeout and the ECU's answer to each sensor frame."""

from __future__ import annotations

import itertools
import time
from pathlib import Path

import can
import pytest

from ecu_sim.ecu import EcuProcess
from hil.can.codec import FrameCodec
from hil.plant.process import SAFE_INPUT, PlantProcess
from hil.profile import load_profile

PROFILE = Path(__file__).resolve().parents[1] / "bench_profiles" / "iepb_smc_492.toml"
_channel = itertools.count()


@pytest.fixture
def buses():
    ch = f"test-proc-{next(_channel)}"
    a = can.Bus(interface="virtual", channel=ch)
    b = can.Bus(interface="virtual", channel=ch)
    try:
        yield a, b
    finally:
        a.shutdown()
        b.shutdown()


def drain(bus):
    out = []
    while (m := bus.recv(0.0)) is not None:
        out.append(m)
    return out


def test_plant_takes_valid_commands_rejects_stale_and_corrupt_and_times_out(buses):
    plant_bus, ecu_bus = buses
    profile = load_profile(PROFILE)
    codec = FrameCodec.from_file()
    proc = PlantProcess(profile.plant, profile.run, plant_bus, codec)
    cmd = codec["command"]
    ecu_bus.send(cmd.encode({"duty": 50.0, "enable": 1}, 0))
    proc._poll(0.1)
    assert proc.u.duty == pytest.approx(0.5) and proc.u.enable
    ecu_bus.send(cmd.encode({"duty": -80.0, "enable": 1}, 0))  # repeated counter: stale
    proc._poll(0.1)
    assert proc.u.duty == pytest.approx(0.5) and proc.rejected == 1
    bad = cmd.encode({"duty": -80.0, "enable": 1}, 1)
    bad.data[2] ^= 0xFF  # corrupt the duty byte: CRC no longer matches
    ecu_bus.send(bad)
    proc._poll(0.1)
    assert proc.u.duty == pytest.approx(0.5) and proc.rejected == 2
    # a fresh command is applied, and the sensor frames of the cycle go out force first
    proc.step(1, time.perf_counter())
    frames = drain(ecu_bus)
    assert [codec.lookup(m).role for m in frames] == ["force", "sensors"]
    assert codec["sensors"].decode(frames[1]).crc_ok
    # no command for longer than command_timeout: the plant's safe state (duty 0, bridge off)
    later = proc.last_cmd + profile.plant.command_timeout + 1e-3
    proc.step(1, later)
    assert proc._timed_out and proc.timeouts == 1
    assert proc.plant.state.current == 0.0  # bridge open: no drive current
    v = proc.plant.state.speed
    for _ in range(20):
        proc.step(1, later)
    assert proc.plant.state.speed < v  # friction brings the unpowered motor down
    assert SAFE_INPUT.duty == 0.0 and not SAFE_INPUT.enable


def test_ecu_answers_each_accepted_sensor_frame_with_one_command(buses):
    ecu_bus, plant_bus = buses
    profile = load_profile(PROFILE)
    codec = FrameCodec.from_file()
    ecu = EcuProcess(profile.ecu, profile.run, ecu_bus, codec)
    req = codec["request"].encode({"mode": 1, "target": 492.0, "target_type": 0, "controller": 1}, 0)
    ecu.handle(req, 0.0)
    assert ecu.core.state == "APPLY" and ecu.core.controller_name == "SMC"
    force = codec["force"].encode({"force": 0.0}, 0)
    sens = codec["sensors"].encode({"angle": 10.0, "current": 2.0}, 0)
    ecu.handle(force, 0.001)
    ecu.handle(sens, 0.001)
    ecu.handle(sens, 0.002)  # the same frame again: rejected
    assert ecu.core.control(0.002) is not None
    ecu.send_command(0.002)
    assert ecu.core.control(0.002) is None  # nothing new since: no second step
    frames = drain(plant_bus)
    assert len(frames) == 1
    d = codec["command"].decode(frames[0])
    assert d.crc_ok and d.values["duty"] > 0 and d.values["enable"] == 1
    assert ecu.core.rejected == 1
    ecu.send_status()
    status = [codec.decode(m) for m in drain(plant_bus)]
    st = next(x for x in status if x.role == "status")
    assert st.values["state"] == 1 and st.values["rejected"] == 1 and st.values["active_controller"] == 1
