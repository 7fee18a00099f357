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

Decoding is compiled: each role's message gets, once, a small Python function made from
cantools' own signal objects (start, length, byte order, sign, float, the conversion's
scale and offset, the DBC limits). It gives the very DecodedFrame the generic path
(cantools' `Message.decode` and the checks after it) gives, about 4x faster: see
"Compiled decoding" below. A message it does not handle (multiplexed, a container)
takes the generic path: `RoleCodec.not_compiled` says why.

Encoding is compiled the same way: each role's `encode` is a function made once from the
message's signals, giving the very Message the generic path (the clip, then cantools'
`Message.encode`, the counter and the CRC) gives, about 4x faster: see "Compiled encoding"
below. A call it does not handle goes to the generic path; a role whose message it does not
handle keeps it (`RoleCodec.encode_not_compiled` says why).

Real DBCs: 29-bit IDs, Motorola and Intel, signed, float (16/32/64-bit) and CAN FD messages up
to 64 bytes are compiled; a multiplexed message takes the generic path both ways. The frames
`encode` builds are as the DBC message says: `is_extended_id` from its ID, `is_fd` from its
`VFrameFormat`, `bitrate_switch` from `CANFD_BRS` (`frame_format`). A signal an encode is not
given (a field left out, or a signal the role map does not name) goes at its `GenSigStartValue`
(cantools' `raw_initial`), else 0 (`start_value`).
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import json
import math
import os
import re
import struct
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path

import can
import cantools
from cantools.database.can import Database
from cantools.database.can import Message as DbcMessage
from cantools.database.can import Signal as DbcSignal
from cantools.database.conversion import (
    BaseConversion,
    IdentityConversion,
    LinearConversion,
    LinearIntegerConversion,
    NamedSignalConversion,
)

from hil.can.e2e import CRC8_TABLE as _CRC_TABLE
from hil.can.e2e import e2e_crc
from hil.can.roles import BENCH_ROLES, DEFAULT_ROLES, REQUIRED_ROLES, MessageRole, RoleMap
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


def merge_bench_frames(db: Database, roles: RoleMap, path: str | os.PathLike[str]) -> tuple[str, ...]:
    """Add to a foreign DBC the bench's own frames it lacks (PLANT_Truth, ECU_Internals), on their IDs.

    Only the roles of BENCH_ROLES that are present and mapped onto the bench's own message are
    taken, from `dbc/brake_hil.dbc`; a message the DBC has already is its own. An ID the DBC uses
    for another message is a DbcError naming both. Returns the names of the messages added (the
    log then attaches the merged DBC, which describes every frame on the bus).
    """
    if Path(path).resolve() == DEFAULT_DBC.resolve():
        return ()
    own = bench_dbc()
    added = []
    for role in BENCH_ROLES:
        spec = roles.roles.get(role)
        if spec is None or not spec.present or spec.message != DEFAULT_ROLES[role].message:
            continue
        if spec.message in {m.name for m in db.messages}:
            continue
        msg = own.get_message_by_name(spec.message)
        for other in db.messages:
            if other.frame_id == msg.frame_id and other.is_extended_frame == msg.is_extended_frame:
                raise DbcError(f"the bench's {msg.name} (0x{msg.frame_id:X}, for role '{role}') has the ID of "
                               f"the DBC's {other.name}", file=str(path),
                               expected=f"no message on 0x{msg.frame_id:X}, or [roles.{role}] present = false")
        db.messages.append(copy.deepcopy(msg))
        added.append(msg.name)
    if added:
        db.refresh()
    return tuple(added)


@functools.cache
def bench_dbc() -> Database:
    """The bench's own DBC, loaded once (do not change it: copy what you take)."""
    return load_dbc(DEFAULT_DBC)


def bench_labels(role: str, field_: str) -> tuple[str, ...]:
    """The labels the bench names a role's field by: its own DBC's value table for the field."""
    base = DEFAULT_ROLES[role]
    if field_ not in base.signals:
        return ()
    sig = bench_dbc().get_message_by_name(base.message).get_signal_by_name(base.signals[field_])
    return tuple(str(n) for n in (sig.choices or {}).values())


def load_station_dbc(path: str | os.PathLike[str], roles: RoleMap | None = None) -> Database:
    """A station's DBC as the bench uses it: loaded strictly, with the bench's frames it lacks."""
    db = load_dbc(path)
    merge_bench_frames(db, roles or RoleMap(), path)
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


# ---------------------------------------------------------------- compiled decoding
#
# cantools decodes a frame generically: bitstruct formats, then one conversion object per
# signal in a loop. The bench knows its messages when it starts, so each message is
# compiled once into a small function. Its source is generated from cantools' own
# objects and exec'd once, as dataclasses and namedtuple make their methods. For each
# signal, it does one shift and one mask on the payload read as an integer
# (int.from_bytes, little- or big-endian as the signal's byte order). Then comes sign
# extension, or the IEEE bits through struct for a float signal. Last, the scale and
# offset of the signal's conversion, as constants, in cantools' own arithmetic
# (`raw * scale + offset`, ints kept ints), so the values are identical, not just close.
# Multiplexed and container messages are not compiled: they keep cantools' decode
# (`not_compiled_reason` says why).

#: IEEE half, single and double from a float signal's bits (bitstruct's f16/f32/f64, MSB first)
_FLOAT_UNPACK = {16: struct.Struct(">e").unpack, 32: struct.Struct(">f").unpack, 64: struct.Struct(">d").unpack}
_new_object = object.__new__
_set_attribute = object.__setattr__
#: a compiled decode builds its DecodedFrame as the dataclass's __init__ does, by setting these fields in
#: the instance's __dict__ in one go (its __init__ makes five frozen setattr calls, a third of the decode)
_FRAME_FIELDS = ("role", "values", "counter", "crc_ok", "out_of_range")


class _NotCompiled(Exception):
    """A message (or role) the compiler does not handle; the message says why."""


def _numeric_conversion_of(sig: DbcSignal) -> BaseConversion:
    """The conversion cantools applies to the signal with decode_choices=False: a NamedSignalConversion
    delegates to the one the factory makes without choices (choices only label values)."""
    conv = sig.conversion
    if isinstance(conv, NamedSignalConversion):
        conv = BaseConversion.factory(scale=conv.scale, offset=conv.offset, choices=None, is_float=conv.is_float)
    return conv


def _numeric_conversion(sig: DbcSignal) -> BaseConversion:
    """`_numeric_conversion_of(sig)`, one of the three the compiler writes out."""
    conv = _numeric_conversion_of(sig)
    if type(conv) not in (IdentityConversion, LinearIntegerConversion, LinearConversion):
        raise _NotCompiled(f"signal {sig.name}: conversion {type(conv).__name__}")
    return conv


def _layout(sig: DbcSignal, length: int) -> tuple[str, int]:
    """Where a signal's bits lie: the payload read as one integer ("le": little-endian, "be": big-endian)
    and the shift of the signal's least significant bit in it."""
    bits = 8 * length
    n = sig.length
    if sig.byte_order == "little_endian":
        word, shift = "le", sig.start
    elif sig.byte_order == "big_endian":  # start is the MSB, in sawtooth numbering; network bit order
        word, shift = "be", bits - (8 * (sig.start // 8) + 7 - sig.start % 8) - n
    else:
        raise _NotCompiled(f"signal {sig.name}: byte order {sig.byte_order!r}")
    if n < 1 or shift < 0 or shift + n > bits:
        raise _NotCompiled(f"signal {sig.name}: {n} bits at {sig.start} do not fit {length} bytes")
    return word, shift


def not_compiled_reason(message: DbcMessage) -> str | None:
    """Why a DBC message's decode is not compiled (it stays cantools'), or None: it is."""
    if message.is_container:
        return "a container message"
    if message.is_multiplexed():
        return "a multiplexed message"
    try:
        for sig in message.signals:
            _Source().signal(sig, message.length, "v")
    except _NotCompiled as exc:
        return str(exc)
    return None


class _Signal:
    """What the compiler knows of one decoded signal: its variable and the range of values it can take."""

    __slots__ = ("var", "is_int", "low", "high")

    def __init__(self, var: str, is_int: bool, low: float | None, high: float | None):
        self.var = var
        self.is_int = is_int  # the value is always a Python int
        self.low = low  # the smallest and largest value it can take (None: a float signal, NaN and inf too)
        self.high = high

    @property
    def finite(self) -> bool:
        return self.low is not None and math.isfinite(self.low) and math.isfinite(self.high)

    def within(self, lo: float | None, hi: float | None) -> bool:
        """True when no value of the signal can fall outside [lo, hi] (None: no limit on that side),
        so that side's check can go."""
        if self.low is None:
            return lo is None and hi is None
        return (lo is None or self.low >= lo) and (hi is None or self.high <= hi)


class _Source:
    """The source of one compiled function, and the constants it refers to."""

    def __init__(self) -> None:
        self.lines: list[str] = []
        self.namespace: dict[str, object] = {"_from_bytes": int.from_bytes, "_T": _CRC_TABLE,
                                             "_new": _new_object, "_set": _set_attribute}
        self.words: set[str] = set()  # "le", "be": the payload as an integer, in each byte order used

    def const(self, value: object) -> str:
        """A constant in the source: a literal for ints and finite floats (repr round-trips), else a name."""
        if type(value) is int or (type(value) is float and math.isfinite(value)):
            return f"({value!r})"
        name = f"_k{len(self.namespace)}"
        self.namespace[name] = value
        return name

    def signal(self, sig: DbcSignal, length: int, var: str) -> _Signal:
        """Emit `var = <the signal's value>`, exactly as cantools' decode(decode_choices=False, scaling=True)."""
        if sig.is_multiplexer or sig.multiplexer_ids:
            raise _NotCompiled(f"signal {sig.name}: multiplexed")
        bits = 8 * length
        n = sig.length
        word, shift = _layout(sig, length)
        conv = _numeric_conversion(sig)
        if sig.is_float and n not in _FLOAT_UNPACK:
            raise _NotCompiled(f"signal {sig.name}: a {n}-bit float")
        self.words.add(word)
        raw = f"({word} >> {shift})" if shift else word
        if shift + n < bits:
            raw = f"({raw} & {(1 << n) - 1:#x})"
        if sig.is_float:
            unpack = f"_f{n}"
            self.namespace[unpack] = _FLOAT_UNPACK[n]
            raw = f"{unpack}({raw}.to_bytes({n // 8}, 'big'))[0]"
            raw_range = None
        elif sig.is_signed:
            sign = 1 << (n - 1)
            raw = f"(({raw} ^ {sign:#x}) - {sign:#x})"
            raw_range = (-sign, sign - 1)
        else:
            raw_range = (0, (1 << n) - 1)
        if isinstance(conv, IdentityConversion):
            expr = raw
        elif isinstance(conv, LinearIntegerConversion):  # ints: `* 1` and `+ 0` change nothing
            expr = raw if conv.scale == 1 else f"{raw} * {self.const(conv.scale)}"
            if conv.offset != 0:
                expr = f"{expr} + {self.const(conv.offset)}"
        else:
            expr = f"{raw} * {self.const(conv.scale)}"
            # `x + 0` is x for any float but -0.0, which only a float signal or a negative scale gives
            if not (conv.offset == 0 and not sig.is_float and conv.scale > 0):
                expr = f"{expr} + {self.const(conv.offset)}"
        self.lines.append(f"{var} = {expr}")
        if raw_range is None:
            return _Signal(var, False, None, None)
        # the conversion is monotonic (and so is each rounding step), so its extremes are at the raw ends
        ends = sorted(conv.raw_to_scaled(r, False) for r in raw_range)
        return _Signal(var, isinstance(conv, (IdentityConversion, LinearIntegerConversion)), ends[0], ends[1])

    def payload_words(self) -> list[str]:
        return [f"{w} = _from_bytes(d, {'little' if w == 'le' else 'big'!r})" for w in sorted(self.words)]

    def build(self, name: str, body: list[str], args: str = "d") -> Callable:
        """The function `name(<args>)` of `body`; a signal's `v<i> = ...` (or the payload word) nothing reads
        is left out."""
        while True:
            names = [re.match(r"(v\d+|le|be) = ", line) for line in body]
            read = set().union(*(set(re.findall(r"\w+", line.split(" = ", 1)[1] if m else line))
                                 for m, line in zip(names, body)))
            kept = [line for m, line in zip(names, body) if m is None or m.group(1) in read]
            if len(kept) == len(body):
                break
            body = kept
        source = f"def {name}({args}):\n" + "".join(f"    {line}\n" for line in body)
        code = compile(source, f"<compiled {name}>", "exec")
        exec(code, self.namespace)  # noqa: S102 - source made above from the DBC's numbers only
        fn = self.namespace[name]
        fn.source = source  # type: ignore[attr-defined]  # for a reader, and the tests
        return fn


def _identifier(name: str) -> str:
    return "".join(c if c.isalnum() else "_" for c in name)


def compile_signals(message: DbcMessage) -> Callable[[bytes | bytearray], dict[str, int | float]] | None:
    """`message.decode(data, decode_choices=False, scaling=True)`, compiled, for a payload of exactly
    `message.length` bytes (the caller checks the length: the function does not).

    The same dict: the same keys in the same order, the same values of the same types.
    None for a message `not_compiled_reason` names.
    """
    if not_compiled_reason(message) is not None:
        return None
    src = _Source()
    decoded = [src.signal(sig, message.length, f"v{i}") for i, sig in enumerate(message.signals)]
    items = ", ".join(f"{sig.name!r}: {d.var}" for sig, d in zip(message.signals, decoded))
    return src.build(f"decode_{_identifier(message.name)}",
                     [*src.payload_words(), *src.lines, f"return {{{items}}}"])


def compile_signals_json(message: DbcMessage) -> Callable[[bytes | bytearray], bytes] | None:
    """The compact JSON of `compile_signals(message)`'s dict, compiled: the bytes
    `json.dumps(values, separators=(",", ":")).encode()` gives. For a payload of exactly
    `message.length` bytes.

    None when a value could be NaN or infinite (a float signal; or a scale that overflows), which JSON
    has no number for, or for a message that is not compiled.
    """
    if not_compiled_reason(message) is not None:
        return None
    src = _Source()
    decoded = [src.signal(sig, message.length, f"v{i}") for i, sig in enumerate(message.signals)]
    if not all(d.finite for d in decoded):
        return None
    parts = []
    for i, (sig, d) in enumerate(zip(message.signals, decoded)):
        key = ("{" if i == 0 else ",") + json.dumps(sig.name) + ":"  # ensure_ascii: printable ASCII only
        parts.append(key.replace("\\", "\\\\").replace('"', '\\"').replace("{", "{{").replace("}", "}}"))
        parts.append(f"{{{d.var}!r}}")  # repr: what json uses for ints and finite floats
    text = "".join(parts) + ("}}" if parts else "{{}}")
    return src.build(f"json_{_identifier(message.name)}",
                     [*src.payload_words(), *src.lines, f'return f"{text}".encode()'])


# ---------------------------------------------------------------- compiled encoding
#
# cantools encodes generically as well: per signal, its conversion's numeric_scaled_to_raw, then two
# bitstruct packs (the big- and the little-endian signals) ORed as integers. Each role's message is
# compiled once into a function doing what RoleCodec._encode_generic does, for the calls it expects: a
# dict of the role's fields, each a float or an int. Per field: the role's scale, the clip to the DBC
# [min, max], then cantools' own arithmetic for the signal's conversion, written out with its
# constants (the same operations in the same order: round() half to even, divmod first for an integer
# scale), so the raw value is the same, not just close. A range check on the raw value follows where
# the clip does not already bound it (bitstruct raises OverflowError outside the signal's bits); the
# bits, shifted, go into the payload as one integer (little- or big-endian, as the signal's byte
# order), with the fields not given, the unmapped signals, and the CRC signal at their start value (a
# constant); the alive counter as given (not clipped); last, the CRC over the bytes, its data ID part
# worked out once. The Message is built as its __init__ builds it, by setting its slots (_plain_message).
# Anything else goes to the generic path, which gives the bytes or raises: a mapping that is not a
# dict, a key that is not a field of the role (or the counter or CRC of an E2E role, which encode sets
# itself), a value of another type (bool, str, a numpy scalar, a NamedSignalValue), an exception on the
# way (NaN or inf into an integer signal), a raw value outside its bits, a float too large for a
# 16- or 32-bit float signal (struct raises where bitstruct's f32 gives inf), a field left out whose
# 0 does not encode. An error from the generic path is raised again as the same type, naming the role,
# the field and its signal and the value (`RoleCodec._encode_checked`).

#: IEEE half, single and double as bytes, MSB first (bitstruct's f16/f32/f64)
_FLOAT_PACK = {16: struct.Struct(">e").pack, 32: struct.Struct(">f").pack, 64: struct.Struct(">d").pack}
#: a field left out of the values (dict.get's default in a compiled encode)
_MISSING = object()
#: the slots python-can's Message.__init__ sets; a compiled encode sets them itself (see _plain_message)
_MESSAGE_FIELDS = ("timestamp", "arbitration_id", "is_extended_id", "is_remote_frame", "is_error_frame", "channel",
                   "is_fd", "is_rx", "bitrate_switch", "error_state_indicator", "data", "dlc")


class _Generic(Exception):
    """Raised inside a compiled encode: this call is one for the generic path."""


def _bit_range(sig: DbcSignal) -> tuple[int, int]:
    """The raw values an integer signal's bits hold (bitstruct's range for s<n> and u<n>)."""
    n = sig.length
    return (-(1 << (n - 1)), (1 << (n - 1)) - 1) if sig.is_signed else (0, (1 << n) - 1)


def _fits(sig: DbcSignal, raw: object) -> bool:
    """A raw value bitstruct packs in the integer signal's bits."""
    low, high = _bit_range(sig)
    return type(raw) is int and low <= raw <= high


def start_value(sig: DbcSignal) -> float:
    """A signal's value when an encode is not given one: its DBC start value (`GenSigStartValue`, a raw
    value) in physical units, else 0 (an int 0, as before start values were read)."""
    raw = sig.raw_initial
    if raw is None:
        return 0
    return _numeric_conversion_of(sig).raw_to_scaled(raw, False)


def _zero_bits(sig: DbcSignal, length: int, value: float | None = None) -> int | None:
    """The signal's bits at `value` (None: its value when not given, `start_value`: its start value or 0),
    as cantools encodes it (None: cantools raises)."""
    value = start_value(sig) if value is None else value
    try:
        data = DbcMessage(0, "zero", length, [sig], strict=False).encode({sig.name: value}, scaling=True,
                                                                         padding=False, strict=False)
    except Exception:  # the conversion's or bitstruct's error: such a 0 takes the generic path
        return None
    word, shift = _layout(sig, length)
    return (int.from_bytes(data, "little" if word == "le" else "big") >> shift) & ((1 << sig.length) - 1)


def _to_raw(src: _Source, conv: BaseConversion, is_float: bool, x: str) -> list[str]:
    """Lines turning the physical value in `x` into the raw value, in `x`: cantools'
    `conv.numeric_scaled_to_raw(x)` for its three numeric conversions, the same operations in the same order."""
    if isinstance(conv, IdentityConversion):
        return [] if is_float else [f"{x} = round({x})"]
    if isinstance(conv, LinearIntegerConversion):  # `x - 0` is x (ints, and floats: -0.0 - 0 is -0.0)
        lines = [] if conv.offset == 0 else [f"{x} = {x} - {src.const(conv.offset)}"]
        if conv.scale == 1:  # divmod(x, 1) leaves no remainder just when x is whole: round(x) either way
            return [*lines, f"{x} = round({x})"]
        scale = src.const(conv.scale)
        return [*lines, f"q, r = divmod({x}, {scale})", f"{x} = round(q) if r == 0 else round({x} / {scale})"]
    # `x - 0` (an int 0) is x; `x - 0.0` is not for an int x (a float, then divided as a float)
    shifted = x if type(conv.offset) is int and conv.offset == 0 else f"({x} - {src.const(conv.offset)})"
    value = f"{shifted} / {src.const(conv.scale)}"
    return [f"{x} = {value}" if is_float else f"{x} = round({value})"]


def _bits_of(sig: DbcSignal, x: str, checked: bool) -> list[str]:
    """Lines turning the raw value in `x` into the signal's bits: the range check (unless `checked`: the raw
    value cannot leave its bits), the two's complement of a signed one, a float's IEEE bits."""
    if sig.is_float:
        return [f"{x} = _from_bytes(_p{sig.length}({x}), 'big')"]
    low, high = _bit_range(sig)
    lines = [] if checked else [f"if {x} < {low} or {x} > {high}:", "    raise _Generic"]
    if sig.is_signed:
        lines.append(f"{x} = {x} & {(1 << sig.length) - 1:#x}")
    return lines


def not_compiled_encode_reason(message: DbcMessage) -> str | None:
    """Why a DBC message's encode is not compiled (it stays cantools'), or None: it is."""
    if message.is_container:
        return "a container message"
    if message.is_multiplexed():
        return "a multiplexed message"
    taken: dict[tuple[int, int], str] = {}  # (byte, bit from the LSB) -> the signal there
    try:
        for sig in message.signals:
            if sig.is_multiplexer or sig.multiplexer_ids:
                raise _NotCompiled(f"signal {sig.name}: multiplexed")
            word, shift = _layout(sig, message.length)
            _numeric_conversion(sig)
            if sig.is_float and sig.length not in _FLOAT_PACK:
                raise _NotCompiled(f"signal {sig.name}: a {sig.length}-bit float")
            if sig.length > 64:
                raise _NotCompiled(f"signal {sig.name}: {sig.length} bits")
            for k in range(shift, shift + sig.length):
                at = (k // 8, k % 8) if word == "le" else (message.length - 1 - k // 8, k % 8)
                if at in taken:
                    raise _NotCompiled(f"signals {taken[at]} and {sig.name} overlap")
                taken[at] = sig.name
    except _NotCompiled as exc:
        return str(exc)
    return None


def _plain_message() -> bool:
    """python-can's Message is still a class of _MESSAGE_FIELDS slots that __init__, given an ID, its kind, a
    bytearray and a timestamp, sets to those and its other defaults (so a compiled encode may set them itself)."""
    if set(getattr(can.Message, "__slots__", ())) - {"__weakref__"} != set(_MESSAGE_FIELDS):
        return False
    data = bytearray(b"\x01\x02")
    made = can.Message(arbitration_id=0x123, is_extended_id=False, data=data, timestamp=1.5)
    want = (1.5, 0x123, False, False, False, None, False, True, False, False, data, 2)
    return all(type(getattr(made, k)) is type(v) and getattr(made, k) == v for k, v in zip(_MESSAGE_FIELDS, want)) \
        and made.data is data


def frame_format(message: DbcMessage) -> tuple[bool, bool]:
    """(is_fd, bitrate_switch) of the frames of a DBC message: CAN FD where its `VFrameFormat` says so
    (cantools' `is_fd`); the bit-rate switch as its `CANFD_BRS` attribute says (Vector's definition,
    "0" or "1"), default on for an FD frame as in Vector's template."""
    if not message.is_fd:
        return False, False
    dbc = message.dbc
    attr = dbc.attributes.get("CANFD_BRS") if dbc is not None else None
    if attr is None:
        return True, True
    return True, str(attr.value) not in ("0", "False")


def _whole_byte(sig: DbcSignal) -> int | None:
    """The byte an 8-bit signal fills exactly (Intel from bit 8k, Motorola from its MSB 8k+7), or None."""
    if sig.length != 8 or sig.is_float:
        return None
    if sig.byte_order == "little_endian" and sig.start % 8 == 0:
        return sig.start // 8
    if sig.byte_order == "big_endian" and sig.start % 8 == 7:
        return sig.start // 8
    return None


def _renamed(exc: Exception, text: str) -> Exception:
    """An exception of exc's type with `text` for its message; exc itself where that type is not made so."""
    try:
        new = type(exc)(text)
    except Exception:
        return exc
    return new if type(new) is type(exc) else exc


def _plain_frame() -> bool:
    """DecodedFrame is still a dataclass of _FRAME_FIELDS whose __init__ only sets them (in its __dict__)."""
    return (tuple(f.name for f in dataclasses.fields(DecodedFrame)) == _FRAME_FIELDS
            and not hasattr(DecodedFrame, "__post_init__") and "__slots__" not in vars(DecodedFrame))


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
        #: signal -> its value when an encode is not given one: the DBC start value or 0 (`start_value`)
        self._start_values = {s.name: start_value(s) for s in msg.signals}
        self.is_fd, self.bitrate_switch = frame_format(msg)
        self.e2e = spec.e2e
        self.crc_byte = -1
        self.data_id = 0
        if spec.e2e:
            crc_sig = msg.get_signal_by_name(spec.signals["crc"])
            self.crc_byte = _whole_byte(crc_sig)
            if self.crc_byte is None:
                raise DbcError(f"E2E CRC signal {msg.name}.{crc_sig.name} must be one whole byte",
                               expected="an 8-bit signal on one byte: Intel starting at bit 8k, "
                                        "or Motorola starting at bit 8k+7")
            if spec.data_id is not None:
                self.data_id = int(spec.data_id)
            else:
                attr = msg.dbc.attributes.get("E2EDataID") if msg.dbc is not None else None
                if attr is None:
                    raise DbcError(f"message {msg.name} has E2E on but no E2EDataID attribute and no data_id "
                                   "in the role map")
                self.data_id = int(attr.value)
        #: why this role's decode is not compiled (it then goes through cantools), or None
        self.not_compiled: str | None = None
        try:
            self._decode_data: Callable[[bytes | bytearray], DecodedFrame] = self._compile()
        except _NotCompiled as exc:
            self.not_compiled = str(exc)
            self._decode_data = self._decode_generic
        #: why this role's encode is not compiled (it then goes through cantools), or None
        self.encode_not_compiled: str | None = None
        try:
            # the compiled function is the instance's encode itself: a call costs no method frame
            self.encode = self._compile_encode()  # type: ignore[method-assign]
        except _NotCompiled as exc:
            self.encode_not_compiled = str(exc)

    def values_of(self, field: str) -> dict[str, int]:
        """A labelled field's bench label -> the raw value on this ECU's bus: the role's value map
        (`[roles.<role>.values.<field>]`) where it has one, else the DBC value table's labels as they are."""
        if field in self.spec.values:
            return dict(self.spec.values[field])
        if field not in self.spec.signals:
            return {}
        sig = self.dbc_message.get_signal_by_name(self.spec.signals[field])
        return {str(n): int(v) for v, n in (sig.choices or {}).items()}

    def encode(self, values: Mapping[str, float], counter: int | None = None,
               timestamp: float = 0.0) -> can.Message:
        """Physical field values -> a python-can Message (unlisted signals at their DBC start value, or 0).

        Each value is divided by the role's scale and clipped to its signal's DBC [min, max]; a field not
        given, and a signal the role does not map, is at its start value (`start_value`: GenSigStartValue,
        else 0; not clipped); with E2E, `counter` (None: 0) is the alive counter and the CRC is made last.
        The frame is 29-bit, CAN FD and bit-rate switched as the DBC message says (`frame_format`).
        For a compiled role (`encode_not_compiled` None) the
        instance's `encode` is the function compiled for its message, giving the same Message as this one;
        this is the generic path, cantools' Message.encode. An error names the role, field, signal and value.
        """
        return self._encode_checked(values, counter, timestamp)

    def _encode_generic(self, values: Mapping[str, float], counter: int | None = None,
                        timestamp: float = 0.0) -> can.Message:
        """The encode through cantools' Message.encode (strict=False: the clip here is the range check).

        What `_compile_encode` gives for the calls it handles; the encode of the others, and of the roles
        it does not compile."""
        sigs: dict[str, float] = dict(self._start_values)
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
                           timestamp=timestamp, is_fd=self.is_fd, bitrate_switch=self.bitrate_switch)

    def _encode_checked(self, values: Mapping[str, float], counter: int | None = None,
                        timestamp: float = 0.0) -> can.Message:
        """`_encode_generic`; what it raises is raised again as the same type, naming what it failed on."""
        try:
            return self._encode_generic(values, counter, timestamp)
        except Exception as exc:
            named = _renamed(exc, f"role {self.role!r}: {self._encode_culprit(values, counter)}: "
                                  f"{type(exc).__name__}: {exc}")
            if named is exc:
                raise
            raise named from exc

    def _encode_culprit(self, values: Mapping[str, float], counter: int | None) -> str:
        """What `_encode_generic` fails on, found by doing its steps again one value at a time: a key that
        is not a field of the role, or the field (its signal) whose value does not clip, convert or fit."""
        signals, scale = self.spec.signals, self.spec.scale
        try:
            items = list(values.items())
        except Exception:
            return f"values of type {type(values).__name__}, not a mapping of field to value"
        sigs: dict[str, object] = dict(self._start_values)
        for f, v in items:
            try:
                sig = signals[f]
            except Exception:
                return f"no field {f!r} (its fields: {', '.join(signals)})"
            try:
                if f in scale:
                    v = v / scale[f]
                lo, hi = self._limits[sig]
                if lo is not None and v < lo:
                    v = lo
                elif hi is not None and v > hi:
                    v = hi
            except Exception:
                return f"field {f!r} ({self.name}.{sig}) = {v!r}"
            sigs[sig] = v
        if self.e2e:
            sigs[signals["counter"]] = counter if counter is not None else 0
        field_of = {s: f for f, s in signals.items()}
        for sig in self.dbc_message.signals:
            if sig.is_multiplexer or sig.multiplexer_ids:
                continue  # a multiplexed signal does not encode alone
            try:
                alone = DbcMessage(self.frame_id, self.name, self.length, [sig], strict=False)
            except Exception:
                continue
            try:
                alone.encode({sig.name: sigs[sig.name]}, scaling=True, padding=False, strict=False)
            except Exception:
                what = f"field {field_of[sig.name]!r} ({self.name}.{sig.name})" if sig.name in field_of \
                    else f"signal {self.name}.{sig.name}"
                return f"{what} = {sigs[sig.name]!r}"
        return f"message {self.name}"

    def _compile_encode(self) -> Callable[..., can.Message]:
        """`_encode_checked`, compiled: the same Message (the same payload bytes) for a dict of the role's
        fields, each a float or an int; any other call goes to `_encode_checked` (see "compiled encoding").

        The fields are read with dict.get; one left out takes its start value's bits, and counts, so that the dict's
        length then says whether it held a key that is not one of them."""
        msg = self.dbc_message
        reason = not_compiled_encode_reason(msg)
        if reason is not None:
            raise _NotCompiled(reason)
        spec = self.spec
        seen: dict[str, str] = {}
        for f, sig_name in spec.signals.items():
            if sig_name in seen:  # the generic path keeps the value given last, in the values' order
                raise _NotCompiled(f"fields {seen[sig_name]} and {f} both map to signal {sig_name}")
            seen[sig_name] = f
        e2e = self.e2e
        if e2e and "counter" not in spec.signals:
            raise _NotCompiled("E2E on, and no signal whose field is 'counter'")
        fields = {sig_name: f for f, sig_name in spec.signals.items() if not (e2e and f in ("counter", "crc"))}
        counter_signal = spec.signals["counter"] if e2e else None
        src = _Source()
        src.namespace.update(_M=_MISSING, _Generic=_Generic, _slow=self._encode_checked, _Message=can.Message)
        src.namespace.update({f"_p{n}": pack for n, pack in _FLOAT_PACK.items()})
        body = ["if type(values) is not dict:", "    raise _Generic", "n = len(values)"]
        terms: dict[str, list[str]] = {"le": [], "be": []}
        base = {"le": 0, "be": 0}  # the bits of the signals always at their 0
        for i, sig in enumerate(msg.signals):
            word, shift = _layout(sig, self.length)
            conv = _numeric_conversion(sig)
            zero = _zero_bits(sig, self.length)  # its start value or 0, as the generic path gives it: not clipped
            if sig.name == counter_signal:  # the counter None is 0, not its start value
                x, lines = "c", self._encode_counter(src, sig, conv, _zero_bits(sig, self.length, 0))
            elif sig.name in fields:
                x, lines = f"x{i}", self._encode_field(src, sig, conv, zero, fields[sig.name], f"x{i}")
            elif zero is None:
                raise _NotCompiled(f"signal {sig.name}: {self._start_values[sig.name]!r}, its value when not given, "
                                   "does not encode")
            else:
                base[word] |= zero << shift
                continue
            body += lines
            terms[word].append(f"({x} << {shift})" if shift else x)
        body += [f"if n != {len(fields)}:", "    raise _Generic"]
        n = self.length
        words = {w: " | ".join([*([f"{base[w]:#x}"] if base[w] or not terms[w] else []), *terms[w]])
                 for w in ("le", "be")}
        if not terms["be"] and not base["be"]:
            payload = f"({words['le']}).to_bytes({n}, 'little')"
        elif not terms["le"] and not base["le"]:
            payload = f"({words['be']}).to_bytes({n}, 'big')"
        else:  # cantools' union of the two: the little-endian word read big-endian, ORed with the other
            payload = f"(_from_bytes(({words['le']}).to_bytes({n}, 'little'), 'big') | {words['be']}).to_bytes({n}, 'big')"
        body.append(f"d = bytearray({payload})")
        if e2e:
            crc = _CRC_TABLE[_CRC_TABLE[0xFF ^ (self.data_id & 0xFF)] ^ ((self.data_id >> 8) & 0xFF)]
            chain = str(crc)
            for k in range(n):
                if k != self.crc_byte:
                    chain = f"_T[{chain} ^ d[{k}]]"
            body.append(f"d[{self.crc_byte}] = {chain} ^ 0xFF")
        out = ["try:", *(f"    {line}" for line in body), "except Exception:",
               "    return _slow(values, counter, timestamp)"]
        if _plain_message():
            given = {"timestamp": "timestamp", "arbitration_id": repr(self.frame_id),
                     "is_extended_id": repr(self.is_extended), "data": "d", "dlc": repr(n),
                     "is_fd": repr(self.is_fd), "bitrate_switch": repr(self.bitrate_switch)}
            defaults = {"is_remote_frame": "False", "is_error_frame": "False", "channel": "None", "is_fd": "False",
                        "is_rx": "True", "bitrate_switch": "False", "error_state_indicator": "False"}
            out += ["m = _new(_Message)", *(f"m.{k} = {given.get(k) or defaults[k]}" for k in _MESSAGE_FIELDS),
                    "return m"]
        else:  # can.Message has changed: its own __init__
            out.append(f"return _Message(arbitration_id={self.frame_id!r}, is_extended_id={self.is_extended!r}, "
                       f"data=d, timestamp=timestamp, is_fd={self.is_fd!r}, bitrate_switch={self.bitrate_switch!r})")
        return src.build(f"encode_{_identifier(self.role)}", out, "values, counter=None, timestamp=0.0")

    def _encode_field(self, src: _Source, sig: DbcSignal, conv: BaseConversion, zero: int | None,
                      field: str, x: str) -> list[str]:
        """Lines putting the bits of `field`'s value (or of its start value when it is not given) in `x`."""
        lines = [f"{x} = values.get({field!r}, _M)", f"if {x} is _M:", "    n += 1",
                 f"    {x} = {zero:#x}" if zero is not None else "    raise _Generic", "else:"]
        code = [f"if (t := type({x})) is not float and t is not int:", "    raise _Generic"]
        if field in self.spec.scale:
            code.append(f"{x} = {x} / {src.const(self.spec.scale[field])}")
        lo, hi = self._limits[sig.name]
        if lo is not None:
            code += [f"if {x} < {src.const(lo)}:", f"    {x} = {src.const(lo)}"]
        if hi is not None:
            code += [f"{'elif' if lo is not None else 'if'} {x} > {src.const(hi)}:", f"    {x} = {src.const(hi)}"]
        code += _to_raw(src, conv, sig.is_float, x)
        checked = False
        if lo is not None and hi is not None and not sig.is_float:
            # the clip keeps the value in [lo, hi] and each step of the conversion is monotonic: the raw
            # value lies between those of lo and hi; if both fit the bits, it needs no check
            try:
                checked = all(_fits(sig, conv.numeric_scaled_to_raw(v)) for v in (lo, hi))
            except Exception:
                checked = False
        code += _bits_of(sig, x, checked)
        return lines + [f"    {line}" for line in code]

    def _encode_counter(self, src: _Source, sig: DbcSignal, conv: BaseConversion, zero: int | None) -> list[str]:
        """Lines putting the bits of the alive counter (None: 0) in `c`: converted, not clipped."""
        lines = ["if counter is None:", f"    c = {zero:#x}" if zero is not None else "    raise _Generic"]
        if isinstance(conv, IdentityConversion) and not sig.is_float:  # round() leaves an int as it is
            lines += ["elif (t := type(counter)) is int:", "    c = counter", "elif t is float:", "    c = round(counter)"]
        else:
            lines += ["elif (t := type(counter)) is int or t is float:", "    c = counter",
                      *(f"    {line}" for line in _to_raw(src, conv, sig.is_float, "c"))]
        lines += ["else:", "    raise _Generic"]
        return lines + _bits_of(sig, "c", False)

    def decode(self, msg: can.Message) -> DecodedFrame:
        """A received frame -> physical field values, the CRC verdict and any field out of its range.

        BadFrame for a frame that is not this message as the DBC defines it: another data
        length (shorter or longer), a remote or error frame. Nothing else is raised.
        """
        data = msg.data
        if len(data) != self.length or msg.is_remote_frame or msg.is_error_frame:
            kind = "remote frame" if msg.is_remote_frame else "error frame" if msg.is_error_frame else "frame"
            raise BadFrame(f"{self.name}: {kind} with {len(data)} data bytes, the DBC says {self.length}")
        return self._decode_data(data)

    def _decode_generic(self, data: bytes | bytearray) -> DecodedFrame:
        """The decode through cantools' Message.decode, for a payload of the DBC's length.

        What `_compile` gives for the messages it handles, and the decode of the others."""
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

    def _compile(self) -> Callable[[bytes | bytearray], DecodedFrame]:
        """`_decode_generic`, compiled: the same DecodedFrame, for a payload of the DBC's length.

        Each mapped signal as `compile_signals` decodes it, the range check on that value (left out
        where the signal cannot leave its [min, max]), the role's scale, then the counter and the
        CRC with the data ID's part of it worked out here. The frame is built the way its
        dataclass __init__ builds it (the same fields in its __dict__) without five frozen setattrs.
        """
        msg = self.dbc_message
        reason = not_compiled_reason(msg)
        if reason is not None:
            raise _NotCompiled(reason)
        fos = self._field_of_signal
        if self.e2e and "counter" not in fos.values():
            raise _NotCompiled("E2E on, and no signal whose field is 'counter'")
        src = _Source()
        src.namespace["_DecodedFrame"] = DecodedFrame
        decoded = {sig.name: src.signal(sig, self.length, f"v{i}")
                   for i, sig in enumerate(msg.signals) if sig.name in fos}
        body = src.lines
        # out of range: the DBC value before the role's scale, in the order of the role map
        body.append("oor = ()")
        for sig_name, (lo, hi) in self._limits.items():
            d = decoded[sig_name]
            tests = []
            if lo is not None and not d.within(lo, None):
                tests.append(f"{d.var} < {src.const(lo)}")
            if hi is not None and not d.within(None, hi):
                tests.append(f"{d.var} > {src.const(hi)}")
            if tests:
                body.append(f"if {' or '.join(tests)}:")
                body.append(f"    oor += ({fos[sig_name]!r},)")
        items, counter, crc_ok = [], "None", "True"
        scale = self.spec.scale
        for sig in msg.signals:
            if sig.name not in fos:
                continue
            field, d = fos[sig.name], decoded[sig.name]
            value = d.var if field not in scale else f"{d.var} * {src.const(scale[field])}"
            if self.e2e and field == "counter":
                counter = value if d.is_int and field not in scale else f"int({value})"
            elif not (self.e2e and field == "crc"):
                items.append(f"{field!r}: {value}")
        if self.e2e:
            crc = _CRC_TABLE[_CRC_TABLE[0xFF ^ (self.data_id & 0xFF)] ^ ((self.data_id >> 8) & 0xFF)]
            chain = str(crc)
            for i in range(self.length):
                if i != self.crc_byte:
                    chain = f"_T[{chain} ^ d[{i}]]"
            crc_ok = f"({chain} ^ 0xFF) == d[{self.crc_byte}]"
        args = (repr(self.role), f"{{{', '.join(items)}}}", counter, crc_ok, "oor")
        if _plain_frame():
            body += ["f = _new(_DecodedFrame)",
                     f"_set(f, '__dict__', {{{', '.join(f'{k!r}: {a}' for k, a in zip(_FRAME_FIELDS, args))}}})",
                     "return f"]
        else:  # DecodedFrame has changed (slots, __post_init__, other fields): its own __init__
            body.append(f"return _DecodedFrame({', '.join(args)})")
        return src.build(f"decode_{_identifier(self.role)}", [*src.payload_words(), *body])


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
            if not spec.present:
                continue  # the ECU under test has no such frame: no codec, nobody sends or waits for it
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
        #: (frame ID, extended) -> (DBC length, the role's payload decode): RoleCodec.decode's checks inlined
        self._decoders = {key: (rc.length, rc._decode_data) for key, rc in self.by_id.items()}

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
        entry = self._decoders.get((msg.arbitration_id, msg.is_extended_id))
        if entry is None:
            return None
        length, decode = entry
        data = msg.data
        if len(data) != length or msg.is_remote_frame or msg.is_error_frame:
            return None
        try:
            return decode(data)
        except BadFrame:
            return None


def raw_range(sig: DbcSignal) -> tuple[int, int]:
    """The raw integers a signal can carry: its bits, within its DBC [min, max] where it has them."""
    lo, hi = (-(1 << (sig.length - 1)), (1 << (sig.length - 1)) - 1) if sig.is_signed else (0, (1 << sig.length) - 1)
    scale, offset = float(sig.scale or 1.0), float(sig.offset or 0.0)
    if sig.minimum is not None and sig.maximum is not None and scale > 0 and sig.maximum > sig.minimum:
        lo = max(lo, math.ceil((sig.minimum - offset) / scale - 1e-9))
        hi = min(hi, math.floor((sig.maximum - offset) / scale + 1e-9))
    return lo, hi


def enum_value(db: Database, message: str, signal: str, label: str) -> int:
    """The numeric value of an enum label in the DBC (so code names states, not numbers)."""
    sig = db.get_message_by_name(message).get_signal_by_name(signal)
    for value, name in (sig.choices or {}).items():
        if str(name) == label:
            return int(value)
    raise DbcError(f"signal {message}.{signal} has no value '{label}'",
                   expected=f"one of {[str(n) for n in (sig.choices or {}).values()]}")
