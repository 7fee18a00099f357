"""What a run settles before it starts: the log's name, the bus-load warning, CPU placement, metadata."""

from __future__ import annotations

import io
import os
from pathlib import Path

from rich.console import Console

from hil.bench.prepare import log_path_for, placement_for, run_metadata, torque_per_newton, warn_bus_load
from hil.can.bus import BusSpec
from hil.can.codec import load_dbc
from hil.profile import load_profile

ROOT = Path(__file__).resolve().parents[1]
IEPB = ROOT / "bench_profiles" / "iepb_smc_492.toml"


def test_a_given_log_path_is_kept_and_its_folder_made(tmp_path):
    path = tmp_path / "a" / "b" / "run.mcap"
    assert log_path_for(path, tmp_path / "unused", "p") == path and path.parent.is_dir()


def test_a_named_log_never_overwrites_an_earlier_one(tmp_path):
    first = log_path_for(None, tmp_path / "runs", "p")
    assert first.parent == tmp_path / "runs" and first.name.startswith("p_") and first.suffix == ".mcap"
    first.write_bytes(b"")
    second = log_path_for(None, tmp_path / "runs", "p")
    assert second != first and not second.exists()


def test_the_bus_load_warning_only_past_the_budget():
    db = load_dbc(ROOT / "dbc" / "brake_hil.dbc")
    out = io.StringIO()
    warn_bus_load(Console(file=out, width=200), db, 1e6)
    assert out.getvalue() == ""
    warn_bus_load(Console(file=out, width=200), db, 10e3)  # the same frames on a 10 kbit/s bus
    assert "warning:" in out.getvalue() and "above the 50 % budget" in out.getvalue()


def test_placement_only_for_the_whole_relay_or_a_named_cpu():
    assert placement_for("internal", "internal", -1, 0) is None
    assert placement_for("external", "internal", None, 0) is None
    named = placement_for("external", "internal", 0, 0)
    assert named is None if not hasattr(os, "sched_setaffinity") else named.chain == {0}


def test_metadata_names_the_run_and_keeps_the_endpoint_kinds():
    p = load_profile(IEPB)
    md = run_metadata(p, BusSpec("virtual", "x"), embedded=True, lockstep=False, ecu="internal", plant="external",
                      placement=None, tpn=None)
    assert (md["ecu"], md["plant"], md["embedded_bus"], md["mode"]) == ("internal", "external", "true", "realtime")
    assert md["profile"] == p.name and "cpu_placement" not in md and "torque_per_newton_m" not in md
    assert md["version.hil"] == md["hil_version"]
    assert torque_per_newton(p) is None  # a motor-angle plant has no brake torque


def test_a_wedge_brake_has_a_torque_per_newton():
    tpn = torque_per_newton(load_profile(ROOT / "bench_profiles" / "fixewb_sawtooth_400.toml"))
    assert tpn is not None and tpn > 0
