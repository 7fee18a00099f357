"""The socketcan path on a real vcan0 (issue 5, item 5), run inside the qemu guest.

1. default-bus detection picks socketcan:vcan0;
2. a lockstep `hil run --engine processes` of iepb_smc_492 on it (no bus named: the default; the
   turns engine, lockstep's default, would keep the parties off the bus) completes, and its
   log holds every frame the run sent; a short real-time run's log holds the frames with the
   kernel's timestamps (a lockstep log stamps each frame with its tick's time instead);
3. `hil replay` of the lockstep log onto vcan0, captured by python-can's own `can.logger` in
   another process, gives back the logged frame sequence (ids + data), kernel-stamped;
4. with vcan0 deleted, `hil run --bus socketcan:vcan0` gives the clear error (exit 2, the two
   `ip link` commands); with vcan0 down opening it is the clear error (`ip link set up vcan0`);
   vcan0 is brought back up after each.

Python starts slowly in the guest (imports over 9p under TCG, 10-40 s a process), so `hil` runs
through the CLI's own `main()` in this process (same parsing, run, messages and exit codes as
the `hil` command; the bench still starts the plant and the ECU as processes), the bench's wait
for its children is raised (see `patient_children`), one shortened lockstep run is shared by
2 and 3, and real-time timing is measured (printed as figures) but not judged.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import can
import pytest
from vcan_helpers import REPO, ip_link, vcan0_up

from hil.can.bus import BusSpec, default_bus_spec, open_bus, vcan_exists
from hil.errors import BusError
from hil.log.reader import RunLogReader
from hil.sections import DiagSection

PROFILE = REPO / "bench_profiles" / "iepb_smc_492.toml"
LOCKSTEP_S = 1.0  # s simulated: the profile's verdicts all judge by then (it holds 492 rad from ~0.7 s)
REALTIME_S = 0.3  # s of the real-time run: its log, not its timing, is what is judged
READY_TIMEOUT = float(os.environ.get("HIL_VCAN_READY_TIMEOUT", "150"))  # s for a child's start-up under TCG


@dataclasses.dataclass
class HilResult:
    returncode: int
    stdout: str
    stderr: str
    wall_s: float


@contextlib.contextmanager
def patient_children():
    """The bench waits READY_TIMEOUT s (not its fixed 20 s) for the plant's and the ECU's HIL-READY.

    Under TCG a child's imports alone take 10-40 s, and `hil run` has no option for this wait
    (hil.bench.runner.RunOptions.ready_timeout); nothing else of the run is changed.
    """
    from hil.bench import runner

    original = runner.BenchRun.__init__

    def __init__(self, profile, opts):
        original(self, profile, dataclasses.replace(opts, ready_timeout=max(opts.ready_timeout, READY_TIMEOUT)))

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(runner.BenchRun, "__init__", __init__)
        yield


def hil(*args: str) -> HilResult:
    """`hil ARGS` through hil.cli.main.main in this process; its stdout and stderr as text."""
    from hil.cli.main import main

    out, err = io.StringIO(), io.StringIO()
    t0 = time.time()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err), patient_children():
        rc = main(list(args))
    res = HilResult(rc, out.getvalue(), err.getvalue(), time.time() - t0)
    print(f"$ hil {' '.join(args)}  -> exit {rc} in {res.wall_s:.1f} s", res.stdout[-3000:], res.stderr[-3000:],
          sep="\n")
    return res


def why(res: HilResult) -> str:
    """The one-line reason a run gave for its exit 3 ('bench error: ...' or the CLI's error line)."""
    m = re.search(r"bench error: (.*?)(?:\nlog:|\Z)", res.stdout, re.S)
    if m:
        return " ".join(m.group(1).split())
    lines = res.stderr.strip().splitlines()
    return lines[-1] if lines else "(no message)"


def frame_key(m: can.Message) -> tuple[int, bool, bytes]:
    return m.arbitration_id, m.is_extended_id, bytes(m.data)


def percentile(values: list[float], q: float) -> float:
    s = sorted(values)
    return s[min(len(s) - 1, round(q * (len(s) - 1)))]


def reports(log: Path) -> dict[str, dict]:
    """The children's own reports (process_stop events), by process name."""
    with RunLogReader(log) as r:
        return {e["process"]: e.get("report") or {} for _, e in r.iter_json("/bench/events")
                if e.get("kind") == "process_stop"}


# ------------------------------------------------------------------ 1. default bus

def test_default_bus_is_socketcan_vcan0():
    assert vcan_exists("vcan0")
    spec = default_bus_spec()
    assert spec == BusSpec("socketcan", "vcan0")
    assert str(spec) == "socketcan:vcan0"
    # and it is a working bus: one frame from one socket to another, with a kernel timestamp
    with open_bus(spec) as tx, open_bus(spec) as rx:
        before = time.time()
        tx.send(can.Message(arbitration_id=0x7AB, data=b"vcan", is_extended_id=False))
        got = rx.recv(timeout=10)
    assert got is not None and got.arbitration_id == 0x7AB and bytes(got.data) == b"vcan"
    assert before - 1 < got.timestamp < time.time() + 1


# ------------------------------------------------------------------ 2. runs on vcan0

@pytest.fixture(scope="module")
def lockstep_run(tmp_path_factory, figures):
    """`hil run iepb_smc_492 --lockstep --engine processes` with no bus named: the default, socketcan:vcan0."""
    vcan0_up()
    log = tmp_path_factory.mktemp("lockstep") / "iepb_smc_492.mcap"
    t0 = time.time()
    res = hil("run", str(PROFILE), "--lockstep", "--engine", "processes", "--no-live", "--set",
              f"duration={LOCKSTEP_S}", "--log", str(log))
    figures.add("hil run --lockstep wall time (children's start-up included)", round(res.wall_s, 1), "s")
    return res, log, t0, time.time()


def test_lockstep_run_on_vcan0_completes(lockstep_run, figures):
    res, log, _, _ = lockstep_run
    assert res.returncode in (0, 1), f"exit {res.returncode}:\n{res.stdout[-2000:]}\n{res.stderr[-2000:]}"
    verdict = re.search(r"iepb_smc_492: (\w+)", res.stdout)
    figures.add("hil run --lockstep outcome", f"{verdict.group(1) if verdict else '?'} (exit {res.returncode})")
    with RunLogReader(log) as r:
        run = next(v for _, v in r.iter_json("/bench/verdict"))["run"]
    figures.add("lockstep simulated / wall", f"{run['sim_s']:.3f} s / {run['wall_s']:.1f} s")


def test_lockstep_log_holds_every_frame_on_tick_times(lockstep_run, figures):
    res, log, t0, t1 = lockstep_run
    assert res.returncode in (0, 1), res.stderr[-2000:]
    with RunLogReader(log) as r:
        assert r.complete, r.problems
        hil_meta = r.metadata["hil"]
        topics = r.topics()
        frames = [f for f, _ in r.iter_frames()]
        metrics = {m["name"]: m["value"] for m in next(v for _, v in r.iter_json("/bench/verdict"))["metrics"]}
        stats = r.metadata.get("hil.log.stats", {})
    assert hil_meta["bus"] == "socketcan:vcan0"
    assert hil_meta["embedded_bus"] == "false"
    assert hil_meta["mode"] == "lockstep"

    # every frame the run sent: the plant's and the ECU's own counts, and the bench's requests
    n = topics["/can/frames"]
    sent = {name: rep.get("frames_sent") for name, rep in reports(log).items()}
    bench = topics.get("/can/BENCH_BrakeRequest", 0)
    assert isinstance(sent.get("plant"), int) and isinstance(sent.get("ecu"), int), sent
    # and the end-of-run DTC read (hil.bench.dtc_read): the bench's request, the ECU's answer (ISO-TP)
    diag = DiagSection()
    uds = sum(1 for f in frames if f.arbitration_id in (diag.request_id, diag.response_id))
    assert uds == 2, uds
    assert n == len(frames) == sent["plant"] + sent["ecu"] + bench + uds, (n, sent, bench, uds)
    assert int(stats.get("frames", n)) == n and int(metrics["frames_total"]) == n
    # ... and what the profile asks for: 3 frames every 1 ms tick, 4 every 10 ms
    ticks = round(LOCKSTEP_S / 1e-3)
    assert topics["/can/ECU_MotorCommand"] == topics["/can/PLANT_Sensors"] == topics["/can/PLANT_ClampForce"] == ticks
    figures.add("lockstep log: frames", f"{n} (plant {sent['plant']}, ECU {sent['ecu']}, bench {bench})")

    # lockstep stamps each frame with its tick's time on a wall-clock base (the run's start),
    # not with the kernel's receive time: the same log times run after run
    stamps = [f.timestamp for f in frames]
    assert all(b >= a for a, b in zip(stamps, stamps[1:])), "log times not rising"
    assert t0 - 1 < stamps[0] and stamps[-1] < t1 + 1, (stamps[0], stamps[-1], t0, t1)
    assert all(round((t - stamps[0]) * 1e6) % 1000 == 0 for t in stamps), "lockstep log times off the 1 ms ticks"


@pytest.fixture(scope="module")
def realtime_run(tmp_path_factory, figures):
    """A short real-time run of the same profile on vcan0: its log keeps the kernel's timestamps."""
    vcan0_up()
    log = tmp_path_factory.mktemp("realtime") / "realtime.mcap"
    t0 = time.time()
    res = hil("run", str(PROFILE), "--no-live", "--set", f"duration={REALTIME_S}", "--bus", "socketcan:vcan0",
              "--log", str(log))
    figures.add(f"hil run real time ({REALTIME_S} s): wall time, exit code", f"{res.wall_s:.1f} s, exit {res.returncode}")
    if res.returncode == 3:
        figures.add("hil run real time: why (emulation; not judged)", why(res)[:200])
    return res, log, t0, time.time()


def test_realtime_log_holds_kernel_timestamps(realtime_run, figures):
    res, log, t0, t1 = realtime_run
    text = res.stdout + res.stderr
    # under emulation the bench may lose real time or find an endpoint silent (exit 3, said so in
    # one line, the log written up to there): the real-time outcome is not judged here, the log is
    assert res.returncode in (0, 1, 3), text[-2000:]
    assert "internal error" not in text, text[-2000:]
    assert log.is_file(), text[-2000:]
    with RunLogReader(log) as r:
        hil_meta = r.metadata["hil"]
        frames = list(r.iter_frames())
    assert hil_meta["bus"] == "socketcan:vcan0" and hil_meta["mode"] == "realtime"
    # the plant's and the ECU's frames as the bench's socket received them: the kernel's receive
    # times (python-can's socketcan reads SO_TIMESTAMPNS), in receive order, within the run's wall
    # time, off any tick grid (the bench stamps its own frames when it sends them)
    received = [f.timestamp for f, sender in frames if sender in ("plant", "ecu")]
    assert len(received) > 50, f"only {len(received)} plant/ECU frames logged"
    assert all(b >= a for a, b in zip(received, received[1:])), "kernel receive times not rising"
    assert t0 < received[0] and received[-1] < t1, (received[0], received[-1], t0, t1)
    off_grid = sum(1 for t in received if round((t - received[0]) * 1e6) % 1000 != 0)
    assert off_grid > len(received) // 2, "receive times on a 1 ms grid: not the kernel's"
    figures.add("real-time log: plant/ECU frames, kernel time span",
                f"{len(received)}, {received[-1] - received[0]:.3f} s")


# ------------------------------------------------------------------ 3. replay captured by can.logger

def _start_can_logger(out: Path) -> tuple[subprocess.Popen[str], list[str]]:
    """python-can's own logger on vcan0, in its own process; returns once it listens."""
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "can.logger", "-i", "socketcan", "-c", "vcan0", "-f", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
    lines: list[str] = []
    ready = threading.Event()

    def read() -> None:
        for line in proc.stdout:
            lines.append(line)
            if line.startswith("Can Logger"):  # printed after the bus is open
                ready.set()
        ready.set()

    threading.Thread(target=read, daemon=True).start()
    if not ready.wait(READY_TIMEOUT) or proc.poll() is not None:
        proc.kill()
        proc.wait()
        pytest.fail(f"can.logger did not start: {''.join(lines)[-2000:]}")
    return proc, lines


def test_replay_onto_vcan0_is_captured_by_can_logger(lockstep_run, tmp_path, figures):
    _, log, _, _ = lockstep_run
    vcan0_up()
    with RunLogReader(log) as r:
        logged = [f for f, _ in r.iter_frames()]
    out = tmp_path / "capture.log"
    logger, lines = _start_can_logger(out)
    try:
        res = hil("replay", str(log), "--bus", "socketcan:vcan0")
        time.sleep(1.0)  # the logger drains its socket's queue
    finally:
        logger.send_signal(signal.SIGINT)  # can.logger stops on Ctrl-C and closes its file
        try:
            logger.wait(60)
        except subprocess.TimeoutExpired:
            logger.kill()
            logger.wait()
    print("".join(lines)[-1000:])
    assert res.returncode == 0, res.stderr[-2000:]
    sent = re.search(r"frames sent\s*│\s*(\d+)", res.stdout)
    assert sent and int(sent.group(1)) == len(logged), res.stdout[-2000:]

    captured = list(can.LogReader(out))
    figures.add("replay: frames logged / replayed / captured by can.logger",
                f"{len(logged)} / {sent.group(1)} / {len(captured)}")
    assert [frame_key(m) for m in captured] == [frame_key(m) for m in logged]
    # can.logger's frames carry the kernel's receive times: rising, in the replay's wall time
    got = [m.timestamp for m in captured]
    assert all(b >= a for a, b in zip(got, got[1:])) and got[0] > 1.6e9

    # timing (an emulated machine: stated, not judged)
    errors = {name: re.search(rf"timing error {name}\s*│\s*([\d.]+) µs", res.stdout) for name in ("p50", "p99", "max")}
    if all(errors.values()):
        figures.add("replay timing error p50 / p99 / max (TCG, not judged)",
                    " / ".join(f"{float(m.group(1)) / 1e3:.1f}" for m in errors.values()), "ms")
    drift = [abs((c.timestamp - captured[0].timestamp) - (g.timestamp - logged[0].timestamp)) * 1e3
             for c, g in zip(captured, logged)]
    figures.add("replay: captured vs logged relative time p99 (not judged)", round(percentile(drift, 0.99), 1), "ms")
    figures.add("replay: captured span / logged span",
                f"{got[-1] - got[0]:.2f} s / {logged[-1].timestamp - logged[0].timestamp:.2f} s")


# ------------------------------------------------------------------ 4. vcan0 gone or down

@pytest.fixture
def vcan0_back_up():
    """Whatever a test did to vcan0, it is up again after, and carries frames."""
    yield
    vcan0_up()
    with open_bus(BusSpec("socketcan", "vcan0")) as tx, open_bus(BusSpec("socketcan", "vcan0")) as rx:
        tx.send(can.Message(arbitration_id=0x123, data=b"\x01", is_extended_id=False))
        back = rx.recv(timeout=10)
    assert back is not None and back.arbitration_id == 0x123, "vcan0 did not come back"


def test_vcan0_deleted_is_the_clear_error(vcan0_back_up, tmp_path, figures):
    ip_link("delete", "dev", "vcan0")
    assert default_bus_spec() is None  # a run without a bus would take the embedded bus now
    res = hil("run", str(PROFILE), "--lockstep", "--no-live", "--bus", "socketcan:vcan0",
              "--log", str(tmp_path / "x.mcap"))
    figures.add("vcan0 deleted: hil run exit code", res.returncode)
    assert res.returncode == 2, res.stderr[-2000:]
    assert "Traceback" not in res.stderr + res.stdout
    assert "SocketCAN interface 'vcan0' does not exist" in res.stderr
    assert "ip link add dev vcan0 type vcan" in res.stderr
    assert "ip link set up vcan0" in res.stderr
    assert not (tmp_path / "x.mcap").exists()  # refused before any file was written


def test_vcan0_down_is_the_clear_error(vcan0_back_up, figures):
    ip_link("set", "vcan0", "down")
    figures.add("vcan0 down: default bus", str(default_bus_spec()))
    with pytest.raises(BusError, match=r"(?s)vcan0.*ip link set up vcan0"):
        open_bus(BusSpec("socketcan", "vcan0")).shutdown()
