"""Replay: the deadline iterator, a real replay onto a bus captured by a listener, a truncated
log, the CLI's errors, and the ECU re-run against a real run's log."""

from __future__ import annotations

import math
import threading
import time
import uuid
from pathlib import Path

import can
import pytest
from hilrun import hil

from hil.can.bus import open_bus
from hil.can.codec import FrameCodec, load_dbc
from hil.can.embedded import EmbeddedBusServer
from hil.cli.main import main
from hil.errors import InputError
from hil.log.reader import RunLogReader
from hil.log.replay import Player, replay_against_ecu, replay_frames, replay_log
from hil.log.writer import RunLogWriter

T0 = 1_800_000_000.0
N = 120  # periods of 1 ms: a 0.12 s replay

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def run_log(tmp_path):
    """A small real run log: sensors+force (plant), command (ecu) every 1 ms, a request (bench) every 10 ms."""
    codec = FrameCodec.from_file()
    path = tmp_path / "run.mcap"
    frames = []
    with RunLogWriter(path, load_dbc(), flush_interval_s=0.01) as w:  # chunks of 10 ms: a cut keeps some
        for k in range(N):
            t = T0 + k * 1e-3
            items = [("sensors", {"angle": k * 0.5, "current": 2.0}, "plant", t),
                     ("force", {"force": 10.0 * k}, "plant", t + 1e-5),
                     ("command", {"duty": 50.0, "enable": 1}, "ecu", t + 2e-4)]
            if k % 10 == 0:
                items.append(("request", {"mode": 1, "target": 300.0}, "bench", t + 5e-4))
            for role, vals, sender, ts in items:
                msg = codec[role].encode(vals, k % 15, timestamp=ts)
                frames.append((msg, sender))
                w.write_frame(msg, sender)
    frames.sort(key=lambda f: f[0].timestamp)
    return path, frames


def key(m: can.Message):
    return m.arbitration_id, bytes(m.data), m.is_extended_id


# ------------------------------------------------------------------ the deadline iterator

def test_deadlines_are_absolute_and_scale_with_speed(run_log):
    _, frames = run_log
    d1 = list(replay_frames(frames))
    d2 = list(replay_frames(frames, speed=2.0, origin_ns=1000))
    assert [m for _, m in d1] == [m for m, _ in frames]
    assert d1[0][0] == 0 and d2[0][0] == 1000
    for (a, m), (b, _) in zip(d1, d2, strict=True):
        assert a == pytest.approx((m.timestamp - T0) * 1e9, abs=500)  # float s at 1.8e9: ~240 ns steps
        assert abs((b - 1000) - a / 2) <= 1
    assert d1[-1][0] == pytest.approx(0.119_2e9, abs=500)


def test_window_and_sender_filters(run_log):
    _, frames = run_log
    win = list(replay_frames(frames, start=0.050, stop=0.0795))
    expect = [m for m, _ in frames if 0.050 - 1e-9 <= m.timestamp - T0 <= 0.0795 + 1e-9]
    assert [key(m) for _, m in win] == [key(m) for m in expect] and len(win) > 60
    assert win[0][0] == 0  # the schedule starts at the first selected frame, no wait for the window
    bench = list(replay_frames(frames, senders={"bench"}))
    assert len(bench) == N // 10
    assert bench[1][0] == pytest.approx(10e6, abs=500)
    inputs = list(replay_frames(frames, senders=["plant", "bench"]))
    assert len(inputs) == 2 * N + N // 10
    with pytest.raises(InputError):
        list(replay_frames(frames, senders={"nobody"}))
    with pytest.raises(InputError):
        list(replay_frames(frames, speed=0))


# ------------------------------------------------------------------ onto a bus

class Listener:
    def __init__(self, bus: can.BusABC):
        self.bus, self.got, self._stop = bus, [], threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self):
        while not self._stop.is_set():
            m = self.bus.recv(0.05)
            if m is not None:
                self.got.append(m)

    def wait_for(self, n: int, timeout: float = 5.0) -> list[can.Message]:
        end = time.monotonic() + timeout
        while len(self.got) < n and time.monotonic() < end:
            time.sleep(0.01)
        time.sleep(0.05)  # and nothing more arrives
        self._stop.set()
        self.thread.join()
        return self.got


def test_replay_onto_the_embedded_bus_is_captured_frame_for_frame(run_log):
    path, frames = run_log
    with EmbeddedBusServer() as server, open_bus(server.spec) as tx, open_bus(server.spec) as rx:
        listener = Listener(rx)
        stats = replay_log(path, tx, senders={"plant", "bench"})
        got = listener.wait_for(stats.frames)
    expect = [m for m, s in frames if s in ("plant", "bench")]
    assert stats.frames == len(expect) and stats.passes == 1 and not stats.interrupted
    assert [key(m) for m in got] == [key(m) for m in expect]
    assert stats.problems == []
    for v in (stats.error_p50_us, stats.error_p99_us, stats.error_max_us):
        assert math.isfinite(v) and v >= 0
    assert stats.error_p50_us <= stats.error_p99_us <= stats.error_max_us
    assert stats.error_p99_us < 20_000  # generous: a shared, noisy machine
    # the schedule held: 0.12 s of log took about that long (not sleep-after-send drift)
    assert 0.11 < stats.duration_s < 1.0
    # the receiver saw the frames spread over the log's span, not in one burst
    assert got[-1].timestamp - got[0].timestamp > 0.08


def test_speed_and_loop_on_a_virtual_bus(run_log):
    path, frames = run_log
    ch = f"replay-{uuid.uuid4()}"
    with can.Bus(interface="virtual", channel=ch) as tx, can.Bus(interface="virtual", channel=ch) as rx:
        stats = replay_log(path, tx, speed=4.0, loop=True, max_passes=3)
        got = []
        while (m := rx.recv(0.2)) is not None:
            got.append(m)
    assert stats.passes == 3 and stats.frames == 3 * len(frames)
    assert [key(m) for m in got] == [key(m) for m, _ in frames] * 3
    # 3 passes of 0.12 s at speed 4: ~0.09 s; times continue from pass to pass
    assert 0.085 < stats.duration_s < 1.0
    assert all(e > -1000 for e in stats.errors_ns)  # never early beyond 1 µs


def test_player_stop_returns_what_was_sent(run_log):
    _, frames = run_log
    ch = f"replay-{uuid.uuid4()}"
    with can.Bus(interface="virtual", channel=ch) as tx:
        player = Player(tx, loop=True)
        threading.Timer(0.15, player.stop).start()
        stats = player.play(lambda origin: replay_frames(frames, origin_ns=origin))
    assert stats.passes >= 1 and 0 < stats.frames
    assert 0.1 < stats.duration_s < 2.0


def test_truncated_log_replays_its_readable_frames(run_log, tmp_path):
    path, frames = run_log
    cut = tmp_path / "cut.mcap"
    data = path.read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    with RunLogReader(cut) as r:
        readable = [m for m, _ in r.iter_frames()]
    assert 0 < len(readable) < len(frames)
    ch = f"replay-{uuid.uuid4()}"
    with can.Bus(interface="virtual", channel=ch) as tx, can.Bus(interface="virtual", channel=ch) as rx:
        stats = replay_log(cut, tx)
        got = []
        while (m := rx.recv(0.2)) is not None:
            got.append(m)
    assert stats.frames == len(readable) == len(got)
    assert [key(m) for m in got] == [key(m) for m, _ in frames[: len(got)]]
    assert stats.problems and any("trunc" in p or "complete" in p or "incomplete" in p for p in stats.problems)


# ------------------------------------------------------------------ the CLI

def test_cli_errors_are_exit_2(tmp_path, run_log, capsys):
    path, _ = run_log
    assert main(["replay", str(tmp_path / "missing.mcap"), "--bus", "virtual:x"]) == 2
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap log")
    assert main(["replay", str(bad), "--bus", "virtual:x"]) == 2
    assert "not an MCAP file" in capsys.readouterr().err
    assert main(["replay", str(path), "--bus", "virtual:x", "--from", "0.1", "--to", "0.05"]) == 2
    # a log without a profile cannot be re-run
    assert main(["replay", str(path), "--against-ecu", "internal"]) == 2
    assert "profile" in capsys.readouterr().err


def test_cli_replays_and_prints_the_timing_table(run_log, capsys):
    path, _ = run_log
    assert main(["replay", str(path), "--bus", f"virtual:{uuid.uuid4()}", "--sender", "ecu", "--speed", "2"]) == 0
    out = capsys.readouterr().out
    assert f"{N}" in out and "timing error p99" in out and "µs" in out


def test_cli_replays_at_the_scheduling_asked_for_says_which_and_gives_it_back(run_log, capsys):
    import gc
    import os

    from hil import rt

    path, _ = run_log
    assert main(["replay", str(path), "--bus", f"virtual:{uuid.uuid4()}", "--rt", "off"]) == 0
    row = next(line for line in capsys.readouterr().out.splitlines() if "scheduling" in line)
    assert "SCHED_OTHER" in row and "FIFO" not in row
    plan = rt.plan("auto", lockstep=False)
    if not (hasattr(os, "sched_getscheduler") and rt.ceiling() > 0):
        pytest.skip("SCHED_FIFO is not permitted here: --rt auto falls back (tests/test_realtime_sched.py)")
    before = os.sched_getscheduler(0), os.sched_getparam(0).sched_priority
    assert main(["replay", str(path), "--bus", f"virtual:{uuid.uuid4()}"]) == 0  # --rt auto, the default
    row = next(line for line in capsys.readouterr().out.splitlines() if "scheduling" in line)
    assert f"SCHED_FIFO {plan['plant']}" in row and "mlockall" in row
    assert (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority) == before and gc.isenabled()


# ------------------------------------------------------------------ against the ECU

@pytest.mark.slow
def test_against_ecu_on_a_real_run(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    done = hil("run", str(ROOT / "bench_profiles" / "iepb_smc_300.toml"), "--out", str(out), "--no-live",
               cwd=ROOT, timeout=120, logs=out)
    assert done.returncode in (0, 1), done.stdout[-1500:] + done.stderr[-1500:]
    (log,) = out.glob("*.mcap")

    same = replay_against_ecu(log)
    # one ECU iteration per logged command, with the mailboxes a real-time log allows searched:
    # the same ECU reproduces its commands (docs/hil-and-replay.md)
    assert same.commands > 1000
    assert not same.diverged, (same.first_divergence_s, same.max_duty_diff_pct, same.rms_duty_diff_pct)
    assert same.first_divergence_s is None and same.max_duty_diff_pct <= 1.0

    # the same log re-run with other SMC gains: detected
    with RunLogReader(log) as r:
        text = next(d for _, m, d in r.attachments if m == "application/toml").decode()
    assert 'controller = "smc"\n' in text
    other = tmp_path / "other_gains.toml"
    other.write_text(text.replace('controller = "smc"\n', 'controller = "smc"\n\n[ecu.smc]\nh1_clamp = 5.0\n'
                                  'h1_gap = 5.0\n', 1))
    changed = replay_against_ecu(log, profile=other)
    assert changed.diverged and changed.first_divergence_s is not None
    assert 0.1 < changed.first_divergence_s < 1.6  # after the apply request at 0.1 s
    assert changed.max_duty_diff_pct > 5.0 and changed.rms_duty_diff_pct > max(1.0, 2 * same.rms_duty_diff_pct)
    assert main(["replay", str(log), "--against-ecu", "internal", "--profile", str(other)]) == 1
    assert main(["replay", str(log), "--against-ecu", "internal"]) == (1 if same.diverged else 0)
