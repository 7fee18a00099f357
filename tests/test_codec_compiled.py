"""The compiled decoders against cantools: the same values, of the same types, on any payload.

`FrameCodec.decode` and `RoleCodec.decode` run a function compiled per message
(hil/can/codec.py, "compiled decoding"). Here each is compared with what the codec
gave before it was compiled, written again from cantools' `decode_message` and the
checks after it (`reference`), and with the generic path the codec keeps for what it
does not compile. The frames are those of every role of the bench's two DBCs (E2E on
and off), encoded, corrupted, out of range, short, long, remote, error, and random
payloads. `compile_signals` and `compile_signals_json` (the MCAP writer's decoded
channels) are compared with `Message.decode` and `json.dumps` on every message of both
DBCs and on random message layouts: both byte orders, signed, float, odd scales and
offsets. Values are compared by type and repr, so 1 is not 1.0 and -0.0 is not 0.0.
"""

from __future__ import annotations

import json
import math

import can
import pytest
from cantools.database.can import Database, Message
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hil.can.codec import (
    DEFAULT_DBC,
    BadFrame,
    DecodedFrame,
    FrameCodec,
    compile_signals,
    compile_signals_json,
    load_dbc,
    not_compiled_reason,
)
from hil.can.e2e import e2e_crc
from hil.can.roles import MessageRole, RoleMap
from tests.codec_cases import FOREIGN_PROFILE, LENGTHS, MUX_DBC, codecs, draw_signals

DBCS = {"bench": DEFAULT_DBC, "foreign": FOREIGN_PROFILE.parent / "foreign.dbc"}
SETTINGS = settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])


CODECS = codecs()
ROLES = [(name, role) for name, codec in CODECS.items() for role in codec.by_role]


# ---------------------------------------------------------------- what the codec gave before

def reference(codec: FrameCodec, msg: can.Message) -> DecodedFrame | None:
    """FrameCodec.decode as it was: cantools' decode_message, the role's fields, range, scale, E2E."""
    rc = codec.lookup(msg)
    if rc is None or len(msg.data) != rc.length or msg.is_remote_frame or msg.is_error_frame:
        return None
    try:
        raw = codec.db.decode_message(msg.arbitration_id, bytes(msg.data), decode_choices=False, scaling=True)
    except Exception:
        return None
    fos = {sig: f for f, sig in rc.spec.signals.items()}
    values = {fos[s]: v for s, v in raw.items() if s in fos}
    oor = []
    for s in dict.fromkeys(rc.spec.signals.values()):
        sig = rc.dbc_message.get_signal_by_name(s)
        if s in raw and ((sig.minimum is not None and raw[s] < sig.minimum)
                         or (sig.maximum is not None and raw[s] > sig.maximum)):
            oor.append(fos[s])
    for f, k in rc.spec.scale.items():
        if f in values:
            values[f] = values[f] * k
    counter, crc_ok = None, True
    if rc.e2e:
        counter = int(values.pop("counter"))
        values.pop("crc", None)
        crc_ok = e2e_crc(rc.data_id, msg.data, rc.crc_byte) == msg.data[rc.crc_byte]
    return DecodedFrame(rc.role, values, counter, crc_ok, tuple(oor))


def same(a, b) -> bool:
    """The same value of the same type: 1 is not 1.0, -0.0 is not 0.0, NaN is NaN."""
    return type(a) is type(b) and repr(a) == repr(b)


def assert_same_dict(got: dict, want: dict) -> None:
    assert list(got) == list(want)  # the same keys in the same order
    bad = {k: (got[k], want[k]) for k in want if not same(got[k], want[k])}
    assert not bad, f"compiled, reference: {bad}"


def assert_same_frame(got: DecodedFrame | None, want: DecodedFrame | None) -> None:
    if want is None:
        assert got is None
        return
    assert type(got) is DecodedFrame
    assert list(vars(got)) == list(vars(want))
    assert (got.role, got.out_of_range) == (want.role, want.out_of_range)
    assert same(got.counter, want.counter) and same(got.crc_ok, want.crc_ok)
    assert_same_dict(got.values, want.values)
    assert repr(got) == repr(want)
    if not any(v != v for v in want.values.values()):  # NaN is not equal to itself, nor a frame holding it
        assert got == want


def check(codec: FrameCodec, msg: can.Message) -> DecodedFrame | None:
    """FrameCodec.decode, RoleCodec.decode and the generic path all give the reference's frame."""
    want = reference(codec, msg)
    got = codec.decode(msg)
    assert_same_frame(got, want)
    rc = codec.lookup(msg)
    if rc is not None:
        if want is None:
            with pytest.raises(BadFrame):
                rc.decode(msg)
        else:
            assert_same_frame(rc.decode(msg), want)
            assert_same_frame(rc._decode_generic(msg.data), want)
    return got


def _message(rc, data, **flags) -> can.Message:
    return can.Message(arbitration_id=rc.frame_id, is_extended_id=rc.is_extended, data=data, **flags)


# ---------------------------------------------------------------- the bench's roles

def test_every_role_of_both_dbcs_is_compiled():
    for name, role in ROLES:
        rc = CODECS[name][role]
        assert rc.not_compiled is None, (name, role, rc.not_compiled)
        assert "_DecodedFrame" in rc._decode_data.source


@pytest.mark.parametrize("name,role", ROLES)
def test_fixed_payloads(name, role):
    codec = CODECS[name]
    rc = codec[role]
    n = rc.length
    payloads = [bytes(n), b"\xff" * n, b"\x80" * n, b"\x7f" * n, b"\x55" * n, b"\xaa" * n,
                bytes(range(1, n + 1)), bytes(range(255, 255 - n, -1))]
    for data in payloads:
        check(codec, _message(rc, data))
        check(codec, _message(rc, data[:-1]))
        check(codec, _message(rc, data + b"\0"))
    check(codec, _message(rc, bytes(n), is_remote_frame=True, dlc=n))
    check(codec, _message(rc, bytes(n), is_error_frame=True))
    assert codec.decode(can.Message(arbitration_id=0x7FE, is_extended_id=False, data=bytes(8))) is None


@SETTINGS
@given(data=st.data())
def test_random_payloads(data):
    name, role = data.draw(st.sampled_from(ROLES))
    codec = CODECS[name]
    rc = codec[role]
    payload = data.draw(st.one_of(st.binary(min_size=rc.length, max_size=rc.length), st.binary(max_size=12)))
    flags = data.draw(st.sampled_from([{}, {}, {}, {"is_remote_frame": True}, {"is_error_frame": True}]))
    if flags.get("is_remote_frame"):
        flags["dlc"] = len(payload) if len(payload) <= 8 else 8
        payload = payload[:8]
    check(codec, _message(rc, payload, **flags))


def _field_value(rc, field: str, draw) -> float:
    sig = rc.dbc_message.get_signal_by_name(rc.spec.signals[field])
    k = rc.spec.scale.get(field, 1)
    lo, hi = sorted(((sig.minimum or 0) * k, (sig.maximum or 0) * k))
    return draw(st.floats(lo, hi, allow_nan=False))


@SETTINGS
@given(data=st.data())
def test_encoded_frames_as_sent_corrupted_out_of_range_and_short(data):
    """A frame as the bench encodes it, then with one byte changed, a byte of 0xFF, one byte short."""
    name, role = data.draw(st.sampled_from(ROLES))
    codec = CODECS[name]
    rc = codec[role]
    fields = [f for f in rc.spec.signals if f not in ("counter", "crc")]
    values = {f: _field_value(rc, f, data.draw) for f in fields}
    sent = rc.encode(values, data.draw(st.integers(0, 14)) if rc.e2e else None)
    decoded = check(codec, sent)
    assert decoded is not None and decoded.crc_ok and not decoded.out_of_range
    i = data.draw(st.integers(0, rc.length - 1))
    corrupted = bytearray(sent.data)
    corrupted[i] ^= data.draw(st.integers(1, 255))
    d = check(codec, _message(rc, corrupted))
    if rc.e2e:
        assert not d.crc_ok  # CRC-8 catches every single-byte error
    high = bytearray(sent.data)
    high[data.draw(st.integers(0, rc.length - 1))] = 0xFF
    check(codec, _message(rc, high))
    assert check(codec, _message(rc, sent.data[:-1])) is None


def test_out_of_range_fields_are_named_in_the_role_maps_order():
    codec = CODECS["bench"]
    rc = codec["sensors"]
    d = check(codec, _message(rc, b"\x00\x0f" + b"\xff\xff\xff\x7f" + b"\xff\x7f"))
    assert d.out_of_range == ("counter", "angle", "current") and d.counter == 15


# ---------------------------------------------------------------- what is not compiled

@pytest.fixture(scope="module")
def mux_codec(tmp_path_factory) -> FrameCodec:
    path = tmp_path_factory.mktemp("mux") / "mux.dbc"
    path.write_text(MUX_DBC)
    roles = RoleMap({"mux": MessageRole("Mux", {"sel": "Sel", "a": "ValA", "b": "ValB"}, scale={"a": 2})})
    return FrameCodec(load_dbc(path), roles, required_roles=())


def test_a_multiplexed_message_takes_the_generic_path(mux_codec):
    rc = mux_codec["mux"]
    assert rc.not_compiled == "a multiplexed message"
    assert rc._decode_data == rc._decode_generic
    assert compile_signals(rc.dbc_message) is None and compile_signals_json(rc.dbc_message) is None
    assert not_compiled_reason(rc.dbc_message) == "a multiplexed message"
    assert check(mux_codec, _message(rc, b"\x00\x00\x10\x00" + bytes(4))).values == {"sel": 0, "a": 1.6 * 2}
    assert check(mux_codec, _message(rc, b"\x05" + bytes(7))) is None  # no such multiplexer value: BadFrame


@SETTINGS
@given(payload=st.binary(min_size=8, max_size=8))
def test_a_multiplexed_message_against_cantools(mux_codec, payload):
    check(mux_codec, _message(mux_codec["mux"], payload))


# ---------------------------------------------------------------- every message of both DBCs, all signals

MESSAGES = [(name, m) for name, path in DBCS.items() for m in load_dbc(path).messages]


def _json(values: dict) -> bytes:
    return json.dumps(values, separators=(",", ":"), allow_nan=False).encode()


@SETTINGS
@given(data=st.data())
def test_compile_signals_matches_cantools_on_every_message(data):
    _, message = data.draw(st.sampled_from(MESSAGES))
    payload = data.draw(st.binary(min_size=message.length, max_size=message.length))
    want = message.decode(payload, decode_choices=False, scaling=True)
    assert_same_dict(compile_signals(message)(payload), want)
    assert_same_dict(compile_signals(message)(bytearray(payload)), want)
    assert compile_signals_json(message)(payload) == _json(want)


# ---------------------------------------------------------------- random message layouts

@st.composite
def layouts(draw) -> Message:
    """A message of 1-8 or 12-64 bytes with up to 8 signals that do not overlap: little- and big-endian,
    signed or not, integers of 1-64 bits and floats, any scale and offset, with choices or not."""
    length = draw(st.sampled_from(LENGTHS))
    signals = draw_signals(draw, 8 * length, set())
    return Message(0x123, "Random", length, signals, is_fd=length > 8, strict=True)


def _finite(values: dict) -> bool:
    return all(not isinstance(v, float) or math.isfinite(v) for v in values.values())


@settings(max_examples=600, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(message=layouts(), data=st.data())
def test_compile_signals_matches_cantools_on_random_layouts(message, data):
    decode, encode_json = compile_signals(message), compile_signals_json(message)
    assert decode is not None, not_compiled_reason(message)
    has_float = any(s.is_float for s in message.signals)
    for _ in range(4):
        payload = data.draw(st.binary(min_size=message.length, max_size=message.length))
        want = message.decode(payload, decode_choices=False, scaling=True)
        assert_same_dict(decode(payload), want)
        if encode_json is not None:
            assert not has_float
            assert encode_json(payload) == _json(want)
        else:
            assert has_float or not _finite(want) or any(abs(s.scale) * 2.0 ** s.length > 1e300
                                                         for s in message.signals)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(message=layouts(), data=st.data())
def test_a_role_on_a_random_layout(message, data):
    """A role over a random layout, its fields scaled: the compiled frame is the reference's."""
    db = Database(messages=[message], strict=True)
    fields = {f"f{i}": s.name for i, s in enumerate(message.signals)}
    scale = {f: data.draw(st.sampled_from([2, 0.5, 100.0, -1])) for f in fields if data.draw(st.booleans())}
    codec = FrameCodec(db, RoleMap({"r": MessageRole(message.name, fields, scale=scale)}), required_roles=())
    rc = codec["r"]
    assert rc.not_compiled is None
    for _ in range(4):
        check(codec, _message(rc, data.draw(st.binary(min_size=message.length, max_size=message.length))))


# ---------------------------------------------------------------- the MCAP writer's decoded channels

def test_the_writers_decoded_channels_are_cantools_json(tmp_path):
    from mcap.reader import make_reader

    from hil.log.writer import RunLogWriter

    db = load_dbc()
    frames = []
    for k, m in enumerate(db.messages * 40):
        data = bytes((k * 37 + i * 101) % 256 for i in range(m.length))
        frames.append(can.Message(arbitration_id=m.frame_id, is_extended_id=False, data=data,
                                  timestamp=1.0 + k * 1e-3))
    with RunLogWriter(tmp_path / "log.mcap", db) as writer:
        for f in frames:
            writer.write_frame(f)
    with open(tmp_path / "log.mcap", "rb") as fh:
        got = [(c.topic, msg.data) for _, c, msg in make_reader(fh).iter_messages() if c.topic != "/can/frames"]
    want = [(f"/can/{db.get_message_by_frame_id(f.arbitration_id).name}",
             _json(db.decode_message(f.arbitration_id, f.data, decode_choices=False))) for f in frames]
    assert got == want


OTHER_DBC = MUX_DBC + '''BO_ 200 Floats: 8 A
 SG_ F : 0|32@1- (1,0) [0|0] "" B
 SG_ G : 32|16@0+ (0.5,-10) [0|0] "" B

SIG_VALTYPE_ 200 F : 1;
'''


def test_the_writer_on_multiplexed_and_float_messages(tmp_path):
    """What the writer does not compile to JSON: a multiplexed message (cantools' decode, a bad
    multiplexer value logged raw) and a float signal (NaN and inf as null)."""
    import struct

    from mcap.reader import make_reader

    from hil.log.writer import RunLogWriter

    path = tmp_path / "other.dbc"
    path.write_text(OTHER_DBC)
    db = load_dbc(path)
    floats = db.get_message_by_name("Floats")
    assert not_compiled_reason(floats) is None and compile_signals_json(floats) is None
    payloads = [(100, b"\x00\x07\x10\x00" + bytes(4)), (100, b"\x01\x00\xff\xff" + bytes(4)),
                (100, b"\x09" + bytes(7))]
    payloads += [(200, struct.pack("<f", x) + b"\x12\x34\0\0") for x in (1.5, float("nan"), float("-inf"), -0.0)]
    with RunLogWriter(tmp_path / "log.mcap", db) as writer:
        for k, (frame_id, data) in enumerate(payloads):
            writer.write_frame(can.Message(arbitration_id=frame_id, is_extended_id=False, data=data,
                                           timestamp=1.0 + k))
    assert writer.undecodable == 1 and "Mux: DecodeError" in next(iter(writer.undecodable_reasons))
    assert floats.decode(payloads[3][1])["G"] == 3318.0  # cantools: 6656 (big-endian, MSB at bit 32) * 0.5 - 10
    with open(tmp_path / "log.mcap", "rb") as fh:
        got = [msg.data for _, c, msg in make_reader(fh).iter_messages() if c.topic != "/can/frames"]
    assert got == [b'{"Sel":0,"Crc":7,"ValA":1.6}', b'{"Sel":1,"ValB":65535}',
                   b'{"F":1.5,"G":3318.0}', b'{"F":null,"G":3318.0}', b'{"F":null,"G":3318.0}',
                   b'{"F":-0.0,"G":3318.0}']
