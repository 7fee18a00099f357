"""The MCAP run log: writer, reader (finished and killed logs) and `hil info`.

Real parts throughout: frames encoded by cantools from the real DBC, real python-can
Messages, real MCAP files read back with the plain `mcap` reader and with RunLogReader.
"""

from __future__ import annotations

import argparse
import base64
import io
import json
import math
import os
import random
import shutil
import signal
import subprocess
import sys
import textwrap
import threading
import time
from collections import defaultdict
from pathlib import Path

import can
import cantools
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from rich.console import Console

from hil.cli import info
from hil.cli.main import main
from hil.errors import EXIT_USAGE, LogError
from hil.log.reader import RunLogReader
from hil.log.writer import FRAMES_TOPIC, RunLogWriter

REPO = Path(__file__).resolve().parents[1]
DBC_PATH = REPO / "dbc" / "brake_hil.dbc"
ALIASES = {"PLANT_Truth": "/plant/truth", "ECU_Internals": "/ecu/internals"}
METADATA = {"hil_version": "0.1.0", "bus": "virtual:test", "mode": "lockstep", "seed": "42",
            "profile": "iepb_smc_step"}
UNKNOWN_ID = 0x7FF
T0 = 1_700_000_000.0  # bus timestamps are epoch seconds


@pytest.fixture(scope="module")
def db():
    return cantools.database.load_file(str(DBC_PATH), strict=True)


def _pick(sig, rng: random.Random):
    """A valid physical value of a signal (an enum's value as a number; a number in the range of a signal whose
    value table only names its SNA, the raw value outside the range that means not available)."""
    labels = [v for v, name in (sig.choices or {}).items() if str(name) != "SNA"]
    if labels:
        return int(rng.choice(sorted(labels)))
    lo, hi = sig.minimum, sig.maximum
    k = rng.randint(math.ceil((lo - sig.offset) / sig.scale), math.floor((hi - sig.offset) / sig.scale))
    return min(max(k * sig.scale + sig.offset, lo), hi)


def bus_frames(db, *, n_per_message: int = 20, seed: int = 1) -> list[tuple[can.Message, str | None]]:
    """Every DBC message n times (cantools-encoded), plus an unknown ID, a wrong-DLC frame,
    an extended frame that shares a DBC message's ID, an RTR and a CAN FD frame."""
    rng = random.Random(seed)
    out: list[tuple[can.Message, str | None]] = []
    t = T0
    for _ in range(n_per_message):
        for m in db.messages:
            data = m.encode({s.name: _pick(s, rng) for s in m.signals}, strict=True)
            t += 0.0003
            out.append((can.Message(timestamp=t, arbitration_id=m.frame_id, is_extended_id=m.is_extended_frame,
                                    data=data), m.senders[0]))
    sensors = db.get_message_by_name("PLANT_Sensors")
    extra = [
        can.Message(arbitration_id=UNKNOWN_ID, is_extended_id=False, data=b"\x01\x02"),
        can.Message(arbitration_id=sensors.frame_id, is_extended_id=False, data=b"\x01\x02\x03"),  # wrong DLC
        can.Message(arbitration_id=sensors.frame_id, is_extended_id=True, data=bytes(8)),  # not the DBC's
        can.Message(arbitration_id=0x200, is_remote_frame=True, dlc=8),
        can.Message(arbitration_id=0x123, is_fd=True, data=bytes(range(12))),
    ]
    for msg in extra:
        t += 0.0003
        msg.timestamp = t
        out.append((msg, None))
    return out


def write_log(path: Path, db, frames, **kwargs) -> RunLogWriter:
    with RunLogWriter(path, db, metadata=METADATA,
                      attachments=[("brake_hil.dbc", "text/plain", DBC_PATH.read_bytes()),
                                   ("profile.toml", "application/toml", b"[run]\nduration_s = 1.0\n")],
                      topic_aliases=ALIASES, **kwargs) as writer:
        writer.write_json("/bench/events", round(T0 * 1e9), {"event": "start", "pid": 123})
        for msg, sender in frames:
            writer.write_frame(msg, sender)
        writer.write_json("/bench/verdict", round(frames[-1][0].timestamp * 1e9), {
            "outcome": "PASS",
            "metrics": [{"name": "final_error", "value": 0.012, "unit": "rad", "passed": True},
                        {"name": "overshoot", "value": 4.9, "unit": "rad", "passed": True}]})
    return writer


@pytest.fixture
def log_path(tmp_path, db):
    path = tmp_path / "run.mcap"
    write_log(path, db, bus_frames(db))
    return path


# -- the plain mcap reader ---------------------------------------------------------------

def test_plain_mcap_reader_round_trip(log_path, db):
    frames = bus_frames(db)
    with open(log_path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        schemas = {cid: json.loads(summary.schemas[ch.schema_id].data) for cid, ch in summary.channels.items()}
        for cid, ch in summary.channels.items():
            assert ch.message_encoding == "json"
            assert summary.schemas[ch.schema_id].encoding == "jsonschema"
            assert schemas[cid]["type"] == "object" and isinstance(schemas[cid].get("properties", {}), dict)
        by_topic: dict[str, list[tuple[int, dict]]] = defaultdict(list)
        for _schema, channel, message in reader.iter_messages():
            assert message.publish_time == message.log_time
            by_topic[channel.topic].append((message.log_time, json.loads(message.data)))
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
        attachments = {a.name: (a.media_type, a.data) for a in reader.iter_attachments()}

    frame_schema = next(s for cid, s in schemas.items() if summary.channels[cid].topic == FRAMES_TOPIC)
    assert frame_schema["properties"]["data"] == {"type": "string", "contentEncoding": "base64",
                                                  "description": "payload bytes"}
    assert metadata["hil"] == METADATA
    assert attachments["brake_hil.dbc"] == ("text/plain", DBC_PATH.read_bytes())

    raw = by_topic[FRAMES_TOPIC]
    assert len(raw) == len(frames)
    decoded = {topic: dict(msgs) for topic, msgs in by_topic.items() if topic.startswith("/can/")}
    n_decoded = 0
    for (log_time, obj), (msg, sender) in zip(raw, frames):
        assert log_time == round(msg.timestamp * 1e9)
        assert (obj["id"], obj["is_extended"], obj["is_rtr"], obj["is_fd"], obj["dlc"], obj["sender"]) == (
            msg.arbitration_id, msg.is_extended_id, msg.is_remote_frame, msg.is_fd, msg.dlc, sender)
        data = base64.b64decode(obj["data"])
        assert data == bytes(msg.data)
        try:
            m = db.get_message_by_frame_id(obj["id"])
        except KeyError:
            continue
        if obj["is_extended"] != m.is_extended_frame or obj["is_rtr"] or len(data) != m.length:
            assert log_time not in decoded[f"/can/{m.name}"]
            continue
        # the raw frame, decoded by cantools, gives what the decoded channel holds
        assert decoded[f"/can/{m.name}"][log_time] == m.decode(data, decode_choices=False)
        n_decoded += 1
    assert n_decoded == 20 * len(db.messages)
    for name, topic in ALIASES.items():
        assert by_topic[topic] == by_topic[f"/can/{name}"] and by_topic[topic]
    assert [o["event"] for _, o in by_topic["/bench/events"]] == ["start"]
    assert by_topic["/bench/verdict"][0][1]["outcome"] == "PASS"


def test_message_schemas_list_every_signal_with_unit_and_labels(log_path, db):
    with RunLogReader(log_path) as log:
        for m in db.messages:
            schema = log.schema(f"/can/{m.name}")
            assert schema["type"] == "object"
            assert set(schema["properties"]) == {s.name for s in m.signals}
            for sig in m.signals:
                prop = schema["properties"][sig.name]
                sna = "SNA" in {str(label) for label in (sig.choices or {}).values()}
                assert prop["type"] == (["number", "null"] if sna else "number")  # SNA: logged as null
                assert f"unit: {sig.unit or '-'}" in prop["description"]
                for value, label in (sig.choices or {}).items():
                    assert f"{int(value)}={label}" in prop["description"]
        assert log.schema("/bench/events")["type"] == "object"


# -- RunLogReader on a finished log --------------------------------------------------------

def test_run_log_reader_round_trip(log_path, db):
    frames = bus_frames(db)
    with RunLogReader(log_path) as log:
        assert log.complete and log.problems == []
        assert log.metadata["hil"] == METADATA
        assert log.metadata["hil.log.stats"]["undecodable"] == "4"  # 0x7FF, wrong DLC, extended 0x120, FD 0x123
        assert ("profile.toml", "application/toml", b"[run]\nduration_s = 1.0\n") in log.attachments
        topics = log.topics()
        assert topics[FRAMES_TOPIC] == len(frames)
        assert topics["/can/PLANT_Truth"] == topics["/plant/truth"] == 20
        assert topics["/bench/verdict"] == 1
        assert log.time_range() == (round(T0 * 1e9), round(frames[-1][0].timestamp * 1e9))
        back = list(log.iter_frames())
        assert len(back) == len(frames)
        for (got, got_sender), (msg, sender) in zip(back, frames):
            assert got_sender == sender
            assert got.timestamp == pytest.approx(msg.timestamp, abs=1e-6)
            assert (got.arbitration_id, got.is_extended_id, got.is_remote_frame, got.is_fd, got.dlc,
                    bytes(got.data)) == (msg.arbitration_id, msg.is_extended_id, msg.is_remote_frame, msg.is_fd,
                                         msg.dlc, bytes(msg.data))
        truth = [obj for _, obj in log.iter_json("/plant/truth")]
        assert set(truth[0]) == {"Stage", "TrueAngle", "TrueForce", "MotorSpeed"}
        assert list(log.iter_json("/no/such/topic")) == []


def test_undecodable_frames_are_logged_raw_and_counted(tmp_path, db):
    frames = bus_frames(db, n_per_message=1)
    writer = write_log(tmp_path / "u.mcap", db, frames)
    assert writer.frames == len(frames)
    assert writer.undecodable == 4
    assert any("unknown frame ID 0x7FF" in r for r in writer.undecodable_reasons)
    assert any("PLANT_Sensors: 3 data bytes" in r for r in writer.undecodable_reasons)


def test_json_topics_nan_becomes_null_and_channels_are_registered_once(tmp_path, db):
    with RunLogWriter(tmp_path / "j.mcap", db) as writer:
        for i in range(3):
            writer.write_json("/ecu/internals", i, {"surface": float("nan") if i == 1 else 1.5, "i": i})
    with open(tmp_path / "j.mcap", "rb") as f:
        summary = make_reader(f).get_summary()
    assert [c.topic for c in summary.channels.values()].count("/ecu/internals") == 1
    with RunLogReader(tmp_path / "j.mcap") as log:
        assert [o["surface"] for _, o in log.iter_json("/ecu/internals")] == [1.5, None, 1.5]


def test_writer_rejects_bad_arguments(tmp_path, db):
    with pytest.raises(ValueError, match="NoSuchMessage"):
        RunLogWriter(tmp_path / "a.mcap", db, topic_aliases={"NoSuchMessage": "/x"})
    with pytest.raises(TypeError, match="seed"):
        RunLogWriter(tmp_path / "b.mcap", db, metadata={"seed": 42})
    with RunLogWriter(tmp_path / "c.mcap", db) as writer:
        with pytest.raises(ValueError, match="/can/"):
            writer.write_json("/can/PLANT_Truth", 0, {})
        with pytest.raises(TypeError):
            writer.write_json("/bench/events", 0, ["not", "an", "object"])
        with pytest.raises(TypeError):
            writer.write_json("/bench/events", 1.5, {})
    with pytest.raises(ValueError, match="closed"):
        writer.write_frame(can.Message(arbitration_id=1, timestamp=1.0))


def test_close_is_idempotent_and_runs_on_error(tmp_path, db):
    path = tmp_path / "e.mcap"
    with pytest.raises(RuntimeError, match="boom"):
        with RunLogWriter(path, db) as writer:
            writer.write_frame(can.Message(arbitration_id=UNKNOWN_ID, timestamp=T0, data=b"\x00"))
            raise RuntimeError("boom")
    writer.close()
    writer.finish()
    with RunLogReader(path) as log:
        assert log.complete and log.topics()[FRAMES_TOPIC] == 1


def test_write_json_from_another_thread(tmp_path, db):
    path = tmp_path / "t.mcap"
    frames = bus_frames(db, n_per_message=100)
    with RunLogWriter(path, db) as writer:
        def events():
            for i in range(300):
                writer.write_json("/bench/events", round(T0 * 1e9) + i, {"i": i})
        other = threading.Thread(target=events)
        other.start()
        for msg, sender in frames:
            writer.write_frame(msg, sender)
        other.join()
    with RunLogReader(path) as log:
        assert log.complete
        assert log.topics()[FRAMES_TOPIC] == len(frames)
        assert sorted(o["i"] for _, o in log.iter_json("/bench/events")) == list(range(300))


def test_reads_a_plain_unchunked_mcap_file(tmp_path):
    from mcap.writer import CompressionType, Writer

    path = tmp_path / "plain.mcap"
    with open(path, "wb") as f:
        writer = Writer(f, use_chunking=False, compression=CompressionType.NONE)
        writer.start()
        schema = writer.register_schema("x", "jsonschema", b'{"type": "object"}')
        channel = writer.register_channel("/bench/events", "json", schema)
        for i in range(3):
            writer.add_message(channel, log_time=10 + i, data=json.dumps({"i": i}).encode(), publish_time=10 + i)
        writer.add_metadata("hil", {"seed": "1"})
        writer.finish()
    with RunLogReader(path) as log:
        assert log.complete and log.problems == []
        assert [o["i"] for _, o in log.iter_json("/bench/events")] == [0, 1, 2]
        assert log.time_range() == (10, 12) and log.metadata == {"hil": {"seed": "1"}}


# -- time-bounded chunks and killed runs ---------------------------------------------------

def _sensor_frame(db, i: int, timestamp: float) -> can.Message:
    m = db.get_message_by_name("PLANT_Sensors")
    data = m.encode({"Crc8": 0, "AliveCounter": i % 15, "ShaftAngle": i * 0.001, "MotorCurrent": 0.0})
    return can.Message(timestamp=timestamp, arbitration_id=m.frame_id, is_extended_id=False, data=data)


def _indexes(log: RunLogReader) -> list[int]:
    return [round(obj["ShaftAngle"] * 1000) for _, obj in log.iter_json("/can/PLANT_Sensors")]


def test_time_bounded_chunks(tmp_path, db):
    """Chunks end every flush_interval_s of log time, and each is on disk while the writer is open.

    This also guards `_end_chunk_and_flush()` (mcap's Writer.flush): if it stopped ending the
    chunk, the copy taken mid-run would hold no frames.
    """
    path, copy = tmp_path / "run.mcap", tmp_path / "copy.mcap"
    interval = 0.1
    with RunLogWriter(path, db, flush_interval_s=interval) as writer:
        n = 2000  # 2 s of log time at 1 kHz; written much faster than real time
        for i in range(n):
            writer.write_frame(_sensor_frame(db, i, T0 + i * 0.001), "PLANT")
        shutil.copyfile(path, copy)  # what a SIGKILL right now would leave
    with open(path, "rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    assert len(chunks) >= 19
    # a chunk ends with the first frame >= interval after its first one (float timestamps: +1 frame period)
    assert all(c.message_end_time - c.message_start_time <= (interval + 0.001) * 1e9 for c in chunks)
    with RunLogReader(copy) as log:
        assert not log.complete and log.problems
        got = _indexes(log)
    assert got == list(range(len(got)))
    # everything older than flush_interval_s before the last frame is there
    assert got[-1] >= n - 1 - round(interval / 0.001)


@pytest.mark.parametrize("fsync", [False, True])
def test_quiet_bus_is_flushed_on_wall_time(tmp_path, db, fsync):
    path, copy = tmp_path / "q.mcap", tmp_path / "copy.mcap"
    with RunLogWriter(path, db, flush_interval_s=0.05, fsync=fsync) as writer:
        for i in range(5):
            writer.write_frame(_sensor_frame(db, i, T0 + i * 0.001), "PLANT")
        deadline = time.monotonic() + 5.0  # the flusher thread needs ~50 ms; poll, do not guess
        got: list[int] = []
        while time.monotonic() < deadline and len(got) < 5:
            time.sleep(0.01)
            shutil.copyfile(path, copy)
            with RunLogReader(copy) as log:
                got = _indexes(log)
    assert got == [0, 1, 2, 3, 4]


_KILLED_WRITER = textwrap.dedent("""
    import sys, time
    import can, cantools
    from hil.log.writer import RunLogWriter

    db = cantools.database.load_file(sys.argv[2], strict=True)
    m = db.get_message_by_name("PLANT_Sensors")
    writer = RunLogWriter(sys.argv[1], db, metadata={"mode": "killed"})
    i, start, said = 0, time.time(), False
    while True:  # ~3400 frames/s in real time, stamped with the wall clock, as on the bench
        due = int((time.time() - start) * 3400)
        while i < due:
            data = m.encode({"Crc8": 0, "AliveCounter": i % 15, "ShaftAngle": i * 0.001, "MotorCurrent": 0.0})
            writer.write_frame(can.Message(timestamp=time.time(), arbitration_id=m.frame_id, is_extended_id=False,
                                               data=data), "PLANT")
            i += 1
        if not said and time.time() - start > float(sys.argv[3]):
            print("running", flush=True)
            said = True
        time.sleep(0.0005)
""")


def test_sigkilled_writer_loses_at_most_the_last_flush_interval(tmp_path):
    path = tmp_path / "killed.mcap"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]))
    proc = subprocess.Popen([sys.executable, "-c", _KILLED_WRITER, str(path), str(DBC_PATH), "0.45"],
                            stdout=subprocess.PIPE, cwd=tmp_path, env=env, text=True)
    try:
        assert proc.stdout.readline().strip() == "running"
        killed_at = time.time()
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.kill()
        proc.wait()
        proc.stdout.close()
    assert proc.returncode == -signal.SIGKILL
    with RunLogReader(path) as log:
        assert not log.complete
        assert any("recovered" in p for p in log.problems)
        assert log.metadata["hil"] == {"mode": "killed"}
        frames = [frame for frame, _ in log.iter_frames()]
        got = _indexes(log)
    assert got == list(range(len(got))) and len(got) == len(frames)
    assert len(got) > 3400 * 0.3
    lost_s = killed_at - frames[-1].timestamp
    # flush_interval_s (0.1 s) plus a margin for the flush itself and scheduling on a busy machine
    assert lost_s < 0.1 + 0.05, f"lost the last {lost_s * 1000:.0f} ms"


@pytest.fixture(scope="module")
def small_log(tmp_path_factory):
    db = cantools.database.load_file(str(DBC_PATH), strict=True)
    path = tmp_path_factory.mktemp("small") / "small.mcap"
    with RunLogWriter(path, db, metadata={"seed": "7"}, flush_interval_s=0.05) as writer:
        for i in range(400):  # 0.4 s of log time: 8 chunks
            writer.write_frame(_sensor_frame(db, i, T0 + i * 0.001), "PLANT")
    return path.read_bytes()


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(cut=st.floats(min_value=0.0, max_value=1.0))
def test_any_truncation_reads_a_prefix_or_raises_log_error(small_log, tmp_path, cut):
    path = tmp_path / "cut.mcap"
    n = int(len(small_log) * cut)
    path.write_bytes(small_log[:n])
    try:
        log = RunLogReader(path)
    except LogError as exc:
        assert str(path) in str(exc)
        assert n < 200  # only a cut inside the magic or the header is unreadable
        return
    with log:
        assert log.complete == (n == len(small_log))
        got = _indexes(log)
        assert got == list(range(len(got)))
        if not log.complete:
            assert log.problems


def test_corrupt_chunk_is_skipped_and_named(small_log, tmp_path):
    first = make_reader(io.BytesIO(small_log)).get_summary().chunk_indexes[0]
    data = bytearray(small_log)
    data[first.chunk_start_offset + first.chunk_length - 10] ^= 0xFF  # inside the first chunk's messages
    path = tmp_path / "corrupt.mcap"
    path.write_bytes(bytes(data))
    with RunLogReader(path) as log:
        got = _indexes(log)
        assert log.complete
        assert any("corrupt chunk" in p for p in log.problems)
    assert got and got == list(range(got[0], 400))


@pytest.mark.parametrize("content, what", [
    (b"", "empty"),
    (b"\x89MCA", "magic"),
    (b"VERSION \"x\"\nBO_ 1 X: 8 Y\n", "not an MCAP"),
])
def test_not_mcap_or_empty_is_log_error(tmp_path, content, what):
    path = tmp_path / "bad.mcap"
    path.write_bytes(content)
    with pytest.raises(LogError, match=what) as exc_info:
        RunLogReader(path)
    assert str(path) in str(exc_info.value)
    assert exc_info.value.exit_code == EXIT_USAGE


def test_missing_file_is_log_error(tmp_path):
    with pytest.raises(LogError, match="cannot open"):
        RunLogReader(tmp_path / "nope.mcap")


# -- hil info ----------------------------------------------------------------------------

def _info(path) -> str:
    out = io.StringIO()
    assert info.run(argparse.Namespace(log=str(path)), console=Console(file=out, width=140)) == 0
    return out.getvalue()


def test_info_shows_status_metadata_topics_and_verdict(log_path):
    text = _info(log_path)
    for expected in ("complete", "iepb_smc_step", "lockstep", "virtual:test", "brake_hil.dbc", "profile.toml",
                     "/can/frames", "/plant/truth", "PASS", "final_error", "overshoot", "rad"):
        assert expected in text, expected


def test_info_on_a_killed_log_says_recovered(small_log, tmp_path):
    path = tmp_path / "cut.mcap"
    path.write_bytes(small_log[: len(small_log) // 2])
    text = _info(path)
    assert "recovered" in text and "truncated" in text


def test_info_on_a_bad_log_is_log_error(tmp_path):
    path = tmp_path / "bad.mcap"
    path.write_text("hello")
    with pytest.raises(LogError):
        info.run(argparse.Namespace(log=str(path)), console=Console(file=io.StringIO()))


def test_hil_info_through_main(log_path, tmp_path, capsys):
    assert main(["info", str(log_path)]) == 0
    assert "/can/frames" in capsys.readouterr().out
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"")
    assert main(["info", str(bad)]) == EXIT_USAGE
    assert str(bad) in capsys.readouterr().err


def test_an_indexed_read_of_one_topic_reads_only_the_chunks_that_hold_it(tmp_path, monkeypatch):
    from hil.can.codec import load_dbc
    from hil.log.reader import RunLogReader
    from hil.log.writer import RunLogWriter

    db = load_dbc(Path(__file__).resolve().parent.parent / "dbc" / "brake_hil.dbc")
    path = tmp_path / "x.mcap"
    with RunLogWriter(path, db, flush_interval_s=0.01) as w:  # a chunk every 10 ms of log time
        for i in range(2000):
            w.write_frame(can.Message(timestamp=1.0 + i * 1e-3, arbitration_id=0x7FF, data=b"\x00"))
        w.write_json("/bench/verdict", int(3.1e9), {"outcome": "PASS"})
    reads: list[int] = []
    original = RunLogReader._read_chunk
    monkeypatch.setattr(RunLogReader, "_read_chunk", lambda self, ref: reads.append(ref.offset) or original(self, ref))
    with RunLogReader(path) as r:
        everything = [v for _t, v in r.iter_json("/bench/verdict")]
        all_chunks = len(reads)
        reads.clear()
        indexed = [v for _t, v in r.iter_json("/bench/verdict", indexed=True)]
    assert everything == indexed == [{"outcome": "PASS"}]
    assert all_chunks > 10 and len(reads) == 1
