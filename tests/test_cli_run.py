"""`hil run` and `hil info` error paths that need no child process: clear message, exit 2."""

from __future__ import annotations

from pathlib import Path

import pytest

from hil.can.bus import vcan_exists
from hil.cli.main import main

PROFILE = Path(__file__).resolve().parents[1] / "bench_profiles" / "iepb_smc_492.toml"


@pytest.mark.skipif(vcan_exists("vcan0"), reason="this machine has a vcan0")
def test_asking_for_a_missing_vcan0_prints_the_ip_link_commands(tmp_path, capsys):
    rc = main(["run", str(PROFILE), "--bus", "socketcan:vcan0", "--out", str(tmp_path)])
    err = capsys.readouterr().err
    assert rc == 2
    assert "ip link add dev vcan0 type vcan" in err and "ip link set up vcan0" in err
    assert not list(tmp_path.glob("*.mcap"))  # bad input: nothing was started, no empty log left


def test_info_on_a_file_that_is_not_mcap(tmp_path, capsys):
    bad = tmp_path / "x.mcap"
    bad.write_bytes(b"not an mcap file at all")
    assert main(["info", str(bad)]) == 2
    assert str(bad) in capsys.readouterr().err


def test_bus_flags_conflict_is_a_usage_error(tmp_path, capsys):
    rc = main(["run", str(PROFILE), "--bus", "virtual:x", "-i", "virtual", "-c", "y", "--out", str(tmp_path)])
    assert rc == 2
    assert "--bus" in capsys.readouterr().err
