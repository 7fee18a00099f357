"""Lockstep logs of every shipped profile stay byte-identical across refactors (tests/golden/lockstep.json).

A profile whose golden entry is null needs real time: lockstep must still refuse it (exit 2).
Regenerate with `python -m tests.lockstep_golden` only for a change meant to alter behaviour.
"""

from __future__ import annotations

import json

import pytest

from tests.lockstep_golden import GOLDEN, PROFILES, run_profile

GOLDEN_TABLE: dict[str, dict | None] = json.loads(GOLDEN.read_text())


def test_every_shipped_profile_has_a_golden_entry():
    assert sorted(GOLDEN_TABLE) == sorted(p.stem for p in PROFILES.glob("*.toml"))


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(GOLDEN_TABLE))
def test_lockstep_log_is_unchanged(name, tmp_path):
    rc, tail, digest = run_profile(PROFILES / f"{name}.toml", tmp_path)
    expected = GOLDEN_TABLE[name]
    if expected is None:
        assert rc == 2 and "needs real time" in tail, tail
        return
    assert digest is not None, tail
    assert {"exit_code": rc, **digest} == expected, tail
