"""DBC codec by role: encode and decode the bench's frames through cantools.

`FrameCodec(db, roles)` checks the role map against the DBC once (a missing
message or signal is a `DbcError` naming both), then gives one `RoleCodec` per
role. Encoding clamps each physical value to its signal's [min, max] (a sensor
saturates on the wire, it does not crash the plant), fills in the alive counter
and CRC for E2E roles; decoding returns the fields in physical units, the CRC verdict
for the receiver's `E2EReceiver` and the fields outside their DBC range. A frame of a
role's ID that is not the DBC's message (another length, a remote or error frame)
is `BadFrame` from `RoleCodec.decode` and None from `FrameCodec.decode`: never
anything else, whatever the bytes.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import can
import cantools
from cantools.database.can import Database
from cantools.database.can import Message as DbcMessage

from hil.can.e2e import e2e_crc
from hil.can.roles import REQUIRED_ROLES, MessageRole, RoleMap
from hil.errors import DbcError

#: the bench's own DBC, in the repository beside the packages
DEFAULT_DBC = Path(__file__).resolve().parents[2] / "dbc" / "brake_hil.dbc"


def load_dbc(path: str | os.PathLike[str] = DEFAULT_DBC) -> Database:
    """Load a DBC strictly; any parse problem is a DbcError naming the file."""
    path = Path(path)
    if not path.is_file():
        raise DbcError("DBC file not found", file=str(path))
    try:
        db = cantools.database.load_file(str(path), database_format="dbc", strict=True)
    except Exception as exc:  # cantools raises several types (ParseError, UnsupportedDatabaseFormatError, ...)
        raise DbcError(f"DBC does not load: {exc}", file=str(path)) from exc
    if not isinstance(db, Database):
        raise DbcError("not a CAN database", file=str(path))
    return db


class BadFrame(ValueError):
    """A frame with a known ID that is not the DBC's message: wrong length, a remote or error frame."""


@dataclass(frozen=True)
class DecodedFrame:
    role: str
    values: dict[str, float]  # field -> physical value
    counter: int | None
    crc_ok: bool
    #: fields whose raw value lies outside the DBC signal's [min, max] (a receiver should not trust them)
    out_of_range: tuple[str, ...] = ()


class RoleCodec:
    """Encoder/decoder for one role's message."""

    def __init__(self, role: str, spec: MessageRole, msg: DbcMessage):
        self.role = role
        self.spec = spec
        self.dbc_message = msg
        self.name = msg.name
        self.frame_id = msg.frame_id
        self.is_extended = msg.is_extended_frame
        self.length = msg.length
        self.cycle_time_s = (msg.cycle_time or 0) / 1000.0
        self._field_of_signal = {sig: f for f, sig in spec.signals.items()}
        self._limits = {}
        for f, sig_name in spec.signals.items():
            sig = msg.get_signal_by_name(sig_name)
            self._limits[sig_name] = (sig.minimum, sig.maximum)
        self._signal_names = [s.name for s in msg.signals]
        self.e2e = spec.e2e
        self.crc_byte = -1
        self.data_id = 0
        if spec.e2e:
            crc_sig = msg.get_signal_by_name(spec.signals["crc"])
            if crc_sig.length != 8 or crc_sig.start % 8 != 0 or crc_sig.byte_order != "little_endian":
                raise DbcError(f"E2E CRC signal {msg.name}.{crc_sig.name} must be one whole byte",
                               expected="8-bit little-endian signal starting on a byte boundary")
            self.crc_byte = crc_sig.start // 8
            if spec.data_id is not None:
                self.data_id = int(spec.data_id)
            else:
                attr = msg.dbc.attributes.get("E2EDataID") if msg.dbc is not None else None
                if attr is None:
                    raise DbcError(f"message {msg.name} has E2E on but no E2EDataID attribute and no data_id "
                                   "in the role map")
                self.data_id = int(attr.value)

    def encode(self, values: Mapping[str, float], counter: int | None = None,
               timestamp: float = 0.0) -> can.Message:
        """Physical field values -> a python-can Message (unlisted signals are 0)."""
        sigs: dict[str, float] = dict.fromkeys(self._signal_names, 0)
        signals = self.spec.signals
        scale = self.spec.scale
        for f, v in values.items():
            sig = signals[f]
            if f in scale:
                v = v / scale[f]
            lo, hi = self._limits[sig]
            if lo is not None and v < lo:
                v = lo
            elif hi is not None and v > hi:
                v = hi
            sigs[sig] = v
        if self.e2e:
            sigs[signals["counter"]] = counter if counter is not None else 0
        data = bytearray(self.dbc_message.encode(sigs, scaling=True, padding=False, strict=False))
        if self.e2e:
            data[self.crc_byte] = e2e_crc(self.data_id, data, self.crc_byte)
        return can.Message(arbitration_id=self.frame_id, is_extended_id=self.is_extended, data=data,
                           timestamp=timestamp)

    def decode(self, msg: can.Message) -> DecodedFrame:
        """A received frame -> physical field values, the CRC verdict and any field out of its range.

        BadFrame for a frame that is not this message as the DBC defines it: another data
        length (shorter or longer), a remote or error frame. Nothing else is raised.
        """
        data = msg.data
        if len(data) != self.length or msg.is_remote_frame or msg.is_error_frame:
            kind = "remote frame" if msg.is_remote_frame else "error frame" if msg.is_error_frame else "frame"
            raise BadFrame(f"{self.name}: {kind} with {len(data)} data bytes, the DBC says {self.length}")
        try:
            raw = self.dbc_message.decode(data, decode_choices=False, scaling=True)
        except Exception as exc:  # cantools' DecodeError and kin: the bytes are not this message
            raise BadFrame(f"{self.name}: {type(exc).__name__}: {exc}") from exc
        fos = self._field_of_signal
        values = {fos[s]: v for s, v in raw.items() if s in fos}
        out_of_range = tuple(fos[s] for s, (lo, hi) in self._limits.items()
                             if s in raw and ((lo is not None and raw[s] < lo) or (hi is not None and raw[s] > hi)))
        for f, k in self.spec.scale.items():
            if f in values:
                values[f] = values[f] * k
        counter = None
        crc_ok = True
        if self.e2e:
            counter = int(values.pop("counter"))
            values.pop("crc", None)
            crc_ok = e2e_crc(self.data_id, data, self.crc_byte) == data[self.crc_byte]
        return DecodedFrame(self.role, values, counter, crc_ok, out_of_range)


class FrameCodec:
    """All roles of one DBC, checked against it at construction."""

    def __init__(self, db: Database, roles: RoleMap | None = None, *, dbc_path: str = "",
                 required_roles: tuple[str, ...] = REQUIRED_ROLES):
        self.db = db
        self.roles = roles or RoleMap()
        self.by_role: dict[str, RoleCodec] = {}
        self.by_id: dict[tuple[int, bool], RoleCodec] = {}
        for role in required_roles:
            if role not in self.roles:
                raise DbcError(f"the role map has no '{role}' role", file=dbc_path or None,
                               expected=f"roles {', '.join(required_roles)}")
        for role, spec in self.roles.roles.items():
            try:
                msg = db.get_message_by_name(spec.message)
            except KeyError:
                if role in required_roles:
                    raise DbcError(f"role '{role}' needs message '{spec.message}', which the DBC does not define",
                                   file=dbc_path or None,
                                   expected=f"one of {', '.join(sorted(m.name for m in db.messages))}") from None
                continue  # optional role (truth, internals) missing from a foreign DBC
            names = {s.name for s in msg.signals}
            for f, sig in spec.signals.items():
                if sig not in names:
                    raise DbcError(f"role '{role}' field '{f}' needs signal '{spec.message}.{sig}', "
                                   "which the DBC does not define", file=dbc_path or None,
                                   expected=f"one of {', '.join(sorted(names))}")
            for f in spec.required:
                if f not in spec.signals:
                    raise DbcError(f"role '{role}' maps no signal for its required field '{f}'",
                                   file=dbc_path or None)
            rc = RoleCodec(role, spec, msg)
            self.by_role[role] = rc
            self.by_id[(rc.frame_id, rc.is_extended)] = rc

    @classmethod
    def from_file(cls, path: str | os.PathLike[str] = DEFAULT_DBC, roles: RoleMap | None = None) -> FrameCodec:
        return cls(load_dbc(path), roles, dbc_path=str(path))

    def __getitem__(self, role: str) -> RoleCodec:
        try:
            return self.by_role[role]
        except KeyError:
            raise DbcError(f"no codec for role '{role}'", expected=f"one of {sorted(self.by_role)}") from None

    def get(self, role: str) -> RoleCodec | None:
        return self.by_role.get(role)

    def lookup(self, msg: can.Message) -> RoleCodec | None:
        """The role codec of a received frame, or None for a frame no role uses."""
        return self.by_id.get((msg.arbitration_id, msg.is_extended_id))

    def decode(self, msg: can.Message) -> DecodedFrame | None:
        """Decode a frame of a known role; None for unknown ids or a frame that is not its message (BadFrame)."""
        rc = self.by_id.get((msg.arbitration_id, msg.is_extended_id))
        if rc is None:
            return None
        try:
            return rc.decode(msg)
        except BadFrame:
            return None


def enum_value(db: Database, message: str, signal: str, label: str) -> int:
    """The numeric value of an enum label in the DBC (so code names states, not numbers)."""
    sig = db.get_message_by_name(message).get_signal_by_name(signal)
    for value, name in (sig.choices or {}).items():
        if str(name) == label:
            return int(value)
    raise DbcError(f"signal {message}.{signal} has no value '{label}'",
                   expected=f"one of {[str(n) for n in (sig.choices or {}).values()]}")
