"""`hil run`: assemble the bench for one profile, run it in real time, judge it, log it.

Assembly: the bus (given, or vcan0, or an embedded bus the bench starts in its
own process), the ECU and plant endpoints (virtual child processes or external
hardware), the MCAP writer. The run: a logger thread records every frame on the
bus; the main thread sends the profile's brake requests (every 10 ms and on
change), shows progress and a live line, and watches the children. At the end:
children stopped by PID and reaped, metrics and verdicts computed, the verdict
written to the log and the log finished, whatever happened before.

Faults ([[faults]], hil/faults.py): the bench logs every fault as an event on
`/bench/events` at its start (and its end), in run time; it applies the ones that are
its own (kill and stall of a child by PID, the bus flood from a thread, frame faults on
its requests); the plant applies the rest. An injected kill is expected: the run goes on
to its end so that the other side's reaction shows (an unexpected death still ends it).
"""

from __future__ import annotations

import contextlib
import gc
import importlib.metadata
import json
import math
import os
import platform
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path

import can
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from hil import __version__
from hil.affinity import Placement, place_process, place_this_thread, plan
from hil.bench.endpoints import Endpoint, make_endpoint
from hil.bench.metrics import compute_metrics
from hil.bench.record import RunRecord
from hil.bench.verdicts import (
    ABORTED,
    ERROR,
    FAIL,
    PASS,
    VerdictResult,
    evaluate,
    outcome,
)
from hil.can.bus import BusSpec, default_bus_spec, open_bus
from hil.can.busload import nominal_load
from hil.can.codec import FrameCodec, enum_value, load_dbc
from hil.can.e2e import AliveCounter
from hil.errors import (
    EXIT_BENCH,
    EXIT_FAIL,
    EXIT_INTERRUPTED,
    EXIT_PASS,
    BusError,
    HilError,
    HilTimeout,
    InputError,
)
from hil.faults import FaultSpec, Flood, frame_gate, realtime_only
from hil.lockstep import (
    OFF_STEP,
    REQUEST_PERIOD,
    BenchTurns,
    RequestTick,
    lockstep_sync,
    request_ticks,
    sync_frame,
    sync_id,
    sync_party,
)
from hil.lockstep import ticks as lockstep_ticks
from hil.log.writer import RunLogWriter
from hil.measures import METRICS
from hil.profile import Profile, value_labels
from hil.sections import CONTROLLER_LABELS, RequestStep

MODE_LABEL = {"off": "OFF", "apply": "APPLY", "hold": "HOLD", "release": "RELEASE"}
TTYPE_LABEL = {"motor_angle": "MOTOR_ANGLE", "shaft_angle": "SHAFT_ANGLE", "clamp_force": "CLAMP_FORCE",
               "brake_torque": "BRAKE_TORQUE"}
CTRL_LABEL = {None: "DEFAULT", **CONTROLLER_LABELS}
STATE_NAMES = {0: "IDLE", 1: "APPLY", 2: "HOLD", 3: "RELEASE", 4: "FAULT"}


@dataclass
class RunOptions:
    out_dir: Path = Path("runs")
    bus: BusSpec | None = None
    ecu: str = "internal"
    plant: str = "internal"
    ready_timeout: float = 20.0
    first_frames_timeout: float = 10.0
    live: bool = True
    console: Console | None = None
    #: None: E2E as the profile says; False: no counters/CRCs generated or checked (an ECU without them)
    e2e: bool | None = None
    #: an endpoint's alive stream silent this long mid-run ends the run (exit 3)
    silence_timeout: float = 1.0
    #: advance the plant one frame period per sensor->command exchange, not by the wall clock
    lockstep: bool = False
    #: the MCAP file to write (default: OUT_DIR/<profile>_<date>-<time>.mcap)
    log_path: Path | None = None
    #: file paths in the profile may point outside its folder (the children load it the same way)
    allow_outside_paths: bool = False
    #: the CPU the plant, ECU and embedded bus share (hil.affinity); None: picked by cpu_slot where the bench
    #: runs both its plant and its ECU; -1: off
    chain_cpu: int | None = None
    #: a suite's job number, so that jobs side by side get different CPUs
    cpu_slot: int = 0


@dataclass
class RunResult:
    outcome: str
    exit_code: int
    log_path: Path
    metrics: dict[str, float] = field(default_factory=dict)
    verdicts: list[VerdictResult] = field(default_factory=list)
    error: str | None = None
    reports: dict[str, dict] = field(default_factory=dict)
    mode: str = "realtime"
    sim_s: float | None = None  # lockstep: simulated seconds run, and the wall time they took
    wall_s: float | None = None

    @property
    def speedup(self) -> float | None:
        return self.sim_s / self.wall_s if self.sim_s and self.wall_s else None


def _versions() -> dict[str, str]:
    out = {"hil": __version__, "python": platform.python_version()}
    for dist in ("python-can", "cantools", "mcap", "numpy", "python-can-remote", "rich"):
        try:
            out[dist] = importlib.metadata.version(dist)
        except importlib.metadata.PackageNotFoundError:
            out[dist] = "?"
    return out


def _torque_per_newton(p: Profile) -> float | None:
    """2·mu·R_eff of a wedge-brake plant (its parameters as the profile sets them), else None."""
    from hil.params import build_params
    from hil.plant.registry import PLANTS

    params_type = PLANTS.lookup(p.actuator, key="actuator").params_type  # type: ignore[attr-defined]
    params = build_params(params_type, p.plant.params, what=f"{p.actuator} plant")
    return params.brake_torque_per_newton  # type: ignore[attr-defined]


@contextlib.contextmanager
def _start_up_frozen() -> Iterator[None]:
    """The objects made so far (modules, the DBC, the codec) out of the collector's way during the run.

    A full collection of the bench's heap held the GIL for 33 ms on a quiet machine (gc.callbacks, a 10 s
    real-time run), long enough on a loaded one to stop the bench's requests past the ECU's timeout. The
    children freeze their start-up the same way (hil.endpoint_main); here the host process (a user's
    pytest, a suite) gets its heap back as it was afterwards.
    """
    gc.collect()
    gc.freeze()
    try:
        yield
    finally:
        gc.unfreeze()


#: a placed run (hil.affinity): the logger drains the bus this often instead of being woken by every frame
LOGGER_POLL = 0.0003  # s


class _Logger(threading.Thread):
    """Receives every frame on the bench's bus connection: to the MCAP log and the run record."""

    def __init__(self, bus: can.BusABC, codec: FrameCodec, writer: RunLogWriter, record: RunRecord,
                 senders: dict[int, str], lock: threading.Lock):
        super().__init__(name="hil-logger", daemon=True)
        self.bus, self.codec, self.writer, self.record = bus, codec, writer, record
        self.senders, self.lock = senders, lock
        self.running = True
        self.error: BaseException | None = None
        self.first_seen: dict[str, float] = {}
        self.last_seen: dict[str, float] = {}  # bus time of each role's latest frame from the bus
        self.latest_bus_time = 0.0  # bus time of the latest frame from the bus
        self.last_rx_wall = time.time()  # wall time the logger last received anything
        self.latest: dict[str, dict[str, float]] = {}
        self.state_changes: list[tuple[float, int, int]] = []
        self.t0: float | None = None  # the run's start (bus time), once it has started
        self._last_state: tuple[int, int] | None = None
        self.lockstep: _LockstepDriver | None = None
        self.sync_id = sync_id(codec.db)  # lockstep sync frames (hil.lockstep.LockstepSync): who sent them
        #: a placed run: drain the bus every `poll` s instead of a wake-up per frame, on these CPUs (hil.affinity)
        self.poll: float | None = None
        self.cpus: frozenset[int] | None = None

    def run(self) -> None:
        # not niced: a niced thread holding the GIL while the kernel keeps it off a contended CPU
        # stalls every thread of the bench (its requests for 100-340 ms here, frames lost on a
        # SIGKILL of the bench: docs/robustness.md)
        if self.cpus is not None:
            place_this_thread(self.cpus)
        try:
            poll = self.poll
            while self.running:
                if poll is None:
                    msg = self.bus.recv(0.05)
                    if msg is not None:
                        self.handle(msg)
                    continue
                msg = self.bus.recv(0)
                if msg is None:  # drained: the others go on without waking this thread for every frame
                    ls = self.lockstep
                    if ls is not None and ls.turn_next():  # they will wait for the bench: it spins, yielding
                        os.sched_yield()  # its CPU to anything else that wants it (a suite's other job)
                    else:
                        time.sleep(poll)
                    continue
                self.handle(msg)
        except Exception as exc:  # the bus went away under us (python-can-remote raises its own WebsocketClosed)
            if self.running:
                self.error = exc

    def handle(self, msg: can.Message, sender: str | None = None) -> None:
        ls = self.lockstep
        if ls is not None:  # simulated time: the tick the frame belongs to (exact, the same every run)
            t = ls.tick * ls.dt
            msg.timestamp = ls.base + t
        else:
            t = msg.timestamp
        rc = self.codec.lookup(msg)
        decoded = self.codec.decode(msg) if rc is not None else None
        if rc is None and sender is None and ls is not None:
            party = sync_party(msg, self.sync_id)
            if party is not None:
                sender = party
                if party == "ecu":  # the ECU ended its turn without a command (no sensor frame to answer)
                    with self.lock:
                        self.writer.write_frame(msg, sender)
                        self.record.add(t, msg.arbitration_id, bytes(msg.data), msg.is_extended_id, None, None)
                    ls.command_seen()
                    return
        with self.lock:
            self.writer.write_frame(msg, sender or self.senders.get(msg.arbitration_id))
            self.record.add(t, msg.arbitration_id, bytes(msg.data), msg.is_extended_id,
                            rc.name if rc else None, decoded)
        if decoded is None:
            return
        role = decoded.role
        if role not in self.first_seen:
            self.first_seen[role] = t
        if sender != "bench":  # what the others sent, in bus time: a lagging logger lags for all alike
            self.last_seen[role] = t
            if t > self.latest_bus_time:
                self.latest_bus_time = t
            self.last_rx_wall = time.time()
        self.latest[role] = decoded.values
        if role == "status":
            key = (int(decoded.values.get("state", 0)), int(decoded.values.get("fault_code", 0)))
            if key != self._last_state:
                self._last_state = key
                self.state_changes.append((t, *key))
                t_run = t - self.t0 if self.t0 is not None else None
                self.writer.write_json("/bench/events", int(msg.timestamp * 1e9),
                                       {"kind": "ecu_state", "t": t_run,
                                        "state": STATE_NAMES.get(key[0], str(key[0])), "fault_code": key[1]})
        elif role == "command" and ls is not None and sender is None:
            ls.command_seen()


class _FloodThread(threading.Thread):
    """The bus-load attack of a [[faults]] flood: its frames on their schedule (hil.faults.Flood), by the wall clock."""

    def __init__(self, flood: Flood, t0: float, send: Callable[[can.Message], None]):
        super().__init__(name="hil-flood", daemon=True)
        self.flood, self.t0, self.send = flood, t0, send
        self.running = True
        self.error: BaseException | None = None

    def run(self) -> None:
        try:
            while self.running:
                t = time.time() - self.t0
                for m in self.flood.due(t):
                    self.send(m)
                if self.flood.finished(t):
                    return
                wait = self.flood.spec.start - t if t < self.flood.spec.start else 1.0 / self.flood.rate
                time.sleep(min(0.05, max(0.0005, wait)))
        except Exception as exc:  # the bus went away: the logger reports that
            self.error = exc


class _LockstepDriver:
    """The bench's turn in a lockstep run (hil.lockstep.BenchTurns): on each end of the ECU's turn
    (its command, or its sync frame) it sends the requests due at the next tick.

    Runs in the logger thread, so the bench's frames are logged in the order they went on the bus.
    """

    def __init__(self, profile: Profile, send: Callable[[RequestTick], None],
                 turn: Callable[[float, bool], None] | None = None):
        self.dt = dt = profile.plant.frame_period
        self.turns = BenchTurns(request_ticks(profile.requests, profile.duration, dt),
                                lockstep_ticks(profile.duration, dt), every_tick=turn is not None)
        self.n = self.turns.n
        self.send = send
        #: turn(t, before): the bench's own business of the tick (faults), before and after its requests
        self.turn = turn
        self.base = 0.0  # wall time of tick 0, for the log's timestamps only
        self.done = threading.Event()
        self.wall_start: float | None = None
        self.wall_end: float | None = None

    @property
    def tick(self) -> int:
        return self.turns.tick

    def start(self, base: float | None = None) -> None:
        """Tick 0: base is the wall time the log stamps it with (default: now)."""
        self.base = self.wall_start = time.time() if base is None else base
        self._send_due()

    def command_seen(self) -> None:
        if self.done.is_set():
            return
        if self.turns.ecu_ended():
            self._send_due()
        else:
            self.wall_end = time.time()
            self.done.set()

    def turn_next(self) -> bool:
        """True when the bench has a turn once the awaited command is in: the others wait for it then."""
        return self.turns.turn_next()

    def _send_due(self) -> None:
        t = self.tick * self.dt
        if self.turn is not None:
            self.turn(t, True)
        for rt in self.turns.due():
            self.send(rt)
        if self.turn is not None:
            self.turn(t, False)


class BenchRun:
    def __init__(self, profile: Profile, opts: RunOptions):
        self.p = profile
        self.o = opts
        self.console = opts.console or Console(stderr=True)
        self.db = load_dbc(profile.station.dbc)
        self.codec = FrameCodec(self.db, profile.station.role_map(opts.e2e), dbc_path=str(profile.station.dbc))
        extra = [] if opts.e2e is None else ["--e2e", "on" if opts.e2e else "off"]
        for item in profile.overrides:
            extra += ["--set", item]
        if opts.lockstep:
            extra.append("--lockstep")
        if opts.allow_outside_paths:
            extra.append("--allow-outside-paths")
        if opts.lockstep and (opts.ecu != "internal" or opts.plant != "internal"):
            which = "ECU" if opts.ecu != "internal" else "plant"
            raise InputError(f"--lockstep needs the virtual ECU and plant: an external {which} keeps its own "
                             "clock and cannot wait for the bench's frames; run it in real time (no --lockstep)")
        self.ecu: Endpoint = make_endpoint("ecu", opts.ecu, extra)
        self.plant: Endpoint = make_endpoint("plant", opts.plant, extra)
        self._check_faults(profile, opts)
        self.req_gate = frame_gate(profile.faults, "request", self.codec["request"], profile.seed)
        self.sync = lockstep_sync(profile.faults)
        self.sync_id = sync_id(self.db)
        self._fault_state = {f.index: "pending" for f in profile.faults}
        self.fault_starts: dict[int, float] = {}  # run time each fault started (a process fault: when signalled)
        self._faulted: set[str] = set()  # endpoints killed or stalled on purpose: their silence is expected
        self._floods: list[_FloodThread] = []
        self._t0_wall = 0.0  # wall time of run time 0 (the log's time base for events)
        self._send_lock = threading.Lock()
        self._last_request_t: float | None = None
        self.request_gap_max = 0.0  # the longest the bench went without sending its request (run time)
        self.lock = threading.Lock()
        self.record = RunRecord()
        self.embedded = None
        self.sent_requests: list[tuple[float, str, float, str]] = []  # (t, mode, target, type) per new request
        self.demand: list[tuple[float, float]] = []  # (t, target) of every request frame sent
        self._req_counter = AliveCounter()
        rq = self.codec["request"]
        sig = rq.spec.signals
        self._mode_num = {k: enum_value(self.db, rq.name, sig["mode"], v) for k, v in MODE_LABEL.items()}
        self._ttype_num = {k: enum_value(self.db, rq.name, sig["target_type"], v) for k, v in TTYPE_LABEL.items()}
        self._ctrl_num = {k: enum_value(self.db, rq.name, sig["controller"], v) for k, v in CTRL_LABEL.items()}

    # ------------------------------------------------------------ faults
    def _check_faults(self, p: Profile, o: RunOptions) -> None:
        """Faults this bench cannot inject are bad input (exit 2), before anything starts."""
        if o.lockstep:
            rt = realtime_only(p.faults)
            if rt:
                f = rt[0]
                raise InputError(f"fault '{f.kind}' (faults[{f.index}]) needs real time: a lockstep run has no wall "
                                 "clock to kill, stall or flood against; run it without --lockstep", file=str(p.path))
        for f in p.faults:
            if f.klass == "process":
                ep = self.ecu if f.target == "ecu" else self.plant
                if ep.kind != "virtual":
                    raise InputError(f"fault '{f.kind}' (faults[{f.index}]) of the {f.target}: the bench can only "
                                     f"signal a process it started, and the {f.target} is external", file=str(p.path))
            elif f.applied_by.startswith("plant") and self.plant.kind != "virtual":
                raise InputError(f"fault '{f.kind}' (faults[{f.index}]) is applied by the plant emulator, and the "
                                 "plant is external (a real rig does not read the profile)", file=str(p.path))

    def _event_at(self, t_run: float, payload: dict) -> None:
        """An event at run time t_run (its log time is the run's time base plus t_run)."""
        with self.lock:
            self.writer.write_json("/bench/events", int((self._t0_wall + t_run) * 1e9), payload)

    def _poll_faults(self, t: float) -> None:
        """Start and end the faults due at run time t: log them, and inject those that are the bench's."""
        for f in self.p.faults:
            st = self._fault_state[f.index]
            if st == "pending" and t >= f.start - 1e-9:
                self._start_fault(f, t)
            elif st == "active" and f.stop is not None and t >= f.stop - 1e-9:
                self._end_fault(f, t)

    def _start_fault(self, f: FaultSpec, t: float) -> None:
        extra: dict = {}
        t_start = f.start
        self._fault_state[f.index] = "active"
        if f.klass == "process":
            ep = self.ecu if f.target == "ecu" else self.plant
            extra["pid"] = ep.pid
            self._faulted.add(f.target)
            if f.kind == "kill":
                sent = ep.kill()
                extra["signal"] = "SIGKILL"
                self._fault_state[f.index] = "done"
            else:
                sent = ep.stall()
                extra["signal"] = "SIGSTOP"
            if sent is not None:
                t_start = sent - self._t0_wall
            else:
                extra["note"] = "the process had already exited"
        self.fault_starts[f.index] = t_start
        self._event_at(t_start, {**f.event(t_start), **extra})

    def _end_fault(self, f: FaultSpec, t: float) -> None:
        self._fault_state[f.index] = "done"
        extra: dict = {}
        t_end = float(f.stop if f.stop is not None else t)
        if f.kind == "stall":
            ep = self.ecu if f.target == "ecu" else self.plant
            sent = ep.resume()
            extra = {"signal": "SIGCONT", "pid": ep.pid}
            if sent is not None:
                t_end = sent - self._t0_wall
        self._event_at(t_end, {"kind": "fault_end", "t": t_end, "fault": f.kind, "target": f.target,
                               "index": f.index, **extra})

    def _send_frame(self, msg: can.Message, logger: _Logger) -> None:
        """One frame of the bench onto the bus, and into the log (threads share the bus through this)."""
        with self._send_lock:
            if logger.lockstep is not None:
                # logged before it is sent: the first request goes out from the main thread, and the
                # plant's answer to it could otherwise reach the log (from the logger thread) first
                logger.handle(msg, "bench")
                self._bus.send(msg)
            else:
                self._bus.send(msg)
                logger.handle(msg, "bench")

    def _send_request(self, msg: can.Message, t: float, logger: _Logger) -> None:
        if self._last_request_t is not None:  # the bench's own schedule (before any fault on it)
            self.request_gap_max = max(self.request_gap_max, t - self._last_request_t)
        self._last_request_t = t
        for m in (self.req_gate.push(msg, t) if self.req_gate else (msg,)):
            self._send_frame(m, logger)

    def _fault_windows(self) -> tuple[list[tuple[float, float | None]], list[tuple[float, float]]]:
        """(start, stop) of the faults injected, and the windows they cut into the plant's frames (run time)."""
        p = self.p
        dt = p.plant.frame_period
        injected, gaps = [], []
        for f in p.faults:
            if f.index not in self.fault_starts:
                continue
            start = self.fault_starts[f.index]
            injected.append((start, f.stop))
            cuts = (f.klass == "process" and f.target == "plant") or (f.klass == "frames" and f.target == "sensors")
            if cuts:
                end = p.duration if f.stop is None else f.stop
                gaps.append((start - dt, end + 2 * dt + float(f.params.get("delay", 0.0))))
        return injected, gaps

    # ------------------------------------------------------------ pieces
    def _senders(self) -> dict[int, str]:
        out = {}
        for m in self.db.messages:
            if m.senders:
                out[m.frame_id] = m.senders[0].lower()
        return out

    def _request_msg(self, step: RequestStep, target: float) -> can.Message:
        vals = {"mode": self._mode_num[step.mode], "target": target,
                "target_type": self._ttype_num[step.target_type], "controller": self._ctrl_num[step.controller]}
        msg = self.codec["request"].encode(vals, self._req_counter.next(), timestamp=time.time())
        return msg

    def _event(self, kind: str, **fields) -> None:
        t = time.time()
        with self.lock:
            self.writer.write_json("/bench/events", int(t * 1e9), {"kind": kind, "t": t, **fields})

    def _live_line(self, logger: _Logger) -> str:
        s = logger.latest.get("sensors", {})
        f = logger.latest.get("force", {})
        c = logger.latest.get("command", {})
        st = logger.latest.get("status", {})
        state = STATE_NAMES.get(int(st.get("state", -1)), "?") if st else "-"
        return (f"angle {s.get('angle', math.nan):8.2f} rad  force {f.get('force', math.nan):8.0f} N  "
                f"current {s.get('current', math.nan):6.2f} A  duty {c.get('duty', math.nan):6.1f} %  {state}")

    # ------------------------------------------------------------ the run
    def run(self) -> RunResult:
        p, o = self.p, self.o
        if o.log_path is not None:
            log_path = o.log_path
            log_path.parent.mkdir(parents=True, exist_ok=True)
        else:
            o.out_dir.mkdir(parents=True, exist_ok=True)
            stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
            log_path = o.out_dir / f"{p.name}_{stamp}.mcap"
            n = 1
            while log_path.exists():
                n += 1
                log_path = o.out_dir / f"{p.name}_{stamp}_{n}.mcap"
        load = nominal_load(self.db, p.station.bitrate)
        if load > 0.5:
            self.console.print(f"[yellow]warning:[/] the DBC's periodic frames need {load:.0%} of "
                               f"{p.station.bitrate / 1e6:g} Mbit/s (worst case), above the 50 % budget")
        spec = o.bus or default_bus_spec()
        # placed where the bench runs the whole relay (its own plant and ECU: always in lockstep), or on the
        # CPU the user named; never with --chain-cpu off
        relay = o.ecu == "internal" and o.plant == "internal"
        placed = (o.chain_cpu is None and relay) or (o.chain_cpu is not None and o.chain_cpu >= 0)
        self.placement: Placement | None = plan(o.chain_cpu, o.cpu_slot) if placed else None
        if spec is None:
            from hil.can.embedded import start_embedded_bus_process

            self.embedded = start_embedded_bus_process()
            spec = self.embedded.spec
            if self.placement is not None:
                place_process(self.embedded.pid, self.placement.chain)
        try:
            bus = open_bus(spec)  # before any file is written: a bus that is not there is bad input
        except BaseException:
            if self.embedded is not None:
                self.embedded.stop()
            raise
        metadata = {"hil_version": __version__, "bus": str(spec), "embedded_bus": str(self.embedded is not None).lower(),
                    "mode": "lockstep" if o.lockstep else "realtime", "seed": str(p.seed),
                    "overrides": json.dumps(list(p.overrides)), "profile": p.name, "profile_path": str(p.path),
                    "actuator": p.actuator, "ecu": o.ecu, "plant": o.plant, "bitrate": f"{p.station.bitrate:g}",
                    "frame_period_s": f"{p.plant.frame_period:g}", "started": datetime.now(timezone.utc).isoformat(),
                    "host": platform.node()}
        if self.placement is not None:
            metadata["cpu_placement"] = self.placement.describe()
        tpn = _torque_per_newton(p)
        if tpn is not None:  # brake torque = clamp force x this (2 mu R_eff), for tools that read the log alone
            metadata["torque_per_newton_m"] = f"{tpn:.9g}"
        metadata.update({f"version.{k}": v for k, v in _versions().items()})
        attachments = [(p.station.dbc.name, "text/x-dbc", p.station.dbc.read_bytes()),
                       (p.path.name, "application/toml", p.text.encode())]
        result = RunResult(outcome=ERROR, exit_code=EXIT_BENCH, log_path=log_path,
                           mode="lockstep" if o.lockstep else "realtime")
        aliases = {self.codec[r].name: topic for r, topic in (("truth", "/plant/truth"),
                                                               ("internals", "/ecu/internals")) if self.codec.get(r)}
        try:
            self.writer = RunLogWriter(log_path, self.db, metadata=metadata, attachments=attachments,
                                       topic_aliases=aliases, profile_name=p.name)
        except BaseException:
            bus.shutdown()
            if self.embedded is not None:
                self.embedded.stop()
            raise
        logger = None
        aborted = False
        # record times are relative to this; the run's t0 comes later (lockstep: simulated time from 0)
        self.record.t0 = 0.0 if o.lockstep else time.time()
        self._bus = bus
        try:
            with bus:
                logger = self._logger = _Logger(bus, self.codec, self.writer, self.record, self._senders(), self.lock)
                if self.placement is not None:  # the logger has a CPU of its own: it polls there
                    logger.poll, logger.cpus = LOGGER_POLL, self.placement.bench
                logger.start()
                try:
                    with _start_up_frozen():
                        error = self._run_on_bus(bus, spec, logger)
                except KeyboardInterrupt:
                    aborted, error = True, "interrupted (Ctrl-C)"
                finally:
                    for fl in self._floods:
                        fl.running = False
                        fl.join(2.0)
                    reports = {}
                    for ep in (self.ecu, self.plant):
                        rep = ep.stop()
                        reports[ep.role] = rep
                        if ep.kind == "virtual":
                            self._event("process_stop", process=ep.role, pid=ep.pid, report=rep)
                    logger.running = False
                    logger.join(2.0)
                result.reports = reports
                if logger.error is not None and error is None:
                    error = f"bus failed during the run: {logger.error}"
            off = getattr(self, "run_offset", 0.0)
            injected, gaps = self._fault_windows()
            cuts = self._plant_cuts = [(float(t), float(a)) for t, a in
                                       result.reports.get("plant", {}).get("duty_cuts", []) if t is not None]
            for t, a in cuts:
                if 0.0 <= t <= p.duration:
                    self._event_at(t, {"kind": "plant_cut", "t": t, "after_s": a,
                                       "detail": "the plant cut the duty: no valid command for its command timeout"})
            result.metrics = compute_metrics(self.record, [(t + off, m, v, tt) for t, m, v, tt in self.sent_requests],
                                             start=off, end=off + p.duration, bitrate=p.station.bitrate,
                                             frame_period=p.plant.frame_period,
                                             demand=[(t + off, v) for t, v in self.demand],
                                             torque_per_newton=_torque_per_newton(p),
                                             faults=[(s + off, None if e is None else e + off) for s, e in injected],
                                             timing_gaps=[(a + off, b + off) for a, b in gaps],
                                             plant_cuts=[(t + off, a) for t, a in cuts])
            if o.lockstep:  # no timing in simulated time: every frame of a tick has the tick's time
                for name in [m for m in result.metrics if m.startswith(("plant_jitter_", "latency_"))]:
                    del result.metrics[name]
            for role, rep in result.reports.items():
                if o.lockstep:  # wall-clock figures would make two identical runs differ
                    break
                for k in ("late_p50_s", "late_p99_s", "late_max_s", "missed_cycles", "worst_wake_s",
                          "dropped_periods", "cpu_s"):
                    if k in rep:
                        result.metrics[f"{role}_loop_{k}"] = float(rep[k])
            result.verdicts = evaluate(p.verdicts, result.metrics,
                                       {"ecu_fault_code": value_labels(self.db, p.station, "status", "fault_code")})
            if error is None and not aborted and not o.lockstep:
                error = self._lost_real_time(result.metrics)
            ls = logger.lockstep if logger is not None else None
            if ls is not None and ls.wall_start is not None:
                result.sim_s = ls.tick * ls.dt
                result.wall_s = (ls.wall_end or time.time()) - ls.wall_start
            if aborted:
                result.outcome, result.exit_code, result.error = ABORTED, EXIT_INTERRUPTED, error
            elif error is not None:
                result.outcome, result.exit_code, result.error = ERROR, EXIT_BENCH, error
            else:
                result.outcome = outcome(result.verdicts)
                result.exit_code = EXIT_PASS if result.outcome == PASS else EXIT_FAIL
        except HilError as exc:
            result.outcome, result.exit_code, result.error = ERROR, exc.exit_code, str(exc)
            raise
        finally:
            self._finish_log(result)
            if self.embedded is not None:
                self.embedded.stop()
        return result

    def _ecu_reported(self, code: str) -> bool:
        """The ECU's status reported this FaultCode (a DBC label) during the run."""
        labels = value_labels(self.db, self.p.station, "status", "fault_code")
        logger = getattr(self, "_logger", None)
        return logger is not None and any(labels.get(fc) == code and (t0 := logger.t0) is not None
                                          and 0.0 <= t - t0 <= self.p.duration
                                          for t, _st, fc in logger.state_changes)

    def _lost_real_time(self, metrics: dict[str, float]) -> str | None:
        """With both endpoints virtual, a sensor gap past the ECU's timeout is the bench's failure.

        The ECU then faults as it must, but the run says nothing about the ECU: it is an
        ERROR (exit 3) with the reason, not a FAIL. Where the plant or the ECU is real
        hardware, the gap is the device's and the verdicts judge it.
        """
        if self.ecu.kind != "virtual" or self.plant.kind != "virtual":
            return None
        # the ECU measures the gap between the requests it accepted: the bench's own gap plus the
        # delivery jitter of two frames, so a gap within two request periods of its timeout counts
        # when the ECU did time out
        timeout = self.p.ecu.request_timeout
        if self.request_gap_max >= timeout or (self.request_gap_max >= timeout - 2 * REQUEST_PERIOD
                                                and self._ecu_reported("REQUEST_TIMEOUT")):
            return (f"the bench lost real time: it sent no request for {self.request_gap_max * 1e3:.0f} ms, past the "
                    f"ECU's request timeout of {self.p.ecu.request_timeout * 1e3:.0f} ms (the machine stalled the "
                    "bench); this run does not judge the ECU")
        first_fault = min(self.fault_starts.values(), default=self.p.duration)
        early = [(t, a) for t, a in getattr(self, "_plant_cuts", []) if 0.0 <= t < min(first_fault, self.p.duration)]
        if early:  # the ECU answers every sensor frame: commands missing this long before any fault are a stall
            t, a = early[0]
            return (f"the bench lost real time: the plant got no command for {a * 1e3:.0f} ms at {t:.3f} s, before "
                    "any fault (the machine stalled the ECU or the bus); this run does not judge the ECU")
        gap = metrics.get("plant_jitter_max", 0.0) + self.p.plant.frame_period
        if math.isfinite(gap) and gap >= self.p.ecu.sensor_timeout:
            return (f"the bench lost real time: no sensor frame on the bus for {gap * 1e3:.0f} ms, past the ECU's "
                    f"sensor timeout of {self.p.ecu.sensor_timeout * 1e3:.0f} ms (the machine stalled the plant or the "
                    "bus); this run does not judge the ECU")
        return None

    def _run_on_bus(self, bus: can.BusABC, spec: BusSpec, logger: _Logger) -> str | None:
        """The timed part; returns an error text if the bench failed (a process died, no frames)."""
        p, o = self.p, self.o
        for ep in (self.plant, self.ecu):  # side by side: each child's start-up is mostly its imports
            ep.launch(p.path, spec)
            if self.placement is not None and ep.pid is not None:
                place_process(ep.pid, self.placement.chain)
        for ep in (self.plant, self.ecu):
            ep.wait_ready(o.ready_timeout)
            if ep.kind == "virtual":
                self._event("process_start", process=ep.role, pid=ep.pid, module=getattr(ep, "module", ""))
        if o.lockstep:
            return self._run_lockstep(bus, logger)
        deadline = time.monotonic() + o.first_frames_timeout
        need = {self.plant.alive_role, self.ecu.alive_role}
        while not need <= set(logger.first_seen):
            for ep in (self.plant, self.ecu):
                why = ep.dead()
                if why:
                    return why
            if time.monotonic() > deadline:
                heard = ", ".join(f"{k}" for k in sorted(logger.first_seen)) or "nothing"
                missing = ", ".join(sorted(need - set(logger.first_seen)))
                raise HilTimeout(f"no {missing} frames within {o.first_frames_timeout:g} s of start "
                                 f"(heard on the bus: {heard})")
            time.sleep(0.01)
        t0 = time.time()
        self.run_offset = t0 - self.record.t0
        self._t0_wall = logger.t0 = t0
        self._event("run_start", t0=t0)
        for f in p.faults:
            if f.kind == "flood":
                fl = _FloodThread(Flood(f), t0, lambda m: self._send_frame(m, logger))
                self._floods.append(fl)
                fl.start()
        steps = list(p.requests)
        # OFF from t0 until the first request (as in lockstep): the plant takes the first request as t0
        current: RequestStep = OFF_STEP
        next_send = 0.0
        period = 0.01
        live = o.live and self.console.is_terminal
        progress = Progress(TextColumn("[bold]{task.description}"), BarColumn(), TextColumn("{task.percentage:>3.0f}%"),
                            TimeElapsedColumn(), TextColumn("{task.fields[live]}"), console=self.console,
                            disable=not live, transient=False)
        with progress:
            task = progress.add_task(p.name, total=p.duration, live="")
            while True:
                now = time.time()
                t = now - t0
                if t >= p.duration:
                    break
                if logger.error is not None:
                    return f"bus failed during the run: {logger.error}"
                if p.faults:
                    self._poll_faults(t)
                    if self.req_gate:
                        for m in self.req_gate.due(t):
                            self._send_frame(m, logger)
                for ep in (self.plant, self.ecu):
                    why = ep.dead()
                    if why:
                        self._event("process_died", process=ep.role, pid=ep.pid, t=t, detail=why)
                        return f"{why}; noticed {t:.3f} s into the run"
                    if ep.role in self._faulted:  # killed or stalled on purpose: its silence is the fault's
                        continue
                    quiet = logger.latest_bus_time - logger.last_seen.get(ep.alive_role, logger.latest_bus_time)
                    if now - logger.last_rx_wall > 5 * o.silence_timeout:  # nothing at all: the bus is gone
                        quiet = now - logger.last_rx_wall
                    if quiet > o.silence_timeout:
                        why = (f"the {ep.kind} {ep.role} went silent: no {self.codec[ep.alive_role].name} frame for "
                               f"{quiet:.2f} s, at {t:.2f} s into the run")
                        self._event("endpoint_silent", process=ep.role, t=t, quiet_s=quiet)
                        return why
                changed = False
                while steps and steps[0].at <= t:
                    current = steps.pop(0)
                    changed = True
                if changed or t >= next_send:
                    target = current.target_at(t)
                    msg = self._request_msg(current, target)
                    self._send_request(msg, t, logger)
                    next_send = t + period
                    self.demand.append((t, target))
                    if changed:
                        self.sent_requests.append((t, current.mode, target, current.target_type))
                        self._event("request", t=t, mode=current.mode, target=current.target,
                                    target_type=current.target_type, controller=current.controller)
                progress.update(task, completed=min(t, p.duration), live=self._live_line(logger))
                time.sleep(max(0.0, min(0.002, next_send - (time.time() - t0))))
            progress.update(task, completed=p.duration, live=self._live_line(logger))
        return None

    def _run_lockstep(self, bus: can.BusABC, logger: _Logger) -> str | None:
        """Lockstep: the logger thread drives the requests; here the children are watched and progress shown."""
        p, o = self.p, self.o
        dt = p.plant.frame_period

        def send(rt: RequestTick) -> None:
            t = rt.tick * dt
            msg = self._request_msg(rt.step, rt.target)
            self._send_request(msg, t, logger)
            self.demand.append((t, rt.target))
            if rt.changed:
                self.sent_requests.append((t, rt.step.mode, rt.target, rt.step.target_type))
                self._event("request", t=t, mode=rt.step.mode, target=rt.step.target,
                            target_type=rt.step.target_type, controller=rt.step.controller)

        def turn(t: float, before: bool) -> None:
            """The bench's faults at tick t: before its requests, start/end them and release held requests;
            after them, end its turn with a sync frame where the plant waits for one."""
            if before:
                if p.faults:
                    self._poll_faults(t)
                if self.req_gate:
                    for m in self.req_gate.due(t):
                        self._send_frame(m, logger)
            elif self.sync.bench:
                self._send_frame(sync_frame(self.sync_id, "bench"), logger)

        ls = logger.lockstep = _LockstepDriver(p, send, turn if p.faults else None)
        self.run_offset = 0.0
        logger.t0 = 0.0
        self._event("run_start", t0=time.time(), mode="lockstep", ticks=ls.n)
        self._t0_wall = time.time()  # ls.base once started; events before it have none
        logger.last_rx_wall = time.time()
        ls.start(self._t0_wall)  # nothing is on the bus before this: the plant waits for the first request
        live = o.live and self.console.is_terminal
        progress = Progress(TextColumn("[bold]{task.description}"), BarColumn(), TextColumn("{task.percentage:>3.0f}%"),
                            TimeElapsedColumn(), TextColumn("{task.fields[live]}"), console=self.console,
                            disable=not live, transient=False)
        stall = max(5.0, 5 * o.silence_timeout)
        with progress:
            task = progress.add_task(f"{p.name} (lockstep)", total=p.duration, live="")
            while not ls.done.wait(0.05):
                if logger.error is not None:
                    return f"bus failed during the run: {logger.error}"
                for ep in (self.plant, self.ecu):
                    why = ep.dead()
                    if why:
                        self._event("process_died", process=ep.role, pid=ep.pid, t=ls.tick * dt, detail=why)
                        return f"{why}; noticed {ls.tick * dt:.3f} s into the run (tick {ls.tick})"
                quiet = time.time() - logger.last_rx_wall
                if quiet > stall:
                    waiting = "command" if logger.latest_bus_time >= ls.tick * dt else "sensor"
                    why = (f"the lockstep run stalled at tick {ls.tick} ({ls.tick * dt:.3f} s): no frame on the "
                           f"bus for {quiet:.1f} s (waiting for a {waiting} frame)")
                    self._event("lockstep_stalled", t=ls.tick * dt, quiet_s=quiet)
                    return why
                progress.update(task, completed=min(ls.tick * dt, p.duration), live=self._live_line(logger))
            progress.update(task, completed=p.duration, live=self._live_line(logger))
        return None

    def _state_changes(self) -> list[dict]:
        """The ECU's state changes as its status frames reported them, in seconds into the run."""
        logger = getattr(self, "_logger", None)
        if logger is None:
            return []
        t0 = logger.t0
        return [{"t": None if t0 is None else t - t0, "state": STATE_NAMES.get(st, str(st)), "fault_code": fc}
                for t, st, fc in logger.state_changes]

    def _finish_log(self, result: RunResult) -> None:
        t = int(time.time() * 1e9)
        metrics = []
        judged: dict[str, bool] = {}
        for vr in result.verdicts:
            judged[vr.metric] = judged.get(vr.metric, True) and vr.passed
        for name, value in sorted(result.metrics.items()):
            unit = METRICS[name].unit if name in METRICS else ("s" if name.endswith("_s") else "1")
            v = value * 100.0 if unit == "%" else value
            entry = {"name": name, "value": v if math.isfinite(v) else None, "unit": unit}
            if name in judged:
                entry["passed"] = judged[name]
            metrics.append(entry)
        verdict = {"outcome": result.outcome, "exit_code": result.exit_code, "error": result.error,
                   "profile": self.p.name, "verdicts": [v.as_dict() for v in result.verdicts],
                   "metrics": metrics, "e2e_bench": self.record.e2e_counters(),
                   "run": {"mode": result.mode, "sim_s": result.sim_s, "wall_s": result.wall_s,
                           "speedup": result.speedup},
                   "ecu_state_changes": self._state_changes()}
        try:
            with self.lock:
                self.writer.write_json("/bench/verdict", t, verdict)
        finally:
            self.writer.close()


def print_result(console: Console, profile: Profile, res: RunResult) -> None:
    table = Table(title=f"{profile.name}: {res.outcome}", title_style="bold green" if res.outcome == PASS
                  else "bold red")
    table.add_column("verdict / metric")
    table.add_column("value", justify="right")
    table.add_column("limits")
    table.add_column("", justify="center")
    for v in res.verdicts:
        value = f"{v.value:.4g} {v.unit}" if v.value_label is None else f"{v.value:.0f} ({v.value_label})"
        table.add_row(v.metric, value, v.limits_text(), "[green]PASS[/]" if v.passed else "[red]FAIL[/]")
    judged = {v.metric for v in res.verdicts}
    for name in ("final_angle_error", "overshoot", "settling_time", "time_to_contact", "power_cut_time",
                 "final_torque", "torque_overshoot", "torque_rise_time", "torque_time_to_target",
                 "torque_settling_time", "torque_steady_state_error", "torque_rms_error", "torque_max_error",
                 "peak_current", "peak_speed", "final_force", "force_hold_drift", "release_final_angle",
                 "release_time", "e2e_rejected_bench", "e2e_rejected_ecu", "frames_total", "bus_load",
                 "plant_jitter_p50", "plant_jitter_p99", "plant_jitter_max", "latency_p50", "latency_p99",
                 "plant_loop_late_p50_s", "plant_loop_late_p99_s", "plant_loop_late_max_s",
                 "plant_loop_missed_cycles", "plant_loop_worst_wake_s", "plant_loop_dropped_periods",
                 "plant_loop_cpu_s", "ecu_loop_cpu_s", "faults_injected", "fault_reaction_time", "motor_off_time",
                 "safe_state_time", "ecu_fault_code", "plant_cut_time", "plant_duty_cuts"):
        if name in judged or name not in res.metrics:
            continue
        v = res.metrics[name]
        unit = METRICS[name].unit if name in METRICS else ("s" if name.endswith("_s") else "1")
        if unit == "%":
            v *= 100.0
        if unit == "s" and ("jitter" in name or "latency" in name or "late" in name):
            table.add_row(name, f"{v * 1e3:.3f} ms", "", "")
        else:
            table.add_row(name, f"{v:.4g} {unit}", "", "")
    console.print(table)
    if res.speedup:
        console.print(f"lockstep: {res.sim_s:.3f} s simulated in {res.wall_s:.3f} s of wall time "
                      f"({res.speedup:.1f}x real time)")
    if res.error:
        console.print(f"[red]bench error:[/] {res.error}")
    console.print(f"log: {res.log_path}")


__all__ = ["BenchRun", "RunOptions", "RunResult", "print_result", "BusError", "FAIL"]
