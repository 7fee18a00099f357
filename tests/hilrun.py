"""Running `hil` as a user would, in a subprocess, for the multi-process tests.

One helper for all of them: the child is killed and reaped on a timeout, and a run the
bench itself spoiled (exit 3, "the bench lost real time": a stalled shared machine, not
the code under test) is run again, up to twice, saying so and counting it (`note_retry`),
then skipped, saying why (a wall-clock test never fails because something else ran): the
session's summary lists every retried run (tests/conftest.py), so a machine that keeps
stalling, or a bug that looks like one, shows.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

#: (test id, why) of every run made once more in this session
RETRIED: list[tuple[str, str]] = []
#: runs made once more at most; a test whose every run the machine spoiled is skipped, saying so
RETRIES = 2


def note_retry(why: str) -> None:
    """Count a run made once more because the machine stalled it, and say so."""
    test = os.environ.get("PYTEST_CURRENT_TEST", "?").rsplit(" (", 1)[0]  # "path::name (call)"
    RETRIED.append((test, why))
    print(f"the bench lost real time on this machine; running once more: {why}")


def _once(args: tuple[str, ...], cwd: Path, timeout: float) -> subprocess.CompletedProcess[str]:
    proc = subprocess.Popen([sys.executable, "-m", "hil.cli.main", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, cwd=cwd)
    try:
        out, err = proc.communicate(timeout=timeout)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    return subprocess.CompletedProcess(proc.args, proc.returncode, out, err)


def hil(*args: str, cwd: Path, timeout: float = 120, retry_lost_real_time: bool = True,
        logs: Path | None = None) -> subprocess.CompletedProcess[str]:
    """`hil ARGS` in cwd; logs: the folder whose MCAPs a repeated run replaces (default cwd)."""
    res = _once(args, cwd, timeout)
    for _ in range(RETRIES):
        if not (retry_lost_real_time and _lost_real_time(res)):
            return res
        note_retry(f"hil {' '.join(args)}: exit 3, {res.stdout[-300:].strip()}")
        for f in (logs or cwd).glob("*.mcap"):
            f.unlink()
        res = _once(args, cwd, timeout)
    if retry_lost_real_time and _lost_real_time(res):
        pytest.skip(f"the machine stalled every one of {RETRIES + 1} runs (the bench lost real time): "
                    f"they say nothing of the code; hil {' '.join(args)}")
    return res


def _lost_real_time(res: subprocess.CompletedProcess[str]) -> bool:
    """The bench's own word that the machine spoiled the run (exit 3, "the bench lost real time")."""
    return res.returncode == 3 and "lost real time" in res.stdout + res.stderr
