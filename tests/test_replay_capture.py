"""`hil replay` of a logged run onto a bus, captured by python-can's own `can.logger` in another
process, reproduces the frame sequence and its timing; side by side with `can.player` playing the
same log exported by `hil export` to ASC and to BLF, captured the same way.

The log is a lockstep run: its timestamps are tick times (the wall time of tick 0 + k x 1 ms,
every frame of a tick at the tick's time), a clean 1 ms grid with bursts of 3-5 frames at one
instant: a demanding reference. The timing figure is the inter-frame error: each interval between
consecutive frames in the capture (stamped by the embedded bus when it received the frame) minus
the same interval in the log, p50/p99/max of its magnitude. It holds the player's scheduling, its
sends through python-can-remote, and the bus server's relaying; the capture's own clock is the
server's, so nothing of the logger's scheduling is in it.

Bounds: on this shared 2-core machine (bus server, logger and player in three processes, other
test runs beside them) hil replay measured p50 ~20 µs and p99 ~1-4 ms, can.player about the same
(docs/hil-and-replay.md "Replay timing"). The test asserts the sequence exactly, hil replay's p99
within 20 ms and p50 within 0.5 ms, and that it is not worse than can.player's p50 by more than
0.2 ms; the p99s are only printed side by side, because one stall of the machine decides a p99 of
~5000 intervals and the two players do not run at the same moment.
"""

from __future__ import annotations

import os
import select
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import can
import numpy as np
import pytest
from hilrun import hil

from hil.can.bus import open_bus
from hil.can.embedded import start_embedded_bus_process
from hil.log.reader import RunLogReader
from hil.log.replay import Player, replay_frames

ROOT = Path(__file__).resolve().parents[1]
PROFILE = ROOT / "bench_profiles" / "iepb_smc_492.toml"
P99_BOUND_US = 20_000.0
P50_BOUND_US = 500.0
P50_MARGIN_US = 200.0  # hil replay's p50 may exceed can.player's by this much at most
MARK_ID = 0x1FFFFFFF  # a frame after the play's (the bench's DBC has no 29-bit IDs), left out of the capture
MARK_ASC = "1FFFFFFFx"  # as the ASC writer writes its ID


@pytest.fixture(scope="module")
def lockstep_log(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("capture")
    log = out / "smc492.mcap"
    res = hil("run", str(PROFILE), "--lockstep", "--log", str(log), "--no-live", cwd=out, timeout=120)
    assert res.returncode == 0, res.stdout + res.stderr
    return log


def _wait_for_line(proc: subprocess.Popen, text: str, timeout: float) -> str:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise AssertionError(f"exited with {proc.returncode} before printing {text!r}: {proc.stderr.read()}")
        ready, _, _ = select.select([proc.stdout], [], [], 0.1)
        if ready:
            line = proc.stdout.readline()
            if text in line:
                return line
    raise AssertionError(f"no {text!r} within {timeout:g} s")


def _wait_until_logged(bus: can.BusABC, frames: int, capture: Path, timeout: float) -> None:
    """Return once the logger has read every one of `frames` frames on the bus.

    This bus (opened before the play) seeing them all means the server has relayed them; it
    relays in one order to every client, so a MARK frame sent after them reaches the logger after
    them, and one MARK in the capture file (the writer flushes a few kB at a time) means the
    logger read them all."""
    deadline = time.monotonic() + timeout
    seen = 0
    while seen < frames:
        assert time.monotonic() < deadline, f"the bus relayed {seen} of {frames} frames within {timeout:g} s"
        seen += bus.recv(timeout=0.5) is not None
    while MARK_ASC not in capture.read_text():
        assert time.monotonic() < deadline, f"no marker frame in {capture} within {timeout:g} s"
        for _ in range(20):
            bus.send(can.Message(arbitration_id=MARK_ID, is_extended_id=True, data=b"MARK"))
        time.sleep(0.01)  # polling the file: the writer flushes when its buffer fills


def _captured(capture: Path, play: list[str], cwd: Path,
              frames: int) -> tuple[list[can.Message], subprocess.CompletedProcess]:
    """Start an embedded bus and `python -m can.logger` on it, run `play` (with URL for the bus's
    URL), stop the logger with SIGINT once it has read the play's `frames` frames (it flushes) and
    read its capture with python-can's reader, marker frames left out."""
    with start_embedded_bus_process() as server:
        logger = subprocess.Popen([sys.executable, "-m", "can.logger", "-i", "remote", "-c", server.url,
                                   "-f", str(capture)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                  stdin=subprocess.DEVNULL, env=dict(os.environ, PYTHONUNBUFFERED="1"))
        try:
            _wait_for_line(logger, "Connected to", 30)
            argv = [a.replace("URL", server.url) for a in play]
            with open_bus(server.spec) as bus:
                res = subprocess.run(argv, capture_output=True, text=True, timeout=120, cwd=cwd,
                                     stdin=subprocess.DEVNULL)
                if res.returncode == 0:
                    _wait_until_logged(bus, frames, capture, 30)
            logger.send_signal(signal.SIGINT)
            logger.communicate(timeout=20)
        finally:
            if logger.poll() is None:
                logger.kill()
                logger.communicate()
    assert logger.returncode == 0, logger.returncode
    with can.LogReader(str(capture)) as reader:
        return [m for m in reader if not (m.is_extended_id and m.arbitration_id == MARK_ID)], res


def _key(m: can.Message) -> tuple:
    return m.arbitration_id, m.is_extended_id, bytes(m.data)


def _interval_errors_us(log_ts: np.ndarray, cap_ts: np.ndarray) -> dict[str, float]:
    e = np.abs(np.diff(cap_ts) - np.diff(log_ts)) * 1e6
    return {"p50": float(np.percentile(e, 50)), "p99": float(np.percentile(e, 99)), "max": float(e.max())}


@pytest.mark.slow
def test_hil_replay_and_can_player_captured_by_can_logger(lockstep_log, tmp_path):
    with RunLogReader(lockstep_log) as r:
        logged = [m for m, _ in r.iter_frames()]
    log_ts = np.array([m.timestamp for m in logged])
    assert len(logged) > 5000 and 1.5 < log_ts[-1] - log_ts[0] < 1.7

    ours, res = _captured(tmp_path / "hil.asc", [sys.executable, "-m", "hil.cli.main", "replay", str(lockstep_log),
                                                 "--bus", "remote:URL"], tmp_path, len(logged))
    assert res.returncode == 0, res.stdout + res.stderr
    assert "timing error p99" in res.stdout
    own = " ".join(" ".join(line.split()) for line in res.stdout.splitlines() if "timing error" in line)
    assert [_key(m) for m in ours] == [_key(m) for m in logged]  # every frame, in order, nothing else
    figures = {"hil replay": _interval_errors_us(log_ts, np.array([m.timestamp for m in ours]))}

    for fmt in ("asc", "blf"):
        exported = tmp_path / f"export.{fmt}"
        done = hil("export", str(lockstep_log), "--format", fmt, "-o", str(exported), cwd=tmp_path, timeout=60)
        assert done.returncode == 0, done.stdout + done.stderr
        theirs, res = _captured(tmp_path / f"player-{fmt}.asc", [sys.executable, "-m", "can.player", "-i", "remote",
                                                                 "-c", "URL", str(exported)], tmp_path, len(logged))
        assert res.returncode == 0, res.stdout + res.stderr
        assert [_key(m) for m in theirs] == [_key(m) for m in logged]
        figures[f"can.player ({fmt.upper()})"] = _interval_errors_us(log_ts, np.array([m.timestamp for m in theirs]))

    print(f"\ninter-frame timing error of {len(logged) - 1} intervals, captured by can.logger (µs):")
    print(f"{'':22} {'p50':>9} {'p99':>9} {'max':>9}")
    for name, f in figures.items():
        print(f"{name:22} {f['p50']:9.1f} {f['p99']:9.1f} {f['max']:9.1f}")
    print("hil replay's own figures (send time vs schedule):", own)
    ours_f = figures["hil replay"]
    assert ours_f["p50"] <= P50_BOUND_US and ours_f["p99"] <= P99_BOUND_US, figures
    best_player_p50 = min(f["p50"] for name, f in figures.items() if name != "hil replay")
    assert ours_f["p50"] <= best_player_p50 + P50_MARGIN_US, figures


def test_frames_due_at_one_instant_go_out_back_to_back_however_slow_reading_is():
    """The player reads ahead while it has time: reading a frame (here 1 ms each) is never done
    between the sends of a burst (4 frames at one instant, every 50 ms)."""
    frames = [(can.Message(arbitration_id=0x100 + k, data=[n, k], timestamp=1000.0 + 0.05 * n), "plant")
              for n in range(5) for k in range(4)]
    events: list[tuple[str, int, int]] = []

    def slow(origin: int):
        for deadline, msg in replay_frames(frames, origin_ns=origin):
            time.sleep(0.001)
            events.append(("read", msg.data[0], msg.data[1]))
            yield deadline, msg

    ch = f"burst-{uuid.uuid4()}"
    with can.Bus(interface="virtual", channel=ch) as tx, can.Bus(interface="virtual", channel=ch) as rx:
        send = tx.send
        tx.send = lambda msg, timeout=None: (events.append(("send", msg.data[0], msg.data[1])), send(msg, timeout))
        stats = Player(tx).play(slow)
        got = []
        while (m := rx.recv(0.2)) is not None:
            got.append(m)
    assert stats.frames == len(got) == 20
    assert [(m.arbitration_id, bytes(m.data)) for m in got] == [(m.arbitration_id, bytes(m.data)) for m, _ in frames]
    for n in range(1, 5):  # the first burst is read as it comes; each later one ahead of its instant
        first, last = events.index(("send", n, 0)), events.index(("send", n, 3))
        assert [e for e in events[first:last] if e[0] == "read"] == [], events[first:last]
