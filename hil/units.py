"""Quantities in profiles: "492 rad", "1.5 s", "12 V" -> SI floats, checked by dimension.

A profile value that has a unit must say it: a bare number where a quantity is
expected is an error ("unit-less value"), so nobody wonders whether 300 meant
rad or deg. Dimensionless keys (friction coefficients, ratios) take plain numbers.
"""

from __future__ import annotations

import math
import re

#: unit -> (dimension, factor to SI)
UNITS: dict[str, tuple[str, float]] = {
    "rad": ("angle", 1.0),
    "mrad": ("angle", 1e-3),
    "deg": ("angle", math.pi / 180.0),
    "rev": ("angle", 2.0 * math.pi),
    "s": ("time", 1.0),
    "ms": ("time", 1e-3),
    "us": ("time", 1e-6),
    "µs": ("time", 1e-6),  # (as the bench's tables write them: a limit copied from one reads back)
    "ns": ("time", 1e-9),
    "V": ("voltage", 1.0),
    "mV": ("voltage", 1e-3),
    "A": ("current", 1.0),
    "mA": ("current", 1e-3),
    "N": ("force", 1.0),
    "kN": ("force", 1e3),
    "Nm": ("torque", 1.0),
    "N.m": ("torque", 1.0),
    "N·m": ("torque", 1.0),
    "rad/s": ("speed", 1.0),
    "rpm": ("speed", 2.0 * math.pi / 60.0),
    "%": ("ratio", 0.01),
    "ohm": ("resistance", 1.0),
    "mm": ("length", 1e-3),
    "m": ("length", 1.0),
    "Hz": ("frequency", 1.0),
    "kHz": ("frequency", 1e3),
    "bit/s": ("bitrate", 1.0),
    "kbit/s": ("bitrate", 1e3),
    "Mbit/s": ("bitrate", 1e6),
}

#: the SI unit each dimension is stored in (for messages and reports)
SI_UNIT = {"angle": "rad", "time": "s", "voltage": "V", "current": "A", "force": "N", "torque": "Nm",
           "speed": "rad/s", "ratio": "1", "resistance": "ohm", "length": "m", "frequency": "Hz",
           "bitrate": "bit/s"}

#: the characters of a unit ("µs" and "N·m" as the tables write them)
UNIT_CHARS = "A-Za-z%/.µ·"
QUANTITY = re.compile(rf"^\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*([{UNIT_CHARS}]+)\s*$")


class UnitError(ValueError):
    """A value that is not a quantity of the expected dimension; the message says what was expected."""


def example(dimension: str) -> str:
    return {"angle": "'492 rad'", "time": "'1.5 s'", "voltage": "'12 V'", "current": "'30 A'",
            "force": "'10 kN'", "torque": "'400 Nm'", "speed": "'1100 rad/s'", "ratio": "'50 %'",
            "length": "'0.5 mm'", "frequency": "'1 kHz'", "bitrate": "'1 Mbit/s'"}.get(dimension, "'1 unit'")


def units_of(dimension: str) -> list[str]:
    return [u for u, (d, _) in UNITS.items() if d == dimension]


def parse_quantity(value: object, dimension: str) -> float:
    """'492 rad' -> 492.0 (SI), for the given dimension; raises UnitError otherwise."""
    article = "an" if dimension[:1] in "aeiou" else "a"
    expected = f"{article} {dimension} with its unit, e.g. {example(dimension)} (units: {', '.join(units_of(dimension))})"
    if isinstance(value, bool):
        raise UnitError(f"got {value!r}; expected {expected}")
    if isinstance(value, (int, float)):
        raise UnitError(f"unit-less value {value!r}; expected {expected}")
    if not isinstance(value, str):
        raise UnitError(f"got {type(value).__name__} {value!r}; expected {expected}")
    m = QUANTITY.match(value)
    if not m:
        raise UnitError(f"cannot read {value!r} as a quantity; expected {expected}")
    number, unit = float(m.group(1)), m.group(2)
    if unit not in UNITS:
        raise UnitError(f"unknown unit '{unit}' in {value!r}; expected {expected}")
    dim, factor = UNITS[unit]
    if dim != dimension:
        raise UnitError(f"{value!r} is {'an' if dim[:1] in 'aeiou' else 'a'} {dim}; expected {expected}")
    if not math.isfinite(number):
        raise UnitError(f"{value!r} is not finite; expected {expected}")
    return number * factor


def split_quantity(text: str) -> tuple[float, str] | None:
    """'492 deg' -> (492.0, 'deg'): the number and the unit as written (None: not a quantity's text)."""
    m = QUANTITY.match(text) if isinstance(text, str) else None
    return (float(m.group(1)), m.group(2)) if m else None


def format_quantity(value: float, dimension: str) -> str:
    return f"{value:g} {SI_UNIT[dimension]}"
