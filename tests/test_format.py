"""hil.format: one way to write a value, its unit and a verdict's limits (issue 21, items 4 and 5).

The regression cases are the strings a new user met, each with what the bench wrote before.
"""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from hil.bench.verdicts import evaluate
from hil.format import (
    MISSING,
    column,
    metric_value,
    number,
    quantity,
    scale_for,
    unit_text,
    verdict_limits,
    verdict_line,
    verdict_value,
)
from hil.measures import METRICS, is_bench_figure, unit_of
from hil.sections import VerdictSpec
from hil.units import UnitError, parse_quantity

C1100_87 = 0x510087  # 5308551: SENSOR_TIMEOUT's DTC


# ------------------------------------------------------------------ the strings of the issue

@pytest.mark.parametrize(("value", "unit", "now", "before"), [
    (0, "1", "0", "0 1"),  # ecu_faults: a count has no unit
    (34330.0, "1", "34330", "3.433e+04 1"),  # frames_total
    (3e-6, unit_of("plant_loop_late_p50_s"), "3 µs", "0.003 ms"),  # the loop's lateness
    (math.nan, "s", MISSING, "nan s"),  # settling_time never settled
    (0.00728958, "s", "7.29 ms", "0.00729 s / 7.29 ms / 0.00728958"),  # one value, three faces before
    (400.0, "Nm", "400 N·m", "400 Nm"),
    (13692.2, "N", "13.69 kN", "1.369e+04 N"),
    (0.592, "s", "592 ms", "0.592 s"),
    (-0.013, "rad", "-0.013 rad", "-0.013 rad"),
    (34.2096, "%", "34.21 %", "34.21 %"),
])
def test_a_value_is_written_once_with_its_unit(value, unit, now, before):
    assert quantity(value, unit) == now


@pytest.mark.parametrize("unit", ["Nm", "N m", "N.m", "N·m"])
def test_torque_is_spelt_one_way(unit):
    assert unit_text(unit) == "N·m"
    assert unit_text(unit + "/A") == "N·m/A" and unit_text(f"rad/({unit})") == "rad/(N·m)"


def test_a_count_has_no_unit_and_a_unit_without_prefixes_keeps_its_own():
    assert unit_text("1") == unit_text("-") == unit_text("") == ""
    assert quantity(1104.4, "rad/s") == "1104 rad/s" and quantity(25.13, "A") == "25.13 A"
    assert quantity(2.5, "1") == "2.5"  # a count that is not whole (a mean) keeps its fraction


def _limits(metric: str, **spec) -> str:
    (v,) = evaluate((VerdictSpec(metric=metric, **spec),), {metric: 0.0})
    return verdict_limits(v.as_dict())


def test_limits_carry_the_units_of_the_value():
    assert _limits("motor_off_time", max=0.025) == "<= 25 ms"  # was "<= 0.025" (the profile said "25 ms")
    assert _limits("final_force", min=10000.0, max=20000.0) == "10 .. 20 kN"  # was ">= 10000 <= 20000"
    assert _limits("final_angle_error", min=-0.5, max=0.5) == "-0.5 .. 0.5 rad"
    assert _limits("settling_time", max=0.75) == "<= 750 ms"
    assert _limits("ecu_faults", max=0.0) == "<= 0"
    assert _limits("bus_load", max=0.5) == "<= 50 %"  # a ratio's limit in % as its value


def test_a_verdict_value_and_its_limits_share_one_prefix():
    (v,) = evaluate((VerdictSpec(metric="motor_off_time", max=0.025),), {"motor_off_time": 0.002})
    assert (verdict_value(v.as_dict()), verdict_limits(v.as_dict())) == ("2 ms", "<= 25 ms")
    (v,) = evaluate((VerdictSpec(metric="motor_off_time", max=1.5),), {"motor_off_time": 0.02054})
    assert (verdict_value(v.as_dict()), verdict_limits(v.as_dict())) == ("0.02054 s", "<= 1.5 s")


def test_a_labelled_value_and_the_dtcs_have_one_face():
    labels = {"ecu_fault_code": {1: "SENSOR_TIMEOUT", 2: "FORCE_TIMEOUT"}}
    fault, dtcs = evaluate((VerdictSpec(metric="ecu_fault_code", equals=(1.0,), equals_labels=("SENSOR_TIMEOUT",)),
                            VerdictSpec(metric="dtcs", includes=(C1100_87,))),
                           {"ecu_fault_code": 1.0, "dtcs": [C1100_87]}, labels)
    f, d = fault.as_dict(), dtcs.as_dict()
    assert (verdict_value(f), verdict_limits(f)) == ("1 (SENSOR_TIMEOUT)", "= SENSOR_TIMEOUT")
    assert (verdict_value(d), verdict_limits(d)) == ("C1100-87", "includes C1100-87")
    # the record's metrics list: the codes, not the number (hil info wrote "[5308551]")
    assert metric_value({"name": "dtcs", "value": [C1100_87], "unit": "1", "codes": ["C1100-87"]}) == "C1100-87"
    assert metric_value({"name": "dtcs", "value": [], "unit": "1", "codes": []}) == "none"
    (unread,) = evaluate((VerdictSpec(metric="dtcs", includes=(C1100_87,)),), {}, dtc_error="no answer")
    assert verdict_value(unread.as_dict()) == "not read"
    assert verdict_line(unread.as_dict()).startswith("dtcs = not read (no answer), includes C1100-87")


def test_a_verdict_line_as_junit_and_the_suite_write_it():
    (v,) = evaluate((VerdictSpec(metric="motor_off_time", max=0.025, description="why"),), {"motor_off_time": 0.031})
    assert verdict_line(v.as_dict()) == "motor_off_time = 31 ms, limits <= 25 ms (why)"
    (n,) = evaluate((VerdictSpec(metric="settling_time", max=0.75),), {})
    assert verdict_line(n.as_dict(), description=False) == "settling_time = not measured, limits <= 750 ms"


def test_time_below_the_logs_resolution_reads_zero():
    # lockstep: a jitter of float noise (1e-16 s) is no time at all on a log of whole nanoseconds
    assert quantity(1.1189e-16, "s") == "0 s"
    assert quantity(3e-9, "s") == "3 ns"


def test_a_column_has_one_prefix_chosen_by_its_largest_value():
    assert column([0.505, 0.67, None, math.nan], "s") == ("ms", ["505", "670", MISSING, MISSING])
    assert column([0.25, 1.6], "s") == ("s", ["0.25", "1.6"])
    assert column([13692.1, 7784.0], "N") == ("kN", ["13.69", "7.784"])
    assert column([3, 0], "1") == ("", ["3", "0"])


def test_every_metric_unit_has_a_written_form_and_the_bench_figures_are_the_benchs():
    for m in METRICS.values():
        assert "N m" not in unit_text(m.unit) and "Nm" not in unit_text(m.unit), m.name
    assert is_bench_figure("plant_jitter_p99") and is_bench_figure("ecu_loop_cpu_s")
    assert is_bench_figure("frames_total") and not is_bench_figure("final_angle_error")
    assert not is_bench_figure("motor_off_time") and not is_bench_figure("e2e_rejected_ecu")
    assert unit_of("plant_loop_missed_cycles") == "1" and unit_of("plant_loop_late_max_s") == "s"


# ------------------------------------------------------------------ properties

DIMENSION = {"s": "time", "N": "force", "rad": "angle", "Nm": "torque", "A": "current"}


@given(st.floats(min_value=-1e8, max_value=1e8, allow_nan=False), st.sampled_from(sorted(DIMENSION)))
def test_a_written_quantity_reads_back_as_a_profile_value(value, unit):
    """What a table shows, copied into a profile, is the value to 4 significant digits (or the log's 1 ns)."""
    text = quantity(value, unit)
    back = parse_quantity(text, DIMENSION[unit])
    assert math.isclose(back, value, rel_tol=5e-4, abs_tol=0.5e-9 if unit == "s" else 1e-300), text


@given(st.floats(allow_nan=False, allow_infinity=False))
def test_a_number_has_at_most_4_significant_digits_and_is_never_minus_zero(value):
    text = number(value)
    assert text != "-0"
    digits = text.split("e")[0].lstrip("-").replace(".", "").lstrip("0")
    assert len(digits) <= 4 or (1e4 <= abs(value) < 1e9 and "." not in text)


@given(st.lists(st.floats(min_value=-1e6, max_value=1e6, allow_nan=False), min_size=1, max_size=8))
def test_a_columns_cells_read_back_in_its_header_unit(values):
    unit, cells = column(values, "s")
    factor = {"s": 1.0, "ms": 1e-3, "µs": 1e-6, "ns": 1e-9}[unit]
    top = max(abs(v) for v in values)
    for v, c in zip(values, cells):
        assert math.isclose(float(c) * factor, v, rel_tol=5e-4, abs_tol=max(top * 5e-4, 0.5e-9))
    assert scale_for("s", values).unit == unit


def test_a_unit_the_tables_write_is_a_unit_a_profile_takes():
    assert parse_quantity("25 µs", "time") == pytest.approx(25e-6)
    assert parse_quantity("400 N·m", "torque") == 400.0
    with pytest.raises(UnitError):
        parse_quantity("400 N·m", "force")
