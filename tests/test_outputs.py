"""No command replaces a file that is already there without --overwrite (issue 21, item 1).

`hil export RUN.mcap --format asc` then `hil import RUN.asc` (the default names) replaced the run log with a
frames-only copy: verdict, profile, truth and metadata gone, exit 0. Each command that writes a file it was
named, or named by default, now refuses one that exists (exit 2, one line naming it and --overwrite) and
leaves it byte-identical; with --overwrite it replaces it.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import pytest
from hilrun import hil

from hil.errors import InputError
from hil.log.reader import RunLogReader
from hil.outputs import claim

ROOT = Path(__file__).resolve().parents[1]
PROFILE = ROOT / "bench_profiles" / "iepb_smc_492.toml"


def _md5(path: Path) -> str:
    return hashlib.md5(path.read_bytes()).hexdigest()


@pytest.fixture(scope="module")
def run_log(tmp_path_factory) -> Path:
    """A real lockstep run's log (verdict, profile, truth), made once for the module."""
    folder = tmp_path_factory.mktemp("outputs")
    res = hil("run", str(PROFILE), "--lockstep", "--no-live", "--set", "duration=0.3 s", "--log", "run.mcap",
              cwd=folder)
    assert res.returncode in (0, 1), res.stderr
    return folder / "run.mcap"


def test_export_then_import_with_the_default_names_leaves_the_run_log_byte_identical(run_log, tmp_path):
    log = tmp_path / "run.mcap"
    log.write_bytes(run_log.read_bytes())
    before = _md5(log)
    exported = hil("export", "run.mcap", "--format", "asc", cwd=tmp_path)
    assert exported.returncode == 0, exported.stderr
    imported = hil("import", "run.asc", cwd=tmp_path)
    assert imported.returncode == 2, imported.stdout + imported.stderr
    assert _md5(log) == before
    line = imported.stderr.strip()
    assert len(line.splitlines()) == 1 and "Traceback" not in line
    assert "run.mcap" in line and "an MCAP log" in line and "--overwrite" in line, line
    with RunLogReader(log) as r:  # still the run, with its verdict
        assert r.topics().get("/bench/verdict") == 1


def test_import_overwrite_replaces_the_file_when_asked(run_log, tmp_path):
    log = tmp_path / "run.mcap"
    log.write_bytes(run_log.read_bytes())
    assert hil("export", "run.mcap", "--format", "log", cwd=tmp_path).returncode == 0
    res = hil("import", "run.log", "--overwrite", cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    with RunLogReader(log) as r:
        assert r.metadata["hil"]["mode"] == "imported" and "/bench/verdict" not in r.topics()


def test_export_refuses_an_existing_output(run_log, tmp_path):
    target = tmp_path / "mine.asc"
    target.write_text("somebody's own file\n")
    res = hil("export", str(run_log), "--format", "asc", "-o", str(target), cwd=tmp_path)
    assert res.returncode == 2 and target.read_text() == "somebody's own file\n", res.stderr
    assert "key '-o'" in res.stderr and "a file" in res.stderr
    assert hil("export", str(run_log), "--format", "asc", "-o", str(target), "--overwrite",
               cwd=tmp_path).returncode == 0
    assert target.read_text().startswith("date ")


def test_run_refuses_an_existing_log_file(run_log, tmp_path):
    log = tmp_path / "kept.mcap"
    log.write_bytes(run_log.read_bytes())
    before = _md5(log)
    res = hil("run", str(PROFILE), "--lockstep", "--no-live", "--set", "duration=0.1 s", "--log", str(log),
              cwd=tmp_path)
    assert res.returncode == 2 and _md5(log) == before, res.stdout + res.stderr
    assert "key '--log'" in res.stderr and "--overwrite" in res.stderr
    again = hil("run", str(PROFILE), "--lockstep", "--no-live", "--set", "duration=0.1 s", "--log", str(log),
                "--overwrite", cwd=tmp_path)
    assert again.returncode in (0, 1) and _md5(log) != before, again.stderr


def test_recover_refuses_an_existing_output(run_log, tmp_path):
    out = tmp_path / "taken.mcap"
    out.write_bytes(b"x")
    res = hil("log", "recover", str(run_log), "-o", str(out), cwd=tmp_path)
    assert res.returncode == 2 and out.read_bytes() == b"x", res.stderr
    assert hil("log", "recover", str(run_log), "-o", str(out), "--overwrite", cwd=tmp_path).returncode == 0
    assert out.stat().st_size > 1000


def test_claim_names_what_would_be_lost(tmp_path):
    mcap = tmp_path / "a.mcap"
    mcap.write_bytes(b"\x89MCAP0\r\n rest")
    with pytest.raises(InputError, match=r"a\.mcap: key '-o': already exists, an MCAP log"):
        claim(mcap, overwrite=False, key="-o")
    assert claim(mcap, overwrite=True, key="-o") == mcap
    with pytest.raises(InputError, match="is a folder"):
        claim(tmp_path, overwrite=True, key="-o")
    with pytest.raises(InputError, match="the output is the input itself"):
        claim(mcap, overwrite=True, key="-o", source=mcap)
    assert claim(tmp_path / "new.mcap", overwrite=False, key="-o") == tmp_path / "new.mcap"
