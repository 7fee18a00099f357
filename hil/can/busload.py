"""Bits on the wire of classical CAN frames, for bus-load figures.

`frame_bits()` counts the exact number of bits a data frame occupies, stuff bits
included (stuffing covers SOF through the CRC sequence), plus the 3-bit
interframe space. `worst_case_bits()` is the textbook bound used for planning
from the DBC's cycle times: an 8-byte standard frame is 111..135 bits.
"""

from __future__ import annotations

from cantools.database.can import Database


def _crc15(bits: list[int]) -> int:
    crc = 0
    for b in bits:
        nxt = b ^ ((crc >> 14) & 1)
        crc = (crc << 1) & 0x7FFF
        if nxt:
            crc ^= 0x4599
    return crc


def _int_bits(value: int, width: int) -> list[int]:
    return [(value >> (width - 1 - i)) & 1 for i in range(width)]


def frame_bits(arbitration_id: int, data: bytes, is_extended: bool = False, is_rtr: bool = False) -> int:
    """Exact length on the wire of one classical CAN frame incl. stuff bits and interframe space."""
    dlc = len(data)
    if is_extended:
        head = ([0] + _int_bits(arbitration_id >> 18, 11) + [1, 1] + _int_bits(arbitration_id & 0x3FFFF, 18)
                + [int(is_rtr), 0, 0])
    else:
        head = [0] + _int_bits(arbitration_id, 11) + [int(is_rtr), 0, 0]
    bits = head + _int_bits(dlc, 4)
    if not is_rtr:
        for byte in data:
            bits += _int_bits(byte, 8)
    bits += _int_bits(_crc15(bits), 15)
    stuffed = 0
    run_bit, run_len = bits[0], 1
    i = 1
    while i < len(bits):
        b = bits[i]
        if b == run_bit:
            run_len += 1
            if run_len == 5:
                stuffed += 1
                # the stuff bit is the complement and starts a new run
                run_bit, run_len = 1 - b, 1
        else:
            run_bit, run_len = b, 1
        i += 1
    # CRC delimiter, ACK slot, ACK delimiter, 7-bit EOF, 3-bit interframe space
    return len(bits) + stuffed + 1 + 2 + 7 + 3


def worst_case_bits(dlc: int, is_extended: bool = False) -> int:
    """Upper bound incl. maximal stuffing and the interframe space (standard: 135 bits at 8 bytes)."""
    if is_extended:
        return 67 + 8 * dlc + (54 + 8 * dlc - 1) // 4
    return 47 + 8 * dlc + (34 + 8 * dlc - 1) // 4


def nominal_load(db: Database, bitrate: float, messages: list[str] | None = None) -> float:
    """Worst-case bus load [fraction] of the DBC's periodic messages at their GenMsgCycleTime."""
    total = 0.0
    for m in db.messages:
        if messages is not None and m.name not in messages:
            continue
        if m.cycle_time:
            total += worst_case_bits(m.length, m.is_extended_frame) / (m.cycle_time / 1000.0)
    return total / bitrate
