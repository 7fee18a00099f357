"""Docs that are tested: every shell block of README.md and docs/*.md is run as a reader would run it.

Each `sh` block runs as one bash script (`set -e`), in a fresh folder that has the repository's
bench_profiles/, suites/, dbc/, tests/, tools/ and benchmarks/ in it (so the docs' relative paths hold
and whatever the commands write stays there), with this session's `hil` and `python` on the PATH.
What the docs test changes, and why:
- The venv and `pip install` steps of a set-up line are not repeated: this test runs inside that
  installed environment (`.ci/run` makes it from scratch, with the README's own install). Each extra a
  `pip install` names must exist in pyproject.toml.
- A command put in the background (`... &`) gets 2 s before the next line, as a reader typing the next
  one would give it; the block's background jobs are ended (by their PIDs) when it ends.
- The embedded bus's port the docs use (54701) is replaced by a free one, so a bus left by something
  else on the machine cannot make a block fail.
Then the block's exit status, the figures it must print (within the stated tolerance) and the files it
must write are checked (tests/docs_blocks.py says how the docs state them).
"""

from __future__ import annotations

import os
import re
import shlex
import signal
import socket
import subprocess
import sys
from pathlib import Path

import pytest
from docs_blocks import ALL_BLOCKS, PAGES, ROOT, Block, blocks, extras, prose, untagged_commands
from hilrun import note_retry

LOST_REAL_TIME = "the bench lost real time"  # exit 3: the machine stalled the run, which judges nothing
RETRIES = 2
#: a run's own timing figures, as its table prints them: past STALL_S, a verdict that failed in real time
#: may be the stall's (an SMC at speed moves ~1 rad a ms), so the block runs again, the last try judged
STALL_FIGURES = re.compile(r"(?:latency_p99|plant_loop_worst_wake_s)[\s│]+([\d.]+) (s|ms|µs)")
STALL_S = 2e-3
LINKED = ("bench_profiles", "suites", "dbc", "tests", "tools", "benchmarks")
DOCS_PORT = "54701"
SETTLE_S = 2
SETUP = re.compile(r"^(python3? -m venv \S+|\. \S+/bin/activate|source \S+/bin/activate)$")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _pip_extras(step: str) -> list[str]:
    """The extras a `pip install` step names (`-e '.[test,plot]'`)."""
    names: list[str] = []
    for word in shlex.split(step):
        m = re.match(r"^[^\[]*\[([^\]]+)\]$", word)
        if m:
            names += [n.strip() for n in m[1].split(",")]
    return names


def script(block: Block, port: int) -> tuple[str, list[str]]:
    """The block as the bash script the test runs, and the pip steps it left out (to check their extras)."""
    lines, pip = ["set -e", "trap 'kill $(jobs -p) 2>/dev/null || true; wait' EXIT"], []
    for raw in block.code.replace(DOCS_PORT, str(port)).splitlines():
        code = raw.split(" #", 1)[0].rstrip() if not raw.lstrip().startswith("#") else ""
        if not code:
            continue
        steps = [s.strip() for s in code.split(" && ")]
        kept = []
        for s in steps:
            if s.startswith("pip install"):
                pip.append(s)
            elif not SETUP.match(s):
                kept.append(s)
        if kept:
            lines.append(" && ".join(kept))
            if kept[-1].endswith("&"):
                lines.append(f"sleep {SETTLE_S}")
    return "\n".join(lines) + "\n", pip


def _workdir(tmp_path: Path) -> Path:
    for name in LINKED:
        (tmp_path / name).symlink_to(ROOT / name, target_is_directory=True)
    return tmp_path


def _run(block: Block, tmp_path: Path) -> tuple[int, str]:
    """The block's exit status and output; run again (in a new folder) where a real-time run of it lost real
    time: a stalled machine is not a wrong doc, and after RETRIES it is a skip that says so. A verdict that
    failed beside a stall in the run's own figures runs again too, and its last try is judged."""
    for attempt in range(RETRIES + 1):
        where = tmp_path / f"try{attempt}"
        where.mkdir()
        rc, out = _run_once(block, where)
        stalled = _stalled_verdict(rc, out, block)
        if stalled and attempt < RETRIES:
            note_retry(f"{block.id}: {stalled}")
            continue
        if not (rc == 3 and LOST_REAL_TIME in out):
            return rc, out
        note_retry(f"{block.id}: {out[out.index(LOST_REAL_TIME):][:200]}")
    pytest.skip(f"{block.id}: the machine stalled its real-time runs {RETRIES + 1} times (exit 3, {LOST_REAL_TIME})")


def _stalled_verdict(rc: int, out: str, block: Block) -> str:
    """Why a block whose verdict failed (exit 1 where the docs expect 0) may have failed for a stall of the
    machine: its run's own table shows a sensor-to-command latency or a plant wake-up past STALL_S."""
    if rc != 1 or block.exit != 0:
        return ""
    scale = {"s": 1.0, "ms": 1e-3, "µs": 1e-6}
    worst = max((float(v) * scale[u] for v, u in STALL_FIGURES.findall(out)), default=0.0)
    return f"exit 1 with a stall in its run ({worst * 1e3:.1f} ms)" if worst >= STALL_S else ""


def _run_once(block: Block, tmp_path: Path) -> tuple[int, str]:
    text, pip = script(block, _free_port())
    unknown = [e for step in pip for e in _pip_extras(step) if e not in extras()]
    assert not unknown, f"{block.id}: pip installs extras pyproject.toml does not declare: {unknown}"
    env = dict(os.environ, PATH=f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}",
               COLUMNS="200", NO_COLOR="1", TERM="dumb", PYTHONUNBUFFERED="1")
    proc = subprocess.Popen(["bash", "-c", text], cwd=_workdir(tmp_path), env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, start_new_session=True)
    try:
        out, _ = proc.communicate(timeout=block.timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)  # the block's own session: bash and what it started
        out, _ = proc.communicate()
        pytest.fail(f"{block.id}: still running after {block.timeout:g} s:\n{out[-3000:]}")
    return proc.returncode, out


@pytest.mark.slow
@pytest.mark.parametrize("block", [b for b in ALL_BLOCKS if b.skip is None], ids=lambda b: b.id)
def test_the_command_does_what_the_docs_say(block: Block, tmp_path: Path):
    rc, out = _run(block, tmp_path)
    here = next(p for p in sorted(tmp_path.iterdir(), reverse=True))  # the attempt that counted
    assert rc == block.exit, f"{block.id}: exit {rc}, the docs expect {block.exit}:\n{out[-4000:]}"
    for fig in block.figures:
        got = fig.read(out)
        assert got is not None, f"{block.id}: nothing in the output matches {fig.regex!r}:\n{out[-4000:]}"
        assert abs(got - fig.value) <= fig.tol, (f"{block.id}: the docs say {fig.text} (± {fig.tol:g}), the "
                                                 f"command printed {got:g} ({fig.regex!r})")
    for name in block.files:
        assert (here / name).exists(), f"{block.id}: the docs name {name}, which the commands did not write"


def test_every_command_in_the_docs_is_in_a_block_the_test_runs():
    untagged = {p.relative_to(ROOT).as_posix(): lines for p in PAGES if (lines := untagged_commands(p))}
    assert not untagged, f"fenced commands not tagged `sh` (the docs test skips them): {untagged}"


def test_every_figure_a_block_checks_is_the_one_the_page_quotes():
    for page in PAGES:
        seen = prose(page)
        for b in blocks(page):
            for fig in b.figures:
                assert fig.text in seen, f"{b.id}: checks {fig.text}, which the page does not say"


def test_skipped_blocks_say_why():
    assert all(b.skip and len(b.skip) > 10 for b in ALL_BLOCKS if b.skip is not None)
    assert sum(b.skip is None for b in ALL_BLOCKS) >= 10  # the docs test runs most of them


def test_the_script_keeps_the_command_and_drops_only_the_set_up(tmp_path: Path):
    b = Block(ROOT / "README.md", 1, "python3 -m venv .venv && . .venv/bin/activate && pip install -e '.[test]' "
                                     "&& hil run x.toml\nhil bus serve --port 54701 &  # the bus\n")
    text, pip = script(b, 6000)
    assert text.splitlines()[2:] == ["hil run x.toml", "hil bus serve --port 6000 &", f"sleep {SETTLE_S}"]
    assert pip == ["pip install -e '.[test]'"] and _pip_extras(pip[0]) == ["test"]
