"""A real DBC through the codec (tests/foreign_fd.dbc): 29-bit IDs, Motorola signed and float signals, a
multiplexed message, CAN FD frames of 12 and 64 bytes; checked against cantools' own decode and encode.

The compiled decoder and encoder take the FD, Motorola, float and 29-bit messages (only the multiplexed one
is left to the generic path); the frames they build carry the DBC's ID format, FD and BRS flags; a signal
the call does not give goes at its GenSigStartValue (else 0); E2E covers all 64 bytes of the FD frame.
"""

from __future__ import annotations

import math

import can
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hil.can.codec import FrameCodec, frame_format, load_dbc, start_value
from hil.can.e2e import e2e_crc
from hil.can.roles import MessageRole, RoleMap
from tests.fd_cases import FD_DBC, fd_codec

SETTINGS = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
CODEC = fd_codec()
DB = CODEC.db


def _same(a, b) -> bool:
    return a == b or (isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b))


def test_the_compilers_take_every_message_but_the_multiplexed_one():
    assert {r: (rc.not_compiled, rc.encode_not_compiled) for r, rc in CODEC.by_role.items()} == {
        "feedback": (None, None), "demand": (None, None), "info": (None, None),
        "diag": ("a multiplexed message", "a multiplexed message")}


def test_frames_carry_the_dbcs_id_format_fd_and_brs():
    got = {r: (m.is_extended_id, m.is_fd, m.bitrate_switch, len(m.data))
           for r in CODEC.by_role for m in [CODEC[r].encode({})]}
    assert got == {"feedback": (True, True, True, 64), "demand": (True, False, False, 8),
                   "diag": (False, False, False, 8), "info": (False, True, False, 12)}
    assert CODEC["feedback"].frame_id == 0x18FF20A0 and CODEC["demand"].frame_id == 0x18FF10F1
    assert [frame_format(DB.get_message_by_name(n)) for n in ("BRK_Feedback", "VCU_Info", "BRK_Diag")] == \
        [(True, True), (True, False), (False, False)]


def test_the_generic_path_builds_the_same_frame_kind():
    rc = CODEC["feedback"]
    assert rc._encode_generic({"speed": 1.0}, 3).data == rc.encode({"speed": 1.0}, 3).data
    m = rc._encode_generic({}, 0)
    assert (m.is_extended_id, m.is_fd, m.bitrate_switch) == (True, True, True)


def test_signals_not_given_go_at_their_start_value_else_0():
    demand = DB.decode_message(0x18FF10F1, CODEC["demand"].encode({"gain": 2.0}).data, decode_choices=False)
    assert demand == {"DemandMode": 3, "DemandCtr": 0, "DemandForce": 0.0, "DemandLevel": 0, "DemandGain": 2.0}
    assert CODEC["demand"].encode({}).data[1:3] == (200).to_bytes(2, "big")  # the raw start value of DemandForce
    info = DB.decode_message(0x2A0, CODEC["info"].encode({"speed": 1.0}).data)
    assert info["InfoMass"] == 1800  # raw 90 x 20 kg: not a mapped field, at its start value
    fb = DB.decode_message(0x18FF20A0, CODEC["feedback"].encode({}).data)
    assert fb["FbTemp"] == 20 and fb["FbCtr"] == 0  # the counter None is 0
    diag = DB.decode_message(0x321, CODEC["diag"].encode({"volt": 5.0}).data)
    assert diag["DiagPage"] == 1 and diag["DiagVolt"] == 5.0  # the multiplexer at its start value: page 1
    assert start_value(DB.get_message_by_name("VCU_BrakeDemand").get_signal_by_name("DemandLevel")) == 0


def test_e2e_covers_all_64_bytes_but_the_crc():
    rc = CODEC["feedback"]
    m = rc.encode({"odometer": 5.0}, 4)
    assert m.data[0] == e2e_crc(0x0B00, m.data, 0)
    assert CODEC.decode(m).crc_ok
    for i in (1, 33, 63):  # a flipped bit anywhere in the frame, the last byte too
        bad = bytearray(m.data)
        bad[i] ^= 0x10
        frame = can.Message(arbitration_id=m.arbitration_id, is_extended_id=True, is_fd=True, data=bad)
        assert CODEC.decode(frame).crc_ok is False


def test_a_motorola_crc_byte_is_one_whole_byte():
    roles = RoleMap({"demand": MessageRole("VCU_BrakeDemand", {"counter": "DemandCtr", "crc": "DemandLevel",
                                                               "gain": "DemandGain"}, e2e=True, data_id=0x42)})
    rc = FrameCodec(load_dbc(FD_DBC), roles, required_roles=())["demand"]
    assert rc.crc_byte == 3  # DemandLevel: 31|8@0, Motorola, byte 3
    m = rc.encode({"gain": 1.0}, 5)
    assert m.data[3] == e2e_crc(0x42, m.data, 3) and rc.decode(m).crc_ok and rc.decode(m).counter == 5


def _reference_decode(rc, data: bytes):
    """cantools' own decode_message of the frame, mapped to the role's fields (None where it raises)."""
    try:
        raw = DB.decode_message(rc.frame_id, data, decode_choices=False)
    except Exception:
        return None
    fos = {s: f for f, s in rc.spec.signals.items()}
    return {fos[s]: v for s, v in raw.items() if s in fos and not (rc.e2e and fos[s] in ("counter", "crc"))}


@SETTINGS
@given(role=st.sampled_from(sorted(CODEC.by_role)), data=st.data())
def test_decode_is_cantools_decode_message(role, data):
    rc = CODEC[role]
    payload = data.draw(st.binary(min_size=rc.length, max_size=rc.length))
    msg = can.Message(arbitration_id=rc.frame_id, is_extended_id=rc.is_extended, is_fd=rc.is_fd, data=payload)
    got = CODEC.decode(msg)
    want = _reference_decode(rc, payload)
    if want is None:
        assert got is None
        return
    assert got is not None and got.values.keys() == want.keys()
    assert all(_same(got.values[k], want[k]) for k in want), (got.values, want)
    if rc.e2e:
        assert got.counter == payload[1] & 0x0F
        assert got.crc_ok == (payload[0] == e2e_crc(rc.data_id, payload, 0))


def _value(sig):
    lo, hi = sig.minimum, sig.maximum
    step = sig.scale
    if sig.is_float:
        return st.floats(lo, hi, allow_nan=False, width=32 if sig.length == 32 else 64)
    return st.integers(round((lo - sig.offset) / step), round((hi - sig.offset) / step)).map(
        lambda r: r * step + sig.offset)


@SETTINGS
@given(role=st.sampled_from(sorted(CODEC.by_role)), data=st.data())
def test_encode_is_cantools_encode(role, data):
    """In-range values of any subset of the fields: the payload cantools encodes from them and the start
    values of the rest (then the CRC), and cantools decodes it back to them within half a step."""
    rc = CODEC[role]
    msg = rc.dbc_message
    fields = {f: s for f, s in rc.spec.signals.items() if not (rc.e2e and f in ("counter", "crc"))}
    if role == "diag":  # one page's signals, with the page
        page = data.draw(st.sampled_from([0, 1]))
        fields = {f: s for f, s in fields.items()
                  if page in (msg.get_signal_by_name(s).multiplexer_ids or [page])}
    chosen = data.draw(st.lists(st.sampled_from(sorted(fields)), unique=True))
    if role == "diag":
        chosen = sorted({*chosen, "page"})
    values = {f: data.draw(_value(msg.get_signal_by_name(fields[f]))) for f in chosen}
    if role == "diag":
        values["page"] = page
    counter = data.draw(st.integers(0, 14)) if rc.e2e else None
    frame = rc.encode(values, counter)
    signals = {s.name: start_value(s) for s in msg.signals}
    signals.update({fields[f]: v for f, v in values.items()})
    if rc.e2e:
        signals[rc.spec.signals["counter"]] = counter
    want = bytearray(msg.encode(signals, padding=False, strict=False))
    if rc.e2e:
        want[rc.crc_byte] = e2e_crc(rc.data_id, want, rc.crc_byte)
    assert frame.data == want
    back = DB.decode_message(frame.arbitration_id, frame.data, decode_choices=False)
    for f, v in values.items():
        sig = msg.get_signal_by_name(fields[f])
        tol = abs(v) * 1e-6 if sig.is_float else sig.scale / 2 + 1e-9
        assert abs(back[fields[f]] - v) <= tol, (f, v, back[fields[f]])


@pytest.mark.parametrize("role", ["feedback", "demand", "info"])
def test_compiled_and_generic_encode_agree_on_fields_left_out(role):
    rc = CODEC[role]
    first = next(f for f in rc.spec.signals if f not in ("counter", "crc"))
    for values in ({}, {first: 1}):
        a, b = rc.encode(values, 2 if rc.e2e else None), rc._encode_generic(values, 2 if rc.e2e else None)
        assert (a.data, a.is_fd, a.bitrate_switch, a.is_extended_id, a.dlc) == \
            (b.data, b.is_fd, b.bitrate_switch, b.is_extended_id, b.dlc)


@pytest.mark.parametrize("kind", ["CorruptCrc", "Duplicate", "FreezeCounter"])
def test_a_frame_fault_keeps_the_fd_frames_kind(kind):
    import numpy as np

    import hil.faults as faults

    rc = CODEC["feedback"]
    fault = getattr(faults, kind)(faults.FaultSpec(index=0, kind=kind, target="feedback", start=0.0, stop=None,
                                                   params={}), rc, np.random.default_rng(1))
    out = [m for m, _ in fault.apply(rc.encode({"speed": 1.0}, 3), 0.0)]
    assert out and all((m.is_fd, m.bitrate_switch, m.is_extended_id, len(m.data)) == (True, True, True, 64)
                       for m in out)


@SETTINGS
@given(name=st.sampled_from(["VCU_BrakeDemand", "BRK_Feedback", "VCU_Info"]), data=st.data())
def test_the_logs_compiled_decoders_are_cantools_decode(name, data):
    """What the log writer decodes each frame with (`compile_signals`, `compile_signals_json`)."""
    import json

    from hil.can.codec import compile_signals, compile_signals_json

    msg = DB.get_message_by_name(name)
    payload = data.draw(st.binary(min_size=msg.length, max_size=msg.length))
    want = msg.decode(payload, decode_choices=False)
    got = compile_signals(msg)(payload)
    assert list(got) == list(want) and all(_same(got[k], want[k]) and type(got[k]) is type(want[k]) for k in want)
    to_json = compile_signals_json(msg)
    if any(s.is_float for s in msg.signals):
        assert to_json is None  # a float signal may be NaN: the writer takes the JSON encoder's path
    else:
        assert to_json(payload) == json.dumps(want, separators=(",", ":")).encode()
