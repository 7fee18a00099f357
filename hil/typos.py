"""Misspelt keys: which declared key a stray one most likely meant (difflib), for one-line errors.

A required key written with a typo (`durration = "1.6 s"`) is both missing and unknown; the
missing one is found first, but the user's mistake is the unknown one, so the error names the
typo, the key it was meant to be and that the required key is missing. Any input reader (the
profile's, a suite's) can ask the same two questions.
"""

from __future__ import annotations

import difflib
from collections.abc import Iterable

#: how alike (difflib's ratio, case folded) a stray key must be to a declared one to count as its typo
CUTOFF = 0.75


def closest(name: str, candidates: Iterable[str], cutoff: float = CUTOFF) -> str | None:
    """The candidate `name` most likely is a typo of (or None): case folded, by difflib's ratio."""
    by_fold: dict[str, str] = {}
    for c in candidates:
        by_fold.setdefault(c.lower(), c)
    found = difflib.get_close_matches(name.lower(), list(by_fold), n=1, cutoff=cutoff)
    return by_fold[found[0]] if found else None


def stray_for(missing: str, present: Iterable[str], valid: Iterable[str]) -> str | None:
    """The key among `present` that is not `valid` here and looks like a typo of the `missing` key."""
    known = set(valid) | {missing}
    return closest(missing, (k for k in present if k not in known))


def did_you_mean(stray: str, valid: Iterable[str]) -> str:
    """"; did you mean 'seed'?" for a stray key close to a valid one, else ""."""
    match = closest(stray, valid)
    return f"; did you mean '{match}'?" if match is not None and match != stray else ""


__all__ = ["CUTOFF", "closest", "did_you_mean", "stray_for"]
