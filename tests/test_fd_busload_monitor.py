"""CAN FD in the bus-load figures and the monitor: an FD frame's bits at the nominal rate and in its data
phase (exact stuffing within the bounds, the data phase at the data bit rate with BRS), the DBC's planned load
with FD messages, and `hil monitor`'s table on a foreign DBC's 29-bit, FD and multiplexed frames."""

from __future__ import annotations

import can
import pytest
from hypothesis import given
from hypothesis import strategies as st

from hil.can.busload import fd_frame_bits, frame_bits, nominal_load, wire_bits, worst_case_fd_bits
from hil.can.codec import load_dbc
from hil.monitor import BusMonitor, role_codec_for
from tests.fd_cases import FD_DBC, FD_ROLES, fd_codec, fd_frames

FD_LENGTHS = [0, 1, 7, 8, 12, 16, 20, 24, 32, 48, 64]


@given(st.booleans(), st.integers(0, 0x1FFFFFFF), st.sampled_from(FD_LENGTHS), st.data())
def test_fd_frame_bits_lie_within_their_bounds(is_extended, can_id, n, data):
    can_id = can_id if is_extended else can_id & 0x7FF
    payload = data.draw(st.binary(min_size=n, max_size=n))
    nominal, data_phase = fd_frame_bits(can_id, payload, is_extended)
    head = 1 + 11 + (1 + 1 + 18 + 1 if is_extended else 2) + 3  # SOF, ID, (SRR, IDE, ID, RRS | RRS, IDE), FDF res BRS
    crc = (4 + 17 + 6) if n <= 16 else (4 + 21 + 7)
    assert head + 13 <= nominal and 1 + 4 + 8 * n + crc <= data_phase
    worst_nominal, worst_data = worst_case_fd_bits(n, is_extended)
    assert nominal <= worst_nominal and data_phase <= worst_data


def test_a_frame_without_runs_of_five_has_no_stuff_bits():
    assert fd_frame_bits(0x555, bytes([0x55] * 8)) == (30, 96)  # 17 + 13 nominal; ESI, DLC, 64 data, 27 CRC
    assert fd_frame_bits(0x555, bytes([0x55] * 20))[1] == 1 + 4 + 160 + 32  # CRC-21 above 16 bytes


def test_a_length_between_fd_lengths_is_padded_on_the_wire():
    assert fd_frame_bits(0x123, bytes(10)) == fd_frame_bits(0x123, bytes(12))


def test_wire_bits_scale_the_data_phase_of_a_switched_frame():
    classic = can.Message(arbitration_id=0x123, data=bytes(8), is_extended_id=False)
    assert wire_bits(classic, 0.25) == frame_bits(0x123, bytes(8))
    fd = can.Message(arbitration_id=0x123, data=bytes(64), is_extended_id=False, is_fd=True, bitrate_switch=True)
    nominal, data_phase = fd_frame_bits(0x123, bytes(64))
    assert wire_bits(fd, 0.25) == nominal + data_phase / 4  # 1 Mbit/s nominal, 4 Mbit/s data
    slow = can.Message(arbitration_id=0x123, data=bytes(64), is_extended_id=False, is_fd=True)
    assert wire_bits(slow, 0.25) == sum(fd_frame_bits(0x123, bytes(64), brs=False))


def test_the_planned_load_counts_fd_messages_at_the_data_rate():
    db = load_dbc(FD_DBC)
    at_nominal = nominal_load(db, 500e3)
    switched = nominal_load(db, 500e3, data_bitrate=2e6)
    assert 0 < switched < at_nominal
    feedback_bits = sum(worst_case_fd_bits(64, True))  # the 64-byte frame every 5 ms dominates
    assert at_nominal >= feedback_bits / 5e-3 / 500e3
    assert nominal_load(db, 500e3, ["BRK_Diag"]) == nominal_load(db, 500e3, ["BRK_Diag"], data_bitrate=2e6)


def test_the_monitor_shows_fd_and_29_bit_frames_of_a_foreign_dbc():
    mon = BusMonitor(fd_codec(), bitrate=500_000, data_bitrate=2_000_000)
    frames = fd_frames(t0=100.0, n=100)
    mon.add_all(frames)
    rows = {r.name or r.id_text: r for r in mon.rows()}
    fb = rows["BRK_Feedback"]
    assert fb.id_text == "0x18FF20A0 FD" and fb.role == "feedback" and fb.crc_errors == 0 and fb.lost == 0
    assert rows["VCU_BrakeDemand"].id_text == "0x18FF10F1" and rows["VCU_Info"].id_text == "0x2A0 FD"
    assert "FbPosition=24.75 mm" in fb.signals and "FbState=" in fb.signals
    assert "DiagPage=1" in rows["BRK_Diag"].signals and "DiagVolt=12.5 V" in rows["BRK_Diag"].signals
    now = frames[-1].timestamp
    in_window = [m for m in frames if now - 1.0 < m.timestamp <= now]
    span = now - frames[0].timestamp  # under the 1 s window: the time since the first frame
    assert mon.bus_load(now) == pytest.approx(sum(wire_bits(m, 0.25) for m in in_window) / 500_000 / span)


def test_the_monitor_counts_a_corrupt_fd_frame_as_a_crc_error():
    codec = role_codec_for(load_dbc(FD_DBC), FD_ROLES)
    mon = BusMonitor(codec)
    good = codec["feedback"].encode({"speed": 1.0}, 0, timestamp=1.0)
    bad = codec["feedback"].encode({"speed": 1.0}, 1, timestamp=1.001)
    bad.data[63] ^= 1
    mon.add_all([good, bad])
    assert mon.counts("BRK_Feedback").crc_errors == 1


def test_hil_monitor_shows_fd_rows_and_the_data_bit_rate(capsys):
    """`hil monitor --fd --data-bitrate` on python-can's virtual bus, fed by another node until it ends."""
    import re
    import threading
    import time
    import uuid

    from hil.cli.main import main

    channel = f"fd-monitor-{uuid.uuid4().hex}"
    stop = threading.Event()

    def feed() -> None:
        with can.Bus(interface="virtual", channel=channel) as bus:
            frames = fd_frames(n=10)
            while not stop.is_set():
                for m in frames:
                    bus.send(m)
                time.sleep(0.005)  # a pace for the sender, not a wait for a state

    th = threading.Thread(target=feed, daemon=True)
    th.start()
    try:
        rc = main(["monitor", "--dbc", str(FD_DBC), "--bus", f"virtual:{channel}", "-b", "500000", "--fd",
                   "--data-bitrate", "2000000", "--duration", "0.6", "--no-live"])
    finally:
        stop.set()
        th.join(5)
    out = capsys.readouterr().out
    assert rc == 0
    assert "of 0.5 Mbit/s, data 2 Mbit/s" in out
    assert re.search(r"0x18FF20A0 FD\s+BRK_Feedback", out) and re.search(r"0x18FF10F1\s+VCU_BrakeDemand", out)
    assert re.search(r"0x2A0 FD\s+VCU_Info", out) and re.search(r"0x321\s+BRK_Diag", out)
