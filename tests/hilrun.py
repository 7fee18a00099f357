"""Running `hil` as a user would, in a subprocess, for the multi-process tests.

One helper for all of them: the child is killed and reaped on a timeout, and a run the
bench itself spoiled (exit 3, "the bench lost real time": a stalled shared machine, not
the code under test) is run once more, saying so.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path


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
    if retry_lost_real_time and res.returncode == 3 and "lost real time" in res.stdout + res.stderr:
        print("the bench lost real time on this machine; running once more:", res.stdout[-300:])
        for f in (logs or cwd).glob("*.mcap"):
            f.unlink()
        res = _once(args, cwd, timeout)
    return res
