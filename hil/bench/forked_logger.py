"""The turns engine's logger: the bench's thread only stamps frames and takes its turn; a forked process
decodes, logs and records them.

In the turns engine one thread runs the plant, the ECU and the bench. What the bench's logger
does per frame (decode it, write it to MCAP, keep it in the run record, follow the ECU's state)
costs about as much as the two parties' work, and none of it decides the run's next frame: only
"was this the ECU's last frame of the tick?" does. So here the bench's side (`ForkedLogger`, on
the TurnBus in the logger's place) stamps each frame with its tick's time, answers that question
(the command frame, decoded; the ECU's sync frame) and hands the frame to the log process
(hil.log.writer_process with a `RecordingSink`), where a `BusLogger` takes it exactly as it would
have here: same order, same record, same log bytes. At the end `collect()` brings the record and
the ECU's state changes back for judging.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Mapping
from typing import Any

import can

from hil.bench.logger import BusLogger, TurnDriver
from hil.bench.record import RunRecord
from hil.bench.states import EcuStates
from hil.can.codec import FrameCodec
from hil.lockstep import sync_id, sync_party
from hil.log.writer import RunLogWriter
from hil.log.writer_process import Frame, WriterProcess, frame_fields


class RecordingSink:
    """In the log process: a BusLogger (no bus, no thread) that takes the frames the bench hands over."""

    def __init__(self, writer: RunLogWriter, codec: FrameCodec, senders: dict[int, str], states: EcuStates,
                 diag_frames: Mapping[tuple[int, bool], str] | None = None):
        self.record = RunRecord(diag_frames=diag_frames)
        self.record.t0 = 0.0  # lockstep: record times are simulated time from tick 0
        self.logger = BusLogger(None, codec, writer, self.record, senders, threading.Lock(), states)
        self.logger.t0 = 0.0

    def take(self, fields: tuple, sender: str | None, t: float) -> None:
        self.logger.take(Frame(fields), sender, t, lockstep=True)

    def collect(self) -> tuple[RunRecord, list[tuple[float, int, int]], dict[str, dict[str, float]]]:
        lg = self.logger
        return self.record, lg.state_changes, lg.latest


def recording_sink(codec: FrameCodec, senders: dict[int, str], states: EcuStates,
                   diag_frames: Mapping[tuple[int, bool], str] | None = None) -> Callable[[RunLogWriter], Any]:
    """The sink factory WriterProcess calls in the child."""
    return lambda writer: RecordingSink(writer, codec, senders, states, diag_frames)


class ForkedLogger:
    """The bench's node on the TurnBus in the turns engine: BusLogger's face, its work in the log process."""

    def __init__(self, writer: WriterProcess, codec: FrameCodec, states: EcuStates):
        self.writer, self.codec, self.states = writer, codec, states
        self.lockstep: TurnDriver | None = None
        self.tap: Callable[[can.Message], object] | None = None  # the end-of-run UDS link's feed
        self.error: BaseException | None = None
        self.t0: float | None = None
        self.latest: dict[str, dict[str, float]] = {}  # from the log process, once collected
        self.state_changes: list[tuple[float, int, int]] = []
        self.first_seen: dict[str, float] = {}
        self.latest_bus_time = 0.0
        self.last_rx_wall = time.time()
        self._sync_id = sync_id(codec.db)
        # the sync frames' ID is no role's (hil.lockstep.sync_id), so a frame on it is a sync frame or nothing
        self._sync = (self._sync_id, False) if codec.lookup(can.Message(arbitration_id=self._sync_id,
                                                                        is_extended_id=False)) is None else None
        cmd = codec["command"].dbc_message
        self._command = (cmd.frame_id, bool(cmd.is_extended_frame))

    def handle(self, msg: can.Message, sender: str | None = None) -> None:
        ls = self.lockstep
        t = ls.tick * ls.dt
        msg.timestamp = ls.base + t
        self.latest_bus_time = t
        self.writer.call("take", frame_fields(msg), sender, t)
        if sender is not None:
            return
        key = (msg.arbitration_id, msg.is_extended_id)
        if key == self._sync:
            party = sync_party(msg, self._sync_id)
            if party is not None:  # (as BusLogger: a sync frame is logged as its party's, fed to no tap)
                if party == "ecu":  # the ECU ended its turn without a command
                    ls.command_seen()
                return
        if self.tap is not None:
            self.tap(msg)
        if key == self._command and self.codec.decode(msg) is not None:
            ls.command_seen()  # as BusLogger: a command that decodes ends the ECU's turn

    def collect(self, record: RunRecord) -> None:
        """The record and the ECU's state changes from the log process, into `record` and here (for judging)."""
        got, self.state_changes, self.latest = self.writer.ask("collect")
        record.__dict__.update(got.__dict__)

    def run_state_changes(self) -> list[dict]:
        return [{"t": t, "state": self.states.name(st), "fault_code": fc} for t, st, fc in self.state_changes]


__all__ = ["ForkedLogger", "RecordingSink", "recording_sink"]
