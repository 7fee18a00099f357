"""A warm start for a suite's cases: one process imports the bench once, then forks a fresh `hil run` per case.

`python -m hil.cli.fork_server` (started by the suite, hil.bench.warm_launch) imports what a
case needs (the CLI, the runner, the plant, the virtual ECU, numpy, cantools, mcap) and waits
for work on stdin, one JSON line each:

    {"op": "run", "id": N, "argv": [...], "stdout": PATH, "stderr": PATH, "env": {...}, "cwd": DIR}
    {"op": "reap", "pid": PID}

and answers on stdout, one JSON line each: {"started": N, "pid": PID}, {"exited": PID} (the
case's process has ended; not reaped, so its process group stays the suite's to clean up),
{"reaped": PID, "rc": CODE} (as subprocess gives it: -N for a signal) and {"failed": N,
"error": TEXT} (it could not be forked).

Each case is a fork of the server that has imported, never run, anything: it starts from the
same state every time (nothing of an earlier case is in it), in its own session (process group
= its pid), with its stdin on /dev/null and its output in its files; SIGINT reaches it if the
server dies (Linux PR_SET_PDEATHSIG), and the server dies when the suite does (its stdin closes).
The server forks from its only thread.
"""

from __future__ import annotations

import contextlib
import gc
import importlib
import json
import os
import select
import signal
import sys
from typing import Any

from hil.cli.main import build_parser, main

#: what a case imports, imported once here (a module missing is a case's own error later, not the server's)
PRELOAD = ("hil.bench.runner", "hil.bench.turn_parties", "hil.plant.process", "ecu_sim.ecu",
           "ecu_sim.controllers", "hil.log.writer_process",
           "numpy.ma",  # (numpy loads it on a run's first percentile: 24 ms of every case's judging)
           "numpy.random")  # (the plant's noise: loaded lazily by numpy, else in every case)


def preload() -> None:
    for name in PRELOAD:
        with contextlib.suppress(ImportError):
            importlib.import_module(name)
    build_parser(["run"])  # the run command's module, as a case's `hil run` builds it
    with contextlib.suppress(Exception):  # the bench's DBC, parsed once for every case's profile checks
        importlib.import_module("hil.profile").default_dbc()
    # what was imported, out of the collector's reach: a case's collections (the bench's own gc.collect at its
    # start among them) then never walk, and so never copy, the server's pages (~70 ms a case here)
    gc.collect()
    gc.freeze()


def _say(obj: dict[str, Any]) -> None:
    sys.stdout.write(json.dumps(obj) + "\n")
    sys.stdout.flush()


def _interrupt_when_parent_dies() -> None:
    import ctypes  # (Linux only, in the forked case)

    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGINT, 0, 0, 0)  # PR_SET_PDEATHSIG


def _case(req: dict[str, Any]) -> int:
    """In the forked child: become the case's `hil run` and return its exit code."""
    os.setsid()
    if sys.platform.startswith("linux"):
        _interrupt_when_parent_dies()
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGCHLD):
        signal.signal(sig, signal.SIG_DFL)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    devnull = os.open(os.devnull, os.O_RDONLY)
    out = os.open(req["stdout"], os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
    err = os.open(req["stderr"], os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
    for fd, target in ((devnull, 0), (out, 1), (err, 2)):
        os.dup2(fd, target)
        os.close(fd)
    os.environ.clear()
    os.environ.update(req["env"])
    os.chdir(req["cwd"])
    sys.argv = ["hil", *req["argv"]]
    try:
        rc = main(req["argv"])
    except SystemExit as exc:  # argparse's exit
        rc = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 2)
    except KeyboardInterrupt:
        rc = 130
    with contextlib.suppress(Exception):
        sys.stdout.flush()
        sys.stderr.flush()
    return rc


class Server:
    def __init__(self) -> None:
        self.live: set[int] = set()  # forked, not reported exited
        self.ended: set[int] = set()  # reported exited, not reaped

    def run(self, req: dict[str, Any]) -> None:
        try:
            pid = os.fork()
        except OSError as exc:
            _say({"failed": req.get("id"), "error": f"{type(exc).__name__}: {exc}"})
            return
        if pid == 0:
            code = 3
            try:
                code = _case(req)
            finally:
                os._exit(code if isinstance(code, int) and 0 <= code < 256 else 3)
        self.live.add(pid)
        _say({"started": req.get("id"), "pid": pid})

    def watch(self) -> None:
        for pid in list(self.live):
            try:
                done = os.waitid(os.P_PID, pid, os.WEXITED | os.WNOHANG | os.WNOWAIT) is not None
            except ChildProcessError:
                done = True
            if done:
                self.live.discard(pid)
                self.ended.add(pid)
                _say({"exited": pid})

    def reap(self, pid: int) -> None:
        try:
            _, status = os.waitpid(pid, 0)
            rc: int | None = os.waitstatus_to_exitcode(status)
        except ChildProcessError:
            rc = None
        self.live.discard(pid)
        self.ended.discard(pid)
        _say({"reaped": pid, "rc": rc})

    def stop(self) -> None:
        """The suite is gone: its running cases finish their logs as ABORTED (SIGINT), then are reaped."""
        for pid in self.live:
            with contextlib.suppress(OSError):
                os.killpg(pid, signal.SIGINT)
        for pid in list(self.live | self.ended):
            with contextlib.suppress(ChildProcessError):
                os.waitpid(pid, 0)


def serve() -> int:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the suite's to handle; it tells the cases
    preload()
    server = Server()
    _say({"ready": os.getpid()})
    stdin = sys.stdin.buffer
    buf = b""
    while True:
        ready, _, _ = select.select([stdin], [], [], 0.005)
        server.watch()
        if not ready:
            continue
        chunk = os.read(stdin.fileno(), 65536)
        if not chunk:
            server.stop()
            return 0
        buf += chunk
        while b"\n" in buf:
            line, buf = buf.split(b"\n", 1)
            req = json.loads(line)
            if req.get("op") == "run":
                server.run(req)
            elif req.get("op") == "reap":
                server.reap(int(req["pid"]))


if __name__ == "__main__":
    sys.exit(serve())
