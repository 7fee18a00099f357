"""Export through python-can's writers and import through its readers: the frames survive."""

from __future__ import annotations

from datetime import datetime

import can
import pytest

from hil.can.codec import FrameCodec, load_dbc
from hil.cli.main import main
from hil.log.interop import export_log, import_log
from hil.log.reader import RunLogReader
from hil.log.writer import RunLogWriter


@pytest.fixture
def run_log(tmp_path):
    """A small real run log: encoded frames of every role, 1 ms apart, plus an unknown id."""
    codec = FrameCodec.from_file()
    path = tmp_path / "run.mcap"
    frames = []
    t = 1_800_000_000.0
    with RunLogWriter(path, load_dbc()) as w:
        for k in range(300):
            for role, vals in (("sensors", {"angle": k * 0.5, "current": 2.0}), ("force", {"force": 10.0 * k}),
                               ("command", {"duty": 50.0, "enable": 1})):
                msg = codec[role].encode(vals, k % 15, timestamp=t + k * 1e-3)
                frames.append(msg)
                w.write_frame(msg, {"command": "ecu"}.get(role, "plant"))
        odd = can.Message(arbitration_id=0x7AB, data=b"\x01\x02", is_extended_id=False, timestamp=t + 0.5)
        frames.append(odd)
        w.write_frame(odd)
    return path, sorted(frames, key=lambda m: m.timestamp)


def same_frames(a, b, tol):
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        assert (x.arbitration_id, bytes(x.data), x.is_extended_id) == (y.arbitration_id, bytes(y.data), y.is_extended_id)
        assert abs(x.timestamp - y.timestamp) <= tol


@pytest.mark.parametrize(("fmt", "tol"), [("asc", 1e-6), ("blf", 1e-5), ("csv", 1e-6), ("log", 1e-6)])
def test_export_reads_back_with_python_can(run_log, tmp_path, fmt, tol):
    path, frames = run_log
    out, stats = export_log(path, fmt, tmp_path / f"x.{fmt}")
    assert stats.frames == len(frames) and stats.source_complete
    back = list(can.LogReader(str(out)))
    if fmt == "asc":  # ASC stores times relative to its start; python-can reads them back relative
        base = frames[0].timestamp - back[0].timestamp
        for m in back:
            m.timestamp += base
    same_frames(sorted(back, key=lambda m: m.timestamp), frames, tol)


def test_import_turns_a_candump_into_a_decoded_run_log(run_log, tmp_path):
    path, frames = run_log
    dump, _ = export_log(path, "log", tmp_path / "bench.log")
    mcap, stats = import_log(dump, tmp_path / "imported.mcap")
    assert stats.frames == len(frames)
    with RunLogReader(mcap) as r:
        assert r.complete and r.metadata["hil"]["mode"] == "imported"
        got = [f for f, _ in r.iter_frames()]
        senders = {s for _, s in r.iter_frames()}
        decoded = [o for _, o in r.iter_json("/can/PLANT_Sensors")]
    same_frames(got, frames, 1e-6)
    assert {"ecu", "plant"} <= senders
    assert decoded[10]["ShaftAngle"] == pytest.approx(5.0)


def test_cli_errors_are_exit_2(tmp_path, capsys):
    assert main(["import", str(tmp_path / "missing.asc")]) == 2
    bad = tmp_path / "x.pcap"
    bad.write_bytes(b"\0")
    assert main(["import", str(bad)]) == 2
    assert "cannot import .pcap" in capsys.readouterr().err


def test_cli_export(run_log, tmp_path, capsys):
    path, frames = run_log
    assert main(["export", str(path), "--format", "blf", "-o", str(tmp_path / "o.blf")]) == 0
    assert f"{len(frames)} frames" in capsys.readouterr().out


@pytest.mark.parametrize("fmt", ["log", "asc"])
def test_an_imported_candump_or_asc_log_is_read_by_info_and_report(run_log, tmp_path, fmt, capsys):
    """A real bench's log (candump / Vector ASC) imported is a run log the other tools take."""
    path, frames = run_log
    dump, _ = export_log(path, fmt, tmp_path / f"bench.{fmt}")
    assert main(["import", str(dump), "-o", str(tmp_path / "imported.mcap")]) == 0
    assert main(["info", str(tmp_path / "imported.mcap")]) == 0
    out = tmp_path / "report"
    assert main(["report", str(tmp_path / "imported.mcap"), "--out", str(out)]) == 0
    pngs = list(out.glob("*.png"))
    assert pngs and all(p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for p in pngs)
    assert "PLANT_Sensors" in capsys.readouterr().out


@pytest.mark.parametrize("fmt", ["asc", "blf"])
def test_an_imported_asc_keeps_absolute_time_as_blf_does(run_log, tmp_path, fmt):
    """ASC holds offsets from its trigger block's date (to the ms): the import stamps the frames absolutely."""
    path, frames = run_log
    exported, _ = export_log(path, fmt, tmp_path / f"bench.{fmt}")
    mcap, stats = import_log(exported, tmp_path / "imported.mcap")
    assert not stats.problems
    with RunLogReader(mcap) as r:
        got = [f for f, _ in r.iter_frames()]
    assert abs(got[0].timestamp - frames[0].timestamp) <= 1e-3  # ASC's date has milliseconds
    same_frames([f for f in got], [f for f in frames], 1e-3 if fmt == "asc" else 1e-5)
    offsets = [g.timestamp - got[0].timestamp - (f.timestamp - frames[0].timestamp) for g, f in zip(got, frames)]
    assert max(map(abs, offsets)) <= 2e-6  # the frames' spacing is exact


def test_the_asc_export_writes_header_dates_with_three_digit_milliseconds(tmp_path):
    """python-can 4.6 writes 01:30:31.041 as "01:30:31.41", which any reader takes for .410 s."""
    t = datetime(2026, 12, 25, 1, 30, 31, 41093).timestamp()
    path = tmp_path / "run.mcap"
    codec = FrameCodec.from_file()
    with RunLogWriter(path, load_dbc()) as w:
        w.write_frame(codec["command"].encode({"duty": 5.0, "enable": 1}, 0, timestamp=t), "ecu")
    out, _ = export_log(path, "asc", tmp_path / "x.asc")
    head = out.read_text().splitlines()
    assert head[0] == "date Fri Dec 25 01:30:31.041 2026"  # the measurement's date, not the export's
    assert "Begin Triggerblock Fri Dec 25 01:30:31.041 2026" in head


def test_an_asc_from_python_cans_own_writer_imports_at_its_real_time(tmp_path):
    t = datetime(2026, 12, 25, 1, 30, 31, 41093).timestamp()
    src = tmp_path / "pc.asc"
    with can.ASCWriter(str(src)) as w:  # python-can's writer, its 2-digit milliseconds
        for k in range(3):
            w.on_message_received(can.Message(arbitration_id=0x7FF, data=b"\x01", is_extended_id=False,
                                              timestamp=t + k * 1e-3))
    assert "01:30:31.41 2026" in src.read_text()
    mcap, stats = import_log(src, tmp_path / "pc.mcap")
    with RunLogReader(mcap) as r:
        got = [f.timestamp for f, _ in r.iter_frames()]
    assert got == pytest.approx([t + k * 1e-3 for k in range(3)], abs=1e-3) and not stats.problems


def test_an_asc_without_a_date_says_its_times_are_relative(tmp_path):
    src = tmp_path / "nodate.asc"
    src.write_text("base hex  timestamps absolute\ninternal events logged\n"
                   " 0.001000 1  7FF             Rx   d 1 01\n 0.002000 1  7FF             Rx   d 1 02\n")
    mcap, stats = import_log(src, tmp_path / "nodate.mcap")
    assert stats.frames == 2
    assert any("no date in the ASC header" in p for p in stats.problems)


def test_report_on_an_imported_log_says_imported_not_unfinished(run_log, tmp_path, capsys):
    path, _ = run_log
    dump, _ = export_log(path, "blf", tmp_path / "bench.blf")
    assert main(["import", str(dump), "-o", str(tmp_path / "imported.mcap")]) == 0
    capsys.readouterr()
    assert main(["report", str(tmp_path / "imported.mcap"), "--out", str(tmp_path / "report")]) == 0
    out = capsys.readouterr().out
    assert "imported log: no verdict" in out and "did not finish" not in out
    assert f"imported log (blf from {dump}): no verdict, no metrics" in " ".join(out.split())
