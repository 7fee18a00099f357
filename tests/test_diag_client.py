"""The UDS client (udsoncan on a fed ISO-TP link) against the virtual ECU's server, in one process over
python-can's `virtual` interface: 11- and 29-bit IDs, padding, CAN FD, multi-frame both ways, no answer;
and `hil diag` on the same bus."""

from __future__ import annotations

import itertools
import threading
import time
from pathlib import Path

import can
import pytest

from ecu_sim.controllers import make_controller
from ecu_sim.core import EcuCore
from ecu_sim.ecu import EcuProcess
from ecu_sim.uds import DTC_OF_FAULT, REQUEST_ID, RESPONSE_ID, UdsServer
from hil import __version__
from hil.sections import EcuSection
from hil.can.codec import FrameCodec
from hil.cli.main import main
from hil.diag.client import DiagClient, DiagTimeout, read_dtc_readout
from hil.diag.transport import BusLink, FedLink, ServerPort
from hil.errors import InputError
from hil.profile import load_profile

PROFILE = Path(__file__).resolve().parents[1] / "bench_profiles" / "iepb_smc_492.toml"


def _sections():
    """The ECU's section and the run's context of the shipped SMC profile."""
    p = load_profile(PROFILE)
    return p.ecu, p.run
_channel = itertools.count()


@pytest.fixture
def channel():
    return f"test-diag-{next(_channel)}"


@pytest.fixture
def buses(channel):
    """(tester's bus, ECU's bus, a third that only listens)."""
    opened = [can.Bus(interface="virtual", channel=channel) for _ in range(3)]
    try:
        yield tuple(opened)
    finally:
        for bus in opened:
            bus.shutdown()


class Ecu:
    """The virtual ECU's frame handling (EcuProcess.handle) fed by a Notifier, as its loop would be."""

    def __init__(self, bus: can.BusABC, **kwargs):
        self.process = EcuProcess(*_sections(), bus, FrameCodec.from_file(), **kwargs)
        self.core = self.process.core
        self.notifier = can.Notifier(bus, [lambda m: self.process.handle(m, time.monotonic())], timeout=0.05)

    def fault(self, code: str, now: float) -> None:
        self.core._enter_fault(code, now)
        self.core.on_request({"target": 0.0}, None, True, now + 0.01, "OFF", "DEFAULT", "MOTOR_ANGLE")

    def stop(self) -> None:
        self.notifier.stop()


@pytest.fixture
def ecu(buses):
    e = Ecu(buses[1])
    try:
        yield e
    finally:
        e.stop()


def drain(bus: can.BusABC) -> list[can.Message]:
    out = []
    while (m := bus.recv(0.0)) is not None:
        out.append(m)
    return out


def test_read_and_clear_the_virtual_ecus_dtcs(buses, ecu):
    tester, _, listener = buses
    for i, code in enumerate(("SENSOR_TIMEOUT", "OVERCURRENT", "TARGET_OUT_OF_RANGE")):
        ecu.fault(code, float(i))
    ecu.core._enter_fault("E2E_ERRORS", 5.0)  # still active
    with DiagClient(BusLink(tester, REQUEST_ID, RESPONSE_ID), timeout=2.0) as client:
        records = {r.code: r.status for r in client.read_dtcs()}
        assert records == {DTC_OF_FAULT["SENSOR_TIMEOUT"]: 0x2E, DTC_OF_FAULT["OVERCURRENT"]: 0x2E,
                           DTC_OF_FAULT["TARGET_OUT_OF_RANGE"]: 0x2E, DTC_OF_FAULT["E2E_ERRORS"]: 0x2F}
        assert client.read_data(0xF195) == f"ecu_sim {__version__}".encode()
        client.clear_dtcs()
        assert [(r.code, r.status) for r in client.read_dtcs()] == [(DTC_OF_FAULT["E2E_ERRORS"], 0x2F)]
    frames = drain(listener)
    assert {m.arbitration_id for m in frames} == {REQUEST_ID, RESPONSE_ID}
    assert all(m.is_extended_id for m in frames)
    assert any(m.data[0] >> 4 == 1 for m in frames)  # 4 DTCs: a first frame, flow control, consecutive frames
    assert ecu.process.unknown == 0


@pytest.mark.parametrize(("request_id", "response_id", "padding", "fd"), [
    (0x7E0, 0x7E8, None, False),        # 11-bit
    (0x7E0, 0x18DAF110, 0xCC, False),   # mixed widths, padded
    (REQUEST_ID, RESPONSE_ID, 0xAA, True),  # 29-bit, CAN FD
])
def test_ids_padding_and_fd(buses, request_id, response_id, padding, fd):
    tester, ecu_bus, listener = buses
    ecu = Ecu(ecu_bus, uds_request_id=request_id, uds_response_id=response_id)
    ecu.process.uds = ServerPort(UdsServer(ecu.core).handle, request_id, response_id, ecu_bus.send,
                                 padding=padding, fd=fd)
    try:
        ecu.fault("OVERCURRENT", 0.0)
        ecu.fault("FORCE_TIMEOUT", 1.0)
        with DiagClient(BusLink(tester, request_id, response_id, padding=padding, fd=fd), timeout=2.0) as client:
            assert len(client.read_dtcs()) == 2
    finally:
        ecu.stop()
    frames = drain(listener)
    assert {(m.arbitration_id, m.is_extended_id) for m in frames} == {(request_id, request_id > 0x7FF),
                                                                       (response_id, response_id > 0x7FF)}
    assert all(m.is_fd == fd for m in frames)
    if padding is not None:
        assert all(len(m.data) == 8 or fd for m in frames)
        assert any(m.data[-1] == padding for m in frames)
    else:
        assert any(len(m.data) < 8 for m in frames)


def test_a_multi_frame_request(buses, ecu):
    tester = buses[0]
    link = BusLink(tester, REQUEST_ID, RESPONSE_ID)
    with DiagClient(link) as client:
        client._client.set_config("data_identifiers", {d: "B" * n for d, n in
                                                       ((0xF186, 1), (0xFD01, 4))} | {0xFD00: "H" * 7})
        response = client._client.read_data_by_identifier([0xF186, 0xFD01, 0xFD00, 0xF186])  # 9 bytes: FF + CF
    assert set(response.service_data.values) == {0xF186, 0xFD01, 0xFD00}


def test_no_answer_is_a_timeout_naming_the_ids_and_the_time(buses):
    tester = buses[0]
    link = BusLink(tester, 0x18DA20F1, 0x18DAF120)
    t0 = time.monotonic()
    with pytest.raises(DiagTimeout, match=r"no UDS response in 0\.3 s .*0x18da20f1.*0x18daf120") as exc:
        with DiagClient(link, timeout=0.3) as client:
            client.read_dtcs()
    assert 0.3 <= time.monotonic() - t0 < 3.0
    assert isinstance(exc.value, TimeoutError) and exc.value.exit_code == 3
    readout = read_dtc_readout(link, timeout=0.2)
    assert readout.records == () and readout.codes == [] and "no UDS response in 0.2 s" in readout.error
    assert readout.as_log()["error"] == readout.error and readout.as_log()["request_id"] == 0x18DA20F1


def test_a_link_fed_by_the_callers_reader_thread(buses, ecu):
    """As in the bench: one thread reads every frame and feeds the link; the link never reads the bus."""
    tester = buses[0]
    link = FedLink(REQUEST_ID, RESPONSE_ID, tester.send)
    ecu.core._enter_fault("OVERCURRENT", 0.0)
    stop, others = threading.Event(), []

    def reader():
        while not stop.is_set():
            msg = tester.recv(0.05)
            if msg is not None and not link.feed(msg):
                others.append(msg)

    thread = threading.Thread(target=reader)
    thread.start()
    try:
        ecu_bus = buses[1]
        ecu_bus.send(can.Message(arbitration_id=0x123, data=b"\x01"))  # some other frame on the bus
        readout = read_dtc_readout(link, timeout=2.0)
    finally:
        stop.set()
        thread.join()
    assert readout.error is None and readout.codes == [DTC_OF_FAULT["OVERCURRENT"]]
    assert readout.as_log()["dtcs"][0]["code_str"] == "C1110-19"
    assert [m.arbitration_id for m in others] == [0x123]
    assert link.feed(can.Message(arbitration_id=RESPONSE_ID, data=b"\x03\x7e\x00")) is True  # closed: dropped


def test_the_ecu_port_sends_nothing_but_answers():
    sent = []
    core = EcuCore(EcuSection(), make_controller, 1e-3)
    port = ServerPort(UdsServer(core).handle, REQUEST_ID, RESPONSE_ID, sent.append)
    for msg in (can.Message(arbitration_id=REQUEST_ID, is_extended_id=False, data=b"\x02\x3e\x00"),  # 11-bit
                can.Message(arbitration_id=RESPONSE_ID, data=b"\x02\x3e\x00"),
                can.Message(arbitration_id=REQUEST_ID, is_remote_frame=True, dlc=3)):
        assert port.feed(msg) is False
    assert sent == [] and not port.busy
    assert port.feed(can.Message(arbitration_id=REQUEST_ID, data=b"\x02\x3e\x80")) is True  # suppressed
    assert sent == []
    port.feed(can.Message(arbitration_id=REQUEST_ID, data=b"\x02\x3e\x00"))
    assert [bytes(m.data) for m in sent] == [b"\x02\x7e\x00"] and sent[0].arbitration_id == RESPONSE_ID


def test_the_ecu_port_keeps_the_testers_stmin():
    """Consecutive frames wait for the STmin the tester's flow control asks (10 ms), sent by poll()."""
    sent: list[tuple[float, can.Message]] = []
    core = EcuCore(EcuSection(), make_controller, 1e-3)
    port = ServerPort(UdsServer(core).handle, REQUEST_ID, RESPONSE_ID, lambda m: sent.append((time.monotonic(), m)))
    port.feed(can.Message(arbitration_id=REQUEST_ID, data=b"\x02\x19\x0a"))  # 3 + 7 x 4 bytes: FF + 4 CF
    assert [m.data[0] >> 4 for _, m in sent] == [1] and port.busy
    port.feed(can.Message(arbitration_id=REQUEST_ID, data=b"\x30\x00\x0a"))  # CTS, no block limit, STmin 10 ms
    deadline = time.monotonic() + 5.0
    while port.busy and time.monotonic() < deadline:
        port.poll()
    cfs = [t for t, m in sent if m.data[0] >> 4 == 2]
    assert len(cfs) == 4 and not port.busy
    assert all(b - a >= 0.009 for a, b in zip(cfs, cfs[1:]))


# ---------------------------------------------------------------- hil diag

def test_hil_diag_dtcs_and_clear(channel, buses, ecu, capsys):
    ecu.fault("REQUEST_TIMEOUT", 0.0)
    args = ["diag", "-i", "virtual", "-c", channel, "--request-id", "0x18DA10F1", "--response-id", "0x18DAF110"]
    assert main([*args[:1], "dtcs", *args[1:]]) == 0
    out = capsys.readouterr().out
    assert "C1102-87" in out and "0x510287" in out and "0x2E" in out and "confirmedDTC" in out
    assert main([*args[:1], "clear", *args[1:]]) == 0
    assert "DTCs cleared" in capsys.readouterr().out
    assert main([*args[:1], "dtcs", *args[1:]]) == 0
    assert "C1102-87" not in capsys.readouterr().out


def test_hil_diag_with_nobody_answering_exits_3_naming_ids_and_timeout(channel, capsys):
    code = main(["diag", "dtcs", "-i", "virtual", "-c", channel, "--request-id", "0x7E0", "--response-id", "0x7E8",
                 "--timeout", "0.3"])
    err = capsys.readouterr().err
    assert code == 3
    assert "no UDS response in 0.3 s" in err and "0x7e0" in err and "0x7e8" in err


@pytest.mark.parametrize("bad", [["--padding", "300"], ["--padding", "x"], ["--timeout", "0"], ["--timeout", "inf"],
                                 ["--request-id", "0x20000000"], ["--response-id", "7E8"]])
def test_hil_diag_bad_flags_exit_2(channel, bad, capsys):
    args = {"--request-id": "0x7E0", "--response-id": "0x7E8", "-i": "virtual", "-c": channel}
    args.update(dict(zip(bad[::2], bad[1::2])))
    with pytest.raises(SystemExit) as exc:
        main(["diag", "dtcs", *itertools.chain.from_iterable(args.items())])
    assert exc.value.code == 2
    assert bad[0] in capsys.readouterr().err


def test_bad_ids_and_padding_in_the_api():
    with pytest.raises(InputError, match="request_id"):
        FedLink(-1, 0x7E8, print)
    with pytest.raises(InputError, match="padding"):
        FedLink(0x7E0, 0x7E8, print, padding=256)
    with pytest.raises(InputError, match="timeout"):
        DiagClient(FedLink(0x7E0, 0x7E8, print), timeout=0)


class _Stop:
    set = False

    def check_parent(self) -> bool:
        return self.set


def test_the_ecu_answers_in_its_lockstep_loop_too(buses):
    """The lockstep loop hands every frame to handle(): a request is answered between ticks."""
    tester, ecu_bus, _ = buses
    ecu = EcuProcess(*_sections(), ecu_bus, FrameCodec.from_file(), lockstep=True)
    ecu.core._enter_fault("SENSOR_TIMEOUT", 0.0)
    stop = _Stop()
    loop = threading.Thread(target=ecu.run, args=(stop,))
    loop.start()
    try:
        with DiagClient(BusLink(tester, REQUEST_ID, RESPONSE_ID), timeout=2.0) as client:
            assert [r.code_str for r in client.read_dtcs()] == ["C1100-87"]
    finally:
        stop.set = True
        loop.join(5.0)
    assert not loop.is_alive() and ecu.unknown == 0


def test_an_ecu_without_a_bus_takes_a_request_and_answers_nobody():
    """ecu_sim.replay_check re-runs the ECU on a log with no bus: a logged UDS request must not break it."""
    ecu = EcuProcess(*_sections(), None, FrameCodec.from_file())  # type: ignore[arg-type]
    ecu.handle(can.Message(arbitration_id=REQUEST_ID, data=b"\x02\x3e\x00"), 0.0)
    assert ecu.unknown == 0 and not ecu.uds.busy
