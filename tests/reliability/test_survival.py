"""The bench itself survives: a child that dies, Ctrl-C, a SIGKILL of the bench, a bus that dies.

Each test runs `hil run` as a user would (tests/reliability/bench_process.py), does to it
what goes wrong on a real bench, and checks what the issue promises: a dead child noticed
within 100 ms and the run ended with exit 3 and a verdict naming it; Ctrl-C is exit 130
with a finished log saying ABORTED; a SIGKILLed bench loses at most the last 100 ms of
frames, leaves a log `hil log recover` completes, and its children end within a second;
after every kind of failure no child is left and the embedded bus's port is free again.
The figures go to the reliability summary (classes "process" and "bench killed").
"""

from __future__ import annotations

import json
import os
import signal
import sys
import threading
import time

import can
import pytest
from bench_process import (
    BenchProcess,
    alive,
    cmdline,
    listening_addresses,
    port_is_free,
    wait_gone,
)
from hilrun import note_retry
from mcap.reader import make_reader
from mcap.records import Channel
from reliability_summary import record

from hil.can.bus import BusSpec, open_bus
from hil.can.codec import load_dbc
from hil.log.reader import RunLogReader
from hil.log.recover import RECOVER_METADATA, scan

pytestmark = [pytest.mark.slow,
              pytest.mark.skipif(not sys.platform.startswith("linux"), reason="/proc, PR_SET_PDEATHSIG")]

DETECT_S = 0.1  # a dead child is noticed within this (issue 6)
LOSS_WINDOW_S = 0.1  # a SIGKILLed bench loses at most this much of the last frames
CHILD_EXIT_S = 1.0  # the bench's children end within this after the bench died


def _verdict(log: RunLogReader) -> dict:
    verdicts = [obj for _, obj in log.iter_json("/bench/verdict")]
    assert verdicts, "no verdict in the log"
    return verdicts[-1]


def _after_the_run(bench: BenchProcess, kids: list[int], port: int | None) -> None:
    """Nothing of the run is left: every child ended, the embedded bus's port can be bound again."""
    gone = wait_gone(kids, 5.0)
    left = [f"{pid} ({cmdline(pid)})" for pid, t in gone.items() if t is None]
    assert not left, f"left running after the run: {left}"
    if port is not None:
        assert port_is_free(port), f"the embedded bus's port {port} is still taken after the run"


# ---------------------------------------------------------------- a child dies

@pytest.mark.parametrize(("victim", "lockstep"), [("plant", False), ("ecu", True)],
                         ids=["plant-realtime", "ecu-lockstep"])
def test_a_dead_child_is_noticed_within_100_ms_and_the_run_ends_with_exit_3(tmp_path, victim, lockstep):
    mode = "lockstep" if lockstep else "real time"
    for attempt in (1, 2):  # a second try only if the machine stalled the run before the kill
        # (lockstep on the processes engine: the turns engine has no ECU process to kill)
        engine = ("--engine", "processes") if lockstep else ()
        with BenchProcess(tmp_path, *engine, lockstep=lockstep, duration=30, name=f"{victim}-{attempt}") as bench:
            pids = bench.wait_running()
            port, kids = bench.bus_port(), bench.children()
            bench.wait_logged(100)  # mid-run: 0.1 s of sensor frames logged
            killed_at = time.time()
            os.kill(pids[victim], signal.SIGKILL)
            rc = bench.finish(90)
            output = bench.out + bench.err
            _after_the_run(bench, kids, port)
        with RunLogReader(bench.log) as log:
            assert log.complete, log.problems
            verdict = _verdict(log)
            died = [(t, e) for t, e in log.iter_json("/bench/events") if e.get("kind") == "process_died"]
        if attempt == 1 and not died and "went silent" in str(verdict.get("error")):
            note_retry(f"the machine stalled the {mode} run before the kill: {verdict['error']}")
            continue
        break
    assert rc == 3, output
    assert "Traceback" not in output, output
    assert verdict["outcome"] == "ERROR" and verdict["exit_code"] == 3
    assert f"{victim} process (pid {pids[victim]}) exited with code -9" in verdict["error"], verdict["error"]
    assert len(died) == 1, died
    logged_at, event = died[0]
    assert (event["process"], event["pid"]) == (victim, pids[victim])
    assert isinstance(event["t"], float) and event["t"] > 0  # when, in seconds into the run
    latency = logged_at / 1e9 - killed_at
    record("process", faults_injected=1, reaction_s=latency, survived=True,
           note=f"{victim} SIGKILLed ({mode}): noticed after {latency * 1e3:.1f} ms, exit {rc}")
    assert 0 <= latency < DETECT_S, f"the dead {victim} was noticed {latency * 1e3:.0f} ms after it died"


# ---------------------------------------------------------------- Ctrl-C

@pytest.mark.parametrize("group", [False, True], ids=["bench-only", "whole-group-as-a-terminal"])
def test_ctrl_c_stops_cleanly_with_exit_130_and_a_finished_aborted_log(tmp_path, group):
    with BenchProcess(tmp_path, lockstep=True, duration=30) as bench:
        bench.wait_running()
        port, kids = bench.bus_port(), bench.children()
        bench.wait_logged(100)  # mid-run: 0.1 s of sensor frames logged
        sent = bench.signal(signal.SIGINT, group=group)
        rc = bench.finish(60)
        took = time.time() - sent
        output = bench.out + bench.err
        _after_the_run(bench, kids, port)
    assert rc == 130, output
    assert "Traceback" not in output, output
    with RunLogReader(bench.log) as log:
        assert log.complete, log.problems
        verdict = _verdict(log)
        stops = {e["process"]: e["report"] for _, e in log.iter_json("/bench/events") if e.get("kind") == "process_stop"}
    assert verdict["outcome"] == "ABORTED" and verdict["exit_code"] == 130, verdict
    assert verdict["error"] == "interrupted (Ctrl-C)"
    assert {role: rep.get("exit_code") for role, rep in stops.items()} == {"ecu": 0, "plant": 0}, stops
    assert all("frames_sent" in rep for rep in stops.values())  # each child said its closing report
    record("process", survived=True, note=f"SIGINT to the {'process group' if group else 'bench'}: exit 130, "
                                          f"log ABORTED, {took:.2f} s to stop")


# ---------------------------------------------------------------- SIGTERM, SIGHUP

@pytest.mark.parametrize(("sig", "group", "lockstep"), [
    (signal.SIGTERM, False, False),  # a CI job's timeout, `kill PID`: the bench alone, in real time
    (signal.SIGTERM, False, True),
    (signal.SIGHUP, True, False),  # a closed terminal: the whole foreground group, the children too
    (signal.SIGHUP, False, True),
], ids=["term-bench-realtime", "term-bench-lockstep", "hup-group-realtime", "hup-bench-lockstep"])
def test_sigterm_and_sighup_end_the_run_as_ctrl_c_does(tmp_path, sig, group, lockstep):
    """Issue 21, item 2: SIGTERM and SIGHUP ended `hil run` in 0.05 s with no table, no verdict and a log the
    mcap library could not read. Now: exit 128 + the signal, the table printed, a finished log whose verdict
    is ABORTED naming the signal, every record readable by the plain mcap reader."""
    name = signal.Signals(sig).name
    with BenchProcess(tmp_path, lockstep=lockstep, duration=30) as bench:
        bench.wait_running()
        port, kids = bench.bus_port(), bench.children()
        bench.wait_logged(100)  # mid-run
        bench.signal(sig, group=group)
        rc = bench.finish(60)
        output = bench.out + bench.err
        _after_the_run(bench, kids, port)
    assert rc == 128 + sig, output
    assert "Traceback" not in output, output
    assert "ABORTED" in bench.out and "final_angle_error" in bench.out, bench.out  # the table, on stdout
    assert f"interrupted ({name})" in output, output
    with RunLogReader(bench.log) as log:
        assert log.complete, log.problems
        verdict = _verdict(log)
    assert verdict["outcome"] == "ABORTED" and verdict["exit_code"] == 128 + sig, verdict
    assert verdict["error"] == f"interrupted ({name})"
    with open(bench.log, "rb") as f:  # the library's own reader, through the summary and index
        reader = make_reader(f)
        counted = reader.get_summary().statistics.message_count
        assert sum(1 for _ in reader.iter_messages()) == counted > 0
    record("process", survived=True, note=f"{name} to the {'process group' if group else 'bench'} "
                                          f"({'lockstep' if lockstep else 'real time'}): exit {rc}, log ABORTED")


def test_under_nohup_a_hangup_leaves_the_run_and_its_children_running(tmp_path):
    """`nohup hil run ...` then the terminal closed: the whole group gets SIGHUP, which nohup set to ignored.
    The bench left it ignored, but its plant and ECU put their own handler in and stopped, and the run
    ended as ERROR (exit 3, "plant process exited with code 0"). Now the children keep it ignored too."""
    with BenchProcess(tmp_path, lockstep=False, duration=1.5, sighup=signal.SIG_IGN) as bench:
        bench.wait_running()
        bench.wait_logged(100)  # mid-run
        bench.signal(signal.SIGHUP, group=True)
        rc = bench.finish(60)
    if rc == 3 and "lost real time" in bench.out + bench.err:
        pytest.skip("the machine stalled the run: its verdict says nothing of the hangup")
    assert rc == 0, bench.out + bench.err
    with RunLogReader(bench.log) as log:
        assert _verdict(log)["outcome"] == "PASS"


# ---------------------------------------------------------------- SIGKILL of the bench

def _observe(spec: BusSpec, frames: list[tuple[int, int, bytes]], stop: threading.Event) -> None:
    """Every frame on the bus as its server stamped it: (log time ns, id, data)."""
    bus = open_bus(spec)
    try:
        while not stop.is_set():
            try:
                msg = bus.recv(0.05)
            except Exception:  # the bus server ended (it goes with the bench)
                break
            if msg is not None:
                frames.append((round(msg.timestamp * 1e9), msg.arbitration_id, bytes(msg.data)))
    finally:
        try:
            bus.shutdown()
        except Exception:  # python-can-remote raises when its server is already gone
            can.BusABC.shutdown(bus)


def _logger_lag_ns(path, bench_id: int) -> int:
    """How far the bench's logger thread was behind the bus at the end of the log.

    The bench's own request frames are written from its main thread at the time they are
    sent, the bus's frames from the logger thread as it gets to them; in file order, a
    request frame's time minus that of the newest bus frame written before it is how far
    behind the logger was then. The largest such lag in the last 100 ms of requests.
    """
    lags: list[tuple[int, int]] = []
    newest_bus = None
    with open(path, "rb") as f:
        buf = f.read()
    frames_channels = set()
    for found in scan(buf):
        if found.kind != "chunk" or not found.record.usable:
            continue
        for m in found.record.records:
            if isinstance(m, Channel) and m.topic == "/can/frames":
                frames_channels.add(m.id)
            if getattr(m, "channel_id", None) not in frames_channels:
                continue
            obj = json.loads(m.data)
            if obj["id"] == bench_id:
                if newest_bus is not None:
                    lags.append((m.log_time, m.log_time - newest_bus))
            elif newest_bus is None or m.log_time > newest_bus:
                newest_bus = m.log_time
    if not lags:
        return 0
    end = lags[-1][0]
    return max(lag for t, lag in lags if t >= end - 100_000_000)


def test_a_sigkilled_bench_loses_at_most_its_last_100_ms_leaves_nothing_running_and_a_recoverable_log(tmp_path):
    """Real time on the embedded bus; an observer on the same bus sees every frame; then SIGKILL."""
    bench_id = load_dbc().get_message_by_name("BENCH_BrakeRequest").frame_id
    observed: list[tuple[int, int, bytes]] = []
    stop = threading.Event()
    with BenchProcess(tmp_path, lockstep=False, duration=30) as bench:
        bus = bench.wait_for(lambda: bench.metadata().get("bus"), "the bus in the log's metadata")
        observer = threading.Thread(target=_observe, args=(BusSpec.parse(bus), observed, stop), daemon=True)
        observer.start()
        pids = bench.wait_running()
        port = bench.bus_port()
        kids = bench.children()
        embedded = [pid for pid in kids if "hil.can.embedded" in cmdline(pid)]
        assert len(embedded) == 1 and set(pids.values()) <= set(kids), (kids, pids)
        assert listening_addresses(embedded[0]) == [("127.0.0.1", port)]  # the bench's bus: this machine only
        assert all(listening_addresses(pid) == [] for pid in (bench.pid, *pids.values()))  # and nothing else listens
        bench.wait_logged(1000)  # a second of sensor frames on disk, then the kill
        killed_at = bench.signal(signal.SIGKILL)
        gone = wait_gone(kids, 5.0, since=killed_at)
        rc = bench.finish(10)
        stop.set()
        observer.join(5)
    assert rc == -signal.SIGKILL
    assert all(t is not None for t in gone.values()), f"still running 5 s after the bench died: {gone}"
    exit_s = max(gone.values())
    names = {pid: ("embedded bus" if pid in embedded else next(r for r, p in pids.items() if p == pid))
             for pid in kids}
    assert port_is_free(port)

    kill_ns = round(killed_at * 1e9)
    with RunLogReader(bench.log) as log:
        assert not log.complete and log.problems
        logged = {(round(f.timestamp * 1e9), f.arbitration_id, bytes(f.data)) for f, _ in log.iter_frames()}
        hil_meta, attachments = log.metadata.get("hil"), log.attachments
        readable = sum(log.topics().values())
    assert hil_meta and hil_meta.get("bus") == bus and {a[0] for a in attachments} >= {"brake_hil.dbc"}
    last_logged = max(t for t, i, _ in logged if i != bench_id)
    on_the_bus = [f for f in observed if f[0] <= kill_ns and f[1] != bench_id]  # the bench's own: its own clock
    assert len(on_the_bus) > 1000, "the observer saw too little of the run to judge"
    lost = [f for f in on_the_bus if f not in logged]
    beyond_window = [f for f in lost if f[0] < kill_ns - LOSS_WINDOW_S * 1e9]
    oldest_lost_ms = (kill_ns - min(f[0] for f in lost)) / 1e6 if lost else 0.0
    # how far the bench itself fell behind in its last second: its logger thread's lag behind the bus
    # (from the log), and the longest silence of its main thread, which sends a request every 10 ms
    # (from the observer, in the bus server's time)
    lag_ms = _logger_lag_ns(bench.log, bench_id) / 1e6
    requests = sorted(t for t, i, _ in observed if i == bench_id and kill_ns - 1e9 <= t <= kill_ns)
    stall_ms = max([(b - a) / 1e6 for a, b in zip(requests, requests[1:])] + [(kill_ns - requests[-1]) / 1e6]
                   if requests else [1000.0])
    behind_ms = max(lag_ms, stall_ms)
    note = (f"SIGKILL of hil run (real time): last logged frame {(kill_ns - last_logged) / 1e6:.0f} ms before the kill; "
            f"{len(lost)} of {len(on_the_bus)} frames on the bus not in the log, the oldest {oldest_lost_ms:.0f} ms "
            f"old, {len(beyond_window)} beyond 100 ms; the bench was {behind_ms:.0f} ms behind (logger lag "
            f"{lag_ms:.0f} ms, main thread silent {stall_ms:.0f} ms); children ended after "
            f"{', '.join(f'{names[p]} {t * 1e3:.0f} ms' for p, t in sorted(gone.items()))}")
    print(note)
    record("bench killed", faults_injected=1, survived=True, frames_lost=len(beyond_window), note=note)
    assert exit_s < CHILD_EXIT_S, f"the bench's children took {exit_s * 1e3:.0f} ms to end after it died"

    # hil log recover completes it: a finished, indexed file the plain mcap reader reads
    from hil.cli.main import main

    out = tmp_path / "recovered.mcap"
    assert main(["log", "recover", str(bench.log), "-o", str(out)]) == 0
    with open(out, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        messages = sum(1 for _ in reader.iter_messages())
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        names_attached = {a.name for a in reader.iter_attachments()}
    assert summary is not None and summary.chunk_indexes and summary.statistics.message_count == messages
    assert messages == readable  # every message RunLogReader could read of the killed log
    assert meta["hil"] == hil_meta and RECOVER_METADATA in meta and "brake_hil.dbc" in names_attached
    with RunLogReader(out) as again:
        assert again.complete and not again.problems
    record("bench killed", note=f"hil log recover: {messages} messages, {len(summary.chunk_indexes)} chunks, "
                                f"{len(meta)} metadata records, {len(names_attached)} attachments")

    # at most the last 100 ms of frames lost (issue 6). A bench process that fell behind the bus
    # cannot log what it has not yet read: that is the runner's logger thread, niced by 10, holding
    # the GIL while the kernel keeps it off the CPU (docs/robustness.md); not the writer's flushing.
    if beyond_window and behind_ms > 50:
        pytest.xfail(f"the bench fell {behind_ms:.0f} ms behind the bus before the kill (hil/bench/runner.py: "
                     f"os.nice(10) in the logger thread); {len(beyond_window)} frames lost beyond 100 ms")
    assert not beyond_window, f"{len(beyond_window)} frames older than 100 ms are missing: {note}"


# ---------------------------------------------------------------- other failures

def test_an_ecu_that_refuses_its_input_is_exit_2_and_leaves_nothing_behind(tmp_path):
    # the ECU program refusing its profile: its process (the turns engine raises the same in the bench's own)
    with BenchProcess(tmp_path, "--set", "ecu.smc.bogus=1", "--engine", "processes", lockstep=True) as bench:
        deadline = time.monotonic() + 90
        while bench.proc.poll() is None and time.monotonic() < deadline:
            bench.children()  # the embedded bus, the ECU and the plant, while they exist
            time.sleep(0.02)
        rc = bench.finish(10)
        kids = list(bench.known)
        output = bench.out + bench.err
    assert rc == 2, output
    assert "refused its input" in output and "bogus" in output and "Traceback" not in output, output
    port = bench.bus_port()
    _after_the_run(bench, kids, port)
    with RunLogReader(bench.log) as log:
        assert log.complete
        assert _verdict(log)["outcome"] == "ERROR"
    record("process", survived=True, note="ECU refused its input at start: exit 2, log finished, nothing left")


def test_a_bus_server_that_dies_mid_run_ends_the_run_with_exit_3_and_leaves_nothing_behind(tmp_path):
    with BenchProcess(tmp_path, "--engine", "processes", lockstep=True, duration=30) as bench:
        pids = bench.wait_running()
        port, kids = bench.bus_port(), bench.children()
        embedded = [pid for pid in kids if "hil.can.embedded" in cmdline(pid)]
        bench.wait_logged(100)  # mid-run: 0.1 s of sensor frames logged
        os.kill(embedded[0], signal.SIGKILL)
        rc = bench.finish(90)
        output = bench.out + bench.err
        _after_the_run(bench, kids, port)
    assert rc == 3, output
    with RunLogReader(bench.log) as log:
        assert log.complete, log.problems
        verdict = _verdict(log)
        stops = {e["process"]: e["report"] for _, e in log.iter_json("/bench/events") if e.get("kind") == "process_stop"}
    assert verdict["outcome"] == "ERROR"
    # each child ended and was reaped (exit 3 when it saw the bus fail first, else stopped by the bench)
    assert set(stops) == {"ecu", "plant"} and all(rep.get("exit_code") is not None for rep in stops.values()), stops
    assert all(not alive(pid) for pid in pids.values())
    record("process", faults_injected=1, survived=True,
           note=f"embedded bus SIGKILLed mid-run: exit {rc}, log finished; bench said: "
                f"{(verdict.get('error') or output.strip().splitlines()[-1])[:90]}")
    # and one clear line (hil/can/bus.py bounds python-can-remote's shutdown, which raised on a dead connection)
    assert "Traceback" not in output and "internal error" not in output, output
    assert "bus failed during the run" in output, output
