"""Logs in and out of the bench: MCAP <-> the formats python-can writes and reads.

`export_log` puts a run's raw frames (`/can/frames`) through python-can's own writers
(ASC and BLF for Vector tools, CSV for a spreadsheet, candump `.log`, TRC, MF4 when
asammdf is installed), so a bench log opens where a real bench's would. `import_log`
goes the other way: any log python-can reads (a candump, a Vector ASC/BLF of a real
bench) becomes an MCAP run log decoded with the DBC, which `hil info` and the rest of
the tools take. A truncated MCAP exports what can be read and says what was not.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import can

from hil.can.codec import DEFAULT_DBC, load_dbc
from hil.errors import InputError, LogError
from hil.log.reader import RunLogReader
from hil.log.writer import RunLogWriter

#: --format -> file suffix python-can chooses its writer by
EXPORT_FORMATS = {"asc": ".asc", "blf": ".blf", "csv": ".csv", "log": ".log", "trc": ".trc", "mf4": ".mf4"}
IMPORT_SUFFIXES = (".asc", ".blf", ".csv", ".log", ".trc", ".mf4")


@dataclass
class Transfer:
    frames: int = 0
    source_complete: bool = True
    problems: list[str] = field(default_factory=list)


def export_log(src: Path, fmt: str, out: Path | None = None) -> tuple[Path, Transfer]:
    if fmt not in EXPORT_FORMATS:
        raise InputError(f"unknown export format {fmt!r}", expected="one of " + ", ".join(EXPORT_FORMATS))
    out = out or src.with_suffix(EXPORT_FORMATS[fmt])
    if out.suffix.lower() != EXPORT_FORMATS[fmt]:
        raise InputError(f"output file {out} does not end in {EXPORT_FORMATS[fmt]}",
                         expected=f"a {EXPORT_FORMATS[fmt]} file for --format {fmt}")
    stats = Transfer()
    with RunLogReader(src) as reader:
        try:
            writer = can.Logger(str(out))
        except ImportError as exc:  # MF4 needs asammdf
            raise InputError(f"python-can cannot write {fmt} here: {exc}",
                             expected="pip install asammdf, for MF4") from exc
        with writer:
            for frame, _sender in reader.iter_frames():
                writer.on_message_received(frame)
                stats.frames += 1
        stats.source_complete = reader.complete
        stats.problems = list(reader.problems)
    return out, stats


def _senders(db) -> dict[int, str]:
    return {m.frame_id: m.senders[0].lower() for m in db.messages if m.senders}


def import_log(src: Path, out: Path | None = None, dbc: Path = DEFAULT_DBC) -> tuple[Path, Transfer]:
    if not src.is_file():
        raise LogError("log not found", file=str(src))
    if src.suffix.lower() not in IMPORT_SUFFIXES:
        raise InputError(f"cannot import {src.suffix or 'a file without suffix'}", file=str(src),
                         expected="a python-can log: " + ", ".join(IMPORT_SUFFIXES))
    db = load_dbc(dbc)
    out = out or src.with_suffix(".mcap")
    if out.resolve() == src.resolve():
        raise InputError("the MCAP would overwrite the source", file=str(out))
    senders = _senders(db)
    stats = Transfer()
    metadata = {"mode": "imported", "source": str(src), "source_format": src.suffix.lower().lstrip("."),
                "dbc": str(dbc)}
    try:
        reader = can.LogReader(str(src))
    except ImportError as exc:
        raise InputError(f"python-can cannot read {src.suffix} here: {exc}", file=str(src)) from exc
    with RunLogWriter(out, db, metadata=metadata, attachments=[(Path(dbc).name, "text/x-dbc", Path(dbc).read_bytes())],
                      topic_aliases={n: t for n, t in (("PLANT_Truth", "/plant/truth"),
                                                      ("ECU_Internals", "/ecu/internals"))
                                     if n in {m.name for m in db.messages}}) as writer:
        try:
            for msg in reader:
                writer.write_frame(msg, senders.get(msg.arbitration_id))
                stats.frames += 1
        except (ValueError, OSError, EOFError) as exc:  # a log cut short: keep what was read
            stats.source_complete = False
            stats.problems.append(f"{src}: stopped reading after {stats.frames} frames: {exc}")
        finally:
            reader.stop()
    return out, stats
