"""A profile's DBC outside its folder is refused unless `hil run --allow-outside-paths`, which reaches the children."""

from __future__ import annotations

from pathlib import Path

import pytest
from hilrun import hil

ROOT = Path(__file__).resolve().parents[1]


def _profile(tmp_path: Path) -> Path:
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    dbc = elsewhere / "bench.dbc"
    dbc.write_text((ROOT / "dbc" / "brake_hil.dbc").read_text())
    prof = tmp_path / "profiles" / "p.toml"
    prof.parent.mkdir()
    text = (ROOT / "bench_profiles" / "iepb_smc_492.toml").read_text()
    prof.write_text(text.replace("[ecu]", f'[station]\ndbc = "{dbc}"\n\n[ecu]', 1))
    return prof


def test_a_dbc_outside_the_profile_folder_is_refused(tmp_path):
    res = hil("run", str(_profile(tmp_path)), "--lockstep", "--no-live", "--set", "duration=0.2",
              cwd=tmp_path, timeout=60)
    assert res.returncode == 2
    assert "allow-outside-paths" in res.stderr and "Traceback" not in res.stderr


@pytest.mark.slow
def test_allow_outside_paths_runs_it_children_included(tmp_path):
    res = hil("run", str(_profile(tmp_path)), "--lockstep", "--no-live", "--set", "duration=0.2",
              "--allow-outside-paths", "--log", str(tmp_path / "run.mcap"), cwd=tmp_path, timeout=120)
    # it ran to its verdicts: lockstep, 0.2 s is too short for the file's (a FAIL, exit 1, every time)
    assert res.returncode == 1, res.stdout[-1500:] + res.stderr[-1500:]
    assert (tmp_path / "run.mcap").exists()
