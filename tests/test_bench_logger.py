"""The bench's logger on its own (handle() called directly, no thread, no bus)."""

from __future__ import annotations

import threading

from hil.bench.logger import BusLogger
from hil.bench.record import RunRecord
from hil.bench.states import EcuStates
from hil.can.codec import FrameCodec
from hil.log.reader import RunLogReader
from hil.log.writer import RunLogWriter


class Driver:
    """A lockstep driver that counts the commands the logger reports."""

    tick, dt, base = 3, 1e-3, 100.0

    def __init__(self):
        self.commands = 0

    def command_seen(self) -> None:
        self.commands += 1

    def turn_next(self) -> bool:
        return False


def test_frames_are_logged_and_state_changes_named_by_the_dbc(tmp_path):
    codec = FrameCodec.from_file()
    writer = RunLogWriter(tmp_path / "l.mcap", codec.db)
    rec = RunRecord()
    rec.t0 = 0.0
    states = EcuStates({1: "APPLY", 3: "HOLD"})  # not the DBC's own numbering
    logger = BusLogger(None, codec, writer, rec, {}, threading.Lock(), states)
    logger.t0 = 10.0
    for k, (t, state) in enumerate([(10.1, 1), (10.2, 1), (10.3, 3)]):
        msg = codec["status"].encode({"state": state}, k, timestamp=t)
        logger.handle(msg)
    assert [(t, s) for t, s, _fc in logger.state_changes] == [(10.1, 1), (10.3, 3)]
    assert [c["state"] for c in logger.run_state_changes()] == ["APPLY", "HOLD"]
    assert logger.first_seen["status"] == 10.1 and logger.latest_bus_time == 10.3
    writer.close()
    with RunLogReader(tmp_path / "l.mcap") as r:
        events = [e for _t, e in r.iter_json("/bench/events")]
    assert [(e["state"], round(e["t"], 6)) for e in events] == [("APPLY", 0.1), ("HOLD", 0.3)]


def test_in_lockstep_the_frame_takes_the_ticks_time_and_a_command_ends_the_turn(tmp_path):
    codec = FrameCodec.from_file()
    writer = RunLogWriter(tmp_path / "l.mcap", codec.db)
    logger = BusLogger(None, codec, writer, RunRecord(), {}, threading.Lock())
    logger.lockstep = driver = Driver()
    msg = codec["command"].encode({"duty": 10.0, "enable": 1}, 0, timestamp=5.0)
    logger.handle(msg)
    assert driver.commands == 1 and msg.timestamp == 100.0 + 3e-3
    logger.handle(codec["request"].encode({}, 0), "bench")  # the bench's own frames end no turn
    assert driver.commands == 1
    writer.close()
