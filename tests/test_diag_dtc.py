"""DTC codes both ways (int, TOML hex, 6 hex digits, SAE letter form) and the status byte's bits."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from hil.diag.dtc import (
    STATUS_BITS,
    DtcRecord,
    confirmed_or_failed,
    decode_status,
    format_dtc,
    parse_dtc,
    parse_dtcs,
)
from hil.errors import InputError


@pytest.mark.parametrize(("text", "code"), [
    ("C11100", 0xC11100),     # 6 hex digits: the 3 bytes as a TOML integer writes them
    ("0xC11100", 0xC11100),
    ("c11100", 0xC11100),
    ("000000", 0),
    ("C1110-00", 0x511000),   # SAE letter form: C = 01, then 1, 110, failure type 00
    ("C111000", 0x511000),
    (" c1110-00 ", 0x511000),
    ("P0420-00", 0x042000),
    ("B3FFF-FF", 0xBFFFFF),
    ("U0100-87", 0xC10087),
    ("U3FFF-FF", 0xFFFFFF),
])
def test_strings_name_the_3_byte_code(text, code):
    assert parse_dtc(text) == code


@pytest.mark.parametrize("value", [0, 0x511000, 0xFFFFFF])
def test_integers_are_codes_as_they_are(value):
    assert parse_dtc(value) == value


@pytest.mark.parametrize("value", [
    -1, 0x1000000, True, 1.5, None, "", "C1110", "C4110-00", "X1110-00", "P11100",  # P is no hex digit
    "C1110-0", "C1110-000", "0xC1110", "C11100FF", "C1110--00", "C 1110-00", [0x511000],
])
def test_what_is_not_a_dtc_is_an_input_error_naming_the_key(value):
    with pytest.raises(InputError) as exc:
        parse_dtc(value, file="p.toml", key="verdicts.includes")
    assert "p.toml" in str(exc.value) and "verdicts.includes" in str(exc.value)
    assert "C1110-00" in str(exc.value)  # says what would do
    assert exc.value.exit_code == 2


def test_one_code_or_a_list():
    assert parse_dtcs("C1110-00") == (0x511000,)
    assert parse_dtcs([0x511000, "C11100"]) == (0x511000, 0xC11100)
    with pytest.raises(InputError):
        parse_dtcs([0x511000, "nope"])


@given(st.integers(0, 0xFFFFFF))
def test_the_letter_form_reads_back(code):
    text = format_dtc(code)
    assert len(text) == 8 and text[0] in "PCBU" and text[5] == "-"
    assert parse_dtc(text) == code
    assert parse_dtc(f"{code:06X}") == code


def test_format_matches_udsoncan():
    from udsoncan import Dtc

    for code in (0, 0x511000, 0x510087, 0xC10087, 0xFFFFFF):
        assert format_dtc(code) == Dtc(code).id_iso()
    with pytest.raises(ValueError):
        format_dtc(0x1000000)


def test_status_bits_in_iso_order():
    assert decode_status(0x01) == {name: name == "testFailed" for name in STATUS_BITS}
    assert [n for n, on in decode_status(0x2F).items() if on] == [
        "testFailed", "testFailedThisOperationCycle", "pendingDTC", "confirmedDTC", "testFailedSinceLastClear"]
    assert decode_status(0x80)["warningIndicatorRequested"] and not decode_status(0x7F)["warningIndicatorRequested"]
    assert decode_status(0x50) == {**{n: False for n in STATUS_BITS}, "testNotCompletedSinceLastClear": True,
                                   "testNotCompletedThisOperationCycle": True}
    for bad in (-1, 256):
        with pytest.raises(ValueError):
            decode_status(bad)


@given(st.integers(0, 0xFF))
def test_status_bits_match_udsoncan(status):
    from udsoncan import Dtc

    s = Dtc.Status.from_byte(status)
    theirs = [s.test_failed, s.test_failed_this_operation_cycle, s.pending, s.confirmed,
              s.test_not_completed_since_last_clear, s.test_failed_since_last_clear,
              s.test_not_completed_this_operation_cycle, s.warning_indicator_requested]
    assert list(decode_status(status).values()) == theirs


def test_records_as_plain_data_and_the_dtcs_metric():
    records = [DtcRecord(0x510087, 0x2F), DtcRecord(0x510187, 0x2E), DtcRecord(0x511019, 0x24),
               DtcRecord(0x511164, 0x08)]
    d = records[0].as_dict()
    assert d == {"code": 0x510087, "code_str": "C1100-87", "status": 0x2F, "status_bits": decode_status(0x2F)}
    assert DtcRecord.from_dict(d) == records[0]
    # testFailed or confirmedDTC: 0x2E is confirmed, 0x24 (pending, failed since clear) is neither
    assert confirmed_or_failed(records) == [0x510087, 0x510187, 0x511164]
    assert confirmed_or_failed([]) == []
