"""Read a run log: a finished one through its summary and chunk index, a killed or
truncated one by a streaming scan of what is readable.

`RunLogReader(path)` never hands out half a record: a finished log (footer, summary)
is read through the mcap reader's summary (`SeekingReader.get_summary()`: channels,
statistics, chunk, metadata and attachment indexes). A log without a readable
footer/summary, as a SIGKILLed run leaves it, is scanned record by record up to the
first incomplete or corrupt one; `complete` is False then and `problems` says what was
missing. A chunk that fails its CRC is skipped (and named in `problems`) in both cases.
Not MCAP, empty, or not even a readable header: `LogError` naming the file.
"""

from __future__ import annotations

import base64
import binascii
import heapq
import io
import itertools
import json
import os
import struct
import zlib
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError, UnsupportedCompressionError
from mcap.opcode import Opcode
from mcap.reader import SeekingReader
from mcap.records import (
    Attachment,
    Channel,
    Chunk,
    DataEnd,
    Footer,
    Header,
    Message,
    Metadata,
    Schema,
)
from mcap.stream_reader import breakup_chunk

from hil.errors import LogError

MAGIC = b"\x89MCAP0\r\n"
_RECORD_HEAD = struct.Struct("<BQ")
_FOOTER_SIZE = 9 + 8 + 8 + 4
_FRAMES_TOPIC = "/can/frames"
_KNOWN_OPCODES = {int(op) for op in Opcode}


@dataclass(frozen=True)
class _ChunkRef:
    offset: int  # of the chunk record (its opcode byte)
    length: int  # of the whole record, header included
    start: int  # message_start_time
    end: int  # message_end_time


class RunLogReader:
    """A run log, finished or recovered. Use as a context manager.

    Attributes: path, complete, problems, metadata, attachments, profile, library.
    """

    def __init__(self, path: str | os.PathLike[str]):
        self.path = Path(path)
        self.complete = False
        self.problems: list[str] = []
        self.profile = ""  # the MCAP header's profile field
        self.library = ""
        self._schemas: dict[int, Schema] = {}
        self._channels: dict[int, Channel] = {}
        self._counts: dict[int, int] = {}
        self._chunks: list[_ChunkRef] = []
        self._loose: list[Message] = []  # messages outside chunks (unchunked files)
        self._metadata: list[Metadata] = []
        self._attachments: list[Attachment] = []
        self._time_range = (0, 0)
        try:
            self._file = open(self.path, "rb")
        except OSError as exc:
            raise LogError(f"cannot open: {exc.strerror or exc}", file=str(self.path)) from exc
        try:
            self._open()
        except LogError:
            self._file.close()
            raise
        except Exception as exc:  # anything the mcap parser raises on bytes it cannot make sense of
            self._file.close()
            raise LogError(f"unreadable MCAP: {type(exc).__name__}: {exc}", file=str(self.path)) from exc

    # -- context manager ---------------------------------------------------------------
    def __enter__(self) -> RunLogReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self._file.close()

    # -- the API -------------------------------------------------------------------------
    @property
    def metadata(self) -> dict[str, dict[str, str]]:
        """Metadata records by name (a name written twice: the later keys win)."""
        out: dict[str, dict[str, str]] = {}
        for record in self._metadata:
            out.setdefault(record.name, {}).update(record.metadata)
        return out

    @property
    def attachments(self) -> list[tuple[str, str, bytes]]:
        return [(a.name, a.media_type, a.data) for a in self._attachments]

    def topics(self) -> dict[str, int]:
        """Every topic of the log with its message count (0 for a channel without messages)."""
        out: dict[str, int] = {}
        for channel_id, channel in self._channels.items():
            out[channel.topic] = out.get(channel.topic, 0) + self._counts.get(channel_id, 0)
        return out

    def schema(self, topic: str) -> dict[str, Any] | None:
        """The decoded JSON schema of `topic`, or None (no such topic, or no schema)."""
        for channel in self._channels.values():
            if channel.topic == topic and channel.schema_id in self._schemas:
                try:
                    return json.loads(self._schemas[channel.schema_id].data)
                except ValueError:
                    return None
        return None

    def time_range(self) -> tuple[int, int]:
        """(first, last) message log time in ns; (0, 0) for a log without messages."""
        return self._time_range

    def iter_json(self, topic: str) -> Iterator[tuple[int, dict[str, Any]]]:
        """(log_time_ns, object) of each message on `topic`, in log-time order.

        A topic the log does not have yields nothing. A payload that is not a JSON
        object is skipped and named in `problems`.
        """
        for log_time, data in self._iter_payloads(topic):
            try:
                obj = json.loads(data)
            except ValueError as exc:
                self._problem(f"{topic} message at {log_time} ns is not JSON ({exc}); skipped")
                continue
            if not isinstance(obj, dict):
                self._problem(f"{topic} message at {log_time} ns is not a JSON object; skipped")
                continue
            yield log_time, obj

    def iter_frames(self) -> Iterator[tuple[can.Message, str | None]]:
        """(frame, sender) of each /can/frames message; frame.timestamp = log_time in s."""
        for log_time, obj in self.iter_json(_FRAMES_TOPIC):
            try:
                data = base64.b64decode(obj["data"], validate=True)
                frame = can.Message(timestamp=log_time / 1e9, arbitration_id=int(obj["id"]),
                                    is_extended_id=bool(obj["is_extended"]), is_remote_frame=bool(obj["is_rtr"]),
                                    is_error_frame=bool(obj["is_error"]), is_fd=bool(obj["is_fd"]),
                                    dlc=int(obj["dlc"]), data=data)
            except (KeyError, TypeError, ValueError, binascii.Error) as exc:
                self._problem(f"{_FRAMES_TOPIC} message at {log_time} ns is not a frame ({exc!r}); skipped")
                continue
            sender = obj.get("sender")
            yield frame, sender if isinstance(sender, str) else None

    # -- opening -------------------------------------------------------------------------
    def _open(self) -> None:
        f = self._file
        self._size = size = os.fstat(f.fileno()).st_size
        if size == 0:
            raise LogError("empty file, not an MCAP log", file=str(self.path))
        head = f.read(len(MAGIC))
        if head != MAGIC:
            if MAGIC.startswith(head):
                raise LogError(f"truncated to {size} bytes: ends inside the MCAP magic", file=str(self.path))
            raise LogError("not an MCAP file (it does not start with the MCAP magic)", file=str(self.path),
                           expected="an MCAP log written by hil run")
        header = self._read_header()
        self.profile, self.library = header.profile, header.library
        if not self._read_summary():
            self._scan()
        self._set_time_range()

    def _read_header(self) -> Header:
        f = self._file
        f.seek(len(MAGIC))
        head = f.read(_RECORD_HEAD.size)
        if len(head) < _RECORD_HEAD.size:
            raise LogError(f"truncated to {self._size} bytes: ends before the MCAP header record",
                           file=str(self.path))
        opcode, length = _RECORD_HEAD.unpack(head)
        if opcode != Opcode.HEADER:
            raise LogError(f"corrupt: the first record is not an MCAP header (opcode 0x{opcode:02X})",
                           file=str(self.path))
        if len(MAGIC) + _RECORD_HEAD.size + length > self._size:
            raise LogError(f"truncated to {self._size} bytes: ends inside the MCAP header record",
                           file=str(self.path))
        return Header.read(ReadDataStream(io.BytesIO(f.read(length))))

    def _read_summary(self) -> bool:
        """Read a finished file through its footer and summary; False if it has none usable."""
        f = self._file
        if self._size < 2 * len(MAGIC) + _FOOTER_SIZE:
            self._problem("no footer: the file ends before a footer could start (writer did not finish)")
            return False
        f.seek(self._size - len(MAGIC))
        if f.read(len(MAGIC)) != MAGIC:
            self._problem("no footer: the file does not end with the MCAP magic (writer did not finish; "
                          "truncated or killed)")
            return False
        f.seek(self._size - len(MAGIC) - _FOOTER_SIZE)
        opcode, length = _RECORD_HEAD.unpack(f.read(_RECORD_HEAD.size))
        if opcode != Opcode.FOOTER or length != _FOOTER_SIZE - _RECORD_HEAD.size:
            self._problem("corrupt footer: the record before the end magic is not a footer")
            return False
        footer = Footer.read(ReadDataStream(io.BytesIO(f.read(length))))
        if footer.summary_start == 0:
            return False  # finished, but without a summary: the scan reads it (and finds the footer)
        try:
            summary = _seeking_reader(f).get_summary()
            if summary is None or not summary.chunk_indexes:
                return False  # no chunk index (e.g. an unchunked file): the scan reads it
            if footer.summary_crc:
                f.seek(footer.summary_start)
                body = f.read(self._size - len(MAGIC) - _FOOTER_SIZE - footer.summary_start)
                crc = zlib.crc32(body + struct.pack("<BQQQ", Opcode.FOOTER, _FOOTER_SIZE - _RECORD_HEAD.size,
                                                    footer.summary_start, footer.summary_offset_start))
                if crc != footer.summary_crc:
                    raise McapError("summary CRC mismatch")
            metadata = list(_seeking_reader(f).iter_metadata())
            attachments = list(_seeking_reader(f).iter_attachments())
        except Exception as exc:
            self._problem(f"summary unreadable ({type(exc).__name__}: {exc}); read by scanning instead")
            return False
        self._schemas, self._channels = dict(summary.schemas), dict(summary.channels)
        self._chunks = sorted((_ChunkRef(ci.chunk_start_offset, ci.chunk_length, ci.message_start_time,
                                         ci.message_end_time) for ci in summary.chunk_indexes),
                              key=lambda c: c.offset)
        self._metadata, self._attachments = metadata, attachments
        if summary.statistics is not None:
            self._counts = dict(summary.statistics.channel_message_counts)
            stats = summary.statistics
            if stats.message_count:
                self._time_range = (stats.message_start_time, stats.message_end_time)
        else:  # another writer's file without statistics: count by reading
            for _, _, message in self._iter_messages(None):
                self._counts[message.channel_id] = self._counts.get(message.channel_id, 0) + 1
        self.complete = True
        return True

    def _scan(self) -> None:
        """Walk the records from the start, keeping every complete, valid one."""
        f, size, pos = self._file, self._size, len(MAGIC)
        seen_footer = seen_data_end = False
        counts: dict[int, int] = {}
        while pos < size:
            f.seek(pos)
            head = f.read(_RECORD_HEAD.size)
            if len(head) < _RECORD_HEAD.size:
                self._problem(f"truncated: the file ends inside a record header at byte {pos}")
                break
            opcode, length = _RECORD_HEAD.unpack(head)
            name = _opcode_name(opcode)
            if opcode not in _KNOWN_OPCODES and opcode < 0x80:
                self._problem(f"corrupt: unknown record opcode 0x{opcode:02X} at byte {pos}; nothing after it read")
                break
            end = pos + _RECORD_HEAD.size + length
            if end > size:
                self._problem(f"truncated: the file ends inside a {name} record at byte {pos} "
                              f"({end - size} of its {length + _RECORD_HEAD.size} bytes missing)")
                break
            body = f.read(length)
            stream = ReadDataStream(io.BytesIO(body))
            try:
                if opcode == Opcode.CHUNK:
                    chunk = Chunk.read(stream)
                    records = breakup_chunk(chunk, validate_crc=True)
                    n = 0
                    for record in records:
                        if isinstance(record, Schema):
                            self._schemas[record.id] = record
                        elif isinstance(record, Channel):
                            self._channels[record.id] = record
                        elif isinstance(record, Message):
                            counts[record.channel_id] = counts.get(record.channel_id, 0) + 1
                            n += 1
                    if n:
                        self._chunks.append(_ChunkRef(pos, end - pos, chunk.message_start_time,
                                                      chunk.message_end_time))
                elif opcode == Opcode.SCHEMA:
                    record = Schema.read(stream)
                    self._schemas[record.id] = record
                elif opcode == Opcode.CHANNEL:
                    record = Channel.read(stream)
                    self._channels[record.id] = record
                elif opcode == Opcode.MESSAGE:
                    record = Message.read(stream, length)
                    self._loose.append(record)
                    counts[record.channel_id] = counts.get(record.channel_id, 0) + 1
                elif opcode == Opcode.METADATA:
                    self._metadata.append(Metadata.read(stream))
                elif opcode == Opcode.ATTACHMENT:
                    self._attachments.append(Attachment.read(stream))
                elif opcode == Opcode.DATA_END:
                    DataEnd.read(stream)
                    seen_data_end = True
                elif opcode == Opcode.FOOTER:
                    Footer.read(stream)
                    seen_footer = True
                # other records (indexes, statistics, summary offsets) are not needed here
            except Exception as exc:
                if opcode == Opcode.CHUNK:  # length is sound, so the records after it can still be read
                    self._problem(_chunk_problem(pos, exc))
                else:
                    self._problem(f"corrupt {name} record at byte {pos} ({type(exc).__name__}: {exc}); "
                                  f"nothing after it read")
                    break
            pos = end
            if seen_footer:
                break
        self._counts = counts
        if seen_footer:
            f.seek(pos)
            self.complete = f.read(len(MAGIC)) == MAGIC
            if not self.complete:
                self._problem("the footer is not followed by the end magic")
        elif not seen_data_end and not any(p.startswith(("truncated", "corrupt")) for p in self.problems):
            self._problem(f"truncated: the file ends after byte {pos} with no data-end record or footer")
        if not self.complete:
            self._problem(f"recovered {sum(counts.values())} messages in {len(self._chunks)} complete chunks"
                          + (f" and {len(self._loose)} unchunked messages" if self._loose else ""))

    def _set_time_range(self) -> None:
        if self._time_range != (0, 0):
            return
        starts = [c.start for c in self._chunks] + [m.log_time for m in self._loose]
        ends = [c.end for c in self._chunks] + [m.log_time for m in self._loose]
        if starts:
            self._time_range = (min(starts), max(ends))

    # -- reading messages ------------------------------------------------------------------
    def _iter_payloads(self, topic: str) -> Iterator[tuple[int, bytes]]:
        ids = {cid for cid, ch in self._channels.items() if ch.topic == topic}
        if not ids:
            return
        for _, _, message in self._iter_messages(ids):
            yield message.log_time, message.data

    def _iter_messages(self, channel_ids: Iterable[int] | None) -> Iterator[tuple[int, int, Message]]:
        """Messages of these channels (None: all) in log-time order, file order among equal times.

        A heap of chunks (keyed by their first log time) and messages: a message is
        yielded only when no unread chunk could hold an earlier one (as mcap's reader does).
        """
        wanted = None if channel_ids is None else set(channel_ids)
        order = itertools.count()
        heap: list[tuple[int, int, int, Any]] = []
        for chunk in self._chunks:
            heap.append((chunk.start, 0, next(order), chunk))
        for message in self._loose:
            if wanted is None or message.channel_id in wanted:
                heap.append((message.log_time, 1, next(order), message))
        heapq.heapify(heap)
        while heap:
            log_time, kind, _, item = heapq.heappop(heap)
            if kind == 1:
                yield log_time, item.channel_id, item
                continue
            for message in self._read_chunk(item):
                if wanted is None or message.channel_id in wanted:
                    heapq.heappush(heap, (message.log_time, 1, next(order), message))

    def _read_chunk(self, ref: _ChunkRef) -> list[Message]:
        try:
            self._file.seek(ref.offset)
            opcode, length = _RECORD_HEAD.unpack(self._file.read(_RECORD_HEAD.size))
            if opcode != Opcode.CHUNK:
                raise McapError(f"expected a chunk record, found opcode 0x{opcode:02X}")
            body = self._file.read(length)
            if len(body) != length:
                raise McapError("chunk runs past the end of the file")
            chunk = Chunk.read(ReadDataStream(io.BytesIO(body)))
            return [r for r in breakup_chunk(chunk, validate_crc=True) if isinstance(r, Message)]
        except Exception as exc:
            self._problem(_chunk_problem(ref.offset, exc))
            return []

    def _problem(self, text: str) -> None:
        if text not in self.problems:
            self.problems.append(text)


def _chunk_problem(offset: int, exc: Exception) -> str:
    if isinstance(exc, UnsupportedCompressionError):
        return (f"chunk at byte {offset} skipped: {exc} (install the `zstandard` or `lz4` package "
                f"to read it)")
    return f"corrupt chunk at byte {offset} skipped ({type(exc).__name__}: {exc})"


def _seeking_reader(f: Any) -> SeekingReader:
    f.seek(0)  # SeekingReader checks the magic at the current position
    return SeekingReader(f, validate_crcs=True)


def _opcode_name(opcode: int) -> str:
    try:
        return Opcode(opcode).name.lower().replace("_", " ")
    except ValueError:
        return f"opcode 0x{opcode:02X}"


__all__ = ["RunLogReader"]
