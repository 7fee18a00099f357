"""The embedded bus's transport, measured: python-can-remote through our server against udp_multicast.

Every figure is between separate processes on this host, the transports interleaved round by
round (full size: 3 rounds; counts summed over the rounds, maxima the largest, other figures
the median round's), with the bench's own client (`hil.can.bus.open_bus`):

- `remote`: the embedded bus, `python -m hil.can.embedded` (a python-can-remote server on
  127.0.0.1), every client a `BufferedRemoteBus`;
- `udp`: python-can's `udp_multicast` interface (needs `msgpack`), group 239.74.163.2 on a
  free port, `hop_limit=0` (TTL 0: its datagrams do not leave the host). No server.

python-can's `virtual` interface is not here: its buses meet only within one Python process.

1. **Exchange**, 1 kHz: a sender that sleeps to 0.2 ms before each deadline and then spins
   sends a ping, an echo answers it, a receiver logs the pings. Round trip p50/p99/max; the
   receiver's period jitter |interval - 1 ms| from its own clock (perf_counter after recv())
   and from `msg.timestamp` (stamped by the server as it forwards the frame on `remote`, by
   the receiving socket's kernel, SO_TIMESTAMPNS, on `udp`).
2. **Full bus**: the same exchange while a loader sends 8-byte frames at the rate that fills
   1 Mbit/s (exact bits, benchmarks.log_throughput.full_bus_rate); two receivers count the
   load frames lost, duplicated and reordered, and the pings lost.
3. **Shutdown**: a receiver in this process while the server (remote) or the only sender
   (udp) is killed: what it sees (an exception or silence) and how fast; what is left
   listening afterwards.
4. **Binding**: the addresses each transport listens on while it runs (/proc/net/*).

`python -m benchmarks transports [--smoke]`; `python -m benchmarks.transports ROLE ...` is a
worker process (sender, echo, receiver, loader).
"""

from __future__ import annotations

import json
import math
import os
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path

import can
from can.interfaces.udp_multicast.utils import is_msgpack_installed

from benchmarks.core import Result

NAME = "transports"
TITLE = "embedded bus transport: python-can-remote server vs udp_multicast, between processes"

ROOT = Path(__file__).resolve().parent.parent
PERIOD = 1e-3
SIZES = {"full": {"rounds": 3, "exchange_s": 10.0, "load_s": 10.0},
         "smoke": {"rounds": 1, "exchange_s": 0.5, "load_s": 0.5}}
PING_ID, PONG_ID = 0x100, 0x101
UDP_GROUP = "239.74.163.2"
SPIN_S = 2e-4  # the sender sleeps to this long before each deadline, then spins
_SEQ = struct.Struct("<I")
_PROC_NET = "/proc/net"


# ---------------------------------------------------------------- pure figures

def stats(values: Iterable[float]) -> dict[str, float]:
    """p50, p99 and max of the values (nan for none)."""
    a = sorted(float(v) for v in values)
    if not a:
        return {"p50": math.nan, "p99": math.nan, "max": math.nan}

    def pct(q: float) -> float:  # linear interpolation, as numpy.percentile's default
        k = (len(a) - 1) * q / 100.0
        lo = math.floor(k)
        hi = min(lo + 1, len(a) - 1)
        return a[lo] + (a[hi] - a[lo]) * (k - lo)

    return {"p50": pct(50), "p99": pct(99), "max": a[-1]}


def jitter(times: Sequence[float], period: float) -> list[float]:
    """|interval - period| of consecutive times."""
    return [abs(b - a - period) for a, b in zip(times, times[1:])]


def sequence_faults(seqs: Sequence[int], sent: int) -> dict[str, int]:
    """What a receiver of frames numbered 0..sent-1 got wrong: lost (never seen), duplicated
    (seen again), reordered (a number below one seen before it)."""
    seen: set[int] = set()
    duplicated = reordered = 0
    highest = -1
    for s in seqs:
        if s in seen:
            duplicated += 1
            continue
        seen.add(s)
        if s < highest:
            reordered += 1
        highest = max(highest, s)
    lost = sum(1 for s in range(sent) if s not in seen)
    return {"lost": lost, "duplicated": duplicated, "reordered": reordered}


_SUMMED = ("lost", "duplicated", "reordered", "missing", "drops", "errors", "sent")


def combine_rounds(rounds: Sequence[dict[str, float]]) -> dict[str, float]:
    """One transport's rounds as one: counts summed, maxima the largest, the rest the median round's."""
    out: dict[str, float] = {}
    for key in rounds[0]:
        values = sorted(r[key] for r in rounds)
        if key.endswith(_SUMMED):
            out[key] = sum(v for v in values if v > 0) if any(v >= 0 for v in values) else -1
        elif key.endswith("_max"):
            out[key] = values[-1]
        else:
            n = len(values)
            out[key] = values[n // 2] if n % 2 else (values[n // 2 - 1] + values[n // 2]) / 2
    out["rounds_with_loss"] = sum(1 for r in rounds if r["load_r1_lost"] > 0 or r["load_r2_lost"] > 0)
    out["rounds"] = len(rounds)
    return out


def _socket_rows(proc_net: str, *tables: str) -> Iterator[tuple[str, list[str]]]:
    """(table, its row's fields) of each socket in these /proc/net tables (a table that cannot be read: none)."""
    for table in tables:
        try:
            lines = Path(proc_net, table).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            yield table, line.split()


def listening(port: int, proto: str, proc_net: str = _PROC_NET) -> list[str]:
    """The local addresses of sockets on ``port`` (tcp: listening only; udp: all), from /proc/net."""
    out = []
    for table, fields in _socket_rows(proc_net, proto, proto + "6"):
        family = socket.AF_INET6 if table.endswith("6") else socket.AF_INET
        addr, state = fields[1], fields[3]
        host_hex, port_hex = addr.rsplit(":", 1)
        if int(port_hex, 16) != port or (proto == "tcp" and state != "0A"):  # 0A: LISTEN
            continue
        out.append(_proc_address(host_hex, family))
    return sorted(set(out))


def igmp_devices(group: str, igmp: str = f"{_PROC_NET}/igmp") -> list[str]:
    """The network devices on which this host has joined an IPv4 multicast group (from /proc/net/igmp)."""
    want = socket.inet_aton(group)[::-1].hex().upper() if sys.byteorder == "little" else socket.inet_aton(group).hex()
    devices, device = [], ""
    try:
        lines = Path(igmp).read_text().splitlines()[1:]
    except OSError:
        return []
    for line in lines:
        fields = line.split()
        if not line[:1].isspace() and len(fields) >= 2:  # "Idx Device : Count Querier"
            device = fields[1]
        elif fields and fields[0].upper() == want:
            devices.append(device)
    return sorted(set(devices))


def socket_drops(inode: int, proc_net: str = _PROC_NET) -> int:
    """Datagrams the kernel dropped for the UDP socket with this inode (its receive buffer was full); -1: none."""
    for _table, fields in _socket_rows(proc_net, "udp", "udp6"):
        if len(fields) >= 13 and int(fields[9]) == inode:
            return int(fields[-1])
    return -1


def _bus_drops(bus) -> int:
    try:
        fd = bus.fileno()
    except (NotImplementedError, OSError):  # the embedded bus's client offers no fileno(): a TCP stream anyway
        return -1
    return socket_drops(os.fstat(fd).st_ino) if fd >= 0 else -1


def udp_receive_buffer_errors(snmp: str = f"{_PROC_NET}/snmp") -> int:
    """The kernel's count of UDP datagrams dropped because a socket's receive buffer was full (host-wide)."""
    try:
        rows = [line.split() for line in Path(snmp).read_text().splitlines() if line.startswith("Udp:")]
    except OSError:
        return -1
    if len(rows) < 2 or "RcvbufErrors" not in rows[0]:
        return -1
    return int(rows[1][rows[0].index("RcvbufErrors")])


def _proc_address(host_hex: str, family: int) -> str:
    """An address as /proc/net prints it (32-bit words in host byte order) as text."""
    raw = bytes.fromhex(host_hex)
    words = b"".join(raw[i:i + 4][::-1] for i in range(0, len(raw), 4)) if sys.byteorder == "little" else raw
    return socket.inet_ntop(family, words)


def loopback_only(addresses: Sequence[str]) -> bool:
    import ipaddress

    return bool(addresses) and all(ipaddress.ip_address(a).is_loopback for a in addresses)


# ---------------------------------------------------------------- worker processes

def _ping(seq: int) -> can.Message:
    return can.Message(arbitration_id=PING_ID, is_extended_id=False, data=_SEQ.pack(seq) + bytes(4))


def _wait_go() -> tuple[float, float]:
    """READY to the parent, then its GO line: (start, end) on time.monotonic()."""
    print("READY", flush=True)
    words = sys.stdin.readline().split()
    if len(words) != 3 or words[0] != "GO":
        raise SystemExit(3)  # the parent went away
    return float(words[1]), float(words[2])


def _sender(bus, t0: float, t_end: float) -> dict:
    """1 kHz pings (sleep, then spin to each deadline); round trips of the echoes, as they come."""
    n = int((t_end - t0) / PERIOD)
    sent_at: dict[int, float] = {}
    rtt, late = [], []
    for k in range(n):
        deadline = t0 + k * PERIOD
        left = deadline - time.monotonic() - SPIN_S
        if left > 0:
            time.sleep(left)
        while time.monotonic() < deadline:
            pass
        now = time.monotonic()
        late.append(now - deadline)
        bus.send(_ping(k))
        sent_at[k] = time.monotonic()
        while True:  # read until just before the next deadline
            left = t0 + (k + 1) * PERIOD - SPIN_S - time.monotonic()
            msg = bus.recv(max(0.0, left))
            if msg is None:
                break
            if msg.arbitration_id == PONG_ID and len(msg.data) >= 4:
                s = _SEQ.unpack_from(msg.data)[0]
                if s in sent_at:
                    rtt.append(time.monotonic() - sent_at.pop(s))
            if left <= 0:
                break
    return {"sent": n, "rtt": rtt, "late": late}


def _echo(bus, t0: float, t_end: float) -> dict:
    answered = 0
    while time.monotonic() < t_end + 0.3:
        msg = bus.recv(0.05)
        if msg is not None and msg.arbitration_id == PING_ID:
            bus.send(can.Message(arbitration_id=PONG_ID, is_extended_id=False, data=msg.data))
            answered += 1
    return {"answered": answered}


def _receiver(bus, t0: float, t_end: float, load_id: int) -> dict:
    """Every ping's (seq, own receive time, msg.timestamp) and every load frame's seq."""
    pings, own, stamp, load = [], [], [], []
    clock = time.perf_counter
    while time.monotonic() < t_end + 0.5:
        msg = bus.recv(0.05)
        if msg is None:
            continue
        if msg.arbitration_id == PING_ID:
            own.append(clock())
            stamp.append(msg.timestamp)
            pings.append(_SEQ.unpack_from(msg.data)[0])
        elif msg.arbitration_id == load_id:
            load.append(_SEQ.unpack_from(msg.data)[0])
    return {"pings": pings, "own": own, "stamp": stamp, "load": load}


def _loader(bus, t0: float, t_end: float, rate: float) -> dict:
    from benchmarks.log_throughput import load_frame

    total = int(round(rate * (t_end - t0)))
    frames = [load_frame(k) for k in range(total)]
    sent = 0
    send = bus.send
    while sent < total:
        due = min(total, int((time.monotonic() - t0) * rate) + 1)
        while sent < due:
            send(frames[sent])
            sent += 1
        time.sleep(0.0002)
    return {"sent": sent, "elapsed": time.monotonic() - t0}


def worker_main(argv: Sequence[str]) -> int:
    """`python -m benchmarks.transports ROLE SPEC_JSON OUT [ARG]`: one party; its figures as JSON to OUT."""
    from hil.can.bus import BusSpec, open_bus

    role, spec_json, out = argv[0], argv[1], argv[2]
    spec = BusSpec(**json.loads(spec_json))
    with open_bus(spec) as bus:
        t0, t_end = _wait_go()
        cpu0 = time.process_time()
        if role == "sender":
            res = _sender(bus, t0, t_end)
        elif role == "echo":
            res = _echo(bus, t0, t_end)
        elif role == "receiver":
            res = _receiver(bus, t0, t_end, int(argv[3]))
        elif role == "loader":
            res = _loader(bus, t0, t_end, float(argv[3]))
        else:
            raise SystemExit(f"unknown role {role!r}")
        res["cpu_s"] = time.process_time() - cpu0  # from GO on: start-up not counted
        res["drops"] = _bus_drops(bus)
        time.sleep(0.1)  # (the last frames leave before the bus closes)
    Path(out).write_text(json.dumps(res))
    return 0


# ---------------------------------------------------------------- the parent

def _env() -> dict[str, str]:
    return dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH")) if p))


def _spec_json(spec) -> str:
    return json.dumps({"interface": spec.interface, "channel": spec.channel, "kwargs": dict(spec.kwargs)})


def run_parties(spec, parties: Sequence[tuple[str, str | None]], seconds: float, tmp: Path) -> list[dict]:
    """Start each (role, arg) as a process on the bus, start them together, return their figures."""
    procs, outs = [], []
    try:
        for i, (role, arg) in enumerate(parties):
            out = tmp / f"{i}-{role}.json"
            argv = [sys.executable, "-m", "benchmarks.transports", role, _spec_json(spec), str(out)]
            procs.append(subprocess.Popen(argv + ([arg] if arg else []), cwd=ROOT, env=_env(), text=True,
                                          stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE))
            outs.append(out)
        for p in procs:
            if p.stdout.readline().strip() != "READY":
                raise RuntimeError(f"a party did not start: {p.stderr.read()[-2000:]}")
        t0 = time.monotonic() + 0.2
        for p in procs:
            p.stdin.write(f"GO {t0!r} {t0 + seconds!r}\n")
            p.stdin.flush()
        for p, (role, _) in zip(procs, parties):
            if p.wait(seconds + 30) != 0:
                raise RuntimeError(f"{role} failed: {p.stderr.read()[-2000:]}")
        return [json.loads(o.read_text()) for o in outs]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
            p.wait()
            for f in (p.stdin, p.stdout, p.stderr):
                f.close()


class Transport:
    """One transport under test: its bus spec while it is up, its ports, who stamps msg.timestamp."""

    name = ""
    stamped_by = ""

    def __enter__(self) -> Transport:
        return self

    def __exit__(self, *exc: object) -> None:
        pass

    def bound(self) -> list[str]:
        raise NotImplementedError

    def server_cpu(self) -> float:
        """CPU seconds of the transport's own process so far (0: it has none)."""
        return 0.0


class RemoteTransport(Transport):
    name = "remote"
    stamped_by = "the embedded bus server (time.time() as it forwards the frame)"

    def __enter__(self) -> RemoteTransport:
        from hil.can.embedded_process import start_embedded_bus_process

        self.server = start_embedded_bus_process()
        self.spec = self.server.spec
        self.port = int(self.server.url.rstrip("/").rsplit(":", 1)[1])
        return self

    def __exit__(self, *exc: object) -> None:
        self.server.close()

    def bound(self) -> list[str]:
        return listening(self.port, "tcp")

    def server_cpu(self) -> float:
        from benchmarks.realtime import _cpu_s  # here, not at the top: the workers need not import numpy

        return _cpu_s(self.server.pid)


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class UdpTransport(Transport):
    name = "udp"
    stamped_by = "the receiving socket's kernel (SO_TIMESTAMPNS)"

    def __enter__(self) -> UdpTransport:
        from hil.can.bus import BusSpec

        self.port = free_udp_port()
        self.spec = BusSpec("udp_multicast", UDP_GROUP, kwargs={"port": self.port, "hop_limit": 0})
        return self

    def bound(self) -> list[str]:
        from hil.can.bus import open_bus

        with open_bus(self.spec):  # (no process of its own: a bus open now is what listens)
            self.joined_on = igmp_devices(UDP_GROUP)
            return listening(self.port, "udp")


def exchange(t: Transport, seconds: float, tmp: Path) -> dict[str, float]:
    from benchmarks.log_throughput import LOAD_ID

    snd, _, rcv = run_parties(t.spec, [("sender", None), ("echo", None), ("receiver", str(LOAD_ID))], seconds, tmp)
    out = _prefixed("rtt", stats(snd["rtt"]))
    out["rtt_missing"] = snd["sent"] - len(snd["rtt"])
    out.update(_prefixed("late", stats(snd["late"])))
    out.update(_prefixed("own_jitter", stats(jitter(rcv["own"], PERIOD))))
    out.update(_prefixed("stamp_jitter", stats(jitter(rcv["stamp"], PERIOD))))
    out["pings_lost"] = sequence_faults(rcv["pings"], snd["sent"])["lost"]
    out["sent"] = snd["sent"]
    return out


def full_load(t: Transport, seconds: float, tmp: Path) -> dict[str, float]:
    from benchmarks.log_throughput import BITRATE, LOAD_ID, full_bus_rate

    rate, bits = full_bus_rate()
    parties = [("sender", None), ("echo", None), ("receiver", str(LOAD_ID)), ("receiver", str(LOAD_ID)),
               ("loader", repr(rate))]
    drops0, cpu0 = udp_receive_buffer_errors(), t.server_cpu()
    results = run_parties(t.spec, parties, seconds, tmp)
    snd, _, r1, r2, load = results
    out = {"load_udp_rcvbuf_errors": udp_receive_buffer_errors() - drops0,
           "load_echo_socket_drops": results[1]["drops"], "load_sender_socket_drops": snd["drops"],
           "load_cpu": 100.0 * (sum(p["cpu_s"] for p in results) + t.server_cpu() - cpu0) / seconds}
    out.update(_prefixed("load_rtt", stats(snd["rtt"])))
    out["load_rtt_missing"] = snd["sent"] - len(snd["rtt"])
    out["load_sent"] = load["sent"]
    out["load_bus"] = 100.0 * load["sent"] / load["elapsed"] * bits / BITRATE
    for i, r in enumerate((r1, r2), 1):
        faults = sequence_faults(r["load"], load["sent"])
        for k, v in faults.items():
            out[f"load_r{i}_{k}"] = v
        pf = sequence_faults(r["pings"], snd["sent"])
        out[f"load_r{i}_pings_lost"] = pf["lost"]
        out[f"load_r{i}_pings_reordered"] = pf["reordered"]
        out[f"load_r{i}_socket_drops"] = r["drops"]
        out.update(_prefixed(f"load_r{i}_own_jitter", stats(jitter(r["own"], PERIOD))))
    return out


def _prefixed(prefix: str, d: dict[str, float]) -> dict[str, float]:
    return {f"{prefix}_{k}": v for k, v in d.items()}


# ---------------------------------------------------------------- shutdown

def _first_error(bus, limit: float) -> tuple[float, str]:
    """Read until recv() raises or ``limit`` s pass: (seconds until it raised or nan, what it raised)."""
    t_kill = time.monotonic()
    while time.monotonic() - t_kill < limit:
        try:
            bus.recv(0.02)
        except Exception as exc:  # what a receiver sees is the figure
            return time.monotonic() - t_kill, type(exc).__name__
    return math.nan, f"silence for {limit:g} s"


def shutdown_remote(sig: int = signal.SIGKILL) -> dict:
    """Kill the server under a connected client: how soon the client's recv() raises, what is left."""
    from hil.can.bus import open_bus
    from hil.can.embedded_process import start_embedded_bus_process

    server = start_embedded_bus_process()
    port = int(server.url.rstrip("/").rsplit(":", 1)[1])
    try:
        bus = open_bus(server.spec)
        try:
            os.kill(server.pid, sig)
            seconds, seen = _first_error(bus, 2.0)
        finally:
            bus.shutdown()
        server.stop()
        left = listening(port, "tcp")
    finally:
        server.close()
    return {"seconds": seconds, "seen": seen, "left": left, "reaped": server.returncode is not None}


def shutdown_udp(spec, tmp: Path) -> dict:
    """Kill the only sender under a receiver in this process: what the receiver sees, what is left."""
    from hil.can.bus import open_bus

    argv = [sys.executable, "-m", "benchmarks.transports", "sender", _spec_json(spec), str(tmp / "dead.json")]
    p = subprocess.Popen(argv, cwd=ROOT, env=_env(), text=True, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                         stderr=subprocess.DEVNULL)
    try:
        with open_bus(spec) as bus:
            if p.stdout.readline().strip() != "READY":
                raise RuntimeError("the udp sender did not start")
            t0 = time.monotonic() + 0.05
            p.stdin.write(f"GO {t0!r} {t0 + 60.0!r}\n")
            p.stdin.flush()
            got = bus.recv(2.0)
            os.kill(p.pid, signal.SIGKILL)
            p.wait(5)
            seconds, seen = _first_error(bus, 1.0)
    finally:
        if p.poll() is None:
            p.kill()
        p.wait()
        p.stdin.close()
        p.stdout.close()
    left = listening(spec.kwargs["port"], "udp")
    return {"seconds": seconds, "seen": seen, "left": left, "received_before": got is not None}


# ---------------------------------------------------------------- the benchmark

def _add_transport(r: Result, name: str, f: dict[str, float]) -> None:
    for k in ("rtt_p50", "rtt_p99", "rtt_max", "own_jitter_p50", "own_jitter_p99", "own_jitter_max",
              "stamp_jitter_p50", "stamp_jitter_p99", "stamp_jitter_max", "late_p99",
              "load_rtt_p50", "load_rtt_p99", "load_rtt_max", "load_r1_own_jitter_p99", "load_r1_own_jitter_max"):
        r.add(f"{name}_{k}", f[k], "s")
    rounds = f"in {f['rounds']:.0f} round{'s' if f['rounds'] != 1 else ''}"
    r.add(f"{name}_rounds_with_loss", f["rounds_with_loss"], "", rounds + " (counts below: summed over them)")
    r.add(f"{name}_rtt_missing", f["rtt_missing"], "", f"of {f['sent']:.0f} pings")
    r.add(f"{name}_pings_lost", f["pings_lost"], "", "at the receiver, no load")
    r.add(f"{name}_load_bus", f["load_bus"], "%", f"{f['load_sent']:.0f} load frames sent")
    for i in (1, 2):
        for k in ("lost", "duplicated", "reordered", "pings_lost", "socket_drops"):
            r.add(f"{name}_load_r{i}_{k}", f[f"load_r{i}_{k}"], "frames")
    r.add(f"{name}_load_rtt_missing", f["load_rtt_missing"], "", "pings without an echo under load")
    r.add(f"{name}_load_cpu", f["load_cpu"], "% of a core", "all parties (and the server) under the full bus")
    r.add(f"{name}_load_udp_rcvbuf_errors", f["load_udp_rcvbuf_errors"], "datagrams",
          "the kernel's UDP RcvbufErrors during the full bus, host-wide (the loader's socket, never read, among them)")
    for who in ("echo", "sender"):
        r.add(f"{name}_load_{who}_socket_drops", f[f"load_{who}_socket_drops"], "datagrams",
              "dropped by the kernel, its receive buffer full (-1: not a UDP socket)")


def _one_round(t: Transport, cfg: dict, tmp: Path) -> dict[str, float]:
    with t:
        f = exchange(t, cfg["exchange_s"], tmp)
        f.update(full_load(t, cfg["load_s"], tmp))
    return f


def _add_setup(r: Result, t: Transport, tmp: Path) -> None:
    """What the transport listens on, and what a receiver sees when it dies (once per transport)."""
    with t:
        bound = t.bound()
        sd = shutdown_udp(t.spec, tmp) if t.name == "udp" else shutdown_remote()
    r.add(f"{t.name}_binds_loopback_only", float(loopback_only(bound)), "", ", ".join(bound))
    joined = getattr(t, "joined_on", None)
    if joined is not None:
        r.add(f"{t.name}_joins_off_loopback", float(any(d != "lo" for d in joined)), "",
              f"joins {UDP_GROUP} on {', '.join(joined) or 'nothing'}")
    r.notes.append(f"{t.name}: listens on {', '.join(bound) or 'nothing'}"
                   + (f", joins {UDP_GROUP} on {', '.join(joined)}" if joined else "") + "; "
                   f"msg.timestamp stamped by {t.stamped_by}")
    r.add(f"{t.name}_shutdown_seen_s", sd["seconds"], "s", sd["seen"])
    r.add(f"{t.name}_shutdown_left_listening", len(sd["left"]), "sockets", ", ".join(sd["left"]))
    if "reaped" in sd:
        r.add(f"{t.name}_shutdown_server_reaped", float(sd["reaped"]))
    r.notes.append(f"{t.name}: when the {'sender' if t.name == 'udp' else 'server'} is killed a receiver sees "
                   f"{sd['seen']}" + (f" after {sd['seconds'] * 1e3:.1f} ms" if math.isfinite(sd["seconds"]) else ""))


def run(size: str) -> Result:
    if size not in SIZES:
        raise ValueError(f"size must be one of {sorted(SIZES)}, got {size!r}")
    cfg = SIZES[size]
    r = Result(NAME, TITLE, size)
    transports: tuple[Transport, ...] = (RemoteTransport(), UdpTransport())
    if not is_msgpack_installed(raise_exception=False):  # udp_multicast's dependency, not the bench's
        transports = transports[:1]
        r.notes.append("udp_multicast not measured: it needs msgpack (pip install msgpack)")
    rounds: dict[str, list[dict]] = {t.name: [] for t in transports}
    with tempfile.TemporaryDirectory(prefix="bench-transports-") as tmp:
        for i in range(cfg["rounds"]):  # interleaved A B, B A, ...: each sees the same machine
            for t in (transports if i % 2 == 0 else transports[::-1]):
                rounds[t.name].append(_one_round(t, cfg, Path(tmp)))
        figures = {name: combine_rounds(rs) for name, rs in rounds.items()}
        for t in transports:
            _add_transport(r, t.name, figures[t.name])
            _add_setup(r, t, Path(tmp))
    for k in ("rtt_p50", "rtt_p99", "own_jitter_p99", "load_rtt_p99") if "udp" in figures else ():
        r.add(f"udp_over_remote_{k}", figures["udp"][k] / figures["remote"][k], "x")
    for name, rs in rounds.items():
        r.notes.append(f"{name}, per round: load frames lost " + ", ".join(
            f"{x['load_r1_lost']:.0f}/{x['load_r2_lost']:.0f}" for x in rs) + "; round trip p99 under load "
            + ", ".join(f"{x['load_rtt_p99'] * 1e3:.2f}" for x in rs) + " ms; quiet p99 "
            + ", ".join(f"{x['rtt_p99'] * 1e3:.2f}" for x in rs) + " ms")
        for i in (1, 2):
            r.target(f"{name}_load_r{i}_lost", "==", 0, "frames")
            r.target(f"{name}_load_r{i}_reordered", "==", 0, "frames")
        r.target(f"{name}_binds_loopback_only", "==", 1)
    return r


if __name__ == "__main__":
    sys.exit(worker_main(sys.argv[1:]))
