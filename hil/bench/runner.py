"""`hil run`: assemble the bench for one profile, run it in real time, judge it, log it.

Assembly: the bus (given, or vcan0, or an embedded bus the bench starts in its
own process), the ECU and plant endpoints (internal child processes or external
hardware), the MCAP writer. The run: a logger thread records every frame on the
bus (hil.bench.logger); the main thread sends the profile's brake requests (every 10 ms
and on change, hil.bench.requests), shows progress and a live line, and watches the
children. Everything started is stopped by one ExitStack, on every path: children
stopped by PID and reaped, then metrics and verdicts computed (hil.bench.outcome), the
verdict written to the log and the log finished, whatever happened before.

Faults ([[faults]], hil/faults.py): the bench logs every fault as an event on
`/bench/events` at its start (and its end), in run time; it applies the ones that are
its own (kill and stall of a child by PID, the bus flood from a thread, frame faults on
its requests); the plant applies the rest. An injected kill is expected: the run goes on
to its end so that the other side's reaction shows (an unexpected death still ends it).
"""

from __future__ import annotations

import contextlib
import dataclasses
import gc
import math
import os
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import can
from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

from hil.affinity import place_process
from hil.bench.dtc_read import CLEAR_AT, clear_dtcs, diag_for, read_dtcs
from hil.bench.endpoints import ALIVE_ROLE, INTERNAL, Endpoint, make_endpoint
from hil.bench.flood import FloodThread
from hil.bench.forked_logger import ForkedLogger, recording_sink
from hil.bench.logger import LOGGER_POLL
from hil.bench.logger import BusLogger
from hil.bench.metrics import compute_metrics
from hil.bench.plant_log import fmu_log_parts, write_plant_log
from hil.bench.outcome import (
    RealTimeFacts,
    RunResult,
    ecu_reported,
    loop_metrics,
    lost_real_time,
    metric_entries,
    timing_free,
    verdict_record,
)
from hil.bench.prepare import log_path_for, placement_for, run_metadata, torque_per_newton, warn_bus_load
from hil.bench.record import RunRecord
from hil.bench.requests import RequestLoop
from hil.bench.restbus import RestBus, RestbusThread
from hil.bench.rt_run import bench_scheduling, fallbacks, rt_record, summary
from hil.bench.states import EcuStates
from hil.bench.turn_parties import TURN_BUS_SPEC, TurnEndpoint
from hil.bench.verdicts import ERROR, FAIL, evaluate
from hil.can.bus import BusSpec, default_bus_spec, open_bus
from hil.can.codec import DEFAULT_DBC, FrameCodec, load_dbc, merge_bench_frames
from hil.can.turn_bus import TurnBus
from hil.can.e2e import AliveCounter
from hil.diag.client import DtcReadout
from hil.can.embedded_process import start_embedded_bus_process
from hil.errors import EXIT_BENCH, BusError, HilError, HilTimeout, InputError
from hil.faults import FaultSpec, Flood, frame_gate, realtime_only
from hil.interrupts import RunInterrupts
from hil.lockstep import BenchTurns, RequestTick, lockstep_sync, request_ticks, sync_frame, sync_id
from hil.lockstep import ticks as lockstep_ticks
from hil.log.writer import RunLogWriter
from hil.log.writer_process import WriterProcess
from hil.measures import METRICS
from hil.profile import Profile, default_dbc, value_labels
from hil.run_table import OUTCOME_STYLE, run_table
from hil import rt
from hil.sections import REQUEST_LABELS, RequestStep

MODE_LABEL = REQUEST_LABELS["mode"]
#: the lockstep engines (RunOptions.engine)
ENGINES = ("turns", "processes")
#: the turns engine: frames pumped between two looks at the progress bar
LIVE_FRAMES = 2000
#: the turns engine, while a thread waits for answers: how long the pump waits for that thread's next frame
PUMP_IDLE = 0.0002
TTYPE_LABEL = REQUEST_LABELS["target_type"]
CTRL_LABEL = REQUEST_LABELS["controller"]


@dataclass
class RunOptions:
    out_dir: Path = Path("runs")
    bus: BusSpec | None = None
    ecu: str = INTERNAL
    plant: str = INTERNAL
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
    #: replace log_path if it exists (default: refuse, exit 2)
    overwrite: bool = False
    #: file paths in the profile may point outside its folder (the children load it the same way)
    allow_outside_paths: bool = False
    #: the CPU the plant, ECU and embedded bus share (hil.affinity); None: picked by cpu_slot where the bench
    #: runs both its plant and its ECU; -1: off
    chain_cpu: int | None = None
    #: a suite's job number, so that jobs side by side get different CPUs
    cpu_slot: int = 0
    #: lockstep only: "turns" runs the virtual plant and ECU in this process on a TurnBus, "processes" as child
    #: processes on a bus; None: turns unless a bus is given (hil.bench.turn_parties)
    engine: str | None = None
    #: real-time runs: "auto" asks for SCHED_FIFO where permitted (hil.rt), "off" keeps normal scheduling
    rt: str = rt.AUTO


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
        # the bench's own DBC is shared, read only (hil.profile.default_dbc: the bench's frames are in it, nothing
        # is merged); a foreign one is parsed for this run, the bench's frames it lacks merged into it
        own = profile.station.dbc == DEFAULT_DBC
        self.db = default_dbc() if own else load_dbc(profile.station.dbc)
        roles = profile.station.role_map(opts.e2e)
        #: the bench's own frames the station's DBC lacked, added on their IDs (the log attaches the merge)
        self.bench_frames = () if own else merge_bench_frames(self.db, roles, profile.station.dbc)
        self.codec = FrameCodec(self.db, roles, dbc_path=str(profile.station.dbc))
        self.absent = frozenset(r for r, spec in profile.station.roles.items() if not spec.present)
        self.states = EcuStates.of(self.codec)
        self._fault_labels = value_labels(self.db, profile.station, "status", "fault_code")
        if opts.lockstep and (opts.ecu != INTERNAL or opts.plant != INTERNAL):
            which = "ECU" if opts.ecu != INTERNAL else "plant"
            raise InputError(f"--lockstep needs the virtual ECU and plant: an external {which} keeps its own "
                             "clock and cannot wait for the bench's frames; run it in real time (no --lockstep)")
        #: the in-process lockstep bus of the turns engine (None: the parties are processes or hardware on a bus)
        self.hub: TurnBus | None = TurnBus() if self._turns_engine(opts) else None
        #: role -> SCHED_FIFO priority (hil.rt); None: normal scheduling (--rt off, lockstep)
        self.rt_plan = rt.plan(rt.parse_mode(opts.rt), opts.lockstep)
        self.rt_got: dict[str, str] = {}  # what each process got (the log's `rt` record)
        self.ecu: Endpoint = self._endpoint("ecu")
        if "status" in self.absent:  # no status frame: the ECU is there from its first command frame
            self.ecu.alive_role = "command"
        self.plant: Endpoint = self._endpoint("plant")
        self._check_faults(profile, opts)
        self.diag = diag_for(profile.diag, self.ecu.kind == INTERNAL)
        self.dtc_readout: DtcReadout | None = None  # the end-of-run DTC read, once done
        if self.diag is None and any(METRICS[v.metric].kind == "dtcs" for v in profile.verdicts):
            raise InputError("a dtcs verdict needs the ECU's UDS IDs: an external ECU is asked only with a [diag] "
                             "section (request_id, response_id)", file=str(profile.path), key="diag")
        self.req_gate = frame_gate(profile.faults, "request", self.codec["request"], profile.seed)
        self.restbus = RestBus.of(profile.station.restbus, self.db, faults=profile.faults, seed=profile.seed,
                                  e2e=profile.station.e2e if opts.e2e is None else opts.e2e)
        self.sync = lockstep_sync(profile.faults)
        self.sync_id = sync_id(self.db)
        self._fault_state = {f.index: "pending" for f in profile.faults}
        self.fault_starts: dict[int, float] = {}  # run time each fault started (a process fault: when signalled)
        self._faulted: set[str] = set()  # endpoints killed or stalled on purpose: their silence is expected
        self._t0_wall = 0.0  # wall time of run time 0 (the log's time base for events)
        self.run_offset = 0.0  # run time 0 in the record's time (seconds after record.t0)
        self._send_lock = threading.Lock()
        self._last_request_t: float | None = None
        self.request_gap_max = 0.0  # the longest the bench went without sending its request (run time)
        self.lock = threading.Lock()
        self.record = RunRecord(diag_frames=self._diag_frames())
        self.placement = None if self.hub else placement_for(opts.ecu, opts.plant, opts.chain_cpu, opts.cpu_slot)
        self.torque_per_newton = torque_per_newton(profile)
        self.embedded = None  # the embedded bus's process, where the bench started one
        self._bus: can.BusABC | None = None
        self.writer: RunLogWriter | None = None
        self.interrupts = RunInterrupts()  # (entered for the run: hil.interrupts)
        self._logger: BusLogger | None = None
        self._plant_cuts: list[tuple[float, float]] = []  # (run time, s without a command) of the plant's cuts
        self.sent_requests: list[tuple[float, str, float, str]] = []  # (t, mode, target, type) per new request
        self.demand: list[tuple[float, float]] = []  # (t, target) of every request frame sent
        self._req_counter = AliveCounter()
        #: request field -> {the bench's value -> the ECU's raw value}, for the fields with a signal (the
        #: profile's value map, else the DBC's labels; the loader checked the requests' labels are there)
        self._request_nums = self._request_numbers()

    @staticmethod
    def _turns_engine(o: RunOptions) -> bool:
        """Whether this lockstep run takes the turns engine; a choice that cannot be: InputError (exit 2)."""
        if o.engine not in (None, *ENGINES):
            raise InputError(f"unknown engine {o.engine!r}", key="--engine", expected=" or ".join(ENGINES))
        if o.engine == "turns" and (not o.lockstep or o.bus is not None):
            why = "a real-time run" if not o.lockstep else f"a bus given ({o.bus})"
            raise InputError(f"--engine turns runs the lockstep parties in the bench's process, not on {why}",
                             key="--engine", expected="--lockstep without a bus, or --engine processes")
        return o.lockstep and o.bus is None and o.engine != "processes"

    def _endpoint(self, role: str) -> Endpoint:
        if self.hub is not None:
            return TurnEndpoint(role, ALIVE_ROLE[role], self.p, self.hub, self.codec)
        prio = ["--rt-priority", str(rt.priority(self.rt_plan, role))] if self.rt_plan else []
        return make_endpoint(role, getattr(self.o, role), self._child_args() + prio)

    def _child_args(self) -> list[str]:
        """The flags the internal endpoints' programs get beyond the profile and the bus."""
        o = self.o
        extra = [] if o.e2e is None else ["--e2e", "on" if o.e2e else "off"]
        for item in self.p.overrides:
            extra += ["--set", item]
        if o.lockstep:
            extra.append("--lockstep")
        if o.allow_outside_paths:
            extra.append("--allow-outside-paths")
        return extra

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
                if ep.kind != INTERNAL:
                    raise InputError(f"fault '{f.kind}' (faults[{f.index}]) of the {f.target}: the bench can only "
                                     f"signal a process it started, and the {f.target} is external", file=str(p.path))
            elif f.applied_by.startswith("plant") and self.plant.kind != INTERNAL:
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

    def _send_frame(self, msg: can.Message, logger: BusLogger) -> None:
        """One frame of the bench onto the bus, and into the log (threads share the bus through this)."""
        with self._send_lock:
            if logger.lockstep is not None:
                # logged before it is sent: the first request goes out from the main thread, and the
                # plant's answer to it could otherwise reach the log (from the logger thread) first
                logger.handle(msg, "bench")
                self._bus.send(msg)
            else:
                if not msg.timestamp:  # a frame built without a time (ISO-TP's): when it went out
                    msg.timestamp = time.time()
                self._bus.send(msg)
                logger.handle(msg, "bench")

    def _send_request(self, msg: can.Message, t: float, logger: BusLogger) -> None:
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

    def _request_numbers(self) -> dict[str, dict[str | None, int]]:
        rq = self.codec["request"]
        out = {}
        for f, labels in REQUEST_LABELS.items():
            if f in rq.spec.signals:  # a field without a signal (an ECU with one target type) is not sent
                nums = rq.values_of(f)
                out[f] = {k: nums[lab] for k, lab in labels.items() if lab in nums}
        return out

    def _request_msg(self, step: RequestStep, target: float) -> can.Message:
        vals = {f: nums[getattr(step, f)] for f, nums in self._request_nums.items()}
        vals["target"] = target
        msg = self.codec["request"].encode(vals, self._req_counter.next(), timestamp=time.time())
        return msg

    def _event(self, kind: str, **fields) -> None:
        t = time.time()
        with self.lock:
            self.writer.write_json("/bench/events", int(t * 1e9), {"kind": kind, "t": t, **fields})

    def _live_line(self, logger: BusLogger) -> str:
        s = logger.latest.get("sensors", {})
        f = logger.latest.get("force", {})
        c = logger.latest.get("command", {})
        st = logger.latest.get("status", {})
        state = logger.states.labels.get(int(st.get("state", -1)), "?") if st else "-"
        return (f"angle {s.get('angle', math.nan):8.2f} rad  force {f.get('force', math.nan):8.0f} N  "
                f"current {s.get('current', math.nan):6.2f} A  duty {c.get('duty', math.nan):6.1f} %  {state}")

    # ------------------------------------------------------------ the run
    def run(self) -> RunResult:
        """Start everything under one ExitStack, run, judge; what was started is stopped on every path."""
        p, o = self.p, self.o
        log_path = log_path_for(o.log_path, o.out_dir, p.name, o.overwrite)
        warn_bus_load(self.console, self.db, p.station.bitrate)
        result = RunResult(outcome=ERROR, exit_code=EXIT_BENCH, log_path=log_path,
                           mode="lockstep" if o.lockstep else "realtime")
        with contextlib.ExitStack() as stack:
            self.interrupts = stack.enter_context(RunInterrupts())
            try:
                spec = self._open_bus(stack)
                self._open_log(stack, log_path, spec, result)
                self._run_logged(stack, spec, result)
            except KeyboardInterrupt:  # outside the timed part (starting, judging): the log, once open, says so
                if self.writer is None:
                    raise
                self.interrupts.taken()
                result.decide(self.interrupts.reason, True, self.interrupts.exit_code)
        return result

    def _run_logged(self, stack: contextlib.ExitStack, spec: BusSpec, result: RunResult) -> None:
        # the logger, the children and the floods: stopped (below, or by `stack` on any error) before judging
        running = stack.enter_context(contextlib.ExitStack())
        try:
            logger = self._start_logger(running)
            for ep in (self.plant, self.ecu):  # stopped the other way round: the ECU first
                running.callback(self._stop_endpoint, ep, result.reports)
            try:
                with _start_up_frozen(), bench_scheduling(rt.priority(self.rt_plan, "bench")) as got:
                    self.rt_got["bench"] = got
                    error, aborted = self._run_on_bus(self._bus, spec, logger, running), False
            except KeyboardInterrupt:
                self.interrupts.taken()
                error, aborted = self.interrupts.reason, True
            running.close()
            self._judge(result, logger, error, aborted)
        except HilError as exc:
            result.outcome, result.exit_code, result.error = ERROR, exc.exit_code, str(exc)
            raise

    def _open_bus(self, stack: contextlib.ExitStack) -> BusSpec:
        """The bus given, else vcan0, else an embedded bus in a process of its own; opened (closed by stack)."""
        if self.hub is not None:  # the turns engine: the bench is a node of its in-process bus
            spec = dataclasses.replace(TURN_BUS_SPEC, fd=self.p.station.fd)
            self._bus = self.hub.node("bench", fd=spec.fd)
            stack.callback(self.hub.close)  # every node, the parties' too, on every path
            return spec
        spec = self.o.bus or default_bus_spec()
        if spec is None:
            self.embedded = start_embedded_bus_process(rt_priority=rt.priority(self.rt_plan, "bus"))
            stack.callback(self.embedded.stop)
            spec = self.embedded.spec
            if self.placement is not None:
                place_process(self.embedded.pid, self.placement.chain)
        if self.p.station.fd and not spec.fd:  # [station] fd: this bus, and the children's (to_argv: --fd)
            spec = dataclasses.replace(spec, fd=True)
        # before any file is written: a bus that is not there is bad input
        self._bus = stack.enter_context(open_bus(spec))
        return spec

    def _diag_frames(self) -> dict[tuple[int, bool], str]:
        """The run's UDS frames by (ID, 29-bit), where it reads DTCs: logged and counted as diagnostics."""
        return self.diag.frames() if self.diag is not None else {}

    def _open_log(self, stack: contextlib.ExitStack, log_path: Path, spec: BusSpec, result: RunResult) -> None:
        """The MCAP writer; the stack writes the verdict (result, as it is then) and finishes the log."""
        p, o = self.p, self.o
        metadata = run_metadata(p, spec, embedded=self.embedded is not None, lockstep=o.lockstep, ecu=o.ecu,
                                plant=o.plant, placement=self.placement, tpn=self.torque_per_newton)
        if not o.lockstep:  # what each process got goes in the `rt` record once they run (_log_rt)
            metadata["rt"] = o.rt
        # a foreign DBC with the bench's frames added: the merge, so that the attachment describes every frame
        dbc_text = self.db.as_dbc_string().encode() if self.bench_frames else p.station.dbc.read_bytes()
        attachments = [(p.station.dbc.name, "text/x-dbc", dbc_text),
                       (p.path.name, "application/toml", p.text.encode())]
        fmu_attachments, fmu_meta = fmu_log_parts(p)  # an FMU plant: the FMU (or its SHA-256), which it was
        attachments += fmu_attachments
        metadata.update(fmu_meta)
        aliases = {self.codec[r].name: topic for r, topic in (("truth", "/plant/truth"),
                                                               ("internals", "/ecu/internals"),
                                                               ("thermal", "/plant/thermal")) if self.codec.get(r)}
        kw = dict(metadata=metadata, attachments=attachments, topic_aliases=aliases, profile_name=p.name,
                  raw_frames=self._diag_frames())
        with self.interrupts.deferred():  # a Ctrl-C now comes once the log that it must finish (ABORTED) has its finisher
            if self.hub is not None and hasattr(os, "fork"):  # the turns engine: logged and recorded on another CPU
                self.writer = WriterProcess(log_path, self.db, sink=recording_sink(self.codec, self._senders(),
                                                                                   self.states, self._diag_frames()),
                                            **kw)
            else:
                self.writer = RunLogWriter(log_path, self.db, **kw)
            stack.callback(self._finish_log, result)

    def _start_logger(self, running: contextlib.ExitStack) -> BusLogger:
        # record times are relative to this; the run's t0 comes later (lockstep: simulated time from 0)
        self.record.t0 = 0.0 if self.o.lockstep else time.time()
        logger = self._logger = BusLogger(self._bus, self.codec, self.writer, self.record, self._senders(), self.lock,
                                        self.states)
        if self.hub is not None:  # the turns engine: the bus hands it every frame, no thread
            if isinstance(self.writer, WriterProcess):  # its work in the log process (hil.bench.forked_logger)
                logger = self._logger = ForkedLogger(self.writer, self.codec, self.states)
            self._bus.on_frame = logger.handle
            return logger
        if self.placement is not None:  # the logger has a CPU of its own: it polls there
            logger.poll, logger.cpus = LOGGER_POLL, self.placement.bench
        if self.rt_plan:
            logger.rt_priority = self.rt_plan["bench"]
        logger.start()
        running.callback(logger.stop)
        return logger

    def _stop_endpoint(self, ep: Endpoint, reports: dict[str, dict]) -> None:
        rep = reports[ep.role] = ep.stop()
        write_plant_log(self.writer, self.lock, self._t0_wall, rep)  # an FMU's `log` variables, out of the report
        if ep.kind == INTERNAL:
            self._event("process_stop", process=ep.role, pid=ep.pid, report=rep)

    def _run_on_bus(self, bus: can.BusABC, spec: BusSpec, logger: BusLogger,
                    running: contextlib.ExitStack) -> str | None:
        """The timed part; returns an error text if the bench failed (a process died, no frames)."""
        for ep in (self.plant, self.ecu):  # side by side: each child's start-up is mostly its imports
            ep.launch(self.p.path, spec)
            if self.placement is not None and ep.pid is not None:
                place_process(ep.pid, self.placement.chain)
        for ep in (self.plant, self.ecu):
            self.interrupts.check()
            ep.wait_ready(self.o.ready_timeout)
            if ep.kind == INTERNAL:
                self._event("process_start", process=ep.role, pid=ep.pid, module=getattr(ep, "module", ""))
        if self.o.lockstep:
            return self._run_lockstep(bus, logger)
        self._log_rt()
        return self._await_first_frames(logger) or self._run_realtime(logger, running)

    def _log_rt(self) -> None:
        """What each process of a real-time run got (hil.rt): the log's `rt` record; a refusal said on the console."""
        got = self.rt_got = rt_record(self.plant, self.ecu, self.rt_got.get("bench", "SCHED_OTHER"),
                                      self.embedded.pid if self.embedded else None,
                                      rt.priority(self.rt_plan, "bus"))
        if self._logger is not None and self._logger.rt_got:
            got["bench"] += f"; logger thread {self._logger.rt_got}"
        with self.lock:
            self.writer.add_metadata("rt", got)
        for line in fallbacks(got) if self.rt_plan else ():
            self.console.print(f"[yellow]real time:[/] {line}: the run goes on at normal priority")

    def _await_first_frames(self, logger: BusLogger) -> str | None:
        """Until both endpoints' alive frames are on the bus; why not, if a child died meanwhile."""
        o = self.o
        deadline = time.monotonic() + o.first_frames_timeout
        need = {self.plant.alive_role, self.ecu.alive_role}
        while not need <= set(logger.first_seen):
            self.interrupts.check()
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
        return None

    def _run_realtime(self, logger: BusLogger, running: contextlib.ExitStack) -> str | None:
        """The requests on their clock for the profile's duration, the run watched between them."""
        p = self.p
        loop = RequestLoop(p.requests, p.duration, lambda t, step, changed: self._send_step(t, step, changed, logger))
        t0 = loop.t0
        self.run_offset = t0 - self.record.t0
        self._t0_wall = logger.t0 = t0
        self._event("run_start", t0=t0)
        for f in p.faults:
            if f.kind == "flood":
                fl = FloodThread(Flood(f), t0, lambda m: self._send_frame(m, logger))
                fl.start()
                running.callback(fl.stop)
        if self.restbus:
            rb = RestbusThread(self.restbus, t0, lambda m: self._send_frame(m, logger))
            rb.start()
            running.callback(rb.stop)
        clearing = self._clear_dtcs_soon(logger)
        with self._progress() as progress:
            task = progress.add_task(p.name, total=p.duration, live="")

            def watch(t: float) -> str | None:
                why = self._watch(t, logger)
                if why is None:
                    progress.update(task, completed=min(t, p.duration), live=self._live_line(logger))
                return why

            why = loop.run(watch)
            if why is None:
                progress.update(task, completed=p.duration, live=self._live_line(logger))
        if clearing is not None:
            clearing.join()
        if why is None:
            self._read_dtcs(logger)
        return why

    def _clear_dtcs_soon(self, logger: BusLogger) -> threading.Timer | None:
        """An external ECU's DTCs cleared CLEAR_AT into the run (hil.bench.dtc_read.clear_dtcs), off the
        request loop's thread; None where there is nothing to clear (no [diag], the virtual ECU)."""
        if self.diag is None or self.ecu.kind == INTERNAL or not self.diag.clear_at_start:
            return None
        timer = threading.Timer(CLEAR_AT, clear_dtcs, (self.diag, logger, lambda m: self._send_frame(m, logger),
                                                       self._event))
        timer.daemon = True
        timer.start()
        return timer

    def _read_dtcs(self, logger: BusLogger) -> None:
        """The ECU's DTCs at the end of the run, the loop still closed (hil.bench.dtc_read)."""
        if self.diag is None:
            return
        killed = [f for f in self.p.faults if f.kind == "kill" and f.target == "ecu" and f.index in self.fault_starts]
        if killed:  # nobody to ask: not worth the timeout
            self.dtc_readout = DtcReadout(error=f"not asked: the ECU was killed (faults[{killed[0].index}])")
            return

        def log_json(topic: str, t_ns: int, obj: dict) -> None:
            with self.lock:
                self.writer.write_json(topic, t_ns, obj)

        self.dtc_readout = read_dtcs(self.diag, logger, lambda m: self._send_frame(m, logger), log_json)

    def _progress(self) -> Progress:
        live = self.o.live and self.console.is_terminal
        return Progress(TextColumn("[bold]{task.description}"), BarColumn(), TextColumn("{task.percentage:>3.0f}%"),
                        TimeElapsedColumn(), TextColumn("{task.fields[live]}"), console=self.console,
                        disable=not live, transient=False)

    def _send_step(self, t: float, step: RequestStep, changed: bool, logger: BusLogger) -> None:
        """The request in force at run time t; a new one is also kept and logged as an event."""
        target = step.target_at(t)
        self._send_request(self._request_msg(step, target), t, logger)
        self.demand.append((t, target))
        if changed:
            self.sent_requests.append((t, step.mode, target, step.target_type))
            self._event("request", t=t, mode=step.mode, target=step.target,
                        target_type=step.target_type, controller=step.controller)

    def _watch(self, t: float, logger: BusLogger) -> str | None:
        """The bench's faults due at run time t, and why the run must end now (the bus, a child), or None."""
        self.interrupts.check()
        if logger.error is not None:
            return f"bus failed during the run: {logger.error}"
        if self.p.faults:
            self._poll_faults(t)
            if self.req_gate:
                for m in self.req_gate.due(t):
                    self._send_frame(m, logger)
        now = self._t0_wall + t
        timeout = self.o.silence_timeout
        for ep in (self.plant, self.ecu):
            why = ep.dead()
            if why:
                self._event("process_died", process=ep.role, pid=ep.pid, t=t, detail=why)
                return f"{why}; noticed {t:.3f} s into the run"
            if ep.role in self._faulted:  # killed or stalled on purpose: its silence is the fault's
                continue
            quiet = logger.latest_bus_time - logger.last_seen.get(ep.alive_role, logger.latest_bus_time)
            if now - logger.last_rx_wall > 5 * timeout:  # nothing at all: the bus is gone
                quiet = now - logger.last_rx_wall
            if quiet > timeout:
                self._event("endpoint_silent", process=ep.role, t=t, quiet_s=quiet)
                return (f"the {ep} went silent: no {self.codec[ep.alive_role].name} frame for "
                        f"{quiet:.2f} s, at {t:.2f} s into the run")
        return None

    def _send_due(self, t: float, logger: BusLogger) -> None:
        """The bench's own frames due at tick time t before its requests: held requests, the rest bus."""
        for m in (*(self.req_gate.due(t) if self.req_gate else ()), *self.restbus.due(t, self._t0_wall + t)):
            self._send_frame(m, logger)

    def _run_lockstep(self, bus: can.BusABC, logger: BusLogger) -> str | None:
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
                self._send_due(t, logger)
            elif self.sync.bench:
                self._send_frame(sync_frame(self.sync_id, "bench"), logger)

        ls = logger.lockstep = _LockstepDriver(p, send, turn if p.faults or self.restbus else None)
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
        with progress:
            task = progress.add_task(f"{p.name} (lockstep)", total=p.duration, live="")
            error = self._pump_turns(ls, logger, progress, task) if self.hub else self._watch_lockstep(
                ls, logger, progress, task)
            if error is not None:
                return error
            progress.update(task, completed=p.duration, live=self._live_line(logger))
        # after the last compared tick: the run's frames before it are as they were
        if self.hub is None:
            self._read_dtcs(logger)
        else:
            self._pumped(self._read_dtcs, logger)
        return None

    def _watch_lockstep(self, ls: _LockstepDriver, logger: BusLogger, progress: Progress, task) -> str | None:
        """The processes engine: the logger thread drives the turns; here the children are watched."""
        dt = ls.dt
        stall = max(5.0, 5 * self.o.silence_timeout)
        while not ls.done.wait(0.05):
            self.interrupts.check()
            if logger.error is not None:
                return f"bus failed during the run: {logger.error}"
            for ep in (self.plant, self.ecu):
                why = ep.dead()
                if why:
                    self._event("process_died", process=ep.role, pid=ep.pid, t=ls.tick * dt, detail=why)
                    return f"{why}; noticed {ls.tick * dt:.3f} s into the run (tick {ls.tick})"
            quiet = time.time() - logger.last_rx_wall
            if quiet > stall:
                return self._stalled(ls, logger, quiet)
            progress.update(task, completed=min(ls.tick * dt, self.p.duration), live=self._live_line(logger))
        return None

    def _stalled(self, ls: _LockstepDriver, logger: BusLogger, quiet: float) -> str:
        t = ls.tick * ls.dt
        waiting = "command" if logger.latest_bus_time >= t else "sensor"
        self._event("lockstep_stalled", t=t, quiet_s=quiet)
        return (f"the lockstep run stalled at tick {ls.tick} ({t:.3f} s): no frame on the bus for {quiet:.1f} s "
                f"(waiting for a {waiting} frame)")

    def _pump_turns(self, ls: _LockstepDriver, logger: BusLogger, progress: Progress, task) -> str | None:
        """The turns engine: this thread hands the TurnBus's frames to the parties until the last tick.

        An empty queue before the end is a stall: every party waits for a frame nobody will send."""
        hub, step = self.hub, max(1, LIVE_FRAMES)
        while not ls.done.is_set():
            self.interrupts.check()
            if hub.pump(step) == 0:
                return self._stalled(ls, logger, 0.0)
            self.writer.flush()  # what ran so far is in the log, whatever happens next
            progress.update(task, completed=min(ls.tick * ls.dt, self.p.duration), live=self._live_line(logger))
        return None

    def _pumped(self, work: Callable[[BusLogger], None], logger: BusLogger) -> None:
        """Run work (the end-of-run DTC read, which waits for answers) in a thread while this one pumps the TurnBus."""
        failed: list[BaseException] = []

        def target() -> None:
            try:
                work(logger)
            except BaseException as exc:  # handed to the caller's thread below
                failed.append(exc)

        worker = threading.Thread(target=target, name="hil-turns-work", daemon=True)
        worker.start()
        while worker.is_alive():
            self.interrupts.check()
            if not self.hub.pump():
                worker.join(PUMP_IDLE)
        if failed:
            raise failed[0]

    # ------------------------------------------------------------ the outcome
    def _judge(self, result: RunResult, logger: BusLogger, error: str | None, aborted: bool) -> None:
        """Metrics, verdicts and the outcome, once the children and the logger have stopped."""
        p, o = self.p, self.o
        if isinstance(logger, ForkedLogger):  # the record was kept in the log process
            logger.collect(self.record)
        if logger.error is not None and error is None:
            error = f"bus failed during the run: {logger.error}"
        cuts = self._plant_cuts = [(float(t), float(a)) for t, a in
                                   result.reports.get("plant", {}).get("duty_cuts", []) if t is not None]
        for t, a in cuts:
            if 0.0 <= t <= p.duration:
                self._event_at(t, {"kind": "plant_cut", "t": t, "after_s": a,
                                   "detail": "the plant cut the duty: no valid command for its command timeout"})
        model_range = result.reports.get("plant", {}).get("model_range")
        if model_range:  # the plant's model driven beyond where it is valid (FIXEWB: G(s) past its identified force)
            self._event_at(float(model_range["t"]), {"kind": "plant_model_range", **model_range})
        result.metrics = self._metrics(result.reports)
        ro = self.dtc_readout
        if ro is not None and ro.error is None:
            result.metrics["dtcs"] = ro.codes
        result.verdicts = evaluate(p.verdicts, result.metrics, {"ecu_fault_code": self._fault_labels},
                                   dtc_error=None if ro is None else ro.error)
        if error is None and not aborted and not o.lockstep:
            error = self._lost_real_time(result.metrics)
        result.rt = self.rt_got
        ls = logger.lockstep
        if ls is not None and ls.wall_start is not None:
            result.sim_s = ls.tick * ls.dt
            result.wall_s = (ls.wall_end or time.time()) - ls.wall_start
        result.decide(error, aborted, self.interrupts.exit_code)

    def _metrics(self, reports: dict[str, dict]) -> dict[str, float]:
        """compute_metrics on the record, the run's times moved into the record's; the children's loop figures."""
        p, off = self.p, self.run_offset
        injected, gaps = self._fault_windows()
        metrics = compute_metrics(self.record, [(t + off, m, v, tt) for t, m, v, tt in self.sent_requests],
                                  start=off, end=off + p.duration, bitrate=p.station.bitrate,
                                  frame_period=p.plant.frame_period,
                                  demand=[(t + off, v) for t, v in self.demand],
                                  torque_per_newton=self.torque_per_newton,
                                  faults=[(s + off, None if e is None else e + off) for s, e in injected],
                                  timing_gaps=[(a + off, b + off) for a, b in gaps],
                                  plant_cuts=[(t + off, a) for t, a in self._plant_cuts], states=self.states,
                                  absent=self.absent)
        if self.o.lockstep:  # no timing in simulated time, and wall-clock figures would make two runs differ
            return timing_free(metrics)
        return {**metrics, **loop_metrics(reports)}

    def _lost_real_time(self, metrics: dict[str, float]) -> str | None:
        """Where both endpoints are internal, whether the machine, not the ECU, broke the run (hil.bench.outcome)."""
        if self.ecu.kind != INTERNAL or self.plant.kind != INTERNAL:
            return None
        p, logger = self.p, self._logger
        reported = logger is not None and ecu_reported(logger.state_changes, logger.t0, p.duration,
                                                       self._fault_labels, "REQUEST_TIMEOUT")
        facts = RealTimeFacts(request_gap_max=self.request_gap_max, request_timeout=p.ecu.request_timeout,
                              sensor_timeout=p.ecu.sensor_timeout, frame_period=p.plant.frame_period,
                              duration=p.duration, ecu_request_timeout=reported,
                              first_fault=min(self.fault_starts.values(), default=p.duration),
                              plant_cuts=tuple(self._plant_cuts))
        return lost_real_time(facts, metrics)

    def _finish_log(self, result: RunResult) -> None:
        t = int(time.time() * 1e9)
        changes = self._logger.run_state_changes() if self._logger is not None else []
        verdict = verdict_record(result, self.p.name, self.record.e2e_counters(), changes)
        try:
            with self.lock:
                self.writer.write_json("/bench/verdict", t, verdict)
        finally:
            self.writer.close()


def print_result(console: Console, profile: Profile, res: RunResult) -> None:
    """The run's table (hil.run_table: its verdicts, its metrics, the bench's figures dimmed) and its lines."""
    record = {"outcome": res.outcome, "verdicts": [v.as_dict() for v in res.verdicts],
              "metrics": metric_entries(res)}
    console.print(run_table(record, f"{profile.name}: {res.outcome}", OUTCOME_STYLE.get(res.outcome)))
    for v in res.verdicts:
        if v.detail:
            console.print(f"[red]{v.metric}:[/] {escape(v.detail)}")
    if res.speedup:
        console.print(f"lockstep: {res.sim_s:.3f} s simulated in {res.wall_s:.3f} s of wall time "
                      f"({res.speedup:.1f}x real time)")
    if res.rt:
        console.print(f"scheduling: {summary(res.rt)}")
    if res.error:
        console.print(f"[red]bench error:[/] {escape(res.error)}")
    console.print(f"log: {res.log_path}")


__all__ = ["BenchRun", "RunOptions", "RunResult", "print_result", "BusError", "FAIL"]
