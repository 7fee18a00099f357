"""Bits on the wire: exact stuffing within the textbook bounds; the DBC's load under budget."""

from __future__ import annotations

from hypothesis import given
from hypothesis import strategies as st

from hil.can.busload import frame_bits, nominal_load, worst_case_bits
from hil.can.codec import load_dbc


@given(st.integers(0, 0x7FF), st.binary(min_size=0, max_size=8))
def test_standard_frame_length_within_bounds(can_id, data):
    n = len(data)
    bits = frame_bits(can_id, data)
    assert 47 + 8 * n <= bits <= worst_case_bits(n)


def test_eight_byte_standard_frame_bounds():
    assert worst_case_bits(8) == 135
    assert frame_bits(0x555, bytes([0x55] * 8)) >= 111


def test_periodic_frames_below_half_of_1_mbit():
    load = nominal_load(load_dbc(), 1e6)
    assert 0.2 < load < 0.5
    assert nominal_load(load_dbc(), 500e3) > 0.5  # the bench warns for such a bitrate


def _frame_bits_bit_by_bit(arbitration_id: int, data: bytes, is_extended: bool, is_rtr: bool) -> int:
    """ISO 11898-1 read literally: the bit list, CRC-15 bit by bit, a stuff bit after every 5 equal bits."""
    def bits_of(v: int, w: int) -> list[int]:
        return [(v >> (w - 1 - i)) & 1 for i in range(w)]

    if is_extended:
        bits = [0] + bits_of(arbitration_id >> 18, 11) + [1, 1] + bits_of(arbitration_id & 0x3FFFF, 18)
    else:
        bits = [0] + bits_of(arbitration_id, 11)
    bits += [int(is_rtr), 0, 0] + bits_of(len(data), 4)
    for b in b"" if is_rtr else data:
        bits += bits_of(b, 8)
    crc = 0
    for b in bits:
        nxt = b ^ (crc >> 14)
        crc = (crc << 1) & 0x7FFF
        crc ^= 0x4599 if nxt else 0
    bits += bits_of(crc, 15)
    stuffed, run_bit, run_len = 0, bits[0], 1
    for b in bits[1:]:
        if b == run_bit:
            run_len += 1
            if run_len == 5:
                stuffed, run_bit, run_len = stuffed + 1, 1 - b, 1
        else:
            run_bit, run_len = b, 1
    return len(bits) + stuffed + 1 + 2 + 7 + 3


def test_frame_bits_agree_with_the_standard_read_bit_by_bit():
    import random

    rng = random.Random(11)
    for _ in range(5000):
        ext = rng.random() < 0.3
        fid = rng.randrange(1 << 29) if ext else rng.randrange(1 << 11)
        data = bytes(rng.choice((0x00, 0xFF, 0x0F, rng.randrange(256))) for _ in range(rng.randrange(9)))
        rtr = rng.random() < 0.05
        assert frame_bits(fid, data, ext, rtr) == _frame_bits_bit_by_bit(fid, data, ext, rtr), (fid, data, ext, rtr)
