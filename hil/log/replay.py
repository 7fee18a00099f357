"""Replay a run log: its frames back onto a bus with their logged timing, or its inputs
into the ECU to see where the ECU's commands diverge from the logged ones.

Three pieces (STYLE 10), so each is testable alone:

- the reader: `RunLogReader.iter_frames()` yields (frame, sender) in log order; a
  truncated or corrupt log yields what can be read and names the rest in `problems`;
- the timing adapter: `replay_frames()` filters by window and sender and gives each
  frame its ABSOLUTE deadline (ns on `time.perf_counter_ns`), computed from the first
  selected frame's log time / speed. Like python-can's `MessageSync`, but the schedule
  is absolute (a late frame does not push the later ones back) and in integer ns;
- the sink: `Player` sends each frame at its deadline on a hybrid clock (sleep until
  ~0.1 ms before, then spin on `perf_counter_ns`) and records the achieved send time
  (taken when the frame is handed to `bus.send`), so the timing error is measured. A thread
  reads ahead (hil.log.prefetch), so reading the log is never on the schedule and frames due at
  one instant go out back to back.

`replay_against_ecu()` runs `python -m ecu_sim.replay_check` as a program by module
name (hil never imports ecu_sim): the re-run is bus-free and deterministic, see that
module. `--against-ecu external` (a real ECU on the bus) is not implemented.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import can

from hil import rt
from hil.can.batching import batch
from hil.errors import HilTimeout, InputError, LogError
from hil.log.prefetch import Prefetched
from hil.log.reader import RunLogReader

SENDERS = ("ecu", "plant", "bench")
#: the hybrid clock spins the last 0.1 ms before a deadline (a sleep wakes ~50-60 µs late on Linux).
#: Spinning 0.5 ms, as first, burned half a core at 1 kHz and, on a 2-core machine shared with the
#: bus server and a logger, doubled the captured p50 inter-frame error (docs/hil-and-replay.md)
SPIN_NS = 100_000
_MAX_SLEEP_S = 0.05  # sleep in slices this long at most, so a stop request is seen


def replay_frames(frames: Iterable[tuple[can.Message, str | None]], *, speed: float = 1.0,
                  start: float | None = None, stop: float | None = None,
                  senders: Iterable[str] | None = None, origin_ns: int = 0) -> Iterator[tuple[int, can.Message]]:
    """(deadline_ns, frame) of the selected frames, in log order.

    `start`/`stop`: the log-time window [start, stop] in seconds from the log's first
    frame. `senders`: keep only frames of these senders (a frame without a sender is
    dropped when a set is given). The first selected frame's deadline is `origin_ns`;
    each later one is origin_ns + (its log time − the first selected frame's) / speed,
    absolute, never accumulated from the previous one.
    """
    if not (speed > 0 and math.isfinite(speed)):
        raise InputError(f"speed {speed!r} is not a positive number", key="--speed", expected="a factor > 0")
    keep = None if senders is None else frozenset(senders)
    if keep is not None and not keep <= set(SENDERS):
        raise InputError(f"unknown sender(s) {sorted(keep - set(SENDERS))}", key="--sender",
                         expected=" or ".join(SENDERS))
    first_ns: int | None = None
    ref_ns: int | None = None
    for msg, sender in frames:
        t_ns = round(msg.timestamp * 1e9)
        if first_ns is None:
            first_ns = t_ns
        rel = (t_ns - first_ns) / 1e9
        if start is not None and rel < start:
            continue
        if stop is not None and rel > stop:
            break  # log order: nothing later is inside the window
        if keep is not None and sender not in keep:
            continue
        if ref_ns is None:
            ref_ns = t_ns
        yield origin_ns + round((t_ns - ref_ns) / speed), msg


def _percentile(sorted_values: list[int], q: float) -> float:
    if not sorted_values:
        return math.nan
    k = min(len(sorted_values) - 1, max(0, math.ceil(q * len(sorted_values)) - 1))
    return float(sorted_values[k])


@dataclass
class ReplayStats:
    frames: int = 0
    error_p50_us: float = math.nan  # achieved − scheduled send time
    error_p99_us: float = math.nan
    error_max_us: float = math.nan
    duration_s: float = 0.0
    passes: int = 0
    interrupted: bool = False
    problems: list[str] = field(default_factory=list)
    errors_ns: list[int] = field(default_factory=list, repr=False)


class Player:
    """Sends frames on `bus` at their deadlines; `play()` returns a ReplayStats.

    `loop=True` replays the source again and again (the times continue: each pass
    starts one mean frame gap after the previous pass's last frame) until `stop()` is
    called, `max_passes` is reached, or Ctrl-C; Ctrl-C returns what was sent so far.
    """

    def __init__(self, bus: can.BusABC, *, loop: bool = False, max_passes: int | None = None,
                 spin_ns: int = SPIN_NS):
        self.bus = bus
        self.loop = loop
        self.max_passes = max_passes if loop else 1
        self.spin_ns = spin_ns
        self._stop = threading.Event()

    def stop(self) -> None:
        self._stop.set()

    def _wait_until(self, deadline: int) -> bool:
        """Hybrid clock: sleep to spin_ns before the deadline, then spin. False if stopped."""
        clock = time.perf_counter_ns
        while True:
            remaining = deadline - clock()
            if remaining <= 0:
                return True
            if self._stop.is_set():
                return False
            if remaining > self.spin_ns:
                time.sleep(min(_MAX_SLEEP_S, (remaining - self.spin_ns) / 1e9))
            else:
                while clock() < deadline:
                    pass
                return True

    @staticmethod
    def _instants(items: Iterator[tuple[int, can.Message]]) -> Iterator[tuple[int, list[can.Message]]]:
        """(deadline, frames due then), in order: a lockstep log's tick is 3-5 frames at one instant."""
        nxt = next(items, None)
        while nxt is not None:
            deadline, group = nxt[0], [nxt[1]]
            nxt = next(items, None)
            while nxt is not None and nxt[0] == deadline:
                group.append(nxt[1])
                nxt = next(items, None)
            yield deadline, group

    def _one_pass(self, items: Iterator[tuple[int, can.Message]], stats: ReplayStats,
                  errors: list[int]) -> tuple[int, int | None, int | None]:
        """Send one pass's frames at their deadlines; (frames sent, first and last deadline)."""
        clock = time.perf_counter_ns
        first = last = None
        n = 0
        for deadline, group in self._instants(items):
            rt.in_slack((deadline - clock()) / 1e9)  # a young collection, if one is due and there is time
            if not self._wait_until(deadline):
                break
            achieved = clock()
            with batch(self.bus):  # frames due at one instant leave in one write where the bus can
                for msg in group:
                    self.bus.send(msg)
            errors.extend([achieved - deadline] * len(group))
            stats.frames += len(group)
            n += len(group)
            first = deadline if first is None else first
            last = deadline
        return n, first, last

    def play(self, source: Callable[[int], Iterable[tuple[int, can.Message]]]) -> ReplayStats:
        """`source(origin_ns)` yields (deadline_ns, frame) — e.g. a `replay_frames` over a reader."""
        stats = ReplayStats()
        errors: list[int] = []
        clock = time.perf_counter_ns
        t_begin = clock()
        origin = t_begin + 1_000_000  # 1 ms to get going
        try:
            while not self._stop.is_set():
                with Prefetched(source(origin)) as ahead:  # read (and decoded) by a thread, off the schedule
                    n, first, last = self._one_pass(iter(ahead), stats, errors)
                stats.passes += 1
                if not self.loop or n == 0 or (self.max_passes and stats.passes >= self.max_passes):
                    break
                gap = (last - first) // (n - 1) if n > 1 else 1_000_000
                origin = last + max(gap, 1)
        except KeyboardInterrupt:
            stats.interrupted = True
        stats.duration_s = (clock() - t_begin) / 1e9
        ordered = sorted(errors)
        stats.errors_ns = errors
        stats.error_p50_us = _percentile(ordered, 0.50) / 1e3
        stats.error_p99_us = _percentile(ordered, 0.99) / 1e3
        stats.error_max_us = float(ordered[-1]) / 1e3 if ordered else math.nan
        return stats


def replay_log(log_path: str | os.PathLike[str], bus: can.BusABC, *, speed: float = 1.0,
               start: float | None = None, stop: float | None = None, senders: Iterable[str] | None = None,
               loop: bool = False, max_passes: int | None = None, player: Player | None = None) -> ReplayStats:
    """Replay a run log's frames onto `bus`; a truncated log replays what is readable
    and its `problems` say what was not (LogError only for a file that is not MCAP at all)."""
    keep = None if senders is None else frozenset(senders)
    with RunLogReader(log_path) as reader:
        p = player or Player(bus, loop=loop, max_passes=max_passes)

        def source(origin: int) -> Iterator[tuple[int, can.Message]]:
            return replay_frames(reader.iter_frames(), speed=speed, start=start, stop=stop, senders=keep,
                                 origin_ns=origin)

        stats = p.play(source)
        stats.problems = list(dict.fromkeys(reader.problems))
        if not reader.complete and not stats.problems:
            stats.problems.append("the log is not complete (no summary): replayed up to where it ends")
    return stats


# ------------------------------------------------------------------ against the ECU

@dataclass(frozen=True)
class Divergence:
    commands: int  # logged ECU commands compared
    first_divergence_s: float | None  # first beyond the tolerance (or enable differing), s from the log's first frame
    first_difference_s: float | None  # first differing by more than one DBC step
    max_duty_diff_pct: float
    rms_duty_diff_pct: float
    enable_mismatches: int
    tolerance_pct: float
    problems: tuple[str, ...] = ()
    mode: str = "realtime"  # the log's run mode: lockstep logs are compared exactly, nothing searched
    reordered_commands: int = 0  # real-time: commands that answered fewer inputs than were logged before them
    late_inputs: int = 0  # real-time: inputs answered by a later command than the log order says
    overrides: tuple[str, ...] = ()  # the --set items the re-run applied (the run's own, then the given ones)

    @property
    def diverged(self) -> bool:
        return self.first_divergence_s is not None or self.max_duty_diff_pct > self.tolerance_pct


def replay_against_ecu(log_path: str | os.PathLike[str], *, tolerance: float = 1.0,
                       profile: str | os.PathLike[str] | None = None, overrides: Iterable[str] = (),
                       timeout: float = 120.0) -> Divergence:
    """Re-run the virtual ECU (`python -m ecu_sim.replay_check`) on the log's inputs.

    `profile`: re-run with this profile instead of the log's own. `overrides`: "KEY=VALUE" items
    (as `hil run --set`) applied on top, e.g. "ecu.smc.h1_clamp=5" for a changed gain.
    """
    if not (tolerance >= 0 and math.isfinite(tolerance)):
        raise InputError(f"tolerance {tolerance!r} is not a number >= 0", key="--tolerance")
    path = Path(log_path)
    if not path.is_file():
        raise LogError("no such file", file=str(path))
    argv = [sys.executable, "-m", "ecu_sim.replay_check", str(path), "--tolerance", repr(float(tolerance))]
    if profile is not None:
        argv += ["--profile", str(profile)]
    for item in overrides:
        argv += ["--set", item]
    try:
        done = subprocess.run(argv, check=False, capture_output=True, text=True, timeout=timeout, stdin=subprocess.DEVNULL,
                              env=dict(os.environ, PYTHONUNBUFFERED="1"))
    except subprocess.TimeoutExpired as exc:
        raise HilTimeout(f"python -m ecu_sim.replay_check did not finish within {timeout:g} s") from exc
    lines = [ln for ln in done.stdout.splitlines() if ln.startswith("{")]
    if done.returncode not in (0, 1) or not lines:
        message = (done.stderr.strip().splitlines() or [f"exit {done.returncode}, no result"])[-1]
        message = message.removeprefix("replay_check: error: ")
        if done.returncode == 2:
            raise InputError(message)
        raise LogError(f"the ECU re-run failed: {message}", file=str(path))
    r = json.loads(lines[-1])
    return Divergence(commands=int(r["commands"]), first_divergence_s=r["first_divergence_s"],
                      first_difference_s=r["first_difference_s"], max_duty_diff_pct=float(r["max_duty_diff_pct"]),
                      rms_duty_diff_pct=float(r["rms_duty_diff_pct"]), enable_mismatches=int(r["enable_mismatches"]),
                      tolerance_pct=float(r["tolerance_pct"]), problems=tuple(r.get("problems", ())),
                      mode=str(r.get("mode", "realtime")), reordered_commands=int(r.get("reordered_commands", 0)),
                      late_inputs=int(r.get("late_inputs", 0)), overrides=tuple(r.get("overrides", ())))


__all__ = ["SENDERS", "Divergence", "Player", "ReplayStats", "replay_against_ecu", "replay_frames", "replay_log"]
