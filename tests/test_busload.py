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
