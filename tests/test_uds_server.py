"""The virtual ECU's UDS server, bus-free: every service, its negative responses, DTCs following the core's faults."""

from __future__ import annotations

import pytest

from ecu_sim.controllers import make_controller
from ecu_sim.core import FAULTS, EcuCore
from ecu_sim.uds import DID_FAULT_COUNTERS, DTC_OF_FAULT, FAILED, UdsServer
from hil.sections import EcuSection
from hil.can.codec import DEFAULT_DBC, load_dbc
from hil.diag.dtc import TEST_FAILED, format_dtc

C1102_29 = DTC_OF_FAULT["TARGET_OUT_OF_RANGE"]


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


@pytest.fixture
def ecu():
    core = EcuCore(EcuSection(), make_controller, 1e-3)
    clock = Clock()
    return core, UdsServer(core, clock=clock, software_version="ecu_sim 9.9"), clock


def ask(server, *request: int) -> bytes | None:
    return server.handle(bytes(request))


def bad_target(core, now=0.0):
    """An APPLY the ECU cannot serve: FAULT TARGET_OUT_OF_RANGE (inputs stay healthy: no stream started)."""
    core.on_request({"target": 1e6}, None, True, now, "APPLY", "DEFAULT", "MOTOR_ANGLE")
    assert (core.state, core.fault) == ("FAULT", "TARGET_OUT_OF_RANGE")


def off(core, now=1.0):
    core.on_request({"target": 0.0}, None, True, now, "OFF", "DEFAULT", "MOTOR_ANGLE")
    assert core.state == "IDLE"


def dtcs(response: bytes) -> dict[int, int]:
    assert response[:3] == bytes([0x59, 0x02, 0x2F])
    body = response[3:]
    return {int.from_bytes(body[i:i + 3], "big"): body[i + 3] for i in range(0, len(body), 4)}


def test_every_fault_code_of_the_dbc_is_a_dtc_of_its_own():
    db = load_dbc(DEFAULT_DBC)
    labels = {str(v) for v in db.get_message_by_name("ECU_Status").get_signal_by_name("FaultCode").choices.values()}
    assert labels == set(FAULTS)
    assert set(DTC_OF_FAULT) == set(FAULTS) - {"NONE"}
    assert len(set(DTC_OF_FAULT.values())) == len(DTC_OF_FAULT)
    assert all(format_dtc(c).startswith("C1") for c in DTC_OF_FAULT.values())  # chassis, manufacturer's codes


def test_no_fault_no_dtc_reported_but_all_are_supported(ecu):
    core, server, _ = ecu
    assert ask(server, 0x19, 0x02, 0xFF) == bytes([0x59, 0x02, 0x2F])
    assert ask(server, 0x19, 0x01, 0xFF) == bytes([0x59, 0x01, 0x2F, 0x01, 0, 0])
    supported = ask(server, 0x19, 0x0A)
    assert supported[:3] == bytes([0x59, 0x0A, 0x2F]) and len(supported) == 3 + 4 * len(DTC_OF_FAULT)
    assert set(supported[6::4]) == {0}


def test_a_fault_entered_is_failed_and_confirmed_and_leaving_it_clears_test_failed(ecu):
    core, server, _ = ecu
    bad_target(core)
    assert dtcs(ask(server, 0x19, 0x02, 0xFF)) == {C1102_29: 0x2F}
    assert ask(server, 0x19, 0x01, 0xFF)[-2:] == b"\x00\x01"
    assert dtcs(ask(server, 0x19, 0x02, 0x08)) == {C1102_29: 0x2F}  # confirmedDTC
    assert dtcs(ask(server, 0x19, 0x02, 0x50)) == {}  # testNotCompleted*: not supported by this ECU
    off(core)
    assert dtcs(ask(server, 0x19, 0x02, 0xFF)) == {C1102_29: FAILED & ~TEST_FAILED}  # 0x2E
    assert dtcs(ask(server, 0x19, 0x02, 0x01)) == {}
    bad_target(core, 2.0)
    off(core, 3.0)
    bad_target(core, 4.0)  # three times, seen at one request: counted three times
    assert ask(server, 0x22, 0xFD, 0x00) == bytes([0x62, 0xFD, 0x00]) + b"".join(
        (3 if f == "TARGET_OUT_OF_RANGE" else 0).to_bytes(2, "big") for f in FAULTS[1:])


def test_clear_all_one_or_none(ecu):
    core, server, _ = ecu
    bad_target(core)
    off(core)
    assert ask(server, 0x14, 0xFF, 0xFF, 0xFF) == b"\x54"
    assert dtcs(ask(server, 0x19, 0x02, 0xFF)) == {}
    bad_target(core, 2.0)
    assert ask(server, 0x14, *C1102_29.to_bytes(3, "big")) == b"\x54"  # one DTC by its code
    # the fault is still active: its test runs again at the next request, and fails again
    assert dtcs(ask(server, 0x19, 0x02, 0xFF)) == {C1102_29: 0x2F}
    assert ask(server, 0x14, 0x12, 0x34, 0x56) == bytes([0x7F, 0x14, 0x31])
    assert ask(server, 0x14, 0xFF, 0xFF) == bytes([0x7F, 0x14, 0x13])
    assert ask(server, 0x14, 0xFF, 0xFF, 0xFF, 0x00) == bytes([0x7F, 0x14, 0x13])


def test_session_control_and_the_s3_timeout(ecu):
    _, server, clock = ecu
    assert ask(server, 0x10, 0x01) == bytes([0x50, 0x01, 0x00, 0x32, 0x01, 0xF4])  # P2 50 ms, P2* 5 s
    assert ask(server, 0x22, 0xF1, 0x86) == bytes([0x62, 0xF1, 0x86, 0x01])
    assert ask(server, 0x10, 0x03)[:2] == bytes([0x50, 0x03])
    clock.t = 4.0
    assert ask(server, 0x22, 0xF1, 0x86)[-1] == 0x03
    clock.t = 9.5  # more than S3 (5 s) since the last request
    assert ask(server, 0x22, 0xF1, 0x86)[-1] == 0x01
    assert ask(server, 0x10, 0x83) is None  # extended, positive response suppressed
    assert ask(server, 0x22, 0xF1, 0x86)[-1] == 0x03
    assert ask(server, 0x10, 0x02) == bytes([0x7F, 0x10, 0x12])  # programming session: not here
    assert ask(server, 0x10, 0x82) == bytes([0x7F, 0x10, 0x12])  # negative answers despite the suppress bit
    assert ask(server, 0x10) == bytes([0x7F, 0x10, 0x13])
    assert ask(server, 0x10, 0x01, 0x00) == bytes([0x7F, 0x10, 0x13])


def test_tester_present(ecu):
    _, server, _ = ecu
    assert ask(server, 0x3E, 0x00) == bytes([0x7E, 0x00])
    assert ask(server, 0x3E, 0x80) is None
    assert ask(server, 0x3E, 0x01) == bytes([0x7F, 0x3E, 0x12])
    assert ask(server, 0x3E) == bytes([0x7F, 0x3E, 0x13])
    assert ask(server, 0x3E, 0x00, 0x00) == bytes([0x7F, 0x3E, 0x13])


def test_read_data_by_identifier(ecu):
    core, server, _ = ecu
    assert ask(server, 0x22, 0xF1, 0x95) == bytes([0x62, 0xF1, 0x95]) + b"ecu_sim 9.9"
    core.rejected = 70000
    assert ask(server, 0x22, 0xFD, 0x01) == bytes([0x62, 0xFD, 0x01]) + (70000).to_bytes(4, "big")
    # several DIDs in one request; an unknown one among known ones is left out
    assert ask(server, 0x22, 0xF1, 0x86, 0x12, 0x34, 0xFD, 0x01) == bytes(
        [0x62, 0xF1, 0x86, 0x01, 0xFD, 0x01]) + (70000).to_bytes(4, "big")
    assert ask(server, 0x22, 0x12, 0x34) == bytes([0x7F, 0x22, 0x31])
    assert ask(server, 0x22, 0xF1) == bytes([0x7F, 0x22, 0x13])
    assert ask(server, 0x22) == bytes([0x7F, 0x22, 0x13])
    assert ask(server, 0x22, 0xF1, 0x95, 0x00) == bytes([0x7F, 0x22, 0x13])
    assert len(ask(server, 0x22, DID_FAULT_COUNTERS >> 8, DID_FAULT_COUNTERS & 0xFF)) == 3 + 2 * (len(FAULTS) - 1)


def test_read_dtc_information_rejects_what_it_does_not_serve(ecu):
    _, server, _ = ecu
    assert ask(server, 0x19, 0x82, 0xFF) == bytes([0x7F, 0x19, 0x12])  # no suppress bit for 0x19 here
    assert ask(server, 0x19, 0x06, 0x51, 0x10, 0x87, 0xFF) == bytes([0x7F, 0x19, 0x12])
    assert ask(server, 0x19) == bytes([0x7F, 0x19, 0x13])
    assert ask(server, 0x19, 0x02) == bytes([0x7F, 0x19, 0x13])
    assert ask(server, 0x19, 0x0A, 0xFF) == bytes([0x7F, 0x19, 0x13])


@pytest.mark.parametrize("sid", [0x11, 0x27, 0x2E, 0x31, 0x85, 0x00])
def test_services_it_does_not_offer(ecu, sid):
    _, server, _ = ecu
    assert ask(server, sid, 0x01) == bytes([0x7F, sid, 0x11])


def test_an_empty_request_gets_no_answer(ecu):
    _, server, _ = ecu
    assert server.handle(b"") is None
