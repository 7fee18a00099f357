"""Logs in and out of the bench: MCAP <-> the formats python-can writes and reads.

`export_log` puts a run's raw frames (`/can/frames`) through python-can's own writers
(ASC and BLF for Vector tools, CSV for a spreadsheet, candump `.log`, TRC, MF4 when
asammdf is installed), so a bench log opens where a real bench's would. `import_log`
goes the other way: any log python-can reads (a candump, a Vector ASC/BLF of a real
bench) becomes an MCAP run log decoded with the DBC, which `hil info` and the rest of
the tools take. A truncated MCAP exports what can be read and says what was not.

CAN FD frames keep their FD, bit-rate switch (BRS) and error state (ESI) flags through
ASC, BLF and candump `.log` (python-can's writers and readers carry them), and through
TRC: python-can's TRC writer skips FD frames, so the export writes them itself as TRC 2.1
has them (types FD, FB, FE, BI; the L column the DLC code), which python-can's reader reads.
CSV (python-can's columns) has no place for the flags: those frames read back as classic
ones, and the export says so in its problems.

Absolute time: MCAP, BLF, candump `.log` and TRC keep each frame's absolute timestamp. ASC keeps
offsets from the date of its `Begin Triggerblock` line (local time, to the millisecond, as Vector
writes it): the export writes that date with 3-digit milliseconds and its `date` line at the
measurement's start (python-can 4.6's writer gives 31.041 s as "31.41", and the export's own
time), and the import reads the frames at that date plus their offsets, as `BLF` frames are read,
taking python-can's 1- and 2-digit milliseconds for what they are.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any

import can

from hil.can.codec import DEFAULT_DBC, load_dbc
from hil.errors import InputError, LogError
from hil.log.reader import RunLogReader
from hil.log.writer import RunLogWriter
from hil.outputs import claim

#: --format -> file suffix python-can chooses its writer by
EXPORT_FORMATS = {"asc": ".asc", "blf": ".blf", "csv": ".csv", "log": ".log", "trc": ".trc", "mf4": ".mf4"}
IMPORT_SUFFIXES = (".asc", ".blf", ".csv", ".log", ".trc", ".mf4")


class _TrcWriter(can.TRCWriter):
    """python-can's TRC 2.1 writer, with the CAN FD frames it skips written as TRC 2.1 types FD (no flag),
    FB (BRS), FE (BRS and ESI), BI (ESI), the L column their DLC code."""

    _FD_TYPES = {(False, False): "FD", (True, False): "FB", (True, True): "FE", (False, True): "BI"}

    def on_message_received(self, msg: can.Message) -> None:
        if not msg.is_fd or msg.is_error_frame or msg.is_remote_frame:
            super().on_message_received(msg)
            return
        if self.first_timestamp is None:
            self.first_timestamp = msg.timestamp
        channel = can.util.channel2int(msg.channel)
        channel = self.channel if channel is None else channel + 1  # as python-can's writer numbers them
        line = self.FORMAT_MESSAGE.replace(" DT ", " {kind} ").format(
            msgnr=self.msgnr, time=(msg.timestamp - self.first_timestamp) * 1000,
            kind=self._FD_TYPES[(bool(msg.bitrate_switch), bool(msg.error_state_indicator))], channel=channel,
            id=f"{msg.arbitration_id:07X}" if msg.is_extended_id else f"{msg.arbitration_id:04X}",
            dir="Rx" if msg.is_rx else "Tx", dlc=can.util.len2dlc(len(msg.data)),
            data=" ".join(f"{b:02X}" for b in msg.data))
        self.msgnr += 1
        self.log_event(line, msg.timestamp)


class _AscWriter(can.ASCWriter):
    """python-can's ASC writer, its header dates with 3-digit milliseconds, its `date` line the measurement's
    start (`start`, epoch s) where python-can writes the time of the export."""

    def __init__(self, file: str, start: float | None = None) -> None:
        self._date = start
        super().__init__(file)

    def _format_header_datetime(self, dt: datetime) -> str:
        if self._date is not None:  # the first call: the `date` line, written as the file opens
            dt, self._date = datetime.fromtimestamp(self._date), None
        return f"{dt:%a %b %d %H:%M:%S}.{dt.microsecond // 1000:03d} {dt:%Y}"


class _AscReader(can.ASCReader):
    """python-can's ASC reader with absolute timestamps (each trigger block's date plus the frames' offsets).
    Header dates with 1 or 2 digits of milliseconds (python-can's writer: "31.41" for 31.041 s; Vector writes
    3) are read as those milliseconds; a date it cannot read leaves the times relative (`undated`)."""

    undated = False

    def __init__(self, file: str) -> None:
        super().__init__(file, relative_timestamp=False)

    def _datetime_to_timestamp(self, datetime_string: str) -> float:  # python-can calls it on the instance
        padded = re.sub(r"(\d{1,2}:\d{2}:\d{2})\.(\d{1,2})(?=\s)", lambda m: f"{m[1]}.{int(m[2]):03d}",
                        datetime_string)
        try:
            return can.ASCReader._datetime_to_timestamp(padded)
        except ValueError:
            self.undated = True
            return 0.0


def _reader(src: Path) -> Any:
    if src.suffix.lower() == ".asc":
        return _AscReader(str(src))
    try:
        return can.LogReader(str(src))
    except ImportError as exc:
        raise InputError(f"python-can cannot read {src.suffix} here: {exc}", file=str(src)) from exc


def _writer(out: Path, fmt: str, start: float | None = None) -> can.Listener:
    if fmt == "trc":
        return _TrcWriter(str(out))
    if fmt == "asc":
        return _AscWriter(str(out), start)
    try:
        return can.Logger(str(out))
    except ImportError as exc:  # MF4 needs asammdf
        raise InputError(f"python-can cannot write {fmt} here: {exc}",
                         expected="pip install asammdf, for MF4") from exc


@dataclass
class Transfer:
    frames: int = 0
    source_complete: bool = True
    problems: list[str] = field(default_factory=list)


def export_log(src: Path, fmt: str, out: Path | None = None, *, overwrite: bool = False) -> tuple[Path, Transfer]:
    """The run's frames into `out` (default: SRC with the format's suffix); an existing `out` only with overwrite."""
    if fmt not in EXPORT_FORMATS:
        raise InputError(f"unknown export format {fmt!r}", expected="one of " + ", ".join(EXPORT_FORMATS))
    out = out or src.with_suffix(EXPORT_FORMATS[fmt])
    if out.suffix.lower() != EXPORT_FORMATS[fmt]:
        raise InputError(f"output file {out} does not end in {EXPORT_FORMATS[fmt]}",
                         expected=f"a {EXPORT_FORMATS[fmt]} file for --format {fmt}")
    claim(out, overwrite=overwrite, key="-o", source=src)
    stats = Transfer()
    fd_frames = 0
    with RunLogReader(src) as reader:
        start = reader.time_range()[0] / 1e9 if reader.topics().get("/can/frames") else None
        with _writer(out, fmt, start) as writer:
            for frame, _sender in reader.iter_frames():
                writer.on_message_received(frame)
                stats.frames += 1
                fd_frames += frame.is_fd
        stats.source_complete = reader.complete
        stats.problems = list(reader.problems)
    if fd_frames and fmt == "csv":
        stats.problems.append(f"CSV (python-can's columns) has no FD, BRS or ESI flag: {fd_frames} CAN FD frames "
                              "read back as classic ones (asc, blf, log and trc keep them)")
    return out, stats


def _senders(db) -> dict[int, str]:
    return {m.frame_id: m.senders[0].lower() for m in db.messages if m.senders}


def import_log(src: Path, out: Path | None = None, dbc: Path = DEFAULT_DBC, *,
               overwrite: bool = False) -> tuple[Path, Transfer]:
    """A python-can log as an MCAP run log at `out` (default: SRC with .mcap); an existing `out` only with
    overwrite (the default name is often the run log the file was exported from)."""
    if not src.is_file():
        raise LogError("log not found", file=str(src))
    if src.suffix.lower() not in IMPORT_SUFFIXES:
        raise InputError(f"cannot import {src.suffix or 'a file without suffix'}", file=str(src),
                         expected="a python-can log: " + ", ".join(IMPORT_SUFFIXES))
    db = load_dbc(dbc)
    out = claim(out or src.with_suffix(".mcap"), overwrite=overwrite, key="-o", source=src)
    senders = _senders(db)
    stats = Transfer()
    metadata = {"mode": "imported", "source": str(src), "source_format": src.suffix.lower().lstrip("."),
                "dbc": str(dbc)}
    reader = _reader(src)
    with RunLogWriter(out, db, metadata=metadata, attachments=[(Path(dbc).name, "text/x-dbc", Path(dbc).read_bytes())],
                      topic_aliases={n: t for n, t in (("PLANT_Truth", "/plant/truth"),
                                                      ("ECU_Internals", "/ecu/internals"))
                                     if n in {m.name for m in db.messages}}) as writer:
        try:
            for msg in reader:
                if msg.is_fd and not msg.is_remote_frame:
                    msg.dlc = len(msg.data)  # the length, as python-can's FD frames have it (TRC gives the DLC code)
                writer.write_frame(msg, senders.get(msg.arbitration_id))
                stats.frames += 1
        except (ValueError, OSError, EOFError) as exc:  # a log cut short: keep what was read
            stats.source_complete = False
            stats.problems.append(f"{src}: stopped reading after {stats.frames} frames: {exc}")
        finally:
            reader.stop()
    if isinstance(reader, _AscReader) and stats.frames and (reader.undated or not reader.start_time):
        stats.problems.append(f"{src}: no date in the ASC header that could be read: the frames' times are "
                              "offsets from 0 s, not absolute")
    return out, stats
