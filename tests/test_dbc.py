"""The DBC: loads strictly with no warnings, defines every contract frame, round-trips every message."""

from __future__ import annotations

import warnings

import cantools
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hil.can.codec import DEFAULT_DBC, load_dbc
from hil.can.roles import DEFAULT_ROLES

CONTRACT = {
    "ECU_MotorCommand": {"MotorDuty", "MotorEnable", "AliveCounter", "Crc8"},
    "PLANT_Sensors": {"ShaftAngle", "MotorCurrent", "AliveCounter", "Crc8"},
    "PLANT_ClampForce": {"ClampForce", "AliveCounter", "Crc8"},
    "BENCH_BrakeRequest": {"Mode", "TargetType", "Target", "Controller", "AliveCounter", "Crc8"},
    "ECU_Status": {"State", "FaultCode", "ActiveController", "TrackingError"},
    "PLANT_Truth": {"Stage", "TrueAngle", "TrueForce", "MotorSpeed"},
}
PERIODS_MS = {"ECU_MotorCommand": 1, "PLANT_Sensors": 1, "PLANT_ClampForce": 1, "BENCH_BrakeRequest": 10,
              "ECU_Status": 10, "PLANT_Truth": 10}


@pytest.fixture(scope="module")
def db():
    return load_dbc()


def test_loads_strict_without_warnings():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        cantools.database.load_file(str(DEFAULT_DBC), strict=True)


@pytest.mark.parametrize("name", sorted(CONTRACT))
def test_contract_frames_and_cycle_times(db, name):
    msg = db.get_message_by_name(name)
    assert CONTRACT[name] <= {s.name for s in msg.signals}
    assert msg.cycle_time == PERIODS_MS[name]


@pytest.mark.parametrize(("message", "signal", "unit", "resolution", "lo", "hi"), [
    ("PLANT_Sensors", "ShaftAngle", "rad", 0.01, -600.0, 10000.0),     # IEPB 492 rad, FIXEWB 200..10000 deg
    ("PLANT_Sensors", "MotorCurrent", "A", 0.01, -60.0, 60.0),
    ("PLANT_ClampForce", "ClampForce", "N", 1.0, 0.0, 50000.0),
    ("ECU_MotorCommand", "MotorDuty", "%", 0.1, -100.0, 100.0),
    ("BENCH_BrakeRequest", "Target", "", 0.01, 0.0, 50000.0),
])
def test_scaling_resolves_the_papers_ranges(db, message, signal, unit, resolution, lo, hi):
    sig = db.get_message_by_name(message).get_signal_by_name(signal)
    assert sig.unit == unit or (unit == "" and sig.unit in (None, ""))
    assert sig.scale <= resolution
    raw_lo = -(2 ** (sig.length - 1)) if sig.is_signed else 0
    raw_hi = (2 ** (sig.length - 1) - 1) if sig.is_signed else 2 ** sig.length - 1
    assert raw_lo * sig.scale + sig.offset <= lo and raw_hi * sig.scale + sig.offset >= hi
    assert sig.minimum <= lo and sig.maximum >= hi


@pytest.mark.parametrize(("message", "signal", "labels"), [
    ("BENCH_BrakeRequest", "Mode", {"OFF", "APPLY", "HOLD", "RELEASE"}),
    ("BENCH_BrakeRequest", "Controller", {"SMC", "BANGBANG", "NONLINEAR_P"}),
    ("ECU_Status", "State", {"IDLE", "APPLY", "HOLD", "RELEASE", "FAULT"}),
    ("PLANT_Truth", "Stage", {"I1_GAP", "I2_CLAMP", "I3_RELEASE", "I4_RETURN"}),
])
def test_value_tables(db, message, signal, labels):
    sig = db.get_message_by_name(message).get_signal_by_name(signal)
    assert labels <= {str(v) for v in sig.choices.values()}


def test_every_e2e_message_has_a_distinct_data_id(db):
    ids = {}
    for role in DEFAULT_ROLES.values():
        if role.e2e:
            msg = db.get_message_by_name(role.message)
            ids[role.message] = msg.dbc.attributes["E2EDataID"].value
    assert len(set(ids.values())) == len(ids) >= 4


def _signal_values(msg):
    """A strategy of raw-representable physical values for every signal of msg."""
    parts = {}
    for sig in msg.signals:
        lo = sig.minimum if sig.minimum is not None else (-(2 ** (sig.length - 1)) if sig.is_signed else 0) * sig.scale
        hi = sig.maximum if sig.maximum is not None else (2 ** sig.length - 1) * sig.scale
        raw_lo, raw_hi = round((lo - sig.offset) / sig.scale), round((hi - sig.offset) / sig.scale)
        parts[sig.name] = st.integers(raw_lo, raw_hi).map(lambda r, s=sig: r * s.scale + s.offset)
    return st.fixed_dictionaries(parts)


@pytest.mark.parametrize("name", [m.name for m in load_dbc().messages])
@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_every_message_round_trips(name, data):
    db = load_dbc()
    msg = db.get_message_by_name(name)
    values = data.draw(_signal_values(msg))
    encoded = msg.encode(values, strict=True)
    assert len(encoded) == msg.length
    decoded = msg.decode(encoded, decode_choices=False)
    for k, v in values.items():
        sig = msg.get_signal_by_name(k)
        assert decoded[k] == pytest.approx(v, abs=sig.scale / 2)
