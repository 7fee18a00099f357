"""What `hil monitor` knows about the bus: per-message counts, rates, E2E and DLC errors, bus load.

Plain and bus-free: :class:`BusMonitor` is fed python-can ``Message`` objects (from a
bus, a log or a test) and answers from their timestamps, never from the wall clock
(``now`` is an argument). Frames are found through the DBC and the bench's role map
(:class:`hil.can.codec.FrameCodec`): a role's E2E-protected frames go through the
same :class:`hil.can.e2e.E2EReceiver` the ECU and the plant use, so the monitor counts
a corrupt, repeated or stale frame exactly as they reject it.

- rate: frames of the message within the sliding window ending at ``now``, over the
  window (or over the time since the first frame, while that is shorter);
- bus load: the exact bits on the wire of those frames (stuff bits included,
  :func:`hil.can.busload.wire_bits`; a CAN FD frame's data phase at the data bit rate when it
  is bit-rate switched) over the same span, at the bitrate;
- last signals: decoded with the DBC on demand (physical values with units, enums by
  label), so a fast bus costs one E2E check per frame, not one full decode;
- the bench's own UDS frames (the end-of-run DTC read, on the IDs of a profile's [diag] or the
  virtual ECU's): no DBC has them, so they are given by (ID, 29-bit) -> "UDS request" / "UDS
  response" (`raw_frames`) and shown as such (role diag, the ISO-TP frame and its service), not
  as unknown IDs;
- E2E figures are per run of a sender: a stream silent for RESTART_SILENCE (longer than any
  run lets a stream pause) that starts again is a new run (a new `hil run`, its counters from 0),
  so its checker starts afresh instead of counting the restart as a counter error.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field

import can
from cantools.database.can import Database
from cantools.database.can import Message as DbcMessage

from hil.can.busload import wire_bits
from hil.can.codec import FrameCodec, RoleCodec
from hil.can.e2e import E2EReceiver
from hil.can.roles import DEFAULT_ROLES, RoleMap

DEFAULT_WINDOW = 1.0  # s
DEFAULT_BITRATE = 1_000_000  # bit/s, the bench's nominal bus
#: s of silence after which a stream is another run's (the bench ends a run whose stream is silent for 1 s)
RESTART_SILENCE = 1.0
#: who sends the bench's UDS frames
RAW_SENDERS = {"UDS request": "tester", "UDS response": "ECU"}
#: UDS services by request SID (responses: SID + 0x40; 0x7F: negative response)
UDS_SERVICES = {0x10: "DiagnosticSessionControl", 0x11: "ECUReset", 0x14: "ClearDiagnosticInformation",
                0x19: "ReadDTCInformation", 0x22: "ReadDataByIdentifier", 0x27: "SecurityAccess",
                0x2E: "WriteDataByIdentifier", 0x31: "RoutineControl", 0x3E: "TesterPresent"}


def role_codec_for(db: Database, roles: RoleMap | None = None, *, dbc_path: str = "") -> FrameCodec:
    """The roles of a DBC the monitor can know: every role of the map whose message and signals fit it.

    The monitor needs no role (it shows any DBC), so a role that does not fit a foreign
    DBC is left out rather than refused; :attr:`FrameCodec.roles` says which remain.
    """
    roles = roles or RoleMap(dict(DEFAULT_ROLES))
    fitting = {}
    for name, spec in roles.roles.items():
        try:
            FrameCodec(db, RoleMap({name: spec}), dbc_path=dbc_path, required_roles=())
        except Exception:  # DbcError for a missing signal or E2E data ID; the role is not this DBC's
            continue
        fitting[name] = spec
    return FrameCodec(db, RoleMap(fitting), dbc_path=dbc_path, required_roles=())


@dataclass
class MessageStats:
    """Everything seen of one arbitration ID."""

    frame_id: int
    is_extended: bool
    dbc: DbcMessage | None = None
    role: RoleCodec | None = None
    count: int = 0
    dlc_errors: int = 0
    remote_frames: int = 0
    e2e: E2EReceiver | None = None
    last_time: float | None = None
    last_data: bytes = b""
    is_fd: bool = False  # CAN FD frames of this ID seen
    kind: str | None = None  # a frame the bench knows without a DBC message: "UDS request", "UDS response"
    restarts: int = 0  # times the stream started again after RESTART_SILENCE (a new run)
    _times: deque[float] = field(default_factory=deque, repr=False)

    @property
    def name(self) -> str | None:
        return self.dbc.name if self.dbc is not None else self.kind

    @property
    def known(self) -> bool:
        return self.dbc is not None or self.kind is not None

    @property
    def crc_errors(self) -> int:
        return self.e2e.counters.crc_error if self.e2e else 0

    @property
    def counter_errors(self) -> int:
        """Frames rejected for their alive counter: repeated, or a jump past the receiver's limit."""
        return self.e2e.counters.repeated + self.e2e.counters.wrong_sequence if self.e2e else 0

    @property
    def lost(self) -> int:
        """Frames missing between accepted ones (counter steps of 2..max_delta)."""
        return self.e2e.counters.lost if self.e2e else 0


@dataclass(frozen=True)
class Row:
    """One message, as the table shows it."""

    frame_id: int
    is_extended: bool
    name: str | None
    role: str | None
    sender: str | None
    count: int
    rate: float  # Hz over the window
    dlc_errors: int
    crc_errors: int | None  # None: the message carries no E2E
    counter_errors: int | None
    lost: int | None
    signals: str  # last decoded signals, or the raw bytes / the decode problem
    is_fd: bool = False

    @property
    def id_text(self) -> str:
        text = f"0x{self.frame_id:08X}" if self.is_extended else f"0x{self.frame_id:03X}"
        return text + " FD" if self.is_fd else text


class BusMonitor:
    """Per-message statistics of a stream of frames (see the module's docstring)."""

    def __init__(self, codec: FrameCodec, *, bitrate: float = DEFAULT_BITRATE, window: float = DEFAULT_WINDOW,
                 e2e_max_delta: int = 3, data_bitrate: float | None = None,
                 raw_frames: Mapping[tuple[int, bool], str] | None = None):
        if window <= 0:
            raise ValueError(f"window must be > 0 s, not {window}")
        if bitrate <= 0:
            raise ValueError(f"bitrate must be > 0 bit/s, not {bitrate}")
        if data_bitrate is not None and data_bitrate <= 0:
            raise ValueError(f"data bitrate must be > 0 bit/s, not {data_bitrate}")
        self.codec = codec
        self.raw_frames = dict(raw_frames or {})
        self.db: Database = codec.db
        self.bitrate = float(bitrate)
        #: the CAN FD data phase's bit rate (None: not known, taken as the nominal one)
        self.data_bitrate = float(data_bitrate) if data_bitrate else None
        self._data_ratio = self.bitrate / self.data_bitrate if self.data_bitrate else 1.0
        self.window = float(window)
        self.e2e_max_delta = e2e_max_delta
        self.messages: dict[tuple[int, bool], MessageStats] = {}
        self.total = 0
        self.error_frames = 0
        self.first_time: float | None = None
        self.latest_time: float | None = None
        self._bits: deque[tuple[float, int]] = deque()  # (timestamp, bits) of the window's frames
        self._status_role = codec.get("status")

    # ------------------------------------------------------------ input
    def add(self, msg: can.Message) -> None:
        t = float(msg.timestamp)
        if self.first_time is None:
            self.first_time = t
        if self.latest_time is None or t > self.latest_time:
            self.latest_time = t
        self.total += 1
        if msg.is_error_frame:
            self.error_frames += 1
            return
        key = (msg.arbitration_id, bool(msg.is_extended_id))
        st = self.messages.get(key)
        if st is None:
            st = self.messages[key] = self._new_stats(*key)
        elif st.e2e is not None and st.last_time is not None and t - st.last_time > RESTART_SILENCE:
            st.e2e = self._new_e2e(st.role)  # another run's stream: its counters start again
            st.restarts += 1
        st.count += 1
        st.last_time = t
        st._times.append(t)
        _prune(st._times, t - self.window)
        st.is_fd = st.is_fd or bool(msg.is_fd)
        if msg.is_remote_frame:  # a DLC but no data on the wire: nothing to decode or check
            st.remote_frames += 1
        self._bits.append((t, wire_bits(msg, self._data_ratio)))
        _prune(self._bits, t - self.window, key=0)
        if msg.is_remote_frame:
            return
        data = bytes(msg.data)
        st.last_data = data
        if st.dbc is None:
            return
        if len(data) != st.dbc.length:
            st.dlc_errors += 1
            return
        if st.e2e is not None and st.role is not None:
            decoded = st.role.decode(msg)
            st.e2e.check(int(decoded.counter or 0), decoded.crc_ok, t)

    def add_all(self, msgs: Iterable[can.Message]) -> None:
        for m in msgs:
            self.add(m)

    def _new_stats(self, frame_id: int, is_extended: bool) -> MessageStats:
        try:
            dbc = self.db.get_message_by_frame_id(frame_id, is_extended)
        except KeyError:
            dbc = None
        if dbc is not None and dbc.is_extended_frame != is_extended:
            dbc = None  # same number, other ID format: not this message
        rc = self.codec.by_id.get((frame_id, is_extended))
        kind = self.raw_frames.get((frame_id, is_extended)) if dbc is None else None
        return MessageStats(frame_id, is_extended, dbc=dbc, role=rc, e2e=self._new_e2e(rc), kind=kind)

    def _new_e2e(self, rc: RoleCodec | None) -> E2EReceiver | None:
        if rc is None or not rc.e2e:
            return None
        return E2EReceiver(rc.name, timeout=max(rc.cycle_time_s * 10, 0.1), max_delta=self.e2e_max_delta)

    # ------------------------------------------------------------ figures
    def _span(self, now: float) -> float:
        """The window, or the time since the first frame while that is shorter (at least a tenth of the
        window: one frame just seen is not a rate of a million Hz)."""
        if self.first_time is None:
            return self.window
        return max(min(self.window, now - self.first_time), self.window / 10)

    def rate(self, key: tuple[int, bool] | int, now: float | None = None) -> float:
        """Frames per second of one message over the window ending at now (default: the latest frame)."""
        st = self.messages.get(key if isinstance(key, tuple) else (key, False))
        if st is None:
            return 0.0
        now = self._now(now)
        start = now - self.window
        return sum(1 for x in st._times if start < x <= now) / self._span(now)

    def bus_load(self, now: float | None = None) -> float:
        """Fraction of the time the window's frames occupied the wire (stuff bits and interframe space
        included; CAN FD data phases at the data bit rate)."""
        now = self._now(now)
        start = now - self.window
        return sum(b for t, b in self._bits if start < t <= now) / (self._span(now) * self.bitrate)

    def _now(self, now: float | None) -> float:
        if now is not None:
            return now
        return self.latest_time if self.latest_time is not None else 0.0

    @property
    def unknown_frames(self) -> int:
        return sum(st.count for st in self.messages.values() if not st.known)

    @property
    def unknown_ids(self) -> int:
        return sum(1 for st in self.messages.values() if not st.known)

    def counts(self, name: str) -> MessageStats:
        """The statistics of one DBC message by name (KeyError listing those seen)."""
        for st in self.messages.values():
            if st.name == name:
                return st
        seen = ", ".join(sorted(st.name for st in self.messages.values() if st.name)) or "none"
        raise KeyError(f"no frame of message {name!r} seen; seen: {seen}")

    def ecu_state(self) -> dict[str, str] | None:
        """The ECU_Status role's latest State, FaultCode and ActiveController, by their DBC labels."""
        rc = self._status_role
        if rc is None:
            return None
        st = self.messages.get((rc.frame_id, rc.is_extended))
        if st is None or len(st.last_data) != rc.length:
            return None
        values = _decode(rc.dbc_message, st.last_data)
        if values is None:
            return None
        out = {}
        for f in ("state", "fault_code", "active_controller"):
            sig = rc.spec.signals.get(f)
            if sig is not None and sig in values:
                out[f] = str(values[sig])
        return out

    def rows(self, now: float | None = None) -> list[Row]:
        """One row per arbitration ID seen, known messages first, each group by ID."""
        now = self._now(now)
        out = []
        for key in sorted(self.messages, key=lambda k: (not self.messages[k].known, k[1], k[0])):
            st = self.messages[key]
            e2e = st.e2e is not None
            sender = st.dbc.senders[0] if st.dbc is not None and st.dbc.senders else RAW_SENDERS.get(st.kind or "")
            out.append(Row(st.frame_id, st.is_extended, st.name,
                           st.role.role if st.role else ("diag" if st.kind else None), sender,
                           st.count, self.rate(key, now), st.dlc_errors,
                           st.crc_errors if e2e else None, st.counter_errors if e2e else None,
                           st.lost if e2e else None, self._signals_text(st), st.is_fd))
        return out

    def _signals_text(self, st: MessageStats) -> str:
        if st.count == st.remote_frames:
            return "(remote frames)"
        if st.kind is not None:
            return isotp_text(st.last_data)
        if st.dbc is None:
            return st.last_data.hex(" ")
        if len(st.last_data) != st.dbc.length:
            return f"DLC {len(st.last_data)}, expected {st.dbc.length}: {st.last_data.hex(' ')}"
        values = _decode(st.dbc, st.last_data)
        if values is None:
            return f"undecodable: {st.last_data.hex(' ')}"
        hide = set()
        if st.role is not None and st.role.e2e:  # the E2E columns say what counter and CRC do
            hide = {st.role.spec.signals["counter"], st.role.spec.signals["crc"]}
        parts = []
        for sig in st.dbc.signals:
            if sig.name in hide or sig.name not in values:
                continue
            v = values[sig.name]
            if isinstance(v, (int, float)) and not isinstance(v, bool):
                text = f"{v:.6g}" + (f" {sig.unit}" if sig.unit else "")
            else:
                text = str(v)
            parts.append(f"{sig.name}={text}")
        return ", ".join(parts)


def isotp_text(data: bytes) -> str:
    """An ISO-TP frame as a diagnostician reads it: "SF 19 02 ff: ReadDTCInformation" (single, first,
    consecutive frame, flow control; the UDS service of a single or first frame)."""
    if not data:
        return "(empty)"
    kind = data[0] >> 4
    if kind == 0:  # single frame: length in the low nibble (0: CAN FD, the length in the next byte)
        n, body = (data[0] & 0xF, data[1:]) if data[0] & 0xF else (data[1] if len(data) > 1 else 0, data[2:])
        payload = body[:n]
        return f"SF {payload.hex(' ')}" + _service(payload)
    if kind == 1:  # first frame: 12-bit length
        length = ((data[0] & 0xF) << 8) | (data[1] if len(data) > 1 else 0)
        return f"FF {length} B: {data[2:].hex(' ')}" + _service(data[2:])
    if kind == 2:
        return f"CF {data[0] & 0xF}: {data[1:].hex(' ')}"
    if kind == 3:
        status = data[0] & 0xF
        return "FC " + (("CTS", "WAIT", "OVFLW")[status] if status < 3 else str(status))
    return data.hex(" ")


def _service(payload: bytes) -> str:
    if not payload:
        return ""
    sid = payload[0]
    if sid == 0x7F:
        asked = UDS_SERVICES.get(payload[1], "?") if len(payload) > 1 else "?"
        return f": negative response to {asked}" + (f" (NRC 0x{payload[2]:02X})" if len(payload) > 2 else "")
    name = UDS_SERVICES.get(sid) or (UDS_SERVICES.get(sid - 0x40) and f"{UDS_SERVICES[sid - 0x40]} response")
    return f": {name}" if name else ""


def _prune(items: deque, older_than: float, key: int | None = None) -> None:
    """Drop items (times, or tuples with the time at index key) at or before older_than."""
    if key is None:
        while items and items[0] <= older_than:
            items.popleft()
    else:
        while items and items[0][key] <= older_than:
            items.popleft()


def _decode(dbc: DbcMessage, data: bytes) -> dict | None:
    try:
        return dbc.decode(data, decode_choices=True, scaling=True)
    except Exception:  # cantools raises DecodeError/ValueError on data that does not fit
        return None


__all__ = ["BusMonitor", "MessageStats", "Row", "role_codec_for", "isotp_text", "DEFAULT_WINDOW", "DEFAULT_BITRATE",
           "RESTART_SILENCE"]
