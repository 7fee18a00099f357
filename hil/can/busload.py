"""Bits on the wire of classical CAN and CAN FD frames, for bus-load figures.

`frame_bits()` counts the exact number of bits a classical data frame occupies, stuff bits
included (stuffing covers SOF through the CRC sequence), plus the 3-bit
interframe space. `worst_case_bits()` is the textbook bound used for planning
from the DBC's cycle times: an 8-byte standard frame is 111..135 bits.

A CAN FD frame (ISO 11898-1:2015) has two parts: `fd_frame_bits()` gives the bits at the
nominal (arbitration) bit rate and those of the data phase, which runs at the data bit rate
when the frame is bit-rate switched (BRS) — ESI, DLC, data and CRC field; the rest (SOF
through BRS, CRC delimiter, ACK, EOF, interframe space) at the nominal rate. Dynamic stuff
bits cover SOF through the data; the CRC field (stuff count and CRC-17 up to 16 data bytes,
CRC-21 above) has fixed stuff bits instead, one before it and one after every 4 bits; a
dynamic stuff bit due right after the data is that first fixed one. `wire_bits()` turns a
frame into nominal bit times (its data phase scaled by nominal / data bit rate), the unit
the bus-load figures add up.
"""

from __future__ import annotations

import re

import can
from cantools.database.can import Database

from hil.can.codec import frame_format


def _int_bits(value: int, width: int) -> list[int]:
    return [(value >> (width - 1 - i)) & 1 for i in range(width)]


def _crc15_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte << 7
        for _ in range(8):
            crc = ((crc << 1) ^ 0x4599) if crc & 0x4000 else crc << 1
            crc &= 0x7FFF
        table.append(crc)
    return tuple(table)


_CRC15 = _crc15_table()


def _crc15_of(value: int, nbits: int) -> int:
    """CAN's CRC-15 of the `nbits` bits of `value`, a byte at a time: with the register starting at 0,
    leading zeros change nothing, so the bits are read left-padded to whole bytes."""
    crc = 0
    for byte in value.to_bytes((nbits + 7) // 8, "big"):
        crc = ((crc << 8) & 0x7FFF) ^ _CRC15[((crc >> 7) ^ byte) & 0xFF]
    return crc


_LONG_RUNS = re.compile("0{4,}|1{4,}")


def _stuff_count(bits: str) -> int:
    """Stuff bits of a classical frame: one after every 5 equal bits, the complement, which then counts as
    the first bit of the run right after (whose value it has). Only runs of 4 or more can take one."""
    stuffed, carry_at = 0, -1
    for m in _LONG_RUNS.finditer(bits):
        start, end = m.span()
        n = end - start + (start == carry_at)
        k = n // 5
        stuffed += k
        carry_at = end if k and n % 5 == 0 else -1
    return stuffed


def frame_bits(arbitration_id: int, data: bytes, is_extended: bool = False, is_rtr: bool = False) -> int:
    """Exact length on the wire of one classical CAN frame incl. stuff bits and interframe space."""
    if is_extended:  # SOF, base ID, SRR, IDE, extension, RTR, r1, r0
        value = ((((arbitration_id >> 18) << 2 | 0b11) << 18 | (arbitration_id & 0x3FFFF)) << 3
                 | int(is_rtr) << 2)
        nbits = 1 + 11 + 2 + 18 + 3
    else:  # SOF, ID, RTR, IDE, r0
        value = arbitration_id << 3 | int(is_rtr) << 2
        nbits = 1 + 11 + 3
    value = value << 4 | len(data)
    nbits += 4
    if not is_rtr and data:
        value = value << (8 * len(data)) | int.from_bytes(data, "big")
        nbits += 8 * len(data)
    value = value << 15 | _crc15_of(value, nbits)
    nbits += 15
    # CRC delimiter, ACK slot, ACK delimiter, 7-bit EOF, 3-bit interframe space
    return nbits + _stuff_count(format(value, f"0{nbits}b")) + 1 + 2 + 7 + 3


def _stuff_bits(bits: list[int]) -> list[int]:
    """Where dynamic stuff bits go: for each, the index of the bit it follows."""
    out = []
    run_bit, run_len = bits[0], 1
    for i in range(1, len(bits)):
        b = bits[i]
        if b == run_bit:
            run_len += 1
            if run_len == 5:
                out.append(i)
                run_bit, run_len = 1 - b, 1  # the stuff bit is the complement and starts a new run
        else:
            run_bit, run_len = b, 1
    return out


def _fd_bits(arbitration_id: int, data: bytes, is_extended: bool, brs: bool, esi: bool) -> tuple[list[int], int]:
    """SOF through the data of an FD frame, and the index of its ESI bit (where the data phase starts)."""
    if is_extended:
        head = ([0] + _int_bits(arbitration_id >> 18, 11) + [1, 1] + _int_bits(arbitration_id & 0x3FFFF, 18)
                + [0])  # SRR, IDE, the 18 bits, RRS
    else:
        head = [0] + _int_bits(arbitration_id, 11) + [0, 0]  # RRS, IDE
    head += [1, 0, int(brs)]  # FDF, res, BRS
    esi_at = len(head)
    head += [int(esi)] + _int_bits(can.util.len2dlc(len(data)), 4)
    for byte in data:
        head += _int_bits(byte, 8)
    return head, esi_at


def fd_payload(data: bytes) -> bytes:
    """The data as the wire carries it: padded to the next CAN FD length (12, 16, 20, 24, 32, 48, 64)."""
    n = can.util.dlc2len(can.util.len2dlc(len(data)))
    return bytes(data) + bytes(n - len(data))


def fd_frame_bits(arbitration_id: int, data: bytes, is_extended: bool = False, brs: bool = True,
                  esi: bool = False) -> tuple[int, int]:
    """(bits at the nominal rate, bits of the data phase) of one CAN FD data frame, stuff bits and interframe
    space included; with `brs` the data phase runs at the data bit rate (see the module's docstring)."""
    data = fd_payload(data)
    bits, esi_at = _fd_bits(arbitration_id, data, is_extended, brs, esi)
    stuffed = [i for i in _stuff_bits(bits) if i < len(bits) - 1]  # after the last data bit: the fixed one
    crc_field = 4 + (17 if len(data) <= 16 else 21)
    crc_field += 1 + (crc_field - 1) // 4  # fixed stuff bits: before it, and after every 4 bits
    data_phase = len(bits) - esi_at + sum(1 for i in stuffed if i >= esi_at) + crc_field
    nominal = esi_at + sum(1 for i in stuffed if i < esi_at) + 1 + 2 + 7 + 3  # CRC delim, ACK, EOF, IFS
    return nominal, data_phase


def wire_bits(msg: can.Message, data_ratio: float = 1.0) -> float:
    """A frame's time on the bus in nominal bit times: a classical frame's `frame_bits`; an FD frame's
    nominal bits plus its data-phase bits x `data_ratio` (nominal / data bit rate) when it is bit-rate
    switched. A remote frame: its DLC, no data."""
    if msg.is_fd and not msg.is_remote_frame:
        nominal, data_phase = fd_frame_bits(msg.arbitration_id, bytes(msg.data), msg.is_extended_id,
                                            msg.bitrate_switch, msg.error_state_indicator)
        return nominal + data_phase * (data_ratio if msg.bitrate_switch else 1.0)
    if msg.is_remote_frame:
        return frame_bits(msg.arbitration_id, bytes(msg.dlc), msg.is_extended_id, True)
    return frame_bits(msg.arbitration_id, bytes(msg.data), msg.is_extended_id)


def worst_case_fd_bits(length: int, is_extended: bool = False) -> tuple[int, int]:
    """Upper bound of `fd_frame_bits` (every 4th bit stuffed from SOF through the data)."""
    data = fd_payload(bytes(length))
    bits, esi_at = _fd_bits(0, data, is_extended, True, False)
    crc_field = 4 + (17 if len(data) <= 16 else 21)
    crc_field += 1 + (crc_field - 1) // 4
    return esi_at + (esi_at - 1) // 4 + 1 + 13, len(bits) - esi_at + (len(bits) - esi_at + 3) // 4 + crc_field


def worst_case_bits(dlc: int, is_extended: bool = False) -> int:
    """Upper bound incl. maximal stuffing and the interframe space (standard: 135 bits at 8 bytes)."""
    if is_extended:
        return 67 + 8 * dlc + (54 + 8 * dlc - 1) // 4
    return 47 + 8 * dlc + (34 + 8 * dlc - 1) // 4


def nominal_load(db: Database, bitrate: float, messages: list[str] | None = None,
                 data_bitrate: float | None = None) -> float:
    """Worst-case bus load [fraction] of the DBC's periodic messages at their GenMsgCycleTime; CAN FD
    messages with their data phase at `data_bitrate` where they switch (None: at `bitrate`)."""
    total = 0.0
    ratio = bitrate / data_bitrate if data_bitrate else 1.0
    for m in db.messages:
        if messages is not None and m.name not in messages:
            continue
        if not m.cycle_time:
            continue
        is_fd, brs = frame_format(m)
        if is_fd:
            nominal, data_phase = worst_case_fd_bits(m.length, m.is_extended_frame)
            bits = nominal + data_phase * (ratio if brs else 1.0)
        else:
            bits = worst_case_bits(m.length, m.is_extended_frame)
        total += bits / (m.cycle_time / 1000.0)
    return total / bitrate
