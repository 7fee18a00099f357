"""The virtual ECU's UDS server (ISO 14229-1), bus-free: request bytes in, response bytes out.

Services: 0x10 DiagnosticSessionControl (default 0x01, extended 0x03; back to default after
S3 = 5 s without a request), 0x3E TesterPresent (0x00, with the suppress-positive-response
bit), 0x19 ReadDTCInformation (0x01 number by status mask, 0x02 by status mask, 0x0A
supported DTCs), 0x14 ClearDiagnosticInformation (0xFFFFFF or one DTC), 0x22
ReadDataByIdentifier (DIDs below). Negative responses: 0x11 service not supported, 0x12
sub-function not supported, 0x13 wrong length, 0x31 request out of range.

Each FaultCode of the ECU (the DBC's ECU_Status FaultCode labels) is a DTC (`DTC_OF_FAULT`,
docs/diagnostics.md). Its status follows the core's faults: entering the fault sets
testFailed, testFailedThisOperationCycle, pendingDTC, confirmedDTC and
testFailedSinceLastClear (the ECU's monitors debounce already: a fault is confirmed when
it is entered); leaving it clears testFailed. A clear sets every status to 0; a fault still
active fails its test again at the next request. The operation cycle is the process's life.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from ecu_sim.core import FAULTS
from hil import __version__
from hil.diag.dtc import (
    CONFIRMED_DTC,
    PENDING_DTC,
    TEST_FAILED,
    TEST_FAILED_SINCE_LAST_CLEAR,
    TEST_FAILED_THIS_OPERATION_CYCLE,
    parse_dtc,
)

REQUEST_ID = 0x18DA10F1  # tester 0xF1 -> ECU 0x10, ISO 15765-4 29-bit normal fixed layout
RESPONSE_ID = 0x18DAF110
#: the DTC of each FaultCode: C11xx (chassis, manufacturer), failure types as SAE J2012-DA names them
DTC_OF_FAULT = {fault: parse_dtc(text) for fault, text in {
    "SENSOR_TIMEOUT": "C1100-87",       # PLANT_Sensors: missing message
    "FORCE_TIMEOUT": "C1101-87",        # PLANT_ClampForce: missing message
    "REQUEST_TIMEOUT": "C1102-87",      # BENCH_BrakeRequest: missing message
    "TARGET_OUT_OF_RANGE": "C1102-29",  # BENCH_BrakeRequest: signal invalid
    "E2E_ERRORS": "C1103-81",           # an input stream: invalid serial data received
    "OVERCURRENT": "C1110-19",          # motor circuit: current above threshold
    "IMPLAUSIBLE_SENSORS": "C1111-64",  # angle/current/force: signal plausibility failure
}.items()}
FAILED = (TEST_FAILED | TEST_FAILED_THIS_OPERATION_CYCLE | PENDING_DTC | CONFIRMED_DTC
          | TEST_FAILED_SINCE_LAST_CLEAR)
AVAILABILITY = FAILED  # the status bits this ECU supports (0x2F)
DID_SESSION = 0xF186           # activeDiagnosticSessionDataIdentifier: 1 byte
DID_SOFTWARE_VERSION = 0xF195  # systemSupplierECUSoftwareVersionNumber: ASCII
DID_FAULT_COUNTERS = 0xFD00    # times each FaultCode was entered: uint16 BE each, in FAULTS order (NONE left out)
DID_REJECTED_FRAMES = 0xFD01   # input frames rejected by E2E/plausibility checks: uint32 BE
DEFAULT_SESSION, EXTENDED_SESSION = 0x01, 0x03
S3_SERVER = 5.0  # s
P2_MS, P2_STAR_10MS = 50, 500  # told in the session response: 50 ms, 5 s
SPRMIB = 0x80  # suppressPosRspMsgIndicationBit


class NegativeResponse(Exception):
    def __init__(self, code: int):
        super().__init__(f"NRC {code:#04x}")
        self.code = code


def _length(request: bytes, n: int) -> None:
    if len(request) != n:
        raise NegativeResponse(0x13)


class UdsServer:
    """UDS for one EcuCore (read: transitions, state, fault, rejected); `handle` answers one request."""

    def __init__(self, core: Any, clock: Callable[[], float] = time.monotonic,
                 software_version: str = f"ecu_sim {__version__}"):
        self.core = core
        self.clock = clock
        self.software_version = software_version
        self.status = {code: 0 for code in sorted(DTC_OF_FAULT.values())}
        self.fault_counts = {fault: 0 for fault in FAULTS[1:]}
        self.session = DEFAULT_SESSION
        self._last_request: float | None = None
        self._seen = 0  # core.transitions taken so far
        self._active: str | None = None
        self._services = {0x10: self._session_control, 0x3E: self._tester_present, 0x19: self._read_dtc_info,
                          0x14: self._clear, 0x22: self._read_data}

    def handle(self, request: bytes, now: float | None = None) -> bytes | None:
        """The response to one request (None: no response, as with the suppress bit)."""
        if not request:
            return None
        now = self.clock() if now is None else now
        if self._last_request is not None and now - self._last_request > S3_SERVER:
            self.session = DEFAULT_SESSION
        self._last_request = now
        self.follow_faults()
        service = self._services.get(request[0])
        try:
            if service is None:
                raise NegativeResponse(0x11)
            return service(bytes(request))
        except NegativeResponse as nrc:
            return bytes([0x7F, request[0], nrc.code])

    # ------------------------------------------------------------ DTC status
    def follow_faults(self) -> None:
        """Take the core's transitions since the last call into the DTC statuses."""
        transitions = self.core.transitions
        for _, state, fault in transitions[self._seen:]:
            if self._active is not None and (state != "FAULT" or fault != self._active):
                self.status[DTC_OF_FAULT[self._active]] &= ~TEST_FAILED & 0xFF
                self._active = None
            if state == "FAULT" and fault in DTC_OF_FAULT:
                self._active = fault
                self.fault_counts[fault] += 1
                self.status[DTC_OF_FAULT[fault]] |= FAILED
        self._seen = len(transitions)
        if self._active is not None:  # also after a clear: the test runs again, and fails again
            self.status[DTC_OF_FAULT[self._active]] |= FAILED

    def _reported(self, mask: int) -> list[tuple[int, int]]:
        return [(code, st) for code, st in self.status.items() if st & mask & AVAILABILITY]

    # ------------------------------------------------------------ services
    def _session_control(self, req: bytes) -> bytes | None:
        sub = self._subfunction(req, (DEFAULT_SESSION, EXTENDED_SESSION))
        _length(req, 2)
        self.session = sub
        if req[1] & SPRMIB:
            return None
        return bytes([0x50, sub]) + P2_MS.to_bytes(2, "big") + P2_STAR_10MS.to_bytes(2, "big")

    def _tester_present(self, req: bytes) -> bytes | None:
        self._subfunction(req, (0x00,))
        _length(req, 2)
        return None if req[1] & SPRMIB else b"\x7e\x00"

    @staticmethod
    def _subfunction(req: bytes, supported: tuple[int, ...], suppress: bool = True) -> int:
        if len(req) < 2:
            raise NegativeResponse(0x13)
        sub = req[1] & ~SPRMIB if suppress else req[1]
        if sub not in supported:
            raise NegativeResponse(0x12)
        return sub

    def _read_dtc_info(self, req: bytes) -> bytes:
        sub = self._subfunction(req, (0x01, 0x02, 0x0A), suppress=False)
        if sub == 0x0A:  # reportSupportedDTC: every DTC, whatever its status
            _length(req, 2)
            records = list(self.status.items())
        else:
            _length(req, 3)
            records = self._reported(req[2])
        if sub == 0x01:  # format 0x01: ISO 14229-1 DTC format
            return bytes([0x59, 0x01, AVAILABILITY, 0x01]) + len(records).to_bytes(2, "big")
        body = b"".join(code.to_bytes(3, "big") + bytes([st]) for code, st in records)
        return bytes([0x59, sub, AVAILABILITY]) + body

    def _clear(self, req: bytes) -> bytes:
        _length(req, 4)
        group = int.from_bytes(req[1:4], "big")
        if group == 0xFFFFFF:
            codes = list(self.status)
        elif group in self.status:
            codes = [group]
        else:
            raise NegativeResponse(0x31)
        for code in codes:
            self.status[code] = 0
        return b"\x54"

    def _read_data(self, req: bytes) -> bytes:
        if len(req) < 3 or len(req) % 2 == 0:
            raise NegativeResponse(0x13)
        out = bytearray(b"\x62")
        for i in range(1, len(req), 2):
            did = int.from_bytes(req[i:i + 2], "big")
            data = self._did(did)
            if data is not None:
                out += req[i:i + 2] + data
        if len(out) == 1:  # none of the DIDs is supported
            raise NegativeResponse(0x31)
        return bytes(out)

    def _did(self, did: int) -> bytes | None:
        if did == DID_SESSION:
            return bytes([self.session])
        if did == DID_SOFTWARE_VERSION:
            return self.software_version.encode("ascii")
        if did == DID_FAULT_COUNTERS:
            return b"".join(min(n, 0xFFFF).to_bytes(2, "big") for n in self.fault_counts.values())
        if did == DID_REJECTED_FRAMES:
            return min(int(self.core.rejected), 0xFFFFFFFF).to_bytes(4, "big")
        return None


__all__ = ["UdsServer", "NegativeResponse", "DTC_OF_FAULT", "REQUEST_ID", "RESPONSE_ID", "AVAILABILITY", "FAILED",
           "DID_SESSION", "DID_SOFTWARE_VERSION", "DID_FAULT_COUNTERS", "DID_REJECTED_FRAMES"]
