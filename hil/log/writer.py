"""The run log: one MCAP file per run (DESIGN.md, "MCAP log").

Topics (all `json` messages with `jsonschema` schemas, so Foxglove plots them as is):

- `/can/frames`: every frame on the bus, raw (`data` base64, `contentEncoding: base64`
  in the schema, the Foxglove convention), `log_time` = the frame's bus timestamp in ns.
  A CAN FD frame also has `bitrate_switch` and `error_state_indicator` (added to the
  schema later, so a classic frame's record is as it always was: they are false there).
- `/can/<MessageName>`: one channel per DBC message, its signals in physical units
  (enums as numbers; the labels are in each signal's schema `description`): the JSON
  of cantools' `decode(data, decode_choices=False)`, byte for byte, made by a function
  compiled per message (`hil.can.codec.compile_signals_json`).
- alias topics (e.g. `PLANT_Truth` -> `/plant/truth`): the same decoded payload again.
- `/bench/events`, `/bench/verdict`, `/ecu/internals`, `/plant/truth` from other
  sources: `write_json()`, channels created on first use.

Chunking is bounded in time, not only in size: the chunk in progress is ended and the
file flushed once its oldest message is `flush_interval_s` old in log time or in wall
time (checked on every write, and by a small flusher thread while the bus is quiet).
So a run killed with SIGKILL loses at most the last `flush_interval_s` of messages.
A flush is a `write()` to the OS: that survives the death of the process, not a power
loss. `fsync=True` also fsyncs after each periodic flush (in the flusher thread, never
on the writer's path); `close()` always fsyncs.

No chunk compression: the `mcap` package only offers lz4 and zstd through the optional
`lz4` / `zstandard` packages, which the bench does not depend on.

Threads: one thread writes frames (the bench's logger thread). Every public method
takes the writer's lock, so `write_json()`, `add_metadata()` and `add_attachment()`
may be called from other threads too.
"""

from __future__ import annotations

import base64
import functools
import json
import math
import os
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable, Mapping
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

import can
import cantools
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import LIBRARY_IDENTIFIER, CompressionType, IndexType, Writer

from hil import __version__ as HIL_VERSION
from hil.can.codec import compile_signals, compile_signals_json

if not callable(getattr(Writer, "flush", None)):  # pragma: no cover - depends on the installed mcap
    raise ImportError("hil.log.writer needs an mcap package whose Writer has flush() (mcap 1.6.0 has it)")

FRAMES_TOPIC = "/can/frames"
MESSAGE_TOPIC_PREFIX = "/can/"
#: Metadata records the writer itself adds (the caller's `metadata` goes to "hil", untouched).
LOG_INFO_METADATA = "hil.log"  # written at open: writer, format and library versions
LOG_STATS_METADATA = "hil.log.stats"  # written at a clean close: counts
LOG_FORMAT_VERSION = "1"

# Maximum chunk size in bytes; chunks normally end earlier, on time (flush_interval_s).
_CHUNK_SIZE = 4 * 1024 * 1024

FRAME_SCHEMA: dict[str, Any] = {
    "title": "hil.CanFrame",
    "description": "One classical CAN or CAN FD frame as seen on the bus (after ROS can_msgs/Frame).",
    "type": "object",
    "properties": {
        "id": {"type": "integer", "description": "arbitration ID (11 or 29 bit)"},
        "is_extended": {"type": "boolean", "description": "29-bit identifier"},
        "is_rtr": {"type": "boolean", "description": "remote transmission request"},
        "is_error": {"type": "boolean", "description": "error frame"},
        "is_fd": {"type": "boolean", "description": "CAN FD frame"},
        "bitrate_switch": {"type": "boolean", "default": False,
                           "description": "CAN FD: data phase at the data bit rate (BRS); written for FD frames only"},
        "error_state_indicator": {"type": "boolean", "default": False,
                                  "description": "CAN FD: sent by an error-passive node (ESI); written for FD frames "
                                                 "only"},
        "dlc": {"type": "integer", "description": "data length in bytes"},
        "data": {"type": "string", "contentEncoding": "base64", "description": "payload bytes"},
        "sender": {"type": ["string", "null"], "description": "node that sent the frame, when known"},
    },
    "required": ["id", "is_extended", "is_rtr", "is_error", "is_fd", "dlc", "data", "sender"],
}

_TOPIC_DESCRIPTIONS = {
    "/bench/events": "Bench events: requests sent, faults injected, process start/stop.",
    "/bench/verdict": "Run verdict: outcome and metrics ({name, value, unit, passed}).",
    "/ecu/internals": "ECU model state the bus does not carry (sliding surfaces, desired current, ...).",
    "/plant/truth": "Plant model truth (stage, true angle/force/speed).",
    "/plant/thermal": "Plant model truth of the motor: winding temperature and resistance, current limit chopping.",
}

_JSON_BOOL = ("false", "true")
#: the value-table label of a raw value that means "signal not available" (logged as null)
SNA = "SNA"


def _dist_version(name: str) -> str:
    try:
        return version(name)
    except PackageNotFoundError:
        return "unknown"


def signal_description(signal: Any) -> str:
    """`unit: ...; range: ...; labels: 0=OFF, 1=ON; <DBC comment>` for a cantools signal."""
    parts = [f"unit: {signal.unit or '-'}"]
    if signal.minimum is not None or signal.maximum is not None:
        parts.append(f"range: {signal.minimum}..{signal.maximum}")
    if signal.choices:
        labels = ", ".join(f"{int(value)}={label}" for value, label in sorted(signal.choices.items()))
        parts.append(f"labels: {labels}")
    comment = signal.comment
    if comment:
        parts.append(str(comment))
    return "; ".join(parts)


def message_schema(message: Any) -> dict[str, Any]:
    """JSON Schema of a DBC message's decoded channel: every signal, its unit, enum labels."""
    description = [f"DBC message {message.name}, frame ID 0x{message.frame_id:X}"
                   f"{' (extended)' if message.is_extended_frame else ''}, {message.length} bytes"]
    if message.cycle_time:
        description.append(f"cycle time {message.cycle_time} ms")
    if message.senders:
        description.append(f"sent by {', '.join(message.senders)}")
    if message.comment:
        description.append(str(message.comment))
    properties = {}
    required = []
    sna = sna_values(message)
    for sig in message.signals:
        properties[sig.name] = {"type": ["number", "null"] if sig.name in sna else "number",
                                "description": signal_description(sig)
                                + ("; null: not available (SNA)" if sig.name in sna else "")}
        if not sig.multiplexer_ids:  # a multiplexed signal is present only with its selector value
            required.append(sig.name)
    return {
        "title": f"hil.dbc.{message.name}",
        "description": "; ".join(description),
        "type": "object",
        "properties": properties,
        "required": required,
    }


def _permissive_schema(topic: str) -> dict[str, Any]:
    return {
        "title": f"hil.json{topic.replace('/', '.')}",
        "description": _TOPIC_DESCRIPTIONS.get(topic, f"JSON objects on {topic}"),
        "type": "object",
        "additionalProperties": True,
    }


def _json_default(obj: Any) -> Any:
    item = getattr(obj, "item", None)  # numpy scalars
    if callable(item):
        return item()
    tolist = getattr(obj, "tolist", None)  # numpy arrays
    if callable(tolist):
        return tolist()
    raise TypeError(f"object of type {type(obj).__name__} is not JSON serializable")


def _finite(obj: Any) -> Any:
    """obj with every NaN/inf float replaced by None (JSON has no such numbers)."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, Mapping):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    return obj


_compact = json.JSONEncoder(separators=(",", ":"), allow_nan=False, check_circular=False,
                            default=_json_default).encode


def _dumps(obj: Any) -> bytes:
    try:
        return _compact(obj).encode()
    except ValueError:  # NaN or inf somewhere: log it as null rather than lose the record
        return _compact(_finite(obj)).encode()


def _end_chunk_and_flush(writer: Writer) -> None:
    """End the chunk in progress (if it holds messages) and flush the writer's stream.

    The one place that depends on how mcap ends a chunk on demand: `Writer.flush()`
    (public in mcap 1.6.0: finalizes the chunk, writes it and its message indexes,
    flushes the stream). Test: tests/test_mcap_log.py::test_time_bounded_chunks.
    """
    writer.flush()


class _Decoded:
    """Per DBC message: its channel ids and the function from a payload to its decoded JSON (made once at open).

    Compiled (`hil.can.codec.compile_signals_json`: the bytes `json.dumps` gives for cantools'
    decode) where every value is a finite number. Otherwise the values (compiled, or cantools'
    decode for a multiplexed or container message) go through the JSON encoder. A float signal's
    NaN or inf becomes null there. Any other value JSON cannot hold raises, and the frame is logged
    raw. A signal at the raw value its value table calls SNA (signal not available: ECU_Internals'
    sliding surfaces under a controller that has none) is null, not the number the raw value scales to.
    """

    __slots__ = ("name", "length", "to_json", "channel_ids")

    def __init__(self, message: Any, channel_ids: tuple[int, ...]):
        self.name = message.name
        self.length = message.length
        self.channel_ids = channel_ids
        to_json = compile_signals_json(message)
        if to_json is None:
            decode = compile_signals(message) or functools.partial(message.decode, decode_choices=False)
            if any(s.is_float for s in message.signals):
                def to_json(data: bytes) -> bytes:
                    return _dumps(decode(data))
            else:
                def to_json(data: bytes) -> bytes:
                    return _compact(decode(data)).encode()
        sna = sna_values(message)
        self.to_json = to_json if not sna else _with_sna(message, sna, to_json)


def sna_values(message: Any) -> dict[str, int]:
    """signal -> the raw value its value table labels SNA (signal not available), for the signals that have one."""
    return {sig.name: int(raw) for sig in message.signals for raw, label in (sig.choices or {}).items()
            if str(label) == SNA}


def _with_sna(message: Any, sna: Mapping[str, int], to_json: Callable[[bytes], bytes]) -> Callable[[bytes], bytes]:
    """to_json, with null for a signal at its SNA raw value (the same bytes where none is)."""
    raw_of = functools.partial(message.decode, decode_choices=False, scaling=False)
    values_of = functools.partial(message.decode, decode_choices=False)

    def json_with_sna(data: bytes) -> bytes:
        raw = raw_of(data)
        gone = [name for name, value in sna.items() if raw.get(name) == value]
        if not gone:
            return to_json(data)
        values = dict(values_of(data))
        for name in gone:
            values[name] = None
        return _dumps(values)

    return json_with_sna


class RunLogWriter:
    """Writes one run's MCAP log. Use as a context manager; `close()` is idempotent.

    path: the file to write (created or overwritten).
    db: the cantools database the frames are decoded with (schemas made from it at open).
    metadata: the `hil` metadata record (versions, bus, mode, seed, profile, ...), str -> str.
    attachments: (name, media_type, data) written at open, e.g. the DBC and the profile.
    topic_aliases: DBC message name -> extra topic the decoded message is also written to.
    flush_interval_s: the longest a message stays unflushed, in log time or wall time.
    profile_name: the MCAP header's `profile` field.
    fsync: also fsync after each periodic flush (power-loss safety; costs disk syncs).
    raw_frames: (CAN ID, 29-bit) -> what they are, for frames the bench knows that no DBC message
        describes (its UDS exchange): logged raw like the others, counted in the stats by that name
        (`raw_frames`), not as undecodable.
    """

    def __init__(self, path: str | os.PathLike[str], db: cantools.database.can.Database, *,
                 metadata: dict[str, str] | None = None,
                 attachments: list[tuple[str, str, bytes]] | None = None,
                 topic_aliases: dict[str, str] | None = None,
                 flush_interval_s: float = 0.1,
                 profile_name: str = "",
                 fsync: bool = False,
                 raw_frames: Mapping[tuple[int, bool], str] | None = None):
        if not (isinstance(flush_interval_s, (int, float)) and 0 < flush_interval_s <= 10):
            raise ValueError(f"flush_interval_s must be in (0, 10] seconds, got {flush_interval_s!r}")
        self.path = Path(path)
        self.db = db
        self.frames = 0  # frames written to /can/frames
        self.undecodable = 0  # frames logged raw only: unknown ID, wrong length, decode error
        self.undecodable_reasons: Counter[str] = Counter()
        self._raw_frames = dict(raw_frames or {})
        self.raw_counts: Counter[str] = Counter()  # frames of raw_frames logged, by what they are
        self._interval_s = float(flush_interval_s)
        self._interval_ns = int(flush_interval_s * 1e9)
        self._fsync = bool(fsync)
        self._lock = threading.Lock()
        self._cond = threading.Condition(self._lock)
        self._closed = False
        self._closing = False
        self._fsync_pending = False
        self._error: BaseException | None = None  # a failure of the flusher thread
        self._dirty_wall: float | None = None  # monotonic time of the oldest unflushed message
        self._dirty_log = 0  # log time of the oldest unflushed message
        self._json_channels: dict[str, int] = {}
        self._sequence: dict[int, int] = {}
        self._senders: dict[str | None, str] = {None: "null"}

        aliases = dict(topic_aliases or {})
        names = {m.name for m in db.messages}
        if len(set(aliases.values())) != len(aliases):
            raise ValueError(f"topic_aliases: two messages map to the same topic: {aliases}")
        for name, topic in aliases.items():
            if name not in names:
                raise ValueError(f"topic_aliases: {name!r} is not a message of the DBC "
                                 f"(messages: {', '.join(sorted(names))})")
            self._check_topic(topic, what=f"topic_aliases[{name!r}]")
        _check_str_map("metadata", metadata or {})
        for i, att in enumerate(attachments or []):
            if not (isinstance(att, tuple) and len(att) == 3 and isinstance(att[0], str)
                    and isinstance(att[1], str) and isinstance(att[2], (bytes, bytearray))):
                raise TypeError(f"attachments[{i}] must be (name: str, media_type: str, data: bytes)")

        self._file = open(self.path, "wb")
        try:
            self._mcap = Writer(self._file, chunk_size=_CHUNK_SIZE, compression=CompressionType.NONE,
                                index_types=IndexType.ALL, repeat_channels=True, repeat_schemas=True,
                                use_statistics=True, use_summary_offsets=True, enable_crcs=True)
            self._mcap.start(profile=profile_name, library=f"brake-hil/{HIL_VERSION} {_mcap_library()}")
            self._mcap.add_metadata(LOG_INFO_METADATA, {
                "writer": "hil.log.writer.RunLogWriter",
                "log_format_version": LOG_FORMAT_VERSION,
                "hil_version": HIL_VERSION,
                "mcap_version": _dist_version("mcap"),
                "python_can_version": can.__version__,
                "cantools_version": cantools.__version__,
                "python_version": sys.version.split()[0],
                "flush_interval_s": repr(self._interval_s),
                "chunk_compression": "none",
            })
            self._mcap.add_metadata("hil", dict(metadata or {}))
            for name, media_type, data in attachments or []:
                self._write_attachment(name, media_type, bytes(data), None)

            frame_schema = self._mcap.register_schema("hil.CanFrame", SchemaEncoding.JSONSchema,
                                                      json.dumps(FRAME_SCHEMA).encode())
            self._frames_channel = self._mcap.register_channel(FRAMES_TOPIC, MessageEncoding.JSON, frame_schema)
            self._by_id: dict[tuple[int, bool], _Decoded] = dict(self._message_channels(db, aliases))
            self._mcap.flush()  # header, metadata and attachments are on disk before the first frame
        except BaseException:
            self._file.close()
            raise
        self._flusher = threading.Thread(target=self._flusher_loop, name=f"mcap-flush:{self.path.name}",
                                         daemon=True)
        self._flusher.start()

    def _message_channels(self, db: cantools.database.can.Database,
                          aliases: dict[str, str]) -> list[tuple[tuple[int, bool], _Decoded]]:
        """Register each DBC message's schema and channel (and its alias topic); ((ID, extended), _Decoded) each."""
        out = []
        for message in db.messages:
            schema_id = self._mcap.register_schema(f"hil.dbc.{message.name}", SchemaEncoding.JSONSchema,
                                                   json.dumps(message_schema(message)).encode())
            channel_meta = {"dbc_message": message.name, "frame_id": f"0x{message.frame_id:X}",
                            "is_extended": _JSON_BOOL[bool(message.is_extended_frame)],
                            "length": str(message.length)}
            if message.is_fd:  # (only then: the channels of a classic DBC stay as they were)
                channel_meta["is_fd"] = "true"
            if message.cycle_time:
                channel_meta["cycle_time_ms"] = str(message.cycle_time)
            ids = [self._mcap.register_channel(MESSAGE_TOPIC_PREFIX + message.name, MessageEncoding.JSON,
                                               schema_id, channel_meta)]
            if message.name in aliases:
                topic = aliases[message.name]
                alias_id = self._mcap.register_channel(topic, MessageEncoding.JSON, schema_id, channel_meta)
                self._json_channels[topic] = alias_id
                ids.append(alias_id)
            out.append(((message.frame_id, bool(message.is_extended_frame)), _Decoded(message, tuple(ids))))
        return out

    # -- context manager -------------------------------------------------------------
    def __enter__(self) -> RunLogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def closed(self) -> bool:
        return self._closed

    # -- writing ---------------------------------------------------------------------
    def write_frame(self, msg: can.Message, sender: str | None = None) -> None:
        """Log one bus frame: raw on /can/frames, decoded on /can/<Message> (+ alias) when it decodes.

        A frame that does not decode is logged raw and counted in `undecodable`; never raises for it.
        """
        log_time = round(msg.timestamp * 1_000_000_000)
        if log_time < 0:
            raise ValueError(f"frame timestamp {msg.timestamp!r} is negative (log times are ns >= 0)")
        data = bytes(msg.data)
        sender_json = self._senders.get(sender)
        if sender_json is None:
            if not isinstance(sender, str):
                raise TypeError(f"sender must be a str or None, got {type(sender).__name__}")
            sender_json = self._senders[sender] = json.dumps(sender)
        raw = (f'{{"id":{msg.arbitration_id},"is_extended":{_JSON_BOOL[msg.is_extended_id]},'
               f'"is_rtr":{_JSON_BOOL[msg.is_remote_frame]},"is_error":{_JSON_BOOL[msg.is_error_frame]},'
               f'"is_fd":{_JSON_BOOL[msg.is_fd]},"dlc":{msg.dlc},'
               f'"data":"{base64.b64encode(data).decode()}","sender":{sender_json}'
               + (f',"bitrate_switch":{_JSON_BOOL[msg.bitrate_switch]},'
                  f'"error_state_indicator":{_JSON_BOOL[msg.error_state_indicator]}}}' if msg.is_fd else "}")).encode()
        decoded_json = None
        reason = None  # why a data frame was not decoded
        entry = None
        raw_kind = None  # a frame the bench knows without a DBC message (UDS)
        if not (msg.is_remote_frame or msg.is_error_frame):
            entry = self._by_id.get((msg.arbitration_id, bool(msg.is_extended_id)))
            if entry is None:
                raw_kind = self._raw_frames.get((msg.arbitration_id, bool(msg.is_extended_id)))
                reason = None if raw_kind is not None else f"unknown frame ID 0x{msg.arbitration_id:X}"
            elif len(data) != entry.length:
                reason = f"{entry.name}: {len(data)} data bytes, the DBC says {entry.length}"
            else:
                try:
                    decoded_json = entry.to_json(data)
                except Exception as exc:  # cantools raises several kinds; any of them means "log it raw"
                    reason = f"{entry.name}: {type(exc).__name__}: {exc}"
        with self._lock:
            self._check_open()
            self._add(self._frames_channel, log_time, raw)
            self.frames += 1
            if decoded_json is not None:
                for channel_id in entry.channel_ids:
                    self._add(channel_id, log_time, decoded_json)
            elif reason is not None:
                self.undecodable += 1
                self.undecodable_reasons[reason] += 1
            elif raw_kind is not None:
                self.raw_counts[raw_kind] += 1
            self._maybe_flush(log_time)

    def write_json(self, topic: str, log_time_ns: int, obj: Mapping[str, Any]) -> None:
        """Log one JSON object on `topic` (e.g. /bench/events, /bench/verdict, /ecu/internals).

        The channel is registered on first use with a permissive schema and kept.
        NaN/inf become null. Thread-safe.
        """
        if not isinstance(obj, Mapping):
            raise TypeError(f"write_json({topic!r}): obj must be a mapping (a JSON object), "
                            f"got {type(obj).__name__}")
        log_time_ns = _check_time(log_time_ns, "log_time_ns")
        payload = _dumps(obj)
        with self._lock:
            self._check_open()
            channel_id = self._json_channels.get(topic)
            if channel_id is None:
                self._check_topic(topic, what="write_json topic")
                schema_id = self._mcap.register_schema(f"hil.json{topic.replace('/', '.')}",
                                                       SchemaEncoding.JSONSchema,
                                                       json.dumps(_permissive_schema(topic)).encode())
                channel_id = self._json_channels[topic] = self._mcap.register_channel(
                    topic, MessageEncoding.JSON, schema_id)
            self._add(channel_id, log_time_ns, payload)
            self._maybe_flush(log_time_ns)

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        """Write a metadata record (str -> str). The record `hil` is written at open from `metadata`."""
        if not isinstance(name, str) or not name:
            raise ValueError("metadata name must be a non-empty str")
        _check_str_map(f"metadata record {name!r}", data)
        with self._lock:
            self._check_open()
            self._mcap.add_metadata(name, dict(data))

    def add_attachment(self, name: str, media_type: str, data: bytes, log_time_ns: int | None = None) -> None:
        """Attach a file (e.g. a plot or a report). log_time defaults to now (wall clock, ns)."""
        if not isinstance(name, str) or not name or not isinstance(media_type, str):
            raise TypeError("attachment name and media_type must be str (name non-empty)")
        if not isinstance(data, (bytes, bytearray, memoryview)):
            raise TypeError(f"attachment {name!r}: data must be bytes, got {type(data).__name__}")
        if log_time_ns is not None:
            log_time_ns = _check_time(log_time_ns, "log_time_ns")
        with self._lock:
            self._check_open()
            self._write_attachment(name, media_type, bytes(data), log_time_ns)

    def flush(self) -> None:
        """End the chunk in progress and hand everything to the OS now."""
        with self._lock:
            self._check_open()
            self._flush_locked()

    def close(self) -> None:
        """Finish the file (last chunk, summary, index, footer), fsync and close it. Idempotent."""
        with self._cond:
            if self._closed or self._closing:
                return
            self._closing = True
            self._cond.notify_all()
        if self._flusher is not threading.current_thread():
            self._flusher.join()
        with self._lock:
            try:
                self._mcap.add_metadata(LOG_STATS_METADATA, {
                    "frames": str(self.frames),
                    "undecodable": str(self.undecodable),
                    "undecodable_reasons": json.dumps(dict(self.undecodable_reasons.most_common(20))),
                    "raw_frames": json.dumps(dict(self.raw_counts)),
                })
                self._mcap.finish()
                self._file.flush()
                os.fsync(self._file.fileno())
            finally:
                self._closed = True
                self._file.close()

    finish = close

    # -- internals (called with the lock held) ---------------------------------------
    def _add(self, channel_id: int, log_time: int, payload: bytes) -> None:
        seq = self._sequence.get(channel_id, 0)
        self._sequence[channel_id] = seq + 1
        self._mcap.add_message(channel_id=channel_id, log_time=log_time, data=payload,
                               publish_time=log_time, sequence=seq)

    def _maybe_flush(self, log_time: int) -> None:
        now = time.monotonic()
        if self._dirty_wall is None:
            self._dirty_wall = now
            self._dirty_log = log_time
            self._cond.notify()  # the flusher now has a deadline
        elif now - self._dirty_wall >= self._interval_s or log_time - self._dirty_log >= self._interval_ns:
            self._flush_locked()

    def _flush_locked(self) -> None:
        _end_chunk_and_flush(self._mcap)
        self._dirty_wall = None
        if self._fsync:
            self._fsync_pending = True
            self._cond.notify()

    def _write_attachment(self, name: str, media_type: str, data: bytes, log_time_ns: int | None) -> None:
        now = time.time_ns()
        self._mcap.add_attachment(create_time=now, log_time=now if log_time_ns is None else log_time_ns,
                                  name=name, media_type=media_type, data=data)

    def _check_open(self) -> None:
        if self._error is not None:
            raise OSError(f"{self.path}: the log's flusher thread failed: {self._error}") from self._error
        if self._closed or self._closing:
            raise ValueError(f"{self.path}: write to a closed run log")

    def _check_topic(self, topic: str, *, what: str) -> None:
        if not isinstance(topic, str) or not topic.startswith("/") or len(topic) < 2:
            raise ValueError(f"{what}: topic must be a str starting with '/', got {topic!r}")
        if topic.startswith(MESSAGE_TOPIC_PREFIX):
            raise ValueError(f"{what}: {topic!r} is under {MESSAGE_TOPIC_PREFIX}, which holds the bus frames")
        if topic in self._json_channels:
            raise ValueError(f"{what}: {topic!r} is already a topic of this log")

    def _flusher_loop(self) -> None:
        """Flushes while the writer is quiet: no message stays unflushed past flush_interval_s of wall time."""
        try:
            while True:
                with self._cond:
                    while not self._closing and not self._fsync_pending:
                        if self._dirty_wall is None:
                            self._cond.wait()
                            continue
                        remaining = self._dirty_wall + self._interval_s - time.monotonic()
                        if remaining <= 0:
                            self._flush_locked()
                        else:
                            self._cond.wait(remaining)
                    if self._closing:
                        return
                    self._fsync_pending = False
                os.fsync(self._file.fileno())  # outside the lock: the writer goes on meanwhile
        except Exception as exc:  # disk full, file gone: the next write raises it
            self._error = exc


def _mcap_library() -> str:
    return LIBRARY_IDENTIFIER


def _check_time(value: Any, what: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise TypeError(f"{what} must be an int (nanoseconds), got {type(value).__name__}")
    if not 0 <= value < 2**64:
        raise ValueError(f"{what} must be in [0, 2**64) ns, got {value}")
    return value


def _check_str_map(what: str, data: Any) -> None:
    if not isinstance(data, Mapping):
        raise TypeError(f"{what} must be a dict of str to str, got {type(data).__name__}")
    for key, value in data.items():
        if not isinstance(key, str) or not isinstance(value, str):
            raise TypeError(f"{what}: key {key!r} -> {value!r}: keys and values must be str")


__all__ = ["RunLogWriter", "FRAMES_TOPIC", "FRAME_SCHEMA", "LOG_INFO_METADATA", "LOG_STATS_METADATA",
           "message_schema", "signal_description"]
