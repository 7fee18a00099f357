"""E2E protection: CRC-8/SAE-J1850 per data ID, alive counter, receiver classification and timeouts."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from hil.can.codec import FrameCodec
from hil.can.e2e import AliveCounter, E2EReceiver, E2EStatus, crc8_j1850, e2e_crc


def test_crc8_j1850_check_value():
    # the catalogue check value of CRC-8/SAE-J1850
    assert crc8_j1850(b"123456789") == 0x4B


def test_data_id_changes_the_crc():
    payload = bytes([0, 5, 1, 2, 3, 4, 5, 6])
    assert e2e_crc(0x1120, payload) != e2e_crc(0x1121, payload)


@given(st.binary(min_size=2, max_size=8), st.integers(0, 7), st.integers(0, 7))
def test_any_single_bit_flip_is_detected(payload, byte, bit):
    byte %= len(payload)
    if byte == 0:
        byte = 1  # byte 0 is the CRC itself
    if byte >= len(payload):
        return
    crc = e2e_crc(0x1234, payload)
    flipped = bytearray(payload)
    flipped[byte] ^= 1 << bit
    assert e2e_crc(0x1234, flipped) != crc


def test_alive_counter_wraps_at_15():
    c = AliveCounter()
    values = [c.next() for _ in range(32)]
    assert values[:15] == list(range(15)) and values[15] == 0 and max(values) == 14


def test_receiver_classifies_sequence():
    rx = E2EReceiver("sensors", timeout=0.003, max_delta=3)
    assert rx.check(0, True, 0.000) is E2EStatus.OK
    assert rx.check(1, True, 0.001) is E2EStatus.OK
    assert rx.check(1, True, 0.002) is E2EStatus.REPEATED
    assert rx.check(3, True, 0.003) is E2EStatus.OK_SOME_LOST
    assert rx.counters.lost == 1
    assert rx.check(10, True, 0.004) is E2EStatus.WRONG_SEQUENCE  # a stale/replayed frame
    assert rx.check(11, True, 0.005) is E2EStatus.OK  # resynchronised on the new sequence
    assert rx.check(12, False, 0.006) is E2EStatus.CRC_ERROR
    assert rx.counters.rejected == 3
    assert rx.check(14, True, 0.007).accepted
    assert rx.check(0, True, 0.008) is E2EStatus.OK  # wrap 14 -> 0


def test_receiver_timeout_after_last_accepted_frame():
    rx = E2EReceiver("sensors", timeout=0.003)
    assert not rx.timed_out(0.0, started=0.0)
    rx.check(0, True, 0.010)
    assert not rx.timed_out(0.012, started=0.0)
    rx.check(0, True, 0.012)  # repeated: not accepted, does not refresh
    assert rx.timed_out(0.0131, started=0.0)


def test_codec_frames_carry_a_valid_crc_and_corruption_is_caught():
    codec = FrameCodec.from_file()
    rc = codec["sensors"]
    msg = rc.encode({"angle": 123.456, "current": 7.5}, counter=9)
    d = rc.decode(msg)
    assert d.crc_ok and d.counter == 9 and d.values["angle"] == pytest.approx(123.456)
    for i in range(1, len(msg.data)):
        bad = bytearray(msg.data)
        bad[i] ^= 0x10
        msg2 = msg._replace(data=bad) if hasattr(msg, "_replace") else None
        if msg2 is None:
            import can
            msg2 = can.Message(arbitration_id=msg.arbitration_id, is_extended_id=False, data=bad)
        assert not rc.decode(msg2).crc_ok, f"byte {i} corruption not detected"
