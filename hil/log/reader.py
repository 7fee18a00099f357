"""Read a run log: a finished one through its summary and chunk index, a killed or
truncated one by a streaming scan of what is readable.

`RunLogReader(path)` never hands out half a record: a finished log (footer, summary)
is read through the mcap reader's summary (`SeekingReader.get_summary()`: channels,
statistics, chunk, metadata and attachment indexes). A log without a readable
footer/summary, as a SIGKILLed run leaves it, is walked record by record with the
strict scan of `hil.log.recover` (every field checked against the bytes that are
there): the chunks whose CRC checks, the complete records of a chunk cut by the end of
the file, and, past unreadable bytes, whatever follows from the next chunk whose CRC
checks; `complete` is False then and `problems` says what was missing or skipped. A
chunk that fails its CRC is skipped (and named in `problems`) in both cases.
Not MCAP, empty, or not even a readable header: `LogError` naming the file; nothing
else is raised for what a file holds, and every read is bounded by the file's size.
"""

from __future__ import annotations

import base64
import binascii
import heapq
import io
import itertools
import json
import mmap
import os
import struct
import zlib
from collections import Counter
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.reader import SeekingReader
from mcap.records import Attachment, Channel, Footer, Header, Message, Metadata, Schema

from hil.errors import LogError
from hil.log.recover import MAGIC, ChunkScan, check_magic, file_bytes, scan, scan_chunk

_RECORD_HEAD = struct.Struct("<BQ")
_FOOTER_SIZE = 9 + 8 + 8 + 4
_FRAMES_TOPIC = "/can/frames"


@dataclass(frozen=True)
class _ChunkRef:
    offset: int  # of the chunk record (its opcode byte)
    length: int  # of the whole record, header included
    start: int  # message_start_time
    end: int  # message_end_time
    #: the channels with messages in it, from the summary's chunk index (None: not known, read it to see)
    channels: frozenset[int] | None = None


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
        self._buf: Any = b""
        try:
            self._file = open(self.path, "rb")
        except OSError as exc:
            raise LogError(f"cannot open: {exc.strerror or exc}", file=str(self.path)) from exc
        try:
            self._open()
        except LogError:
            self.close()
            raise
        except Exception as exc:  # anything the mcap parser raises on bytes it cannot make sense of
            self.close()
            raise LogError(f"unreadable MCAP: {type(exc).__name__}: {exc}", file=str(self.path)) from exc

    # -- context manager ---------------------------------------------------------------
    def __enter__(self) -> RunLogReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        if isinstance(self._buf, mmap.mmap):
            self._buf.close()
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

    def iter_json(self, topic: str, *, indexed: bool = False) -> Iterator[tuple[int, dict[str, Any]]]:
        """(log_time_ns, object) of each message on `topic`, in log-time order.

        A topic the log does not have yields nothing. A payload that is not a JSON
        object is skipped and named in `problems`. indexed: read only the chunks the summary's
        index lists for the topic (a suite reading each case's verdict: ~10x faster); a chunk
        damaged elsewhere in the file then goes unnoticed, so what reports on a log reads all.
        """
        for log_time, data in self._iter_payloads(topic, indexed):
            obj = self._json_object(topic, log_time, data)
            if obj is not None:
                yield log_time, obj

    def iter_json_topics(self, topics: Iterable[str]) -> Iterator[tuple[str, int, dict[str, Any]]]:
        """(topic, log_time_ns, object) of each message on any of `topics`, in log-time order, in one pass.

        As `iter_json` for each topic, but the chunks are read once for all of them: a chunk's cost is
        parsing all its records, so reading three decoded channels this way costs what one does.
        """
        wanted = set(topics)
        by_id = {cid: ch.topic for cid, ch in self._channels.items() if ch.topic in wanted}
        if not by_id:
            return
        for log_time, channel_id, message in self._iter_messages(by_id):
            topic = by_id[channel_id]
            obj = self._json_object(topic, log_time, message.data)
            if obj is not None:
                yield topic, log_time, obj

    def _json_object(self, topic: str, log_time: int, data: bytes) -> dict[str, Any] | None:
        """A message's JSON object, or None (a problem noted) where it is not one."""
        try:
            obj = json.loads(data)
        except ValueError as exc:
            self._problem(f"{topic} message at {log_time} ns is not JSON ({exc}); skipped")
            return None
        if not isinstance(obj, dict):
            self._problem(f"{topic} message at {log_time} ns is not a JSON object; skipped")
            return None
        return obj

    def iter_frames(self) -> Iterator[tuple[can.Message, str | None]]:
        """(frame, sender) of each /can/frames message; frame.timestamp = log_time in s; the FD flags
        (`bitrate_switch`, `error_state_indicator`: false where a record has none, as a classic frame's)."""
        for log_time, obj in self.iter_json(_FRAMES_TOPIC):
            try:
                data = base64.b64decode(obj["data"], validate=True)
                frame = can.Message(timestamp=log_time / 1e9, arbitration_id=int(obj["id"]),
                                    is_extended_id=bool(obj["is_extended"]), is_remote_frame=bool(obj["is_rtr"]),
                                    is_error_frame=bool(obj["is_error"]), is_fd=bool(obj["is_fd"]),
                                    bitrate_switch=bool(obj.get("bitrate_switch", False)),
                                    error_state_indicator=bool(obj.get("error_state_indicator", False)),
                                    dlc=int(obj["dlc"]), data=data)
            except (KeyError, TypeError, ValueError, binascii.Error) as exc:
                self._problem(f"{_FRAMES_TOPIC} message at {log_time} ns is not a frame ({exc!r}); skipped")
                continue
            sender = obj.get("sender")
            yield frame, sender if isinstance(sender, str) else None

    # -- opening -------------------------------------------------------------------------
    def _open(self) -> None:
        f = self._file
        self._buf = file_bytes(f)
        self._size = len(self._buf)
        check_magic(self._buf, self.path)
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
                                         ci.message_end_time, _indexed_channels(ci)) for ci in summary.chunk_indexes),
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
        """Walk the records from the start (hil.log.recover.scan), keeping every readable one.

        Chunks whose CRC checks are indexed (read again when their messages are asked for);
        the complete records of a chunk cut by the end of the file are kept in memory; a
        chunk that fails its CRC is skipped; after unreadable bytes the walk resumes at the
        next chunk whose CRC checks.
        """
        buf = self._buf
        counts: Counter[int] = Counter()
        spare: dict[str, dict[int, Any]] = {"schema": {}, "channel": {}}
        salvaged = 0  # messages from chunks cut by the end of the file
        ended, seen_data_end = "eof", False
        for found in scan(buf, messages=False):
            kind, record = found.kind, found.record
            if kind == "schema":
                self._schemas.setdefault(record.id, record)
            elif kind == "channel":
                self._channels.setdefault(record.id, record)
            elif found.summary:
                if kind == "end":
                    ended = record
                continue
            elif kind == "message":
                self._loose.append(record)
                counts[record.channel_id] += 1
            elif kind == "metadata":
                self._metadata.append(record)
            elif kind == "attachment":
                self._attachments.append(record)
            elif kind == "data_end":
                seen_data_end = True
            elif kind == "problem":
                self._problem(record)
            elif kind == "end":
                ended = record
            elif kind == "chunk":
                cs: ChunkScan = record
                if cs.status == "ok":
                    if cs.detail:
                        self._problem(f"chunk at byte {cs.offset}: {cs.detail}; read (its CRC checks)")
                    self._define(cs.records, self._schemas, self._channels)
                    if cs.messages:
                        self._chunks.append(_ChunkRef(cs.offset, 0, cs.start, cs.end))
                        counts.update(cs.counts)
                elif cs.status == "truncated":
                    cs = scan_chunk(buf, cs.offset)  # again, with its messages
                    self._define(cs.records, self._schemas, self._channels)
                    self._loose.extend(r for r in cs.records if isinstance(r, Message))
                    counts.update(cs.counts)
                    salvaged += cs.messages
                    self._problem(f"truncated: chunk at byte {cs.offset} is cut ({cs.detail}): {cs.messages} "
                                  f"messages recovered of it")
                else:
                    self._define(cs.records, spare["schema"], spare["channel"])
                    self._problem(_chunk_problem(cs))
        borrowed = sorted(cid for cid in spare["channel"] if cid not in self._channels)
        for sid, schema in spare["schema"].items():
            self._schemas.setdefault(sid, schema)
        for cid in borrowed:
            self._channels[cid] = spare["channel"][cid]
        if borrowed:
            self._problem("channel records of " + ", ".join(sorted({self._channels[c].topic for c in borrowed}))
                          + " read from chunks that fail their CRC (no other copy)")
        self._counts = dict(counts)
        self.complete = ended == "footer"
        if ended == "eof" and not seen_data_end and not any(p.startswith(("truncated", "corrupt"))
                                                            for p in self.problems):
            self._problem(f"truncated: the file ends after byte {len(buf)} with no data-end record or footer")
        if not self.complete:
            loose = len(self._loose) - salvaged
            total = sum(counts.values())
            parts = [f"{total - salvaged - loose} in {len(self._chunks)} complete chunks"]
            if salvaged:
                parts.append(f"{salvaged} of a truncated chunk")
            if loose:
                parts.append(f"{loose} unchunked")
            self._problem(f"recovered {total} messages" + (f": {', '.join(parts)}" if len(parts) > 1
                                                           else f" in {len(self._chunks)} complete chunks"))

    @staticmethod
    def _define(records: list[Any], schemas: dict[int, Schema], channels: dict[int, Channel]) -> None:
        for r in records:
            if isinstance(r, Schema):
                schemas.setdefault(r.id, r)
            elif isinstance(r, Channel):
                channels.setdefault(r.id, r)

    def _set_time_range(self) -> None:
        if self._time_range != (0, 0):
            return
        starts = [c.start for c in self._chunks] + [m.log_time for m in self._loose]
        ends = [c.end for c in self._chunks] + [m.log_time for m in self._loose]
        if starts:
            self._time_range = (min(starts), max(ends))

    # -- reading messages ------------------------------------------------------------------
    def _iter_payloads(self, topic: str, indexed: bool = False) -> Iterator[tuple[int, bytes]]:
        ids = {cid for cid, ch in self._channels.items() if ch.topic == topic}
        if not ids:
            return
        for _, _, message in self._iter_messages(ids, indexed):
            yield message.log_time, message.data

    def _iter_messages(self, channel_ids: Iterable[int] | None,
                       indexed: bool = False) -> Iterator[tuple[int, int, Message]]:
        """Messages of these channels (None: all) in log-time order, file order among equal times.

        A heap of chunks (keyed by their first log time) and messages: a message is
        yielded only when no unread chunk could hold an earlier one (as mcap's reader does).
        """
        wanted = None if channel_ids is None else set(channel_ids)
        order = itertools.count()
        heap: list[tuple[int, int, int, Any]] = []
        for chunk in self._chunks:
            if not indexed or wanted is None or chunk.channels is None or not wanted.isdisjoint(chunk.channels):
                heap.append((chunk.start, 0, next(order), chunk))  # (indexed: a chunk without them is not read)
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
        cs = scan_chunk(self._buf, ref.offset)
        if cs.status != "ok":
            self._problem(_chunk_problem(cs))
            return []
        return [r for r in cs.records if isinstance(r, Message)]

    def _problem(self, text: str) -> None:
        if text not in self.problems:
            self.problems.append(text)


def _indexed_channels(ci: Any) -> frozenset[int] | None:
    """The channels a chunk index says its chunk has messages of; None where it has no message indexes
    (a file written without them: every chunk is read)."""
    offsets = getattr(ci, "message_index_offsets", None)
    return frozenset(offsets) if offsets else None


def _chunk_problem(cs: ChunkScan) -> str:
    if cs.status == "unsupported":
        return (f"chunk at byte {cs.offset} skipped: {cs.detail} (install the `zstandard` or `lz4` package "
                f"to read it)")
    return f"corrupt chunk at byte {cs.offset} skipped ({cs.detail}; {cs.messages} messages)"


def _seeking_reader(f: Any) -> SeekingReader:
    f.seek(0)  # SeekingReader checks the magic at the current position
    return SeekingReader(f, validate_crcs=True)


__all__ = ["RunLogReader"]
