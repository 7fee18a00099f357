"""The compiled encoders against the generic path: the same Message, byte for byte, or the same exception.

`RoleCodec.encode` is a function compiled per message (hil/can/codec.py, "compiled
encoding"); `RoleCodec._encode_generic` is the encode it replaced (the clip to the DBC
range, then cantools' `Message.encode(strict=False)`, the counter and the CRC), kept
for what is not compiled. Here both are run on the same calls and must give the same
python-can Message (every slot, the payload a bytearray of the same bytes) or raise
the same exception type, the compiled one's message naming the field and its signal.
The calls: every role of the bench's DBC (E2E on and off, every field scaled) and of
the foreign ECU's DBC with its profile's role map; fixed edge values (the limits and
just past them, halves of a scale step, -0.0, NaN, inf, huge ints, bool, str, None,
numpy scalars, fields left out, keys that are no field, counters outside 0..14, a
mapping that is not a dict); random values; random message layouts (both byte
orders, signed, float, scales and offsets, 1-64 bytes, E2E or not). A frame encoded
in range decodes to its values within half a scale step.
"""

from __future__ import annotations

import math
import types
from collections.abc import Mapping
from fractions import Fraction

import can
import numpy as np
import pytest
from cantools.database import Database
from cantools.database.can import Message, Signal
from cantools.database.conversion import BaseConversion
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import hil.can.codec as codec_module
from hil.can.codec import (
    _MESSAGE_FIELDS,
    DEFAULT_DBC,
    FrameCodec,
    RoleCodec,
    load_dbc,
    not_compiled_encode_reason,
)
from hil.can.roles import MessageRole, RoleMap
from tests.codec_cases import LENGTHS, LIMITS, MUX_DBC, codecs, draw_signals

SETTINGS = settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])


CODECS = codecs()
ROLES = [(name, role) for name, codec in CODECS.items() for role in codec.by_role]


# ---------------------------------------------------------------- the comparison

def _fields(m: can.Message) -> list[tuple[type, object]]:
    return [(type(getattr(m, k)), getattr(m, k)) for k in _MESSAGE_FIELDS]


def check(rc: RoleCodec, values, counter=None, timestamp=0.0) -> can.Message | None:
    """rc.encode gives what rc._encode_generic gives: the same Message, or an exception of the same type
    whose message names the role and, where the generic path fails on a key or value, it."""
    try:
        want = rc._encode_generic(values, counter, timestamp)
    except Exception as exc:
        with pytest.raises(Exception) as got:
            rc.encode(values, counter, timestamp)
        assert type(got.value) is type(exc), (got.value, exc)
        assert f"role {rc.role!r}" in str(got.value)
        return None
    got = rc.encode(values, counter, timestamp)
    assert type(got) is can.Message and type(got.data) is bytearray
    assert got.data == want.data, f"compiled {got.data.hex()}, generic {want.data.hex()} for {values!r}, {counter!r}"
    assert _fields(got) == _fields(want)
    return got


# ---------------------------------------------------------------- what each role's signals allow

def _limits(rc: RoleCodec, field: str) -> tuple[float, float, float]:
    """The field's DBC range in the bench's unit (the role's scale applied), and one raw step in it."""
    sig = rc.dbc_message.get_signal_by_name(rc.spec.signals[field])
    k = rc.spec.scale.get(field, 1)
    lo = (sig.minimum if sig.minimum is not None else -1e6) * k
    hi = (sig.maximum if sig.maximum is not None else 1e6) * k
    # + 0.0: a range 0 .. 0 scaled by a negative factor is 0 .. -0.0, which hypothesis takes for an empty one
    return min(lo, hi) + 0.0, max(lo, hi) + 0.0, abs(sig.scale * k)


def _edges(rc: RoleCodec, field: str) -> list:
    lo, hi, step = _limits(rc, field)
    out = [lo, hi, math.nextafter(lo, -math.inf), math.nextafter(hi, math.inf), lo - step / 2, hi + step / 2,
           lo - 1e12, hi + 1e12, 0, 0.0, -0.0, 1, -1, int(lo), int(hi), int(hi) + 1, int(lo) - 1, 10**30, -10**30,
           math.nan, math.inf, -math.inf, 2.5 * step, 3.5 * step, -2.5 * step, 0.5 * step, -0.5 * step,
           (lo + hi) / 2, step / 3]
    return out


def _fields_of(rc: RoleCodec) -> list[str]:
    return [f for f in rc.spec.signals if not (rc.e2e and f in ("counter", "crc"))]


def _typical(rc: RoleCodec) -> dict:
    return {f: (_limits(rc, f)[0] + _limits(rc, f)[1]) / 3 for f in _fields_of(rc)}


# ---------------------------------------------------------------- the bench's roles

def test_every_role_of_both_dbcs_is_compiled():
    for name, role in ROLES:
        rc = CODECS[name][role]
        assert rc.encode_not_compiled is None, (name, role, rc.encode_not_compiled)
        assert "_Message" in rc.encode.source and rc.encode.__name__.startswith("encode_")


@pytest.mark.parametrize("name,role", ROLES)
def test_fixed_edge_values(name, role):
    rc = CODECS[name][role]
    fields = _fields_of(rc)
    base = _typical(rc)
    check(rc, base, 3 if rc.e2e else None)
    check(rc, {}, None)
    for field in fields:
        for v in _edges(rc, field):
            check(rc, {**base, field: v}, 7)
            check(rc, {field: v})
        for other in (True, False, "1", None, np.float64(1.5), np.float32(2.5), np.int64(3), Fraction(1, 3),
                      [1.0], 1 + 0j):
            check(rc, {**base, field: other}, 7)
        check(rc, {k: v for k, v in base.items() if k != field}, 2)  # left out: 0
    check(rc, {**base, "no_such_field": 1.0}, 1)
    check(rc, {**base, "counter": 5, "crc": 9}, 1)  # with E2E, the codec's counter and CRC win
    check(rc, {**base, "crc": math.nan}, 1)
    check(rc, {**base, "counter": "x"}, 1)
    for counter in (None, 0, 1, 14, 15, 16, -1, 3.0, 2.5, 3.5, 14.4, 15.6, math.nan, math.inf, True, "3", 2**70):
        check(rc, base, counter)
    check(rc, types.MappingProxyType(base), 4)  # another mapping: the generic path
    check(rc, list(base.items()), 4)  # not a mapping: AttributeError, as before
    check(rc, None, 4)
    check(rc, base, 4, timestamp=1_700_000_000.123)
    check(rc, base, 4, timestamp=None)


def test_the_bench_calls_as_the_plant_and_ecu_make_them():
    codec = CODECS["bench"]
    for k in range(300):
        x = (k - 150) * 0.37
        check(codec["sensors"], {"angle": x * 3.3, "current": x / 7}, k % 15)
        check(codec["force"], {"force": x * 1000.0}, k % 15)
        check(codec["command"], {"duty": x, "enable": k % 2}, k % 15)
        check(codec["status"], {"state": k % 5, "fault_code": 0, "active_controller": 1,
                                "rejected": min(k, 4095), "tracking_error": x}, k % 15)
        check(codec["internals"], {"s1": x, "s2": 0.5, "i_desired": x / 3, "speed": -x}, None)
        check(codec["truth"], {"stage": k % 5, "angle": x, "force": max(0.0, x * 10), "speed": x}, None)


def _value(draw, rc: RoleCodec, field: str):
    lo, hi, step = _limits(rc, field)
    return draw(st.one_of(
        st.floats(lo, hi, allow_nan=False),
        st.floats(lo, hi, allow_nan=False).map(lambda v: (round(v / step) + 0.5) * step),  # halves of a step
        st.sampled_from([lo, hi, -lo, -hi]),
        st.floats(allow_nan=True, allow_infinity=True),
        st.floats(-4 * max(abs(lo), abs(hi), 1), 4 * max(abs(lo), abs(hi), 1)),
        st.integers(int(lo) - 3, int(hi) + 3),
        st.integers(-2**80, 2**80),
    ))


@SETTINGS
@given(data=st.data())
def test_random_values(data):
    name, role = data.draw(st.sampled_from(ROLES))
    rc = CODECS[name][role]
    fields = data.draw(st.lists(st.sampled_from(_fields_of(rc)), unique=True))
    values = {f: _value(data.draw, rc, f) for f in fields}
    counter = data.draw(st.one_of(st.none(), st.integers(0, 14), st.integers(-3, 20), st.floats(-1, 16)))
    check(rc, values, counter, data.draw(st.floats(0, 2e9)))


@SETTINGS
@given(data=st.data())
def test_a_frame_encoded_in_range_decodes_to_its_values(data):
    name, role = data.draw(st.sampled_from(ROLES))
    codec = CODECS[name]
    rc = codec[role]
    values = {}
    for f in _fields_of(rc):
        lo, hi, _ = _limits(rc, f)
        values[f] = data.draw(st.one_of(st.floats(lo, hi, allow_nan=False), st.integers(math.ceil(lo), math.floor(hi))))
    counter = data.draw(st.integers(0, 14)) if rc.e2e else None
    msg = check(rc, values, counter)
    frame = codec.decode(msg)
    assert frame is not None and frame.crc_ok and frame.out_of_range == ()
    assert frame.counter == counter
    for f, v in values.items():
        _, _, step = _limits(rc, f)
        assert abs(frame.values[f] - v) <= step / 2 * (1 + 1e-9) + 1e-9 * abs(v), (f, v, frame.values[f])


def test_an_error_names_the_field_and_its_signal():
    rc = CODECS["bench"]["command"]
    with pytest.raises(ValueError, match=r"role 'command'.*'duty'.*ECU_MotorCommand\.MotorDuty.*nan"):
        rc.encode({"duty": math.nan, "enable": 1}, 0)
    with pytest.raises(KeyError, match=r"no field 'dutty'.*duty, enable"):
        rc.encode({"dutty": 1.0}, 0)
    with pytest.raises(OverflowError, match=r"'counter'.*AliveCounter.*16"):
        rc.encode({"duty": 1.0, "enable": 1}, 16)
    with pytest.raises(TypeError, match=r"'enable'.*MotorEnable.*'on'"):
        rc.encode({"duty": 1.0, "enable": "on"}, 0)
    with pytest.raises(AttributeError, match=r"not a mapping"):
        rc.encode([("duty", 1.0)], 0)
    foreign = CODECS["foreign"]["sensors"]
    with pytest.raises(ValueError, match=r"'current'.*PotCur\.MotCurr.*nan"):  # divmod(nan, 10), then round
        foreign.encode({"angle": 0.0, "current": math.nan}, 0)


def test_the_clip_and_the_rounding_are_cantools():
    """Spot values, worked out by hand: clipped to the DBC range, round() half to even."""
    rc = CODECS["bench"]["command"]
    assert check(rc, {"duty": 250.0, "enable": 1}, 0).data[2:] == (10000).to_bytes(2, "little")
    assert check(rc, {"duty": -250, "enable": 1}, 0).data[2:] == (-10000 & 0xFFFF).to_bytes(2, "little")
    assert check(rc, {"duty": 0.125, "enable": 1}, 0).data[2:] == (12).to_bytes(2, "little")  # 12.5 -> 12
    assert check(rc, {"duty": 0.135, "enable": 1}, 0).data[2:] == (14).to_bytes(2, "little")  # 13.5 -> 14
    assert check(rc, {"duty": 0.145, "enable": 1}, 0).data[2:] == (14).to_bytes(2, "little")  # 14.4999...
    assert check(rc, {"duty": 50, "enable": True}, 0).data[1:] == b"\x10\x88\x13"  # an int; a bool: 1
    assert check(rc, {"duty": 1.0, "enable": 1}, 15).data[1] == 0x1F  # 15 is not clipped (0..14 in the DBC)


# ---------------------------------------------------------------- what is not compiled

@pytest.fixture(scope="module")
def other_codec(tmp_path_factory) -> FrameCodec:
    path = tmp_path_factory.mktemp("mux") / "mux.dbc"
    path.write_text(MUX_DBC)
    roles = RoleMap({"mux": MessageRole("Mux", {"sel": "Sel", "a": "ValA", "b": "ValB"}, scale={"a": 2}),
                     "offset": MessageRole("Offset", {"rest": "Rest"}),
                     "twice": MessageRole("Offset", {"low": "Low", "again": "Low", "rest": "Rest"})})
    return FrameCodec(load_dbc(path), roles, required_roles=())


def test_a_multiplexed_message_takes_the_generic_path(other_codec):
    rc = other_codec["mux"]
    assert rc.encode_not_compiled == "a multiplexed message"
    assert not_compiled_encode_reason(rc.dbc_message) == "a multiplexed message"
    assert rc.encode.__func__ is RoleCodec.encode
    assert check(rc, {"sel": 0, "a": 3.2}).data == bytearray(b"\x00\x00\x10\x00" + bytes(4))
    with pytest.raises(Exception, match="role 'mux'"):
        rc.encode({"sel": 5})


def test_a_signal_whose_0_does_not_encode_and_two_fields_on_one_signal(other_codec):
    """Offset.Low, unmapped, is 0 when not given: raw -10 in an unsigned byte, which cantools does not pack."""
    rc = other_codec["offset"]
    assert rc.encode_not_compiled == "signal Low: 0, its value when not given, does not encode"
    with pytest.raises(OverflowError, match=r"signal Offset\.Low = 0"):
        rc.encode({"rest": 1})
    twice = other_codec["twice"]
    assert twice.encode_not_compiled == "fields low and again both map to signal Low"
    for values in ({"low": 20, "again": 30, "rest": 1}, {"again": 30, "low": 20, "rest": 1}):
        check(twice, values)


def test_overlapping_signals_and_a_container_are_not_compiled():
    a = Signal("A", 0, 8, "little_endian")
    b = Signal("B", 4, 8, "little_endian")
    assert not_compiled_encode_reason(Message(1, "Overlap", 2, [a, b], strict=False)) == "signals A and B overlap"
    inner = Message(2, "Inner", 1, [Signal("C", 0, 8, "little_endian")], header_id=0x10)
    container = Message(3, "Box", 8, [], contained_messages=[inner])
    assert not_compiled_encode_reason(container) == "a container message"


def test_without_the_fast_message_build(monkeypatch):
    """A python-can Message that has changed: the compiled encode calls its __init__."""
    monkeypatch.setattr(codec_module, "_plain_message", lambda: False)
    codec = FrameCodec(load_dbc(DEFAULT_DBC))
    for role, rc in codec.by_role.items():
        assert "_new(_Message)" not in rc.encode.source and rc.encode_not_compiled is None
        check(rc, _typical(rc), 5)


def test_this_python_can_gets_the_fast_message_build():
    """So the comparisons above are of the Message a compiled encode builds itself."""
    assert codec_module._plain_message()
    assert all("_new(_Message)" in CODECS[name][role].encode.source for name, role in ROLES)


def test_the_checker_catches_a_wrong_encoder():
    """check() is not blind: a compiled encode that is off by one bit, or raises another type, fails it."""
    rc = RoleCodec("command", CODECS["bench"]["command"].spec, CODECS["bench"]["command"].dbc_message)
    good = rc.encode

    def flipped(values, counter=None, timestamp=0.0):
        m = good(values, counter, timestamp)
        m.data[3] ^= 0x01
        return m

    rc.encode = flipped
    with pytest.raises(AssertionError):
        check(rc, {"duty": 1.0, "enable": 1}, 0)

    def wrong_type(values, counter=None, timestamp=0.0):
        raise TypeError("role 'command'")

    rc.encode = wrong_type
    with pytest.raises(AssertionError):
        check(rc, {"duty": math.nan, "enable": 1}, 0)


# ---------------------------------------------------------------- random message layouts

@st.composite
def roles(draw) -> tuple[RoleCodec, dict[str, str]]:
    """A role on a message of 1-8 or 12-64 bytes with up to 8 signals that do not overlap: little- and
    big-endian, signed or not, integers of 1-64 bits and floats, any scale and offset, limits or none,
    choices or not; some of them mapped (some scaled); E2E (a CRC byte and a 4-bit counter) or not."""
    length = draw(st.sampled_from(LENGTHS))
    bits = 8 * length
    taken: set[tuple[int, int]] = set()
    signals = []
    e2e = length >= 2 and draw(st.booleans())
    if e2e:
        cb = draw(st.integers(0, length - 1))
        first = draw(st.sampled_from([k for k in range(0, bits - 3) if k // 8 != cb and (k + 3) // 8 != cb]))
        signals += [Signal("Crc", 8 * cb, 8, "little_endian"), Signal("Ctr", first, 4, "little_endian")]
        taken |= {(cb, k) for k in range(8)} | {(k // 8, k % 8) for k in range(first, first + 4)}
    signals += draw_signals(draw, bits, taken, LIMITS + [(-1e30, 1e30), (0.5, 2.5), (-2**70, 2**70)])
    message = Message(0x123, "Random", length, signals, is_fd=length > 8, strict=True)
    names = [s.name for s in message.signals if s.name not in ("Crc", "Ctr")]
    mapped = draw(st.lists(st.sampled_from(names), unique=True)) if names else []
    fields = {f"f{s}": s for s in mapped}
    if e2e:
        fields.update(counter="Ctr", crc="Crc")
    # the counter unscaled: encode takes it as the raw count, decode would scale it
    scale = {f: draw(st.sampled_from([2, 0.5, 100.0, -1, 0.001])) for f in fields
             if f not in ("counter", "crc") and draw(st.booleans())}
    spec = MessageRole(message.name, fields, e2e=e2e, data_id=draw(st.integers(0, 0xFFFF)) if e2e else None,
                       scale=scale)
    return RoleCodec("r", spec, message), fields


def _any_value(draw):
    return draw(st.one_of(
        st.floats(-1e3, 1e3), st.floats(allow_nan=True, allow_infinity=True), st.integers(-2**70, 2**70),
        st.integers(-300, 300), st.sampled_from([0, -0.0, 0.5, 1.5, 2.5, -2.5, 1e300, -1e300, 3e38, 7e4]),
        st.integers(-2**62, 2**62).map(lambda k: 30 * k),  # whole multiples of the integer scales, past 2**53
        st.sampled_from([True, "ON", "OFF", "nope", None]),
    ))


@settings(max_examples=600, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(made=roles(), data=st.data())
def test_random_layouts(made, data):
    rc, fields = made
    if rc.encode_not_compiled is not None:  # an unmapped signal that cannot be 0: every encode raises
        assert rc.encode_not_compiled.endswith(": 0, its value when not given, does not encode")
        with pytest.raises(OverflowError):
            rc.encode({}, 0)
    names = [f for f in fields if not (rc.e2e and f in ("counter", "crc"))]
    for _ in range(6):
        given_fields = data.draw(st.lists(st.sampled_from(names), unique=True)) if names else []
        values = {f: _any_value(data.draw) for f in given_fields}
        counter = data.draw(st.one_of(st.none(), st.integers(0, 15), st.integers(-2, 17), st.floats(-1, 16)))
        check(rc, values, counter)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(made=roles(), data=st.data())
def test_random_layouts_round_trip(made, data):
    """On a FrameCodec of the random message: values in range decode to within half a raw step."""
    rc, fields = made
    db = Database([rc.dbc_message])
    codec = FrameCodec(db, RoleMap({"r": rc.spec}), required_roles=())
    rc = codec["r"]
    values = {}
    for f, s in fields.items():
        sig = rc.dbc_message.get_signal_by_name(s)
        if (rc.e2e and f in ("counter", "crc")) or sig.is_float or f in rc.spec.scale:
            continue
        low, high = rc._limits[s]
        raw = (-(1 << (sig.length - 1)), (1 << (sig.length - 1)) - 1) if sig.is_signed else (0, (1 << sig.length) - 1)
        ends = sorted(sig.conversion.raw_to_scaled(r, False) for r in raw)
        lo, hi = max(ends[0], low if low is not None else -math.inf), min(ends[1], high if high is not None else math.inf)
        if not lo <= hi or not math.isfinite(lo) or not math.isfinite(hi) or abs(lo) > 1e12 or abs(hi) > 1e12:
            continue
        values[f] = data.draw(st.floats(lo + 0.0, hi + 0.0, allow_nan=False))  # (+ 0.0: 0 .. -0.0 is 0 .. 0)
    counter = data.draw(st.integers(0, 14)) if rc.e2e else None
    msg = check(rc, values, counter)
    if msg is None:  # a value within its range whose raw value rounds just past the signal's bits
        return
    frame = codec.decode(msg)
    assert frame is not None and frame.crc_ok and frame.counter == counter
    for f, v in values.items():
        step = abs(rc.dbc_message.get_signal_by_name(fields[f]).scale)
        assert abs(frame.values[f] - v) <= step / 2 * (1 + 1e-6) + 1e-6 * abs(v), (f, v, frame.values[f])


def test_cantools_arithmetic_where_floats_are_not_enough():
    """Where a shorter formula gives other bits: an integer scale dividing an int past 2**53 (cantools
    divides exactly when there is no remainder), an offset of 0.0 before an integer scale (the int
    becomes a float first), an offset of -0.0 (-0.0 - -0.0 is 0.0)."""
    conv = BaseConversion.factory
    signals = [Signal("A", 0, 64, "little_endian", is_signed=True, conversion=conv(3, 0, None, False)),
               Signal("B", 64, 64, "little_endian", conversion=conv(3, 0.0, None, True)),
               Signal("C", 128, 32, "little_endian", conversion=conv(0.5, -0.0, None, True)),
               Signal("D", 160, 32, "little_endian", is_signed=True, conversion=conv(2, 7, None, False))]
    message = Message(0x42, "Exact", 24, signals, is_fd=True, strict=True)
    rc = RoleCodec("exact", MessageRole("Exact", {"a": "A", "b": "B", "c": "C", "d": "D"}), message)
    assert rc.encode_not_compiled is None
    big = 3 * (2**60 + 1)
    assert (big / 3) != big // 3
    for a, b, c, d in [(big, big + 1, -0.0, 7 + 2 * (2**30 - 1)), (-big, -big, 0.0, 7), (big, 2**62 * 3 + 3, -0.0, -3.0)]:
        check(rc, {"a": a, "b": b, "c": c, "d": d})
    assert check(rc, {"a": big}).data[:8] == (2**60 + 1).to_bytes(8, "little")


def test_a_raw_value_past_its_bits_raises_as_before():
    """No limits, or limits wider than the bits: the raw value is checked (bitstruct's OverflowError)."""
    signals = [Signal("U", 0, 8, "little_endian"),
               Signal("S", 8, 8, "little_endian", is_signed=True, minimum=-1000, maximum=1000)]
    rc = RoleCodec("raw", MessageRole("Raw", {"u": "U", "s": "S"}), Message(0x44, "Raw", 2, signals, strict=True))
    assert "raise _Generic" in rc.encode.source
    for v in (0, 255, 256, -1, -0.4, -0.5, -0.6, 254.5, 255.4, 255.5, 1e9, -1e9):
        check(rc, {"u": v, "s": 1})
    for v in (127, 128, -128, -129, 127.4, 127.5, 127.6, -128.5, -128.6, 999.0):
        check(rc, {"u": 1, "s": v})
    with pytest.raises(OverflowError, match=r"'u' \(Raw\.U\) = 256"):
        rc.encode({"u": 256, "s": 1})


def test_float_signals_as_bitstruct_packs_them():
    """NaN, inf, -0.0, subnormals, and values too large for a float: bitstruct's f32 gives inf where
    struct raises (the compiled encode then takes the generic path); a clip to a limit of 0 keeps -0.0."""
    conv = BaseConversion.factory
    signals = [Signal("F", 0, 32, "little_endian", conversion=conv(1, 0, None, True)),
               Signal("G", 39, 64, "big_endian", conversion=conv(0.5, -10, None, True)),
               Signal("H", 96, 32, "little_endian", conversion=conv(1, 0, None, True), minimum=0, maximum=100),
               Signal("K", 128, 32, "little_endian", conversion=conv(2.0, 0.0, None, True), minimum=-5, maximum=0)]
    message = Message(0x43, "Floats", 20, signals, is_fd=True, strict=True)
    rc = RoleCodec("floats", MessageRole("Floats", {"f": "F", "g": "G", "h": "H", "k": "K"}), message)
    assert rc.encode_not_compiled is None
    specials = [math.nan, -math.nan, math.inf, -math.inf, 1e300, -1e300, 3.5e38, -3.5e38, 3.4e38, 1e-50, -1e-50,
                5e-324, 1.5e-45, -0.0, 0.0, 0, -1, 10**40, 100, 100.0, 1e308]
    for v in specials:
        for field in ("f", "g", "h", "k"):
            check(rc, {"f": 1.5, field: v})
    assert check(rc, {"f": 1e300}).data[:4] == b"\x00\x00\x80\x7f"  # inf
    assert check(rc, {"h": -0.0}).data[12:16] == b"\x00\x00\x00\x80"  # -0.0 is not below 0
    assert check(rc, {"k": -0.0}).data[16:20] == b"\x00\x00\x00\x80"  # nor above it


def test_a_mapping_subclass_is_the_generic_path():
    class Values(dict):
        def get(self, key, default=None):
            raise AssertionError("the compiled path reads a dict subclass")

    rc = CODECS["bench"]["sensors"]
    check(rc, Values(angle=1.0, current=2.0), 1)
    assert isinstance(Values(), Mapping)
