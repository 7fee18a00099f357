"""CAN FD and 29-bit frames through the run log and everything that reads it: the MCAP writer and reader,
`hil replay` onto python-can's virtual bus and onto the embedded bus (captured on a second node), and export
to ASC, BLF, candump .log and TRC and import back: ID format, FD, BRS and ESI flags and payloads kept."""

from __future__ import annotations

import json
import uuid

import can
import pytest

from hil.can.bus import open_bus
from hil.can.codec import load_dbc
from hil.can.embedded import EmbeddedBusServer
from hil.cli.main import main
from hil.log.interop import export_log, import_log
from hil.log.reader import RunLogReader
from hil.log.replay import replay_log
from hil.log.writer import RunLogWriter
from tests.fd_cases import FD_DBC, fd_frames, flags


@pytest.fixture
def fd_log(tmp_path):
    frames = fd_frames()
    path = tmp_path / "fd.mcap"
    with RunLogWriter(path, load_dbc(FD_DBC)) as w:
        for m in frames:
            w.write_frame(m, "ecu")
    return path, frames


def test_the_log_gives_fd_and_29_bit_frames_back(fd_log):
    path, frames = fd_log
    with RunLogReader(path) as r:
        back = [m for m, _ in r.iter_frames()]
        feedback = [o for _, o in r.iter_json("/can/BRK_Feedback")]
        diag = [o for _, o in r.iter_json("/can/BRK_Diag")]
        raw = [o for _, o in r.iter_json("/can/frames")]
        schema = r.schema("/can/frames")
    assert [flags(m) for m in back] == [flags(m) for m in frames]
    assert [m.timestamp for m in back] == pytest.approx([m.timestamp for m in frames], abs=1e-6)
    assert [m.dlc for m in back if m.is_fd][:2] == [64, 12]
    assert len(feedback) == 20 and feedback[3]["FbPosition"] == 0.75 and feedback[3]["FbTemp"] == 20
    assert [o.get("DiagTemp") for o in diag[:2]] == [21.5, None] and diag[1]["DiagVolt"] == 12.5
    assert "bitrate_switch" in schema["properties"] and "bitrate_switch" not in schema["required"]
    classic = next(o for o in raw if not o["is_fd"])
    assert "bitrate_switch" not in classic  # a classic frame's record is as it was before FD


def test_a_record_without_the_fd_flags_reads_as_classic_flags(tmp_path):
    """A log written before bitrate_switch/error_state_indicator existed still reads."""
    path = tmp_path / "old.mcap"
    with RunLogWriter(path, load_dbc(FD_DBC)) as w:
        w.write_json("/other", 1, {})
        w.write_frame(can.Message(arbitration_id=0x1F0, is_fd=True, data=bytes(12), timestamp=1.0))
    with RunLogReader(path) as r:
        ((m, _),) = list(r.iter_frames())
    assert (m.is_fd, m.bitrate_switch, m.error_state_indicator, len(m.data)) == (True, False, False, 12)


def _drain(bus: can.BusABC, n: int, timeout: float = 10.0) -> list[can.Message]:
    got = []
    while len(got) < n:
        m = bus.recv(timeout)
        if m is None:
            break
        got.append(m)
    return got


def test_replay_sends_fd_frames_as_fd_on_the_virtual_bus(fd_log):
    path, frames = fd_log
    channel = f"fd-replay-{uuid.uuid4().hex}"
    with can.Bus(interface="virtual", channel=channel) as out, can.Bus(interface="virtual", channel=channel) as cap:
        stats = replay_log(path, out, speed=10.0)
        got = _drain(cap, len(frames), 2.0)
    assert stats.frames == len(frames)
    assert [flags(m) for m in got] == [flags(m) for m in frames]


def test_replay_onto_the_embedded_bus_keeps_fd_frames(fd_log):
    path, frames = fd_log
    with EmbeddedBusServer() as server:
        with open_bus(server.spec) as out, open_bus(server.spec) as cap:
            stats = replay_log(path, out, speed=10.0)
            got = _drain(cap, len(frames))
    assert stats.frames == len(frames)
    assert [flags(m) for m in got] == [flags(m) for m in frames]


@pytest.mark.parametrize(("fmt", "tol"), [("asc", 1e-6), ("blf", 1e-5), ("log", 1e-6), ("trc", 1e-5)])
def test_export_and_import_keep_fd_brs_and_esi(fd_log, tmp_path, fmt, tol):
    path, frames = fd_log
    out, stats = export_log(path, fmt, tmp_path / f"x.{fmt}")
    assert stats.frames == len(frames) and stats.problems == []
    back = list(can.LogReader(str(out)))
    assert [flags(m) for m in back] == [flags(m) for m in frames]
    rel = [m.timestamp - back[0].timestamp for m in back]
    assert rel == pytest.approx([m.timestamp - frames[0].timestamp for m in frames], abs=tol)
    mcap, stats = import_log(out, tmp_path / "imported.mcap", dbc=FD_DBC)
    assert stats.frames == len(frames)
    with RunLogReader(mcap) as r:
        again = [m for m, _ in r.iter_frames()]
        feedback = [o for _, o in r.iter_json("/can/BRK_Feedback")]
    assert [flags(m) for m in again] == [flags(m) for m in frames]
    assert [m.dlc for m in again] == [m.dlc for m in frames]  # the length, not TRC's DLC code
    assert len(feedback) == 20 and feedback[19]["FbOdometer"] == pytest.approx(1019.0)


def test_csv_export_says_it_loses_the_fd_flags(fd_log, tmp_path, capsys):
    path, frames = fd_log
    _, stats = export_log(path, "csv", tmp_path / "x.csv")
    assert stats.frames == len(frames)
    assert stats.problems == ["CSV (python-can's columns) has no FD, BRS or ESI flag: 60 CAN FD frames read back "
                              "as classic ones (asc, blf, log and trc keep them)"]
    assert main(["export", str(path), "--format", "csv", "-o", str(tmp_path / "y.csv")]) == 0
    assert "no FD, BRS or ESI flag" in capsys.readouterr().out


def test_the_channel_of_an_fd_message_says_so(fd_log):
    path, _ = fd_log
    with open(path, "rb") as f:
        from mcap.reader import make_reader

        summary = make_reader(f).get_summary()
    meta = {c.topic: c.metadata for c in summary.channels.values()}
    assert meta["/can/BRK_Feedback"]["is_fd"] == "true" and "is_fd" not in meta["/can/BRK_Diag"]
    assert json.loads(json.dumps(meta["/can/VCU_BrakeDemand"]))["is_extended"] == "true"
