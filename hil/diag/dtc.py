"""DTC codes and status bytes (ISO 14229-1, SAE J2012) as plain data that a log and a verdict can hold.

A DTC is 3 bytes: the 2-byte SAE code and a failure type byte. Written out it is either
6 hex digits ("C11100" = 0xC11100, as a TOML integer would write it) or the SAE letter
form: P/C/B/U, a digit 0-3, 3 hex digits, then the failure type's 2 hex digits, with an
optional dash ("C1110-00" = 0x511000). The two forms never read the same text two ways:
6 characters are hex, 7 (8 with the dash) are the letter form.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

from hil.errors import InputError

#: ISO 14229-1 DTC status bits, bit 0 first
STATUS_BITS = ("testFailed", "testFailedThisOperationCycle", "pendingDTC", "confirmedDTC",
               "testNotCompletedSinceLastClear", "testFailedSinceLastClear",
               "testNotCompletedThisOperationCycle", "warningIndicatorRequested")
TEST_FAILED = 0x01
TEST_FAILED_THIS_OPERATION_CYCLE = 0x02
PENDING_DTC = 0x04
CONFIRMED_DTC = 0x08
TEST_FAILED_SINCE_LAST_CLEAR = 0x20

MAX_DTC = 0xFFFFFF
_LETTERS = "PCBU"
_SAE = re.compile(r"([PCBU])([0-3])([0-9A-F]{3})-?([0-9A-F]{2})")
_HEX = re.compile(r"(?:0X)?([0-9A-F]{6})")
_EXPECTED = ('a DTC: an integer 0..0xFFFFFF, 6 hex digits ("C11100" = 0xC11100) or the SAE letter form '
             '("C1110-00": P/C/B/U, 0-3, 3 hex digits, failure type byte)')


def parse_dtc(value: Any, *, file: str | None = None, key: str | None = None) -> int:
    """The 3-byte DTC that `value` names (int, TOML hex or a string as in the module doc)."""
    if isinstance(value, int) and not isinstance(value, bool):
        if 0 <= value <= MAX_DTC:
            return value
        raise InputError(f"DTC {value:#x} does not fit in 3 bytes", file=file, key=key, expected=_EXPECTED)
    if isinstance(value, str):
        text = value.strip().upper()
        if m := _HEX.fullmatch(text):
            return int(m.group(1), 16)
        if m := _SAE.fullmatch(text):
            letter, first, rest, failure = m.groups()
            return (_LETTERS.index(letter) << 22) | (int(first) << 20) | (int(rest, 16) << 8) | int(failure, 16)
    raise InputError(f"bad DTC {value!r}", file=file, key=key, expected=_EXPECTED)


def parse_dtcs(value: Any, *, file: str | None = None, key: str | None = None) -> tuple[int, ...]:
    """One DTC or a list of them (a verdict's `includes`/`excludes`)."""
    items = value if isinstance(value, (list, tuple)) else [value]
    return tuple(parse_dtc(v, file=file, key=key) for v in items)


def format_dtc(code: int) -> str:
    """The SAE letter form, "C1110-00" (as udsoncan's Dtc.id_iso writes it)."""
    if not 0 <= code <= MAX_DTC:
        raise ValueError(f"DTC {code:#x} does not fit in 3 bytes")
    return f"{_LETTERS[code >> 22]}{(code >> 20) & 3}{(code >> 8) & 0xFFF:03X}-{code & 0xFF:02X}"


def decode_status(status: int) -> dict[str, bool]:
    """The status byte as its 8 named bits."""
    if not 0 <= status <= 0xFF:
        raise ValueError(f"DTC status {status!r} is not a byte")
    return {name: bool(status >> i & 1) for i, name in enumerate(STATUS_BITS)}


@dataclass(frozen=True)
class DtcRecord:
    """One DTC as an ECU reported it: code and status byte."""

    code: int
    status: int

    @property
    def code_str(self) -> str:
        return format_dtc(self.code)

    @property
    def failed_or_confirmed(self) -> bool:
        return bool(self.status & (TEST_FAILED | CONFIRMED_DTC))

    def as_dict(self) -> dict[str, Any]:
        """Ready to log: code (int), code string, status byte, decoded bits."""
        return {"code": self.code, "code_str": self.code_str, "status": self.status,
                "status_bits": decode_status(self.status)}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> DtcRecord:
        return cls(int(d["code"]), int(d["status"]))


def confirmed_or_failed(records: Iterable[DtcRecord]) -> list[int]:
    """The codes with testFailed or confirmedDTC set: the `dtcs` metric."""
    return [r.code for r in records if r.failed_or_confirmed]


__all__ = ["STATUS_BITS", "TEST_FAILED", "TEST_FAILED_THIS_OPERATION_CYCLE", "PENDING_DTC", "CONFIRMED_DTC",
           "TEST_FAILED_SINCE_LAST_CLEAR", "MAX_DTC", "DtcRecord", "parse_dtc", "parse_dtcs", "format_dtc",
           "decode_status", "confirmed_or_failed"]
