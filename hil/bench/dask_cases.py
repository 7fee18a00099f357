"""The `dask` executor: a suite's cases as tasks on a Dask distributed cluster (`hil suite --executor dask`).

Each case is one task that runs the whole case on its worker: `hil run` as a subprocess in a
temporary folder there, its profile and every file the profile names (its DBC) rebuilt under
that folder in their relative layout, so relative paths resolve as they do here. The task
returns the log, stdout and stderr as bytes and the exit code, and the launcher writes them
where the suite expects them: no shared filesystem is assumed.

What the suite's loop asks of a running case maps onto the cluster so:

- Started: the task logs an event (topic per suite) when it starts on a worker; until then
  the case is queued and its deadline does not run. A worker lost mid-case: the scheduler
  runs the task again elsewhere (up to `distributed.scheduler.allowed-failures` times, 3 by
  default; then the case is an ERROR row naming KilledWorker), with a fresh deadline.
- Signals: SIGINT/SIGTERM/SIGKILL go to the case's process group on its worker
  (`Client.run`); SIGKILL also cancels the task. A case not started yet is cancelled and is
  a NOT_RUN row (Ctrl-C cancels what is queued; the running cases finish their logs as
  ABORTED, as local ones do).
- On the worker the subprocess has a timeout of its own (the suite's, plus the time the
  suite takes to escalate, plus 10 s) and is killed, process group and all, when its task
  is cancelled (or its client went away); a worker that dies interrupts it (PR_SET_PDEATHSIG).

`distributed` is optional (`pip install 'brake-hil[cluster]'`), imported only when used; so is the
rest of the bench: `hil` imports this module to list its executors, every command would pay for it.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path, PurePosixPath
from typing import Any

from hil.bench.case_launch import (
    LAUNCHERS,
    CaseFiles,
    RunningCase,
    _interrupt_when_parent_dies,
    case_env,
    hil_run_argv,
)
from hil.errors import EXIT_BENCH, InputError

INSTALL = "pip install 'brake-hil[cluster]'"
CONNECT_TIMEOUT = 5.0  # s: an unreachable scheduler is bad input within a few seconds


@dataclass(frozen=True)
class CaseJob:
    """What travels to the worker: one case, whole."""

    key: str  # the task's key, unique in the cluster
    origin: str  # the folder here that `files` are relative to (for the messages that come back)
    name: str  # the case's name (its log's file name)
    topic: str  # the suite's event topic ("started on WORKER")
    profile: str  # the profile's path in `files`
    files: dict[str, bytes]  # relative path (POSIX) -> content: the profile and every file it names
    args: tuple[str, ...]  # `hil run` flags after the profile (--set as given; no CPU, no bus: the worker's)
    timeout: float  # s: the worker's own limit on the subprocess
    kill_wait: float  # s between SIGINT, SIGTERM and SIGKILL at that limit


@dataclass(frozen=True)
class CaseOutput:
    """What comes back: the case's files as bytes and how `hil run` ended."""

    log: bytes | None
    stdout: bytes
    stderr: bytes
    code: int
    worker: str
    folder: str  # where the worker rebuilt the job's files
    out: str  # where it wrote the log


# ---------------------------------------------------------------- here: what a case needs to travel

def profile_files(profile: Any) -> list[Path]:
    """Every file a loaded Profile names by path (its DBC, ...), not the profile itself nor the bench's
    own DBC (every install has that one)."""
    from hil.can.codec import DEFAULT_DBC  # (late: `hil` imports this module to list its executors)

    found: dict[Path, None] = {}

    def walk(obj: Any) -> None:
        if isinstance(obj, Path):
            found[obj.resolve()] = None
        elif dataclasses.is_dataclass(obj) and not isinstance(obj, type):
            for f in dataclasses.fields(obj):
                walk(getattr(obj, f.name))
        elif isinstance(obj, dict):
            for v in obj.values():
                walk(v)
        elif isinstance(obj, (list, tuple)):
            for v in obj:
                walk(v)

    for f in dataclasses.fields(profile):
        if f.name != "path":
            walk(getattr(profile, f.name))
    return [p for p in found if p != DEFAULT_DBC.resolve() and p.is_file()]


def _flag_values(args: Sequence[str], flag: str) -> list[str]:
    return [args[i + 1] for i, a in enumerate(args[:-1]) if a == flag]


def _without(args: Sequence[str], flag: str) -> list[str]:
    """args without `flag VALUE` (a flag taking one value)."""
    out, skip = [], False
    for a in args:
        if skip:
            skip = False
        elif a == flag:
            skip = True
        else:
            out.append(a)
    return out


def case_job(name: str, run_args: Sequence[str], timeout: float, kill_wait: float, topic: str) -> CaseJob:
    """The job of one case from its `hil run` arguments (the profile first; --chain-cpu is this machine's
    and dropped: the worker places the chain on its own CPUs)."""
    from hil.profile import load_profile  # (late: 0.8 s of imports that every `hil` command would pay)

    profile = Path(run_args[0]).resolve()
    loaded = load_profile(profile, _flag_values(run_args, "--set"))
    files = [profile, *profile_files(loaded)]
    root = Path(os.path.commonpath([f.parent for f in files]))
    return CaseJob(key=f"hil-case-{name}-{uuid.uuid4().hex[:12]}", origin=str(root), name=name, topic=topic,
                   profile=profile.relative_to(root).as_posix(),
                   files={f.relative_to(root).as_posix(): f.read_bytes() for f in files},
                   args=tuple(_without(run_args[1:], "--chain-cpu")),
                   timeout=timeout + 3 * kill_wait + 10.0, kill_wait=kill_wait)


# ---------------------------------------------------------------- there: the task on a worker

_RUNNING: dict[str, subprocess.Popen] = {}  # task key -> its `hil run`, in this worker process
_RUNNING_LOCK = threading.Lock()


def rebuild(folder: Path, job: CaseJob) -> Path:
    """The job's files under folder in their relative layout; the profile's path there."""
    for rel, data in job.files.items():
        parts = PurePosixPath(rel).parts
        if PurePosixPath(rel).is_absolute() or ".." in parts:
            raise ValueError(f"a case's file must lie below its folder, got {rel!r}")
        dst = folder.joinpath(*parts)
        dst.parent.mkdir(parents=True, exist_ok=True)
        dst.write_bytes(data)
    return folder.joinpath(*PurePosixPath(job.profile).parts)


@contextlib.contextmanager
def chain_slot() -> Iterator[int]:
    """A job slot unique on this machine while the case runs (a file lock), so cases of several workers on
    one machine get their lockstep chains on different CPUs (hil.affinity.plan)."""
    import fcntl  # (POSIX; a worker's)

    folder = Path(tempfile.gettempdir()) / f"hil-chain-slots-{os.getuid()}"
    folder.mkdir(exist_ok=True)
    fd, slot = None, 0
    for n in range(256):
        fd = os.open(folder / f"{n}.lock", os.O_CREAT | os.O_RDWR, 0o600)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            slot = n
            break
        except OSError:
            os.close(fd)
            fd = None
    try:
        yield slot
    finally:
        if fd is not None:
            os.close(fd)  # (the lock goes with it)


@contextlib.contextmanager
def worker_bus() -> Iterator[list[str]]:
    """Bus flags for a case here: none (`hil run` starts its own embedded bus), or, where vcan0 is the
    default and other cases may run beside this one, an embedded bus of the case's own."""
    from hil.can.bus import default_bus_spec  # (late, as every import of the worker's side)
    from hil.can.embedded_process import start_embedded_bus_process

    if default_bus_spec() is None:
        yield []
        return
    bus = start_embedded_bus_process()
    try:
        yield bus.spec.to_argv()
    finally:
        bus.close()


def signal_case(key: str, sig: int) -> bool:
    """On a worker (`Client.run`): sig to the process group of the case with task `key`, if it runs here."""
    with _RUNNING_LOCK:
        proc = _RUNNING.get(key)
        if proc is None or proc.returncode is not None:
            return False
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(proc.pid, sig)
        return True


def _leader_exited(pid: int) -> bool:
    """Has it exited? Not reaped, so the process group stays ours while we clean it up."""
    try:
        return os.waitid(os.P_PID, pid, os.WEXITED | os.WNOHANG | os.WNOWAIT) is not None
    except ChildProcessError:
        return True


def watch(proc: subprocess.Popen, job: CaseJob, wanted: Any) -> None:
    """Until `hil run` exits: past the job's timeout SIGINT, SIGTERM, SIGKILL to its group; SIGKILL at once
    when nobody wants the result (the task was cancelled, its client is gone)."""
    limit, stage = time.monotonic() + job.timeout, 0
    while not _leader_exited(proc.pid):
        now = time.monotonic()
        if not wanted():
            signal_case(job.key, signal.SIGKILL)
            limit, stage = now + job.kill_wait, 3
        elif now >= limit:
            stage += 1
            signal_case(job.key, {1: signal.SIGINT, 2: signal.SIGTERM}.get(stage, signal.SIGKILL))
            limit = now + job.kill_wait
        time.sleep(0.05)


def run_hil(argv: list[str], files: CaseFiles, job: CaseJob, wanted: Any) -> int:
    """`hil run` in its own process group, watched; whatever it left in its group killed; its exit code."""
    linux = sys.platform.startswith("linux")
    with open(files.stdout, "wb") as out, open(files.stderr, "wb") as err:
        proc = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=out, stderr=err, env=case_env(),
                                start_new_session=True, preexec_fn=_interrupt_when_parent_dies if linux else None)
    with _RUNNING_LOCK:
        _RUNNING[job.key] = proc
    try:
        watch(proc, job, wanted)
    finally:
        with _RUNNING_LOCK:
            _RUNNING.pop(job.key, None)
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(proc.pid, signal.SIGKILL)  # what the case left behind (the leader is a zombie, not reaped)
        proc.wait()
    return proc.returncode


def run_case(job: CaseJob) -> CaseOutput:
    """The task: the whole case on this worker, in a temporary folder; its files come back as bytes."""
    import distributed  # (the optional cluster package: a worker has it)

    from hil.affinity import plan  # (late, as every import of the worker's side)

    worker = distributed.get_worker()
    worker.log_event(job.topic, {"key": job.key, "worker": worker.address})

    def wanted() -> bool:
        ts = worker.state.tasks.get(job.key)
        return ts is not None and ts.state in ("executing", "long-running")

    with tempfile.TemporaryDirectory(prefix="hil-case-") as tmp, chain_slot() as slot, worker_bus() as bus_argv:
        folder, out = Path(tmp).resolve() / "files", Path(tmp).resolve() / "out"
        profile = rebuild(folder, job)
        out.mkdir()
        files = CaseFiles(log=out / f"{job.name}.mcap", stdout=out / "stdout.txt", stderr=out / "stderr.txt")
        placement = plan(slot=slot)
        chain = ["--chain-cpu", str(min(placement.chain))] if placement is not None else []
        code = run_hil(hil_run_argv([str(profile), *job.args, *chain, *bus_argv], files), files, job, wanted)
        return CaseOutput(log=files.log.read_bytes() if files.log.exists() else None,
                          stdout=files.stdout.read_bytes(), stderr=files.stderr.read_bytes(), code=code,
                          worker=worker.address, folder=str(folder), out=str(out))


# ---------------------------------------------------------------- here: the launcher and its cases

class DaskCase(RunningCase):
    """One case submitted to the cluster: queued, then running on a worker, then its files here."""

    def __init__(self, launcher: DaskLauncher, case: Any, files: CaseFiles, timeout: float, slot: int,
                 future: Any, key: str, origin: str = ""):
        super().__init__(case, files, timeout, slot)
        self.launcher, self.future, self.key, self.origin = launcher, future, key, origin
        self.worker: str | None = None  # where it runs (the latest start: a lost worker's case runs again)
        self._seen: tuple[float, str] | None = None
        self.not_run: str | None = None  # cancelled before it started anywhere: the suite's NOT_RUN row
        self._there: tuple[tuple[str, str], ...] = ()  # (its worker's folder, the one here) once it is back

    def _follow(self) -> None:
        """Its deadline runs from its latest start on a worker; queued, it does not run yet."""
        seen = self.launcher.started.get(self.key)
        if seen is None:
            if self.stage == 0:
                self.started = time.monotonic()
                self.deadline = self.started + self.timeout
        elif seen != self._seen:
            self._seen, self.worker = seen, seen[1]
            self.started = seen[0]
            if self.stage == 0:
                self.deadline = self.started + self.timeout

    def exited(self) -> bool:
        self._follow()
        return self.future.done()

    def signal_group(self, sig: int) -> None:
        """To its process group on its worker; SIGKILL cancels the task too. Queued: cancelled (NOT_RUN)."""
        if self.future.done():
            return
        self._follow()
        if self.worker is None:
            self.not_run = ("not run: the suite was interrupted" if self.interrupted
                            else "not run: cancelled before it started on a worker")
            self.launcher.cancel(self.future)
            return
        self.launcher.signal(self.worker, self.key, sig)
        if sig == signal.SIGKILL:
            self.launcher.cancel(self.future)

    def wait_code(self) -> int | None:
        """Its files written here from what the task returned; its exit code (the task failed: 3)."""
        if not self.future.done():
            self.launcher.wait(self.future, 10.0)
        status = self.future.status
        try:
            if status == "finished":
                out: CaseOutput = self.future.result(timeout=60)
                if out.log is not None:
                    self.files.log.write_bytes(out.log)
                self._there = ((out.folder, self.origin), (out.out, str(self.files.log.parent)))
                self.files.stdout.write_bytes(self.local_paths(out.stdout.decode(errors="replace")).encode())
                self.files.stderr.write_bytes(self.local_paths(out.stderr.decode(errors="replace")).encode())
                self.worker = out.worker
                return out.code
            if status == "cancelled":
                if self.not_run is None:
                    self._say(f"the case was stopped on its worker {self.worker} and its task cancelled")
                return -signal.SIGKILL
            if status == "pending":
                return None
            exc = self.future.exception(timeout=60)
        except Exception as caught:  # noqa: BLE001  (a result that does not come back is this case's ERROR)
            exc = caught
        self._say(f"the case's task failed on the cluster: {type(exc).__name__}: {exc}")
        return EXIT_BENCH

    def reap(self) -> int | None:
        """Also releases its future: the cluster forgets its result."""
        try:
            return super().reap()
        finally:
            self.future.release()

    def local_paths(self, text: str) -> str:
        """The worker's folders in a message of the case as this machine's, so it reads as a local run's
        (the log itself keeps the worker's)."""
        for there, here in self._there:
            text = text.replace(there, here)
        return text

    def _say(self, text: str) -> None:
        self.files.stderr.write_text(f"hil suite: error: {text}\n", encoding="utf-8")


class DaskLauncher:
    """Cases as tasks of a Dask cluster: all of them submitted at once, the scheduler places them."""

    def __init__(self, scheduler: str, kill_wait: float = 5.0, console: Any = None,
                 connect_timeout: float = CONNECT_TIMEOUT):
        import concurrent.futures
        distributed = _distributed()
        self.kill_wait = kill_wait
        try:
            self.client = distributed.Client(scheduler, timeout=connect_timeout, set_as_default=False)
        except Exception as exc:  # noqa: BLE001  (OSError, TimeoutError, ValueError of a bad address...)
            raise InputError(f"cannot connect to the Dask scheduler at {scheduler}: {type(exc).__name__}: {exc}",
                             key="--scheduler", expected="the address of a running `dask scheduler`, "
                             "e.g. tcp://127.0.0.1:8786") from None
        self.topic = f"hil-suite-{uuid.uuid4().hex}"
        self.started: dict[str, tuple[float, str]] = {}  # task key -> (when here, worker) of its latest start
        self.client.subscribe_topic(self.topic, self._on_event)
        self._requests = concurrent.futures.ThreadPoolExecutor(max_workers=1, thread_name_prefix="hil-dask")  # never blocks the loop
        workers = self.client.scheduler_info().get("workers", {})
        if console is not None and not workers:
            console.print(f"[yellow]the scheduler at {scheduler} has no workers yet:[/] the cases wait for one")

    def _on_event(self, event: tuple[float, dict[str, Any]]) -> None:
        msg = event[1]
        self.started[msg["key"]] = (time.monotonic(), msg["worker"])

    def start(self, case: Any, run_args: Sequence[str], files: CaseFiles, timeout: float,
              slot: int = 0) -> RunningCase:
        files.clear()
        job = case_job(case.name, run_args, timeout, self.kill_wait, self.topic)
        future = self.client.submit(run_case, job, key=job.key, pure=False, retries=0)
        return DaskCase(self, case, files, timeout, slot, future, job.key, job.origin)

    def signal(self, worker: str, key: str, sig: int) -> None:
        self._requests.submit(self.client.run, signal_case, key, int(sig), workers=[worker], on_error="ignore")

    def cancel(self, future: Any) -> None:
        self._requests.submit(future.cancel)

    def wait(self, future: Any, timeout: float) -> None:
        with contextlib.suppress(Exception):
            _distributed().wait([future], timeout=timeout)

    def close(self) -> None:
        self._requests.shutdown(wait=True)
        with contextlib.suppress(Exception):
            self.client.unsubscribe_topic(self.topic)
        with contextlib.suppress(Exception):
            self.client.close(timeout=10)


def _distributed() -> Any:
    try:
        import distributed  # (optional: the `cluster` extra)
    except ImportError:
        raise InputError("--executor dask needs the `distributed` package, which is not installed",
                         key="--executor", expected=INSTALL) from None
    return distributed


def dask_launcher(opts: Any) -> DaskLauncher:
    """The launcher of `hil suite --executor dask --scheduler ADDRESS` (SuiteOptions)."""
    if not opts.scheduler:
        raise InputError("--executor dask needs the cluster's scheduler", key="--scheduler",
                         expected="--scheduler tcp://HOST:PORT, the address a `dask scheduler` prints")
    if opts.bus_argv or opts.own_buses:
        raise InputError("a bus given is this machine's; on a cluster each case runs on a bus of its worker",
                         key="--executor", expected="no bus flags with --executor dask")
    _distributed()
    return DaskLauncher(opts.scheduler, kill_wait=opts.kill_wait, console=opts.console)


LAUNCHERS["dask"] = dask_launcher

__all__ = ["CaseJob", "CaseOutput", "DaskCase", "DaskLauncher", "case_job", "dask_launcher", "profile_files",
           "run_case"]
