"""End-to-end protection of safety-relevant frames: alive counter + CRC-8 (SAE J1850).

As AUTOSAR E2E profile 1 does: the CRC covers the message's 16-bit data ID (low
byte, then high byte) followed by every payload byte except the CRC byte itself,
with CRC-8/SAE-J1850 (poly 0x1D, init 0xFF, xor-out 0xFF; check("123456789") = 0x4B).
The alive counter runs 0..14 and wraps (15 is reserved, as in profile 1).

A CAN FD frame (up to 64 bytes) is protected the same way, unchanged: the CRC covers the
data ID and then every byte of the frame as long as its DBC message is (bytes after the
last signal included), in byte order, all but the CRC byte, which may lie anywhere in the
frame (an 8-bit signal on one byte, Intel or Motorola). Profile 1 was written for short
frames; over 64 bytes an 8-bit CRC still catches every single-bit error and every burst of
up to 8 bits, but fewer errors of several scattered bits than over 8 bytes.

`E2EReceiver` is the receiving side's checker: it classifies each frame as OK,
REPEATED (same counter again), WRONG_SEQUENCE (a jump beyond `max_delta`, i.e. a
stale or replayed frame) or CRC_ERROR, counts each, and says whether the stream
has timed out. It takes times as arguments; it never reads the clock.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

COUNTER_MODULO = 15  # counter values 0..14


def _make_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


#: CRC-8/SAE-J1850 lookup table (poly 0x1D), shared with the compiled codec's inline CRC
CRC8_TABLE = _make_table()


def crc8_j1850(data: bytes | bytearray, crc: int = 0xFF) -> int:
    """CRC-8/SAE-J1850 of data (init 0xFF, xor-out 0xFF)."""
    table = CRC8_TABLE
    for b in data:
        crc = table[crc ^ b]
    return crc ^ 0xFF


def e2e_crc(data_id: int, payload: bytes | bytearray, crc_byte: int = 0) -> int:
    """CRC of a frame: data ID (low, high) then the payload without its CRC byte."""
    table = CRC8_TABLE
    crc = 0xFF
    crc = table[crc ^ (data_id & 0xFF)]
    crc = table[crc ^ ((data_id >> 8) & 0xFF)]
    for i, b in enumerate(payload):
        if i != crc_byte:
            crc = table[crc ^ b]
    return crc ^ 0xFF


class E2EStatus(enum.Enum):
    OK = "ok"
    OK_SOME_LOST = "ok_some_lost"  # valid, but 1..max_delta-1 frames were missed in between
    REPEATED = "repeated"
    WRONG_SEQUENCE = "wrong_sequence"
    CRC_ERROR = "crc_error"

    @property
    def accepted(self) -> bool:
        return self in (E2EStatus.OK, E2EStatus.OK_SOME_LOST)


@dataclass
class E2ECounters:
    ok: int = 0
    lost: int = 0
    repeated: int = 0
    wrong_sequence: int = 0
    crc_error: int = 0

    @property
    def rejected(self) -> int:
        return self.repeated + self.wrong_sequence + self.crc_error


@dataclass
class E2EReceiver:
    """Checks one received stream (one message).

    max_delta: the largest counter step still accepted (1 = no frame may be lost).
    timeout: seconds without an accepted frame after which `timed_out()` is True.
    """

    message: str
    timeout: float
    max_delta: int = 3
    counters: E2ECounters = field(default_factory=E2ECounters)
    last_counter: int | None = None
    last_ok_time: float | None = None
    #: frames needed in a row after a sequence error before the stream is trusted again
    resync: bool = True

    def check(self, counter: int, crc_ok: bool, now: float) -> E2EStatus:
        if not crc_ok:
            self.counters.crc_error += 1
            return E2EStatus.CRC_ERROR
        status: E2EStatus
        if self.last_counter is None:
            status = E2EStatus.OK
        else:
            delta = (counter - self.last_counter) % COUNTER_MODULO
            if delta == 0:
                self.counters.repeated += 1
                return E2EStatus.REPEATED
            if delta == 1:
                status = E2EStatus.OK
            elif delta <= self.max_delta:
                self.counters.lost += delta - 1
                status = E2EStatus.OK_SOME_LOST
            else:
                # A jump beyond max_delta: a stale/replayed frame or a long gap.
                # Re-synchronise on it, but do not accept it.
                self.counters.wrong_sequence += 1
                self.last_counter = counter
                return E2EStatus.WRONG_SEQUENCE
        self.counters.ok += 1
        self.last_counter = counter
        self.last_ok_time = now
        return status

    def timed_out(self, now: float, started: float) -> bool:
        """No accepted frame for longer than `timeout` (counting from `started` before the first)."""
        ref = self.last_ok_time if self.last_ok_time is not None else started
        return now - ref > self.timeout


class AliveCounter:
    """The sending side's counter: 0..14, +1 per frame."""

    __slots__ = ("value",)

    def __init__(self, start: int = 0) -> None:
        self.value = start % COUNTER_MODULO

    def next(self) -> int:
        v = self.value
        self.value = (v + 1) % COUNTER_MODULO
        return v

    def skip(self, n: int) -> None:
        """Advance without sending: the receiver sees n lost frames."""
        if n > 0:
            self.value = (self.value + n) % COUNTER_MODULO
