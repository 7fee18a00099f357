"""A `hil run` as a user starts it, watched from outside: its log, its children, their sockets.

`BenchProcess` starts `python -m hil.cli.main run ...` in its own session (so signals go
to it alone, or to its group as a terminal's Ctrl-C does), reads its MCAP log while it
runs (the writer flushes every 100 ms), lists its children from /proc, and on exit ends
everything it started: the bench by its PID, then any of the bench's children still
alive, each by its PID. Linux only (/proc).
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from hil.errors import LogError
from hil.log.reader import RunLogReader

ROOT = Path(__file__).resolve().parents[2]
PROFILE = ROOT / "bench_profiles" / "iepb_smc_492.toml"


def parent_of(pid: int) -> int | None:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return int(f.read().rsplit(")", 1)[1].split()[1])
    except (OSError, IndexError, ValueError):
        return None


def alive(pid: int) -> bool:
    """Running (a zombie has ended; only its exit status waits for its parent)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        return False


def children_of(pid: int) -> list[int]:
    out = []
    for name in os.listdir("/proc"):
        if name.isdigit() and parent_of(int(name)) == pid:
            out.append(int(name))
    return sorted(out)


def cmdline(pid: int) -> str:
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            return f.read().replace(b"\0", b" ").decode(errors="replace").strip()
    except OSError:
        return ""


def _addr(hex_addr: str) -> tuple[str, int]:
    host, port = hex_addr.split(":")
    raw = bytes.fromhex(host)
    if len(raw) == 4:
        ip = socket.inet_ntop(socket.AF_INET, raw[::-1])
    else:  # four little-endian 32-bit words
        ip = socket.inet_ntop(socket.AF_INET6, b"".join(raw[i:i + 4][::-1] for i in range(0, 16, 4)))
    return ip, int(port, 16)


def listening_addresses(pid: int) -> list[tuple[str, int]]:
    """(address, port) of every TCP socket process `pid` listens on (from /proc/PID/fd and /proc/net/tcp*)."""
    inodes = set()
    with contextlib.suppress(OSError):
        for fd in os.listdir(f"/proc/{pid}/fd"):
            with contextlib.suppress(OSError):
                target = os.readlink(f"/proc/{pid}/fd/{fd}")
                if target.startswith("socket:["):
                    inodes.add(target[8:-1])
    out = []
    for table in ("tcp", "tcp6"):
        with contextlib.suppress(OSError):
            with open(f"/proc/{pid}/net/{table}") as f:
                for line in f.readlines()[1:]:
                    cols = line.split()
                    if len(cols) > 9 and cols[3] == "0A" and cols[9] in inodes:  # 0A: LISTEN
                        out.append(_addr(cols[1]))
    return sorted(out)


def port_is_free(port: int, host: str = "127.0.0.1") -> bool:
    """True if a listening socket can be bound to host:port now (as the embedded bus binds it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
            s.listen(1)
        except OSError:
            return False
    return True


def wait_gone(pids: list[int], timeout: float, since: float | None = None) -> dict[int, float | None]:
    """Seconds (from `since`, default now) until each PID had ended; None for one still running at the timeout."""
    since = time.time() if since is None else since
    gone: dict[int, float | None] = dict.fromkeys(pids)
    deadline = time.monotonic() + timeout
    while any(v is None for v in gone.values()) and time.monotonic() < deadline:
        for pid in pids:
            if gone[pid] is None and not alive(pid):
                gone[pid] = time.time() - since
        time.sleep(0.005)
    return gone


class BenchProcess:
    """`hil run PROFILE --no-live --log LOG [--lockstep] [--set duration=D] ARGS...` in its own session."""

    def __init__(self, tmp_path: Path, *args: str, lockstep: bool = True, duration: float | None = None,
                 profile: Path = PROFILE, name: str = "run", sighup: Any = signal.SIG_DFL):
        """sighup: the SIGHUP disposition the bench starts with: a terminal's default whatever pytest itself
        runs under (`nohup pytest` would pass SIG_IGN on), or SIG_IGN as `nohup hil run` gives it."""
        self.log = tmp_path / f"{name}.mcap"
        argv = [sys.executable, "-m", "hil.cli.main", "run", str(profile), "--no-live", "--log", str(self.log)]
        if lockstep:
            argv.append("--lockstep")
        if duration is not None:
            argv += ["--set", f"duration={duration}"]
        argv += list(args)
        previous = signal.signal(signal.SIGHUP, sighup)  # inherited through exec; ours again at once
        try:
            self.proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                         cwd=tmp_path, stdin=subprocess.DEVNULL, start_new_session=True)
        finally:
            signal.signal(signal.SIGHUP, previous)
        self.pid = self.proc.pid
        #: every child of the bench seen, with its command line: ended by the cleanup if still running
        self.known: dict[int, str] = {}
        self.out = self.err = ""

    def __enter__(self) -> BenchProcess:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- watching ----------------------------------------------------------------------
    def children(self) -> list[int]:
        kids = children_of(self.pid)
        for pid in kids:
            self.known.setdefault(pid, cmdline(pid))
        return kids

    def read(self) -> RunLogReader | None:
        """The log as it is on disk now (None before it exists or while its first bytes are missing)."""
        if not self.log.exists():
            return None
        try:
            return RunLogReader(self.log)
        except LogError:
            return None

    def events(self) -> list[tuple[int, dict[str, Any]]]:
        log = self.read()
        if log is None:
            return []
        with log:
            return list(log.iter_json("/bench/events"))

    def metadata(self) -> dict[str, str]:
        log = self.read()
        if log is None:
            return {}
        with log:
            return log.metadata.get("hil", {})

    def wait_for(self, predicate, what: str, timeout: float = 60.0, poll: float = 0.05) -> Any:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self.children()
            value = predicate()
            if value:
                return value
            if self.proc.poll() is not None:
                self.finish(5)
                raise AssertionError(f"hil run ended (exit {self.proc.returncode}) before {what}:\n"
                                     f"{self.out[-1500:]}\n{self.err[-1500:]}")
            time.sleep(poll)
        raise AssertionError(f"no {what} within {timeout:g} s")

    def wait_running(self, timeout: float = 60.0) -> dict[str, int]:
        """Until the run has started (its run_start event is in the log): {"ecu": pid, "plant": pid}."""
        def started() -> dict[str, int] | None:
            events = [obj for _, obj in self.events()]
            pids = {e["process"]: e["pid"] for e in events if e.get("kind") == "process_start"}
            if len(pids) == 2 and any(e.get("kind") == "run_start" for e in events):
                return pids
            return None
        return self.wait_for(started, "run_start and both process_start events in the log", timeout)

    def wait_logged(self, frames: int, topic: str = "/can/PLANT_Sensors", timeout: float = 60.0) -> None:
        """Until the log on disk holds `frames` messages of `topic`: the run is that far along."""
        def far_enough() -> bool:
            log = self.read()
            if log is None:
                return False
            with log:
                return log.topics().get(topic, 0) >= frames
        self.wait_for(far_enough, f"{frames} {topic} messages in the log", timeout)

    def bus_port(self) -> int | None:
        """The embedded bus's port, from the log's `hil` metadata (None for another bus)."""
        bus = self.metadata().get("bus", "")
        if not bus.startswith("remote:ws://127.0.0.1:"):
            return None
        return int(bus.rsplit(":", 1)[1].strip("/"))

    # -- ending ------------------------------------------------------------------------
    def signal(self, sig: int, group: bool = False) -> float:
        """Send `sig` to the bench (group: to its whole process group, as a terminal does); the time sent."""
        self.children()
        t = time.time()
        if group:
            os.killpg(self.pid, sig)
        else:
            os.kill(self.pid, sig)
        return t

    def finish(self, timeout: float = 120.0) -> int:
        """Wait for the bench to end; its exit code (stdout/stderr in .out/.err)."""
        try:
            out, err = self.proc.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.close()
            raise AssertionError(f"hil run did not end within {timeout:g} s") from None
        self.out, self.err = out or "", err or ""
        return self.proc.returncode

    def close(self) -> None:
        if self.proc.poll() is None:
            os.kill(self.pid, signal.SIGKILL)
        try:
            out, err = self.proc.communicate(timeout=10)
            self.out, self.err = self.out or out or "", self.err or err or ""
        except (subprocess.TimeoutExpired, ValueError):
            pass
        leftover = [pid for pid in sorted(self.known) if alive(pid)]
        wait_gone(leftover, 2.0)  # they should end by themselves (the bench is gone): give them 2 s
        for pid in leftover:
            if alive(pid) and cmdline(pid) == self.known[pid]:  # still the process this bench started
                with contextlib.suppress(OSError):
                    os.kill(pid, signal.SIGKILL)


__all__ = ["BenchProcess", "alive", "children_of", "cmdline", "listening_addresses", "port_is_free", "wait_gone",
           "PROFILE", "ROOT"]
