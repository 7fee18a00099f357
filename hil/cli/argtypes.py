"""argparse `type=` parsers for the commands' numeric options: one message per kind of bad value."""

from __future__ import annotations

import argparse
import math


def count(text: str) -> int:
    """A whole number >= 0 (poles, zeros)."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a whole number: {text!r}") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"{text} is negative")
    return v


def number(text: str) -> float:
    """Any finite number."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"{text} is not a finite number")
    return v


def nonneg(text: str) -> float:
    """A finite number >= 0 (a time into a log, a wait, a tolerance)."""
    v = number(text)
    if v < 0:
        raise argparse.ArgumentTypeError(f"{text} is not a number >= 0")
    return v


def positive(text: str) -> float:
    """A finite number > 0 (a speed factor)."""
    v = nonneg(text)
    if v == 0:
        raise argparse.ArgumentTypeError("must be > 0")
    return v


__all__ = ["count", "nonneg", "number", "positive"]
