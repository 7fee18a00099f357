"""Bad input gets one clear line and a non-zero exit, never a traceback (issue 6, item 4).

Through `hil.cli.main.main` as the console script calls it: profiles (malformed, unknown
keys, wrong units, out-of-range targets, bad overrides), DBCs (do not parse, lack a
role's message or signal), buses (not there, refused), a port in use, logs (truncated,
corrupt, not MCAP, empty, missing) for every command that reads one; then `hil log
recover` on each kind of damage, and frames with unknown IDs or wrong DLCs on a running
bench (ignored and counted by the ECU, the plant and the logger).
"""

from __future__ import annotations

import json
import re
import socket
import sys
import time
from pathlib import Path

import can
import pytest
from bench_process import PROFILE, ROOT, BenchProcess
from mcap.reader import make_reader
from reliability_summary import record

from hil.can.bus import BusSpec, open_bus
from hil.can.codec import load_dbc
from hil.can.embedded import EmbeddedBusServer
from hil.cli.main import main
from hil.errors import EXIT_BENCH, EXIT_USAGE
from hil.log.reader import RunLogReader
from hil.log.recover import RECOVER_METADATA, recover_log, scan
from hil.log.writer import RunLogWriter

DBC = ROOT / "dbc" / "brake_hil.dbc"


def _hil(capsys, *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    assert "Traceback" not in out + err, out + err
    return code, out, err


def _one_error_line(err: str, command: str) -> str:
    lines = [line for line in err.splitlines() if line.startswith(f"hil {command}: error:")]
    assert lines, err
    return lines[0]


# ---------------------------------------------------------------- profiles and DBCs

def _profile(tmp_path: Path, text: str, name: str = "bad.toml") -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


GOOD_HEAD = '[profile]\nname = "x"\nduration = "1 s"\n'

PROFILE_CASES = [
    # (profile text, extra args, what the error must say)
    ('[profile\nname = "x"\n', (), ["bad.toml:1: ", "not valid TOML"]),
    (GOOD_HEAD + "colour = 3\n", (), ["bad.toml:4: ", "key 'profile.colour'", "unknown key", "expected one of"]),
    (GOOD_HEAD + "[ecu]\ncontroller = 7\n", (), ["key 'ecu.controller'"]),
    ('[profile]\nname = "x"\nduration = "1 kg"\n', (), ["key 'profile.duration'", "time"]),
    ('[profile]\nname = "x"\n', (), ["key 'profile.duration'", "missing"]),
    (GOOD_HEAD + '[[requests]]\nat = "0.1 s"\nmode = "apply"\ntarget = "99999 rad"\n', (),
     ["key 'requests[0].target'", "above the allowed maximum"]),
    (GOOD_HEAD + '[[requests]]\nat = "0.1 s"\nmode = "squeeze"\ntarget = "100 rad"\n', (), ["key 'requests[0].mode'"]),
    (GOOD_HEAD + '[[verdicts]]\nmetric = "no_such_metric"\nmax = 1\n', (), ["no_such_metric"]),
    (GOOD_HEAD + '[station]\ndbc = "missing.dbc"\n', (), ["key 'station.dbc'", "does not exist"]),
    # the role map is the profile's, the message the DBC's: the error names the DBC and lists its messages
    (GOOD_HEAD + '[roles.command]\nmessage = "NOPE"\n', (), ["brake_hil.dbc", "'NOPE'", "ECU_MotorCommand"]),
    (None, ("--set", "target=99999"), ["--set target=99999", "above the allowed maximum"]),
    (None, ("--set", "target"), ["--set 'target'", "KEY=VALUE"]),
    (None, ("--set", "plant.no_such_parameter=1"), ["no_such_parameter"]),
]


@pytest.mark.parametrize(("text", "extra", "says"), PROFILE_CASES,
                         ids=[f"profile-{i}" for i in range(len(PROFILE_CASES))])
def test_bad_profiles_are_exit_2_with_file_key_and_expectation(tmp_path, capsys, text, extra, says):
    path = PROFILE if text is None else _profile(tmp_path, text)
    code, _, err = _hil(capsys, "run", str(path), "--lockstep", "--no-live", "--out", str(tmp_path), *extra)
    assert code == EXIT_USAGE, err
    line = _one_error_line(err, "run")
    assert path.name in line or "brake_hil.dbc" in line
    for text in says:
        assert text in err, (text, err)
    assert not list(tmp_path.glob("*.mcap"))  # refused before anything ran or was written
    record("bad input", bad_inputs=1)


def test_a_missing_profile_is_exit_2(tmp_path, capsys):
    code, _, err = _hil(capsys, "run", str(tmp_path / "nope.toml"), "--no-live")
    assert code == EXIT_USAGE and "profile not found" in _one_error_line(err, "run")
    record("bad input", bad_inputs=1)


DBC_TEXT = DBC.read_text()
DBC_CASES = [
    ("garbage\n", ["DBC does not load", "Invalid syntax"]),
    (DBC_TEXT.replace("MotorDuty", "MotorDutX"), ["role 'command'", "MotorDuty", "expected one of"]),
    (DBC_TEXT.replace("ECU_MotorCommand", "ECU_MotorCmd"), ["ECU_MotorCommand", "does not define"]),
    (DBC_TEXT[: len(DBC_TEXT) // 2], ["DBC does not load"]),
]


@pytest.mark.parametrize(("dbc", "says"), DBC_CASES, ids=["not-a-dbc", "no-signal", "no-message", "cut"])
def test_bad_dbcs_are_exit_2_naming_the_dbc_and_what_is_missing(tmp_path, capsys, dbc, says):
    (tmp_path / "x.dbc").write_text(dbc)
    path = _profile(tmp_path, GOOD_HEAD + '[station]\ndbc = "x.dbc"\n')
    code, _, err = _hil(capsys, "run", str(path), "--lockstep", "--no-live", "--out", str(tmp_path))
    assert code == EXIT_USAGE, err
    assert "x.dbc" in _one_error_line(err, "run")
    for text in says:
        assert text in err, (text, err)
    record("bad input", bad_inputs=1)


# ---------------------------------------------------------------- buses and ports

def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.parametrize(("bus", "code", "says"), [
    ("socketcan:vcan9", EXIT_USAGE, ["'vcan9' does not exist", "sudo ip link add dev vcan9 type vcan",
                                     "sudo ip link set up vcan9"]),
    ("nosuch:x", EXIT_USAGE, ["unknown CAN interface 'nosuch'"]),
    ("remote", EXIT_USAGE, ["bad bus"]),
    ("remote:ws://127.0.0.1:{port}/", EXIT_BENCH, ["cannot open CAN bus", "Connection refused", "hil bus serve"]),
], ids=["missing-vcan", "unknown-interface", "no-channel", "bus-down"])
def test_a_bus_that_is_not_there_is_a_clear_error(tmp_path, capsys, bus, code, says):
    bus = bus.format(port=_free_port())
    got, _, err = _hil(capsys, "run", str(PROFILE), "--no-live", "--out", str(tmp_path), "--bus", bus)
    assert got == code, err
    _one_error_line(err, "run")
    for text in says:
        assert text in err, (text, err)
    assert not list(tmp_path.glob("*.mcap"))
    record("bad input", bad_inputs=1)


def test_hil_bus_serve_on_a_port_in_use_is_exit_2(capsys):
    with EmbeddedBusServer() as taken:
        port = taken.port
        code, _, err = _hil(capsys, "bus", "serve", "--port", str(port))
    assert code == EXIT_USAGE, err
    line = _one_error_line(err, "bus")
    assert f"port {port} is in use" in line and "--port" in line
    record("bad input", bad_inputs=1)


# ---------------------------------------------------------------- logs

T0 = 1_700_000_000.0


def _synthetic_log(path: Path, seconds: float = 0.5, interval: float = 0.05) -> Path:
    """A log written by the bench's own writer: sensor frames at 1 kHz, events, a verdict."""
    db = load_dbc(DBC)
    m = db.get_message_by_name("PLANT_Sensors")
    with RunLogWriter(path, db, metadata={"profile": "synthetic", "mode": "lockstep"},
                      attachments=[("brake_hil.dbc", "text/x-dbc", DBC.read_bytes())],
                      flush_interval_s=interval) as w:
        w.write_json("/bench/events", round(T0 * 1e9), {"kind": "run_start"})
        for i in range(int(seconds * 1000)):
            data = m.encode({"Crc8": 0, "AliveCounter": i % 15, "ShaftAngle": i * 0.001, "MotorCurrent": 0.0})
            w.write_frame(can.Message(timestamp=T0 + i * 1e-3, arbitration_id=m.frame_id, is_extended_id=False,
                                      data=data), "plant")
        w.write_json("/bench/verdict", round((T0 + seconds) * 1e9), {"outcome": "PASS", "metrics": []})
    return path


def _chunks(path: Path) -> list:
    return [f.record for f in scan(path.read_bytes()) if f.kind == "chunk"]


@pytest.fixture
def logs(tmp_path) -> dict[str, Path]:
    good = _synthetic_log(tmp_path / "good.mcap")
    data = good.read_bytes()
    chunks = _chunks(good)
    middle = chunks[len(chunks) // 2]
    flipped = bytearray(data)
    flipped[middle.offset + 60] ^= 0x10  # inside the middle chunk's records
    out = {"good": good}
    for name, content in (("truncated", data[: middle.offset + 500]), ("corrupt", bytes(flipped)),
                          ("not-mcap", b"VERSION \"\"\nBO_ 1 X: 8 Y\n"), ("empty", b""),
                          ("magic-only", data[:8]), ("header-cut", data[:20])):
        path = tmp_path / f"{name}.mcap"
        path.write_bytes(content)
        out[name] = path
    out["missing"] = tmp_path / "missing.mcap"
    return out


LOG_COMMANDS = [("info",), ("export", "-f", "csv"), ("report", "--no-figures"), ("log", "recover")]


@pytest.mark.parametrize("kind", ["not-mcap", "empty", "magic-only", "header-cut", "missing"])
@pytest.mark.parametrize("command", LOG_COMMANDS, ids=[c[0] for c in LOG_COMMANDS])
def test_a_file_that_is_not_a_log_is_exit_2_naming_it(logs, capsys, command, kind):
    path = logs[kind]
    code, _, err = _hil(capsys, command[0], *command[1:], str(path))
    assert code == EXIT_USAGE, err
    assert path.name in _one_error_line(err, command[0])
    record("bad input", bad_inputs=1)


@pytest.mark.parametrize("kind", ["not-mcap", "empty", "missing"])
def test_replay_of_a_file_that_is_not_a_log_is_exit_2_before_any_bus(logs, capsys, kind):
    code, _, err = _hil(capsys, "replay", str(logs[kind]), "--bus", "virtual:never-opened")
    assert code == EXIT_USAGE and logs[kind].name in _one_error_line(err, "replay")
    record("bad input", bad_inputs=1)


@pytest.mark.parametrize("kind", ["truncated", "corrupt"])
@pytest.mark.parametrize("command", LOG_COMMANDS, ids=[c[0] for c in LOG_COMMANDS])
def test_a_damaged_log_is_read_as_far_as_it_goes_and_the_damage_named(logs, capsys, command, kind, tmp_path):
    path = logs[kind]
    code, out, err = _hil(capsys, command[0], *command[1:], str(path))
    assert code == 0, err
    text = (out + err).replace("\n", " ")
    assert ("truncated" if kind == "truncated" else "corrupt chunk" if command[0] != "log" else "corrupt") in text, text
    record("bad input", bad_inputs=1)


@pytest.mark.parametrize("kind", ["truncated", "corrupt"])
def test_a_damaged_log_replays_what_it_holds(logs, capsys, kind):
    code, out, err = _hil(capsys, "replay", str(logs[kind]), "--bus", "virtual:replay-bad", "--speed", "50")
    assert code == 0, err
    assert "frames sent" in out and "warning:" in out
    record("bad input", bad_inputs=1)


# ---------------------------------------------------------------- hil log recover on each kind of damage

def _plain(path: Path) -> tuple[int, object, dict, set]:
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        n = sum(1 for _ in reader.iter_messages())
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        attached = {a.name for a in reader.iter_attachments()}
    return n, summary, meta, attached


def _messages(path: Path) -> list[tuple[str, int, bytes]]:
    with RunLogReader(path) as log:
        return sorted((topic, t, json.dumps(o, sort_keys=True).encode()) for topic in log.topics()
                      for t, o in log.iter_json(topic))


def test_recover_of_a_complete_log_is_the_same_log(logs, tmp_path):
    out = tmp_path / "copy.mcap"
    rec = recover_log(logs["good"], out)
    assert rec.source_complete and not rec.problems and rec.lossless
    n, summary, meta, attached = _plain(out)
    assert n == rec.messages == len(_messages(logs["good"])) and _messages(out) == _messages(logs["good"])
    assert meta["hil"] == {"profile": "synthetic", "mode": "lockstep"} and RECOVER_METADATA in meta
    assert attached == {"brake_hil.dbc"} and summary.chunk_indexes and summary.attachment_indexes


def test_recover_keeps_the_complete_messages_of_a_cut_chunk_and_says_so(logs, tmp_path, capsys):
    good = _messages(logs["good"])
    out = tmp_path / "cut.recovered.mcap"
    code, text, _ = _hil(capsys, "log", "recover", str(logs["truncated"]), "-o", str(out))
    assert code == 0
    got = _messages(out)
    assert got and set(got) <= set(good)
    frames = [m for m in got if m[0] == "/can/PLANT_Sensors"]
    assert [round(json.loads(m[2])["ShaftAngle"] * 1000) for m in frames] == list(range(len(frames)))  # a prefix
    flat = " ".join(text.split())
    assert re.search(r"chunk at byte \d+ truncated \(\d+ of its bytes are missing\): \d+ messages recovered of it",
                     flat), flat
    assert "no footer" in flat
    n, summary, meta, _ = _plain(out)
    assert n == len(got) and summary.statistics.message_count == n
    assert json.loads(meta[RECOVER_METADATA]["problems"])  # the recover record says what was lost
    with RunLogReader(logs["truncated"]) as killed:  # the reader salvages the same
        assert sum(killed.topics().values()) == n
        assert any("messages recovered of it" in p for p in killed.problems)


def test_recover_skips_a_chunk_that_fails_its_crc_or_keeps_it_unverified(logs, tmp_path):
    good = _messages(logs["good"])
    rec = recover_log(logs["corrupt"], tmp_path / "a.mcap")
    assert rec.chunks_skipped == 1 and rec.messages_dropped > 0
    assert any("corrupt" in p and "messages lost" in p for p in rec.problems)
    assert set(_messages(tmp_path / "a.mcap")) <= set(good)
    assert len(_messages(tmp_path / "a.mcap")) == len(good) - rec.messages_dropped
    kept = recover_log(logs["corrupt"], tmp_path / "b.mcap", keep_corrupt=True)
    assert kept.messages > rec.messages and any("unverified messages kept" in p for p in kept.problems)


def test_recover_resumes_after_a_corrupt_record_length_at_the_next_chunk(logs, tmp_path):
    data = bytearray(logs["good"].read_bytes())
    chunks = _chunks(logs["good"])
    victim = chunks[2]
    # its record length far past the end of the file (its records' own length still right)
    data[victim.offset + 1:victim.offset + 9] = (2**63).to_bytes(8, "little")
    bad = tmp_path / "length.mcap"
    bad.write_bytes(bytes(data))
    rec = recover_log(bad, tmp_path / "l.mcap")
    assert len(_messages(tmp_path / "l.mcap")) == len(_messages(logs["good"]))  # nothing lost
    assert any("record length is corrupt" in p for p in rec.problems), rec.problems
    # the opcode of a chunk damaged: still recognised as the chunk it is (its CRC checks)
    data = bytearray(logs["good"].read_bytes())
    data[victim.offset] = 0x86
    bad.write_bytes(bytes(data))
    rec = recover_log(bad, tmp_path / "o.mcap")
    assert any("damaged opcode" in p for p in rec.problems), rec.problems
    assert len(_messages(tmp_path / "o.mcap")) == len(_messages(logs["good"]))
    # junk in the middle: skipped, the walk resumes at the next chunk whose CRC checks
    data = bytearray(logs["good"].read_bytes())
    data[victim.offset:victim.offset + 40] = b"\x42" * 40
    bad.write_bytes(bytes(data))
    rec = recover_log(bad, tmp_path / "j.mcap")
    assert any("resumed at the chunk at byte" in p for p in rec.problems), rec.problems
    after = {m for m in _messages(tmp_path / "j.mcap")}
    assert after <= set(_messages(logs["good"])) and len(after) >= len(_messages(logs["good"])) - 2 * victim.messages
    record("bad input", bad_inputs=4, note="hil log recover: cut chunk, CRC failure, corrupt length, damaged "
                                           "opcode, junk: each named, the rest recovered")


def test_recover_never_writes_over_its_source(logs, capsys):
    before = logs["truncated"].read_bytes()
    code, _, err = _hil(capsys, "log", "recover", str(logs["truncated"]), "-o", str(logs["truncated"]))
    assert code == EXIT_USAGE and "never changes the log" in err
    assert logs["truncated"].read_bytes() == before
    assert not list(logs["truncated"].parent.glob(".*.partial"))


# ---------------------------------------------------------------- frames on a running bench

@pytest.mark.slow
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="/proc")
def test_frames_with_unknown_ids_or_wrong_dlcs_are_ignored_and_counted(tmp_path):
    """Injected on the bench's own bus mid-run (lockstep): the run goes on, every receiver counts them."""
    db = load_dbc(DBC)
    command = db.get_message_by_name("ECU_MotorCommand")
    n_unknown, n_short, n_long = 40, 25, 25
    with BenchProcess(tmp_path, "--engine", "processes", lockstep=True, duration=4) as bench:  # (on a bus)
        bench.wait_running()
        bus = bench.metadata()["bus"]
        with open_bus(BusSpec.parse(bus)) as injector:
            for i in range(max(n_unknown, n_short, n_long)):
                if i < n_unknown:
                    injector.send(can.Message(arbitration_id=0x7F0 + i % 8, is_extended_id=False, data=bytes(8)))
                if i < n_short:
                    injector.send(can.Message(arbitration_id=command.frame_id, is_extended_id=False, data=b"\x01\x02"))
                if i < n_long:
                    injector.send(can.Message(arbitration_id=command.frame_id, is_extended_id=False, data=bytes(8)))
                time.sleep(0.005)
        rc = bench.finish(120)
        output = bench.out + bench.err
    assert rc == 0, output  # the run went on to its verdicts, and they pass: the frames were ignored
    with RunLogReader(bench.log) as log:
        stats = log.metadata["hil.log.stats"]
        reports = {e["process"]: e["report"] for _, e in log.iter_json("/bench/events") if e["kind"] == "process_stop"}
        verdict = [o for _, o in log.iter_json("/bench/verdict")][-1]
    reasons = json.loads(stats["undecodable_reasons"])
    logged_unknown = sum(v for k, v in reasons.items() if k.startswith("unknown frame ID 0x7F"))
    assert logged_unknown == n_unknown, reasons  # the logger saw every one, logged it raw and counted it
    assert reasons.get("ECU_MotorCommand: 2 data bytes, the DBC says 4") == n_short, reasons
    assert reasons.get("ECU_MotorCommand: 8 data bytes, the DBC says 4") == n_long, reasons
    ecu, plant = reports["ecu"], reports["plant"]
    assert ecu["frames_unknown"] >= n_unknown, ecu
    assert ecu["rejected"] >= n_short + n_long, ecu  # the ECU does not take a command-ID frame of another length
    assert plant["frames_unknown"] >= n_unknown, plant
    assert plant["rejected"] >= n_short + n_long, plant  # nor does the plant, to which commands are addressed
    assert verdict["outcome"] in ("PASS", "FAIL") and not any(
        v["metric"] == "ecu_faults" and not v["passed"] for v in verdict["verdicts"]), verdict
    record("bad input", bad_inputs=n_unknown + n_short + n_long,
           note=f"frames on the bus: {n_unknown} unknown IDs, {n_short} short and {n_long} long commands: "
                f"ECU counted {ecu['frames_unknown']} unknown / {ecu['rejected']} rejected, plant "
                f"{plant['frames_unknown']} unknown / {plant['rejected']} rejected, logger {sum(reasons.values())} "
                f"undecodable; run {verdict['outcome']}")
