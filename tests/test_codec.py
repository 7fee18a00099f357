"""Role map and codec: frames found by DBC names, foreign DBCs checked at start."""

from __future__ import annotations

import pytest

from hil.can.codec import FrameCodec, enum_value, load_dbc
from hil.can.roles import DEFAULT_ROLES, MessageRole, RoleMap
from hil.errors import DbcError


def test_roles_resolve_to_the_dbc_ids():
    codec = FrameCodec.from_file()
    db = load_dbc()
    for role, spec in DEFAULT_ROLES.items():
        assert codec[role].frame_id == db.get_message_by_name(spec.message).frame_id


def test_encode_clamps_to_the_signal_range():
    codec = FrameCodec.from_file()
    d = codec["command"].decode(codec["command"].encode({"duty": 250.0, "enable": 1}, 0))
    assert d.values["duty"] == pytest.approx(100.0)


def test_unknown_and_short_frames_decode_to_none():
    import can

    codec = FrameCodec.from_file()
    assert codec.decode(can.Message(arbitration_id=0x7FF, is_extended_id=False, data=b"\0" * 8)) is None
    sid = codec["sensors"].frame_id
    assert codec.decode(can.Message(arbitration_id=sid, is_extended_id=False, data=b"\0\0")) is None


def test_missing_message_names_the_role_and_message():
    roles = dict(DEFAULT_ROLES)
    roles["sensors"] = MessageRole("NoSuchMessage", {"angle": "ShaftAngle", "current": "MotorCurrent"})
    with pytest.raises(DbcError, match="role 'sensors' needs message 'NoSuchMessage'"):
        FrameCodec(load_dbc(), RoleMap(roles))


def test_missing_signal_names_message_and_signal():
    roles = dict(DEFAULT_ROLES)
    roles["force"] = MessageRole("PLANT_ClampForce", {"force": "Force"})
    with pytest.raises(DbcError, match=r"PLANT_ClampForce\.Force"):
        FrameCodec(load_dbc(), RoleMap(roles))


def test_dbc_that_does_not_parse(tmp_path):
    bad = tmp_path / "bad.dbc"
    bad.write_text("BO_ this is not a dbc\n")
    with pytest.raises(DbcError, match="bad.dbc"):
        load_dbc(bad)


def test_e2e_off_leaves_counter_and_crc_unchecked():
    codec = FrameCodec(load_dbc(), RoleMap().with_e2e(False))
    d = codec["sensors"].decode(codec["sensors"].encode({"angle": 1.0, "current": 0.0}))
    assert d.counter is None and d.crc_ok


def test_enum_value_by_label():
    db = load_dbc()
    assert enum_value(db, "ECU_Status", "State", "FAULT") == 4
    with pytest.raises(DbcError, match="no value 'BROKEN'"):
        enum_value(db, "ECU_Status", "State", "BROKEN")
