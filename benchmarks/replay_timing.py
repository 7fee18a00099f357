"""Replay timing: `hil replay` against python-can's `can.player` on the same log.

The log is a lockstep run (its frames lie on an exact 1 ms grid, a clean reference),
exported to ASC for `can.player`. Each player puts it onto an embedded bus; python-can's
own `can.logger`, in another process, captures what arrives. The figure is the error of
each inter-frame interval, captured minus logged, p50/p99/max, over the same frames.
"""

from __future__ import annotations

import math
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from benchmarks.core import Result

NAME = "replay"
TITLE = "replay timing: hil replay vs can.player, captured by can.logger in another process"

ROOT = Path(__file__).resolve().parent.parent
PROFILE = ROOT / "bench_profiles" / "iepb_smc_492.toml"
#: interleaved rounds of the two players (issue 15: hil replay's p99 at or below can.player's in each)
ROUNDS = 5


def _hil(*args: str, timeout: float = 300) -> subprocess.CompletedProcess[str]:
    res = subprocess.run([sys.executable, "-m", "hil.cli.main", *args], capture_output=True, text=True,
                         timeout=timeout)
    if res.returncode not in (0, 1):
        raise RuntimeError(f"hil {' '.join(args[:2])} exited {res.returncode}: {res.stderr[-600:]}")
    return res


def _capture(url: str, out: Path, play: list[str], timeout: float) -> None:
    """Start can.logger on the bus, run the player, stop the logger (SIGINT: it flushes)."""
    logger = subprocess.Popen([sys.executable, "-m", "can.logger", "-i", "remote", "-c", url, "-f", str(out)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        time.sleep(2.5)  # its start-up (imports, connecting): nothing is sent before it listens
        if logger.poll() is not None:
            raise RuntimeError(f"can.logger exited at start: {logger.stderr.read()[-600:]}")
        res = subprocess.run(play, capture_output=True, text=True, timeout=timeout)
        if res.returncode != 0:
            raise RuntimeError(f"{' '.join(play[:4])} exited {res.returncode}: {res.stderr[-600:]}")
        time.sleep(0.5)
    finally:
        if logger.poll() is None:
            logger.send_signal(signal.SIGINT)
            try:
                logger.wait(10)
            except subprocess.TimeoutExpired:
                logger.kill()
                logger.wait()


def _frames_of_log(path: Path) -> list[tuple[float, int, bytes]]:
    from hil.log.reader import RunLogReader

    with RunLogReader(path) as r:
        return [(m.timestamp, m.arbitration_id, bytes(m.data)) for m, _s in r.iter_frames()]


def _frames_of_capture(path: Path) -> list[tuple[float, int, bytes]]:
    import can

    with can.LogReader(str(path)) as reader:
        return [(m.timestamp, m.arbitration_id, bytes(m.data)) for m in reader]


def interval_errors(logged: list[tuple[float, int, bytes]], captured: list[tuple[float, int, bytes]]) -> np.ndarray:
    """|captured interval - logged interval| over the frames both hold, matched in order by (id, data)."""
    want = [(i, d) for _t, i, d in logged]
    got = [(i, d) for _t, i, d in captured]
    if got != want[:len(got)] or len(got) < len(want):
        # match the captured sequence to the logged one; what was not captured breaks an interval
        j = 0
        pairs = []
        for t, i, d in captured:
            while j < len(logged) and (logged[j][1], logged[j][2]) != (i, d):
                j += 1
            if j < len(logged):
                pairs.append((logged[j][0], t, j))
                j += 1
        errs = [abs((b[1] - a[1]) - (b[0] - a[0])) for a, b in zip(pairs, pairs[1:]) if b[2] == a[2] + 1]
        return np.asarray(errs)
    lt = np.asarray([t for t, _i, _d in logged])
    ct = np.asarray([t for t, _i, _d in captured])
    return np.abs(np.diff(ct) - np.diff(lt))


def run(size: str) -> Result:
    from hil.can.embedded import start_embedded_bus_process

    r = Result(NAME, TITLE, size)
    duration = 0.3 if size == "smoke" else 5.0
    with tempfile.TemporaryDirectory() as tmp:
        tmp_path = Path(tmp)
        log = tmp_path / "run.mcap"
        _hil("run", str(PROFILE), "--lockstep", "--no-live", "--set", f"duration={duration}", "--log", str(log))
        asc = tmp_path / "run.asc"
        _hil("export", str(log), "--format", "asc", "-o", str(asc))
        logged = _frames_of_log(log)
        r.add("frames", len(logged), "", f"{duration:g} s of an iepb_smc_492 lockstep run")
        players = {
            "hil_replay": lambda url: [sys.executable, "-m", "hil.cli.main", "replay", str(log), "--bus",
                                       f"remote:{url}"],
            "can_player": lambda url: [sys.executable, "-m", "can.player", "-i", "remote", "-c", url, str(asc)],
            # side by side, not judged: hil replay at normal scheduling, as can.player runs
            "hil_replay_rt_off": lambda url: [sys.executable, "-m", "hil.cli.main", "replay", str(log), "--bus",
                                              f"remote:{url}", "--rt", "off"],
        }
        rounds = 1 if size == "smoke" else ROUNDS
        errs: dict[str, list[np.ndarray]] = {tag: [] for tag in players}
        captured: dict[str, int] = {}
        with start_embedded_bus_process() as bus:
            url = bus.spec.channel
            for k in range(rounds):
                # interleaved, the order swapped every round (hil, player | player, hil | ...): both see the
                # same machine; the figure is every round's pair, not an average or a best round
                order = list(players) if k % 2 == 0 else list(players)[::-1]
                if size == "smoke":
                    order = order[:2]
                p99 = {}
                for tag in order:
                    cap = tmp_path / f"{tag}_{k}.log"
                    _capture(url, cap, players[tag](url), timeout=duration * 5 + 60)
                    got = _frames_of_capture(cap)
                    captured[tag] = min(captured.get(tag, len(got)), len(got))  # every round must capture all
                    e = interval_errors(logged, got)
                    errs[tag].append(e)
                    p99[tag] = float(np.percentile(e, 99)) if e.size else math.inf
                    r.add(f"round{k + 1}_{tag}_err_p99", p99[tag], "s")
                r.add(f"round{k + 1}_p99_hil_over_player", p99["hil_replay"] / p99["can_player"]
                      if p99["can_player"] > 0 else math.nan, "x")
        wins = sum(1 for k in range(rounds)
                   if r.figure(f"round{k + 1}_p99_hil_over_player").value <= 1.0)
        for tag in players:
            if not errs[tag]:
                continue
            e = np.concatenate(errs[tag])
            r.add(f"{tag}_captured", captured[tag], "", f"of {len(logged)} frames, fewest of the rounds")
            for q in (50, 99):
                r.add(f"{tag}_err_p{q}", float(np.percentile(e, q)) if e.size else math.nan, "s",
                      f"all {rounds} rounds")
            r.add(f"{tag}_err_max", float(e.max()) if e.size else math.nan, "s", f"all {rounds} rounds")
        a, b = r.figure("hil_replay_err_p99").value, r.figure("can_player_err_p99").value
        r.add("p99_hil_over_player", a / b if b > 0 else math.nan, "x", "all rounds; < 1: hil replay keeps time better")
        r.add("rounds_hil_at_or_below_player", wins, "", f"of {rounds} interleaved rounds, hil replay's p99 <= "
              "can.player's")
        r.target("hil_replay_captured", ">=", len(logged))
        r.target("rounds_hil_at_or_below_player", ">=", rounds)
    r.notes.append("both send on an absolute schedule (start + logged offset); hil replay sleeps to 0.1 ms "
                   "before each deadline and spins the rest, sends the frames due at one instant in one write, reads "
                   "the log in a thread of its own (hil.log.prefetch) and, at its default --rt auto, runs at "
                   "SCHED_FIFO where permitted; hil_replay_rt_off is the same at normal scheduling, as can.player "
                   "runs (not judged). can.player (MessageSync) only sleeps, and not at all for less than 0.1 ms, so "
                   "its sends land by the sleep's granularity")
    return r
