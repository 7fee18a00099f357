"""What a damaged MCAP file still holds, and `recover_log()`: a complete, indexed copy of it.

Two parts:

- `scan(buf)`: a strict, bounded walk over the records of an MCAP file's bytes (a
  killed run's log, a truncated copy, a file with flipped bits). Every field is
  checked against the bytes that are there, so nothing is read past the end and
  nothing raises but the walk's own findings. It yields what it finds, in file order:
  header, schemas, channels, messages outside chunks, metadata, attachments, and each
  chunk with its records, and a `problem` line for each damage it meets:
    * a chunk whose CRC checks: all its records;
    * a chunk that ends with the file (the writer was killed while writing it, or the
      file was copied while being written): the complete records in it, named as
      truncated ("chunk at byte N truncated: M messages recovered of it"); no CRC can
      vouch for them, but they are the bytes the writer wrote;
    * a chunk that fails its CRC: skipped, its message count named; its schema and
      channel records are kept aside, used only where no other copy exists (so later
      chunks can still be read);
    * a record that does not parse, or an opcode that does not exist: the walk
      resynchronises on the next chunk (or attachment) whose CRC checks, and names the
      bytes it skipped;
    * after the data-end record, only the summary's schemas and channels are taken.
- `recover_log(src, out)`: two such walks (definitions first, then the data), written
  with the mcap writer into a new file with a summary, statistics, chunk, message,
  attachment and metadata indexes; plus a metadata record `hil.log.recover` saying what
  was recovered and what was lost. The source is never changed; the output appears
  under its name only when it is complete (written beside it, then renamed).

`hil.log.reader.RunLogReader` reads an unfinished log with the same walk.
"""

from __future__ import annotations

import json
import mmap
import os
import struct
import tempfile
import zlib
from collections import Counter
from collections.abc import Generator, Iterator
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from mcap.opcode import Opcode
from mcap.records import Attachment, Channel, Header, Message, Metadata, Schema
from mcap.writer import CompressionType, IndexType, Writer

from hil import __version__ as HIL_VERSION
from hil.errors import InputError, LogError
from hil.outputs import claim

MAGIC = b"\x89MCAP0\r\n"
RECOVER_METADATA = "hil.log.recover"
_HEAD = struct.Struct("<BQ")
_CHUNK_HEAD = struct.Struct("<QQQI")  # message start, message end, uncompressed size, uncompressed CRC
_KNOWN = frozenset(int(op) for op in Opcode)
_CHUNK_SIZE = 4 * 1024 * 1024

try:  # optional, as in the mcap package: chunks compressed with them are read where they are installed
    import zstandard
except ImportError:  # pragma: no cover - depends on the environment
    zstandard = None
try:
    import lz4.frame as lz4_frame
except ImportError:  # pragma: no cover
    lz4_frame = None


class _Corrupt(Exception):
    """A record whose fields do not fit its bytes."""


class _BadCrc(_Corrupt):
    """A record whose fields fit but whose CRC does not check."""


def opcode_name(opcode: int) -> str:
    try:
        return Opcode(opcode).name.lower().replace("_", " ")
    except ValueError:
        return f"opcode 0x{opcode:02X}"


# ---------------------------------------------------------------- strict record parsing

class _Cursor:
    """Reads little-endian fields from buf[pos:end]; anything past `end` is _Corrupt."""

    __slots__ = ("buf", "pos", "end")

    def __init__(self, buf: Any, pos: int, end: int):
        self.buf, self.pos, self.end = buf, pos, end

    def take(self, n: int) -> bytes:
        if n < 0 or self.pos + n > self.end:
            raise _Corrupt(f"a field of {n} bytes runs past the record's end")
        data = bytes(self.buf[self.pos:self.pos + n])
        self.pos += n
        return data

    def _unpack(self, fmt: str, n: int) -> int:
        if self.pos + n > self.end:
            raise _Corrupt("the record ends inside a field")
        (value,) = struct.unpack_from(fmt, self.buf, self.pos)
        self.pos += n
        return value

    def u16(self) -> int:
        return self._unpack("<H", 2)

    def u32(self) -> int:
        return self._unpack("<I", 4)

    def u64(self) -> int:
        return self._unpack("<Q", 8)

    def text(self) -> str:
        raw = self.take(self.u32())
        try:
            return raw.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise _Corrupt(f"a string is not UTF-8 ({exc.reason})") from None

    def strmap(self) -> dict[str, str]:
        size = self.u32()
        stop = self.pos + size
        if stop > self.end:
            raise _Corrupt("a map runs past the record's end")
        out: dict[str, str] = {}
        inner = _Cursor(self.buf, self.pos, stop)
        while inner.pos < stop:
            key = inner.text()
            out[key] = inner.text()
        self.pos = stop
        return out


def _header(c: _Cursor) -> Header:
    return Header(profile=c.text(), library=c.text())


def _schema(c: _Cursor) -> Schema:
    schema_id = c.u16()
    if schema_id == 0:
        raise _Corrupt("schema id 0 (reserved for 'no schema')")
    name, encoding = c.text(), c.text()
    return Schema(id=schema_id, name=name, encoding=encoding, data=c.take(c.u32()))


def _channel(c: _Cursor) -> Channel:
    channel_id, schema_id = c.u16(), c.u16()
    topic, encoding = c.text(), c.text()
    return Channel(id=channel_id, schema_id=schema_id, topic=topic, message_encoding=encoding,
                   metadata=c.strmap())


def _message(c: _Cursor) -> Message:
    if c.end - c.pos < 22:
        raise _Corrupt("a message record shorter than its fixed fields")
    channel_id, sequence, log_time, publish_time = c.u16(), c.u32(), c.u64(), c.u64()
    return Message(channel_id=channel_id, sequence=sequence, log_time=log_time, publish_time=publish_time,
                   data=c.take(c.end - c.pos))


def _metadata(c: _Cursor) -> Metadata:
    return Metadata(name=c.text(), metadata=c.strmap())


def _attachment(c: _Cursor) -> Attachment:
    start = c.pos
    log_time, create_time = c.u64(), c.u64()
    name, media_type = c.text(), c.text()
    data = c.take(c.u64())
    body_end = c.pos
    crc = c.u32()
    if c.pos != c.end:
        raise _Corrupt("an attachment record longer than its fields")
    if crc and zlib.crc32(c.buf[start:body_end]) != crc:
        raise _BadCrc(f"attachment {name!r} fails its CRC")
    return Attachment(log_time=log_time, create_time=create_time, name=name, media_type=media_type, data=data)


_PARSERS = {Opcode.HEADER: _header, Opcode.SCHEMA: _schema, Opcode.CHANNEL: _channel, Opcode.MESSAGE: _message,
            Opcode.METADATA: _metadata, Opcode.ATTACHMENT: _attachment}
_CHUNK_RECORDS = {Opcode.SCHEMA: _schema, Opcode.CHANNEL: _channel, Opcode.MESSAGE: _message}


@dataclass
class Records:
    """What parse_records found: schema, channel (and message) records, per-channel message counts,
    the first and last message log time, and why it stopped early (None: it read them all)."""

    records: list[Any] = field(default_factory=list)
    counts: Counter[int] = field(default_factory=Counter)
    start: int = 0
    end: int = 0
    error: str | None = None

    @property
    def messages(self) -> int:
        return sum(self.counts.values())


def parse_records(raw: bytes, *, messages: bool = True) -> Records:
    """The records of a chunk's (uncompressed) records field, as far as they make sense.

    messages=False counts messages (and their times) without building Message objects.
    """
    out = Records()
    counts = out.counts
    first = last = None
    pos, size = 0, len(raw)
    while pos < size:
        if size - pos < _HEAD.size:
            out.error = f"it ends inside a record header at chunk byte {pos}"
            break
        opcode, length = _HEAD.unpack_from(raw, pos)
        end = pos + _HEAD.size + length
        if end > size:
            out.error = f"it ends inside a {opcode_name(opcode)} record at chunk byte {pos}"
            break
        if opcode == Opcode.MESSAGE:
            if length < 22:
                out.error = f"a message record at chunk byte {pos} is shorter than its fixed fields"
                break
            channel_id, _, log_time = struct.unpack_from("<HIQ", raw, pos + _HEAD.size)
            counts[channel_id] += 1
            first = log_time if first is None or log_time < first else first
            last = log_time if last is None or log_time > last else last
            if messages:
                out.records.append(_message(_Cursor(raw, pos + _HEAD.size, end)))
        elif opcode in (Opcode.SCHEMA, Opcode.CHANNEL):
            try:
                out.records.append(_CHUNK_RECORDS[opcode](_Cursor(raw, pos + _HEAD.size, end)))
            except _Corrupt as exc:
                out.error = f"corrupt {opcode_name(opcode)} record at chunk byte {pos} ({exc})"
                break
        elif opcode not in _KNOWN and opcode < 0x80:
            out.error = f"unknown opcode 0x{opcode:02X} at chunk byte {pos}"
            break
        pos = end
    if first is not None:
        out.start, out.end = first, last
    return out


# ---------------------------------------------------------------- chunks

@dataclass
class ChunkScan:
    """One chunk as the walk found it.

    status: "ok" (CRC checks, or the writer wrote none), "truncated" (ends with the file:
    the complete records in it are kept), "corrupt" (fails its CRC, or its records do not
    parse: its messages are not used), "unsupported" (a compression this Python lacks).
    """

    offset: int
    status: str
    records: list[Any] = field(default_factory=list)
    counts: Counter[int] = field(default_factory=Counter)  # messages per channel id (corrupt: as it appears)
    start: int = 0  # first and last message log time in it (0, 0 without messages)
    end: int = 0
    detail: str = ""
    next_pos: int | None = None  # where the next record starts; None: resynchronise
    compression: str = ""
    crc_checked: bool = False  # its records were checked against a CRC

    @property
    def usable(self) -> bool:
        return self.status in ("ok", "truncated")

    @property
    def messages(self) -> int:
        return sum(self.counts.values())


def _decompress(compression: str, data: bytes, size: int) -> bytes:
    if compression == "":
        return data
    if compression == "zstd" and zstandard is not None:
        if size > 64 * len(data) + (1 << 20):
            raise _Corrupt(f"uncompressed size {size} is implausible for {len(data)} bytes")
        return zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
    if compression == "lz4" and lz4_frame is not None:
        return lz4_frame.decompress(data)
    raise LookupError(compression)


def scan_chunk(buf: Any, pos: int, *, messages: bool = True) -> ChunkScan:
    """The chunk record at `pos` (its opcode byte), checked as far as its bytes go."""
    size = len(buf)
    cs = ChunkScan(offset=pos, status="truncated")
    if size - pos < _HEAD.size:
        cs.detail = "the file ends inside its record header"
        return cs
    _, length = _HEAD.unpack_from(buf, pos)
    end = pos + _HEAD.size + length
    c = _Cursor(buf, pos + _HEAD.size, min(end, size))
    try:
        _, _, usize, crc = (c.u64(), c.u64(), c.u64(), c.u32())
        compression = c.text()
        records_len = c.u64()
    except _Corrupt:
        cs.status = "truncated" if end > size else "corrupt"
        cs.detail = "its header is incomplete" if end > size else "its header does not parse"
        return cs
    cs.compression = compression
    start = c.pos
    if not _read_checked(cs, buf, (start, end, start + records_len), usize, crc, messages):
        _read_damaged(cs, buf, (start, end, start + records_len), messages)
    return cs


def _read_checked(cs: ChunkScan, buf: Any, spans: tuple[int, int, int], usize: int, crc: int,
                  messages: bool) -> bool:
    """Fill cs from the chunk's records where a CRC (or, without one, both lengths) vouch for them."""
    start, end, records_end = spans
    # where the records may end: by the record's length, and by the records' own length
    candidates = [e for e in dict.fromkeys((end, records_end)) if start <= e <= len(buf)]
    for stop in candidates:
        data = bytes(buf[start:stop])
        try:
            raw = _decompress(cs.compression, data, usize)
        except LookupError:
            if stop == end == records_end:
                cs.status, cs.next_pos = "unsupported", end
                cs.detail = f"compressed with {cs.compression!r}, which this Python cannot read"
                return True
            continue
        except Exception:  # a decompressor's error: these are not the chunk's bytes
            continue
        if crc and zlib.crc32(raw) != crc:
            continue
        if not crc and not (stop == end == records_end):
            continue  # without a CRC only a chunk whose two lengths agree is taken
        found = parse_records(raw, messages=messages)
        _fill(cs, found)
        cs.next_pos = stop
        cs.crc_checked = bool(crc)
        if found.error is None:
            cs.status = "ok"
            if stop != end:
                cs.detail = "its record length is corrupt; its records' length is right"
        else:
            cs.status = "corrupt"
            cs.detail = f"its records do not parse: {found.error}"
        return True
    return False


def _read_damaged(cs: ChunkScan, buf: Any, spans: tuple[int, int, int], messages: bool) -> None:
    """A chunk nothing vouches for: failing its CRC (counted, not used), or cut (its complete records)."""
    start, end, records_end = spans
    size = len(buf)
    if end <= size and records_end == end:  # both lengths agree: the bytes are there, the CRC says they are wrong
        if cs.compression == "":
            _fill(cs, parse_records(bytes(buf[start:end]), messages=False))
        cs.status, cs.next_pos = "corrupt", end
        cs.detail = "its CRC does not match its records"
        return
    # the chunk runs past the end of the file (or its lengths are corrupt): keep its complete records
    cs.status = "truncated" if max(end, records_end) > size else "corrupt"
    if cs.compression != "":
        cs.detail = f"compressed ({cs.compression}) and incomplete: nothing in it can be read"
        return
    stop = min(records_end, size) if records_end >= start else min(end, size)
    _fill(cs, parse_records(bytes(buf[start:stop]), messages=messages))
    missing = max(end, records_end) - size
    cs.detail = (f"{missing} of its bytes are missing" if cs.status == "truncated"
                 else "its lengths do not agree")


def _fill(cs: ChunkScan, found: Records) -> None:
    cs.records, cs.counts, cs.start, cs.end = found.records, found.counts, found.start, found.end


def _verifiable_at(buf: Any, pos: int) -> bool:
    """A chunk or attachment starts at `pos` whose CRC checks (a safe place to resume)."""
    size = len(buf)
    if size - pos < _HEAD.size:
        return False
    opcode, length = _HEAD.unpack_from(buf, pos)
    end = pos + _HEAD.size + length
    if end > size:
        return False
    if opcode == Opcode.ATTACHMENT:
        c = _Cursor(buf, pos + _HEAD.size, end)
        try:
            c.u64(), c.u64(), c.text(), c.text()
            c.take(c.u64())
            crc_pos = c.pos
            crc = c.u32()
        except _Corrupt:
            return False
        return bool(crc) and c.pos == end and zlib.crc32(buf[pos + _HEAD.size:crc_pos]) == crc
    if opcode != Opcode.CHUNK or length < _CHUNK_HEAD.size + 12:
        return False
    _, _, _, crc = _CHUNK_HEAD.unpack_from(buf, pos + _HEAD.size)
    if not crc:
        return False
    cs = scan_chunk(buf, pos, messages=False)
    return cs.status == "ok" and cs.next_pos == end


def resync(buf: Any, start: int) -> int | None:
    """The first position >= start where a CRC-checked chunk or attachment begins."""
    found: dict[int, int] = {}
    for op in (Opcode.CHUNK, Opcode.ATTACHMENT):
        found[op] = buf.find(bytes((op,)), start)
    while True:
        live = [(p, op) for op, p in found.items() if p >= 0]
        if not live:
            return None
        p, op = min(live)
        if _verifiable_at(buf, p):
            return p
        found[op] = buf.find(bytes((op,)), p + 1)


# ---------------------------------------------------------------- the walk

@dataclass(frozen=True)
class Found:
    """One thing the walk found.

    kind: header, schema, channel, message, metadata, attachment, chunk (record: ChunkScan),
    data_end, footer, problem (record: the text), end (record: "footer", "eof",
    "truncated" or "corrupt": how the walk ended).
    summary: found after the data-end record.
    """

    kind: str
    offset: int
    record: Any = None
    summary: bool = False


def scan(buf: Any, *, messages: bool = True) -> Iterator[Found]:
    """Walk an MCAP file's bytes (which start with the magic) record by record; see the module doc."""
    yield from _Walk(buf, messages).records()


class _Walk:
    """The state of one `scan`: where the next record starts (-1: the walk is over), in the summary or not."""

    def __init__(self, buf: Any, messages: bool):
        self.buf, self.messages = buf, messages
        self.size = len(buf)
        self.pos = len(MAGIC)
        self.in_summary = False

    def records(self) -> Iterator[Found]:
        buf, size = self.buf, self.size
        while self.pos >= 0:
            at = self.pos
            if at >= size:
                yield Found("end", at, "eof")
                return
            if size - at < _HEAD.size:
                yield Found("problem", at, f"truncated: the file ends inside a record header at byte {at}")
                yield Found("end", at, "truncated")
                return
            opcode, length = _HEAD.unpack_from(buf, at)
            end = at + _HEAD.size + length
            if opcode == Opcode.CHUNK and not self.in_summary:
                yield from self._chunk(at)
                continue
            if end > size:
                yield from self._lost(at, f"truncated: the file ends inside a {opcode_name(opcode)} record at byte "
                                          f"{at} ({end - size} of its {length + _HEAD.size} bytes missing)", True)
                continue
            damage = yield from self._record(at, opcode, length, end)
            if damage is None:
                continue
            yield from self._disguised(at, damage)
            if self.pos == at:
                yield from self._lost(at, f"corrupt: {damage} at byte {at}", False)

    def _chunk(self, at: int) -> Iterator[Found]:
        cs = scan_chunk(self.buf, at, messages=self.messages)
        yield Found("chunk", at, cs)
        if cs.next_pos is not None:
            self.pos = cs.next_pos
            return
        truncated = cs.status == "truncated"
        yield from self._lost(at, f"chunk at byte {at} {cs.status}: {cs.detail}", truncated, quiet=truncated)

    def _record(self, at: int, opcode: int, length: int, end: int) -> Generator[Found, None, str | None]:
        """A complete record that is not a data chunk: None when it is read (or skipped), else its damage."""
        if opcode == Opcode.FOOTER:
            return (yield from self._footer(at, length, end))
        if opcode == Opcode.DATA_END:
            if length != 4:
                return f"a data-end record of {length} bytes"
            yield Found("data_end", at, None, self.in_summary)
            self.in_summary = True
            self.pos = end
            return None
        if self.in_summary:
            yield from self._summary_record(at, opcode, end)
            return None
        parser = _PARSERS.get(opcode)
        if parser is not None:
            return (yield from self._parsed(at, opcode, parser, end))
        if opcode == Opcode.MESSAGE_INDEX:
            if length >= 6 and (length - 6) % 16 == 0 and struct.unpack_from("<I", self.buf, at + 11)[0] == length - 6:
                self.pos = end
                return None
            return "a message index record that does not parse"
        if opcode in _KNOWN or opcode >= 0x80:  # an index in the data section, or a private record
            yield from self._disguised(at, opcode_name(opcode))
            if self.pos == at:
                self.pos = end
            return None
        return f"unknown record opcode 0x{opcode:02X}"

    def _footer(self, at: int, length: int, end: int) -> Generator[Found, None, str | None]:
        if length != 20 or bytes(self.buf[end:end + len(MAGIC)]) != MAGIC:
            return "a footer that is not at the end of the file"
        yield Found("footer", at, None, self.in_summary)
        if end + len(MAGIC) != self.size:
            yield Found("problem", end, f"{self.size - end - len(MAGIC)} bytes after the end magic ignored")
        yield Found("end", end, "footer")
        self.pos = -1
        return None

    def _summary_record(self, at: int, opcode: int, end: int) -> Iterator[Found]:
        """After the data end only schemas and channels are taken: the indexes and statistics are rebuilt."""
        if opcode in (Opcode.SCHEMA, Opcode.CHANNEL):
            try:
                yield Found(Opcode(opcode).name.lower(), at, _PARSERS[opcode](_Cursor(self.buf, at + _HEAD.size, end)),
                            True)
            except _Corrupt as exc:
                yield Found("problem", at, f"corrupt {opcode_name(opcode)} record in the summary at byte {at} ({exc}); "
                                           f"skipped")
        self.pos = end

    def _parsed(self, at: int, opcode: int, parser: Any, end: int) -> Generator[Found, None, str | None]:
        name = opcode_name(opcode)
        if opcode == Opcode.MESSAGE:  # any bytes parse as a message: a chunk whose opcode flipped would too
            yield from self._disguised(at, name)
            if self.pos != at:
                return None
        try:
            record = parser(_Cursor(self.buf, at + _HEAD.size, end))
        except _BadCrc as exc:
            yield Found("problem", at, f"corrupt {name} record at byte {at}: {exc}; skipped")
            self.pos = end
            return None
        except _Corrupt as exc:
            return f"a {name} record that does not parse ({exc})"
        yield Found(Opcode(opcode).name.lower(), at, record)
        self.pos = end
        return None

    def _lost(self, at: int, why: str, truncated: bool, quiet: bool = False) -> Iterator[Found]:
        """Damage at `at`: resume at the next verifiable record, or end the walk."""
        q = resync(self.buf, at + 1)
        if q is None:
            if not quiet:
                yield Found("problem", at, why + ("" if truncated else "; nothing readable after it"))
            yield Found("end", at, "truncated" if truncated else "corrupt")
            self.pos = -1
            return
        what = "chunk" if self.buf[q] == Opcode.CHUNK else "attachment"
        yield Found("problem", at, f"{why}; skipped bytes {at}..{q - 1} ({q - at} bytes), resumed at the {what} "
                                   f"at byte {q}")
        self.pos = q

    def _disguised(self, at: int, name: str) -> Iterator[Found]:
        """A record that is not what its opcode says, but whose body is a chunk whose CRC checks."""
        cs = scan_chunk(self.buf, at, messages=self.messages)
        if cs.status != "ok" or not cs.crc_checked or cs.next_pos is None:
            return
        yield Found("problem", at, f"the record at byte {at} has a damaged opcode ({name}); it is a chunk whose "
                                   f"CRC checks: read as one")
        yield Found("chunk", at, cs)
        self.pos = cs.next_pos


#: files up to this size are read into memory; larger ones are mapped (a mapped file that
#: someone truncates meanwhile would kill the process with SIGBUS: keep that to huge logs)
MAP_ABOVE = 256 * 1024 * 1024


def file_bytes(f: Any) -> Any:
    """The bytes of an open binary file, to scan: bytes, or an mmap of a file above MAP_ABOVE."""
    size = os.fstat(f.fileno()).st_size
    if size > MAP_ABOVE:
        return mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ)
    f.seek(0)
    return f.read()


def open_bytes(path: Path) -> tuple[Any, Any]:
    """(file, its bytes) of a file to scan (see file_bytes)."""
    f = open(path, "rb")
    try:
        return f, file_bytes(f)
    except BaseException:
        f.close()
        raise


def check_magic(buf: Any, path: Path) -> None:
    """LogError unless buf starts with the MCAP magic (what every reader of a log checks first)."""
    size = len(buf)
    if size == 0:
        raise LogError("empty file, not an MCAP log", file=str(path))
    head = bytes(buf[:len(MAGIC)])
    if head != MAGIC:
        if MAGIC.startswith(head):
            raise LogError(f"truncated to {size} bytes: ends inside the MCAP magic", file=str(path))
        raise LogError("not an MCAP file (it does not start with the MCAP magic)", file=str(path),
                       expected="an MCAP log written by hil run")


# ---------------------------------------------------------------- recover_log

@dataclass
class Recovery:
    """What `recover_log` did: counts of what it wrote, and one line per damage it found."""

    source: Path
    output: Path
    source_complete: bool = False  # the source had its footer and end magic
    messages: int = 0
    schemas: int = 0
    channels: int = 0
    metadata: int = 0
    attachments: int = 0
    chunks: int = 0  # chunks read whole
    chunks_truncated: int = 0
    chunks_skipped: int = 0
    messages_dropped: int = 0  # seen but not written (corrupt chunks, channels that are gone)
    topics: Counter[str] = field(default_factory=Counter)
    problems: list[str] = field(default_factory=list)
    time_range: tuple[int, int] = (0, 0)

    @property
    def lossless(self) -> bool:
        return self.source_complete and not self.problems


def default_output(src: Path) -> Path:
    return src.with_name(f"{src.stem}.recovered.mcap")


def recover_log(src: str | os.PathLike[str], out: str | os.PathLike[str] | None = None, *,
                keep_corrupt: bool = False, overwrite: bool = False) -> Recovery:
    """Write everything readable of `src` to `out` (default: SRC.recovered.mcap) as a finished MCAP file.

    keep_corrupt: also write the messages of chunks that fail their CRC, as far as their
    records parse (they may hold wrong bytes; the recover record says so).
    LogError if src is not MCAP or holds nothing readable; InputError if out is src, or exists and not overwrite.
    """
    src = Path(src)
    out = Path(out) if out is not None else default_output(src)
    try:
        f, buf = open_bytes(src)
    except OSError as exc:
        raise LogError(f"cannot open: {exc.strerror or exc}", file=str(src)) from exc
    try:
        if out.exists() and out.resolve() == src.resolve():
            raise InputError("the output is the log itself: recover writes a new file and never changes the log",
                             file=str(out), key="-o", expected="another file name")
        claim(out, overwrite=overwrite, key="-o")
        check_magic(buf, src)
        return _recover(buf, src, out, keep_corrupt)
    finally:
        if isinstance(buf, mmap.mmap):
            buf.close()
        f.close()


def _definitions(buf: Any) -> tuple[Header | None, dict[int, Schema], dict[int, Channel], list[str], bool]:
    """Pass 1: header, schemas and channels (the best copy of each), problems, whether the file was finished."""
    header = None
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    spare_schemas: dict[int, Schema] = {}  # from chunks that fail their CRC: used only where nothing else is
    spare_channels: dict[int, Channel] = {}
    problems: list[str] = []
    complete = False
    for found in scan(buf, messages=False):
        kind, record = found.kind, found.record
        if kind == "header" and header is None:
            header = record
        elif kind == "schema":
            schemas.setdefault(record.id, record)
        elif kind == "channel":
            channels.setdefault(record.id, record)
        elif kind == "chunk":
            target = (schemas, channels) if record.usable else (spare_schemas, spare_channels)
            for r in record.records:
                if isinstance(r, Schema):
                    target[0].setdefault(r.id, r)
                elif isinstance(r, Channel):
                    target[1].setdefault(r.id, r)
        elif kind == "problem":
            problems.append(record)
        elif kind == "end":
            complete = record == "footer" and not any("end magic" in p for p in problems)
    borrowed = [cid for cid in spare_channels if cid not in channels]
    for sid, schema in spare_schemas.items():
        schemas.setdefault(sid, schema)
    for cid in borrowed:
        channels[cid] = spare_channels[cid]
    if borrowed:
        topics = ", ".join(sorted({spare_channels[cid].topic for cid in borrowed}))
        problems.append(f"channel records of {topics} found only in chunks that fail their CRC: used to read "
                        f"the other chunks' messages on them")
    return header, schemas, channels, problems, complete


def _recover(buf: Any, src: Path, out: Path, keep_corrupt: bool) -> Recovery:
    rec = Recovery(source=src, output=out)
    header, schemas, channels, problems, rec.source_complete = _definitions(buf)
    rec.problems = list(problems)
    if header is None:
        rec.problems.insert(0, "no readable header record: the output gets an empty profile")
        header = Header(profile="", library="")
    out.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{out.name}.", suffix=".partial", dir=out.parent)
    tmp = Path(tmp_name)
    try:
        with os.fdopen(fd, "wb") as stream:
            _write(buf, stream, header, schemas, channels, rec, keep_corrupt)
            stream.flush()
            os.fsync(stream.fileno())
        if rec.messages == 0 and rec.metadata == 0 and rec.attachments == 0 and not channels:
            raise LogError("nothing readable in it: no channel, message, metadata or attachment record "
                           + (f"({rec.problems[-1]})" if rec.problems else ""), file=str(src))
        os.replace(tmp, out)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return rec


def _write(buf: Any, stream: Any, header: Header, schemas: dict[int, Schema], channels: dict[int, Channel],
           rec: Recovery, keep_corrupt: bool) -> None:
    writer = Writer(stream, chunk_size=_CHUNK_SIZE, compression=CompressionType.NONE, index_types=IndexType.ALL,
                    repeat_channels=True, repeat_schemas=True, use_statistics=True, use_summary_offsets=True,
                    enable_crcs=True)
    writer.start(profile=header.profile, library=header.library)
    copy = _Copy(writer, channels, _register(writer, schemas, channels, rec), rec)
    for found in scan(buf):
        if not found.summary:
            copy.take(found, buf, keep_corrupt)
    copy.close()
    if not rec.source_complete:
        rec.problems.insert(0, "the source has no footer (its writer did not finish, or the file was cut): "
                               "summary and indexes rebuilt")
    writer.add_metadata(RECOVER_METADATA, _recover_metadata(rec, len(buf), keep_corrupt))
    writer.finish()


def _register(writer: Writer, schemas: dict[int, Schema], channels: dict[int, Channel],
              rec: Recovery) -> dict[int, int]:
    """Register the schemas and channels found; the new id of each old channel id."""
    schema_ids = {0: 0}
    for sid in sorted(schemas):
        s = schemas[sid]
        schema_ids[sid] = writer.register_schema(s.name, s.encoding, s.data)
    channel_ids: dict[int, int] = {}
    lost_schemas = set()
    for cid in sorted(channels):
        ch = channels[cid]
        if ch.schema_id not in schema_ids:
            lost_schemas.add(ch.topic)
        channel_ids[cid] = writer.register_channel(ch.topic, ch.message_encoding, schema_ids.get(ch.schema_id, 0),
                                                   dict(ch.metadata))
    if lost_schemas:
        rec.problems.append(f"the schema of {', '.join(sorted(lost_schemas))} is lost: written without one")
    rec.schemas, rec.channels = len(schemas), len(channels)
    return channel_ids


class _Copy:
    """Writes what the second walk finds, counting it in the Recovery; messages on a lost channel are orphans."""

    def __init__(self, writer: Writer, channels: dict[int, Channel], channel_ids: dict[int, int], rec: Recovery):
        self.writer, self.channels, self.channel_ids, self.rec = writer, channels, channel_ids, rec
        self.orphans: Counter[int] = Counter()
        self.first: int | None = None
        self.last: int | None = None

    def take(self, found: Found, buf: Any, keep_corrupt: bool) -> None:
        kind, record, rec = found.kind, found.record, self.rec
        if kind == "message":
            self.put(record)
        elif kind == "metadata":
            self.writer.add_metadata(record.name, dict(record.metadata))
            rec.metadata += 1
        elif kind == "attachment":
            self.writer.add_attachment(create_time=record.create_time, log_time=record.log_time, name=record.name,
                                       media_type=record.media_type, data=record.data)
            rec.attachments += 1
        elif kind == "chunk":
            self.chunk(record, buf, keep_corrupt)

    def chunk(self, cs: ChunkScan, buf: Any, keep_corrupt: bool) -> None:
        rec = self.rec
        if cs.status == "ok":
            rec.chunks += 1
            if cs.detail:  # read, but a field of it was damaged
                rec.problems.append(f"chunk at byte {cs.offset}: {cs.detail}; read (its CRC checks)")
        elif cs.status == "truncated":
            rec.chunks_truncated += 1
            rec.problems.append(f"chunk at byte {cs.offset} truncated ({cs.detail}): {cs.messages} messages "
                                f"recovered of it" + (f", {_span(cs)}" if cs.messages else ""))
        else:
            rec.chunks_skipped += 1
            kept = keep_corrupt and cs.status == "corrupt" and cs.compression == ""
            if kept:
                cs = _unverified_messages(buf, cs)
            rec.problems.append(f"chunk at byte {cs.offset} {cs.status} ({cs.detail}): "
                                + (f"{cs.messages} unverified messages kept (--keep-corrupt)" if kept
                                   else f"skipped, {cs.messages} messages lost"))
            if not kept:
                rec.messages_dropped += cs.messages
                return
        for r in cs.records:
            if isinstance(r, Message):
                self.put(r)

    def put(self, message: Message) -> None:
        new_id = self.channel_ids.get(message.channel_id)
        if new_id is None:
            self.orphans[message.channel_id] += 1
            return
        self.writer.add_message(channel_id=new_id, log_time=message.log_time, data=message.data,
                                publish_time=message.publish_time, sequence=message.sequence)
        self.rec.messages += 1
        self.rec.topics[self.channels[message.channel_id].topic] += 1
        self.first = message.log_time if self.first is None else min(self.first, message.log_time)
        self.last = message.log_time if self.last is None else max(self.last, message.log_time)

    def close(self) -> None:
        """Name the orphans; the time range of what was written."""
        for cid, n in sorted(self.orphans.items()):
            self.rec.problems.append(f"{n} messages on channel id {cid}, whose channel record is lost: dropped")
            self.rec.messages_dropped += n
        if self.first is not None:
            self.rec.time_range = (self.first, self.last)


def _recover_metadata(rec: Recovery, source_size: int, keep_corrupt: bool) -> dict[str, str]:
    """The `hil.log.recover` record: what was recovered and what was lost."""
    return {
        "source": str(rec.source),
        "source_size": str(source_size),
        "source_complete": str(rec.source_complete).lower(),
        "recovered_by": f"hil {HIL_VERSION} (hil log recover)",
        "recovered_at": datetime.now(timezone.utc).isoformat(),
        "messages": str(rec.messages),
        "messages_dropped": str(rec.messages_dropped),
        "chunks_read": str(rec.chunks),
        "chunks_truncated": str(rec.chunks_truncated),
        "chunks_skipped": str(rec.chunks_skipped),
        "keep_corrupt": str(keep_corrupt).lower(),
        "problems": json.dumps(rec.problems),
    }


def _unverified_messages(buf: Any, cs: ChunkScan) -> ChunkScan:
    """A corrupt chunk's records as far as they parse (only for --keep-corrupt)."""
    _, length = _HEAD.unpack_from(buf, cs.offset)
    c = _Cursor(buf, cs.offset + _HEAD.size, min(cs.offset + _HEAD.size + length, len(buf)))
    try:
        c.u64(), c.u64(), c.u64(), c.u32(), c.text()
        records_len = c.u64()
    except _Corrupt:
        return cs
    out = ChunkScan(offset=cs.offset, status=cs.status, detail=cs.detail, compression=cs.compression)
    _fill(out, parse_records(bytes(buf[c.pos:min(c.pos + records_len, c.end)])))
    return out


def _span(cs: ChunkScan) -> str:
    return f"log time {cs.start / 1e9:.3f}..{cs.end / 1e9:.3f} s"


__all__ = ["scan", "scan_chunk", "parse_records", "Records", "resync", "Found", "ChunkScan", "Recovery", "recover_log",
           "default_output", "check_magic", "open_bytes", "file_bytes", "MAGIC", "RECOVER_METADATA"]
