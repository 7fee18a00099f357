"""Logging: frames/s the MCAP logger sustains (decoding on) against python-can's BLF and ASC writers,
bytes per frame, and no frame lost at a full 1 Mbit/s bus load on the embedded bus.

1. Writers on the same frames (the frames of a run, `benchmarks.decode.run_frames`),
   side by side each round in CPU time, the fastest round kept, the file finished (close) timed too:
   - `mcap`: `RunLogWriter.write_frame(msg, sender)` as the bench calls it: raw frame
     JSON on /can/frames, decoded signals on /can/<Message> (+ the /plant/truth and
     /ecu/internals aliases; the JSON from a function compiled per message), time-bounded
     chunks, CRCs;
   - `blf`: `can.BLFWriter` (zlib-compressed containers, python-can's default level);
   - `asc`: `can.ASCWriter` (text).
2. Full bus: an embedded bus server process (`start_embedded_bus_process`, as `hil run`
   starts it), a sender process putting 8-byte frames on it at the rate that fills
   1 Mbit/s (rate = 1e6 / the frames' exact bits on the wire, stuff bits included:
   118 bits, so 8,473/s, more than the ~7,400/s of worst-case 135-bit frames), and in
   this process the bench's logger (`hil.bench.logger.BusLogger`, its thread, at normal
   priority as in a real-time run) receiving them into a `RunLogWriter`. Each frame carries a sequence
   number; the MCAP file is read back with the plain `mcap` reader and sent, logged,
   lost, duplicated and reordered frames are counted. The logger's lag (receive wall
   time minus the server's timestamp) says whether it kept up live.
"""

from __future__ import annotations

import argparse
import io
import math
import os
import struct
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import can

from benchmarks.core import Result, percentiles

NAME = "logging"
TITLE = "logging: MCAP logger frames/s and bytes/frame vs python-can BLF/ASC; no frame lost at 1 Mbit/s"

ROOT = Path(__file__).resolve().parent.parent
SIZES = {"full": {"ticks": 3000, "rounds": 9, "load_s": 5.0}, "smoke": {"ticks": 100, "rounds": 1, "load_s": 0.25}}
#: the full-bus frame: ECU_Internals (8 bytes, no E2E), a sequence number in bytes 0-3
LOAD_ID = 0x210
BITRATE = 1_000_000


# ---------------------------------------------------------------- 1. writers side by side

def _time_mcap(frames: Sequence[can.Message], path: Path, db, senders: dict[int, str], aliases) -> float:
    from hil.log.writer import RunLogWriter

    w = RunLogWriter(path, db, topic_aliases=aliases, profile_name="bench-logging")
    try:
        write = w.write_frame
        t0 = time.process_time()
        for m in frames:
            write(m, senders.get(m.arbitration_id))
        w.close()
        return time.process_time() - t0
    finally:
        w.close()


def _time_can_writer(cls, frames: Sequence[can.Message], path: Path) -> float:
    w = cls(str(path))
    stopped = False
    try:
        on = w.on_message_received
        t0 = time.process_time()
        for m in frames:
            on(m)
        w.stop()
        stopped = True
        return time.process_time() - t0
    finally:
        if not stopped:  # python-can's writers do not take a second stop()
            w.stop()


def _time_mcap_record(n: int, payload: bytes) -> tuple[float, float]:
    """(mcap Writer.add_message s, struct-packed message record s) for n messages: the writer's hot spot."""
    from mcap.writer import CompressionType, IndexType, Writer

    w = Writer(io.BytesIO(), chunk_size=4 * 1024 * 1024, compression=CompressionType.NONE,
               index_types=IndexType.ALL, enable_crcs=True)
    w.start()
    channel = w.register_channel("/x", "json", w.register_schema("x", "jsonschema", b"{}"))
    add = w.add_message
    t0 = time.process_time()
    for k in range(n):
        add(channel_id=channel, log_time=k * 1000, data=payload, publish_time=k * 1000, sequence=k)
    t_mcap = time.process_time() - t0
    w.finish()
    # the same message record (opcode, length, channel, sequence, log/publish time, data) by one struct
    head = struct.Struct("<BQHIQQ")
    buf = bytearray()
    index: list[tuple[int, int]] = []
    length = 2 + 4 + 8 + 8 + len(payload)
    t0 = time.process_time()
    for k in range(n):
        index.append((k * 1000, len(buf)))
        buf += head.pack(0x05, length, channel, k, k * 1000, k * 1000)
        buf += payload
    return t_mcap, time.process_time() - t0


def writers(frames: Sequence[can.Message], rounds: int) -> dict[str, dict[str, float]]:
    from benchmarks.decode import _senders
    from hil.can.codec import FrameCodec, load_dbc

    codec = FrameCodec(load_dbc())
    aliases = {codec[r].name: topic for r, topic in (("truth", "/plant/truth"), ("internals", "/ecu/internals"))
               if codec.get(r)}
    senders = _senders(codec.db)
    best = {k: math.inf for k in ("mcap", "blf", "asc")}
    size = {}
    with tempfile.TemporaryDirectory(prefix="bench-logging-") as tmp:
        paths = {k: Path(tmp) / f"frames.{k}" for k in best}
        fns: dict[str, Callable[[], float]] = {
            "mcap": lambda: _time_mcap(frames, paths["mcap"], codec.db, senders, aliases),
            "blf": lambda: _time_can_writer(can.BLFWriter, frames, paths["blf"]),
            "asc": lambda: _time_can_writer(can.ASCWriter, frames, paths["asc"]),
        }
        for _ in range(max(1, rounds)):
            for k, fn in fns.items():
                best[k] = min(best[k], fn())
        for k, p in paths.items():
            size[k] = p.stat().st_size
        # every frame is in each file (read back with the formats' own readers)
        counts = {"mcap": len(mcap_frames(paths["mcap"]))}
        with can.BLFReader(str(paths["blf"])) as rd:
            counts["blf"] = sum(1 for _ in rd)
        with can.ASCReader(str(paths["asc"])) as rd:
            counts["asc"] = sum(1 for _ in rd)
    return {k: {"fps": len(frames) / best[k], "bytes_per_frame": size[k] / len(frames), "read_back": counts[k]}
            for k in best}


def mcap_frames(path: Path) -> list[tuple[int, bytes]]:
    """(id, data) of every /can/frames message, read with the plain `mcap` reader (its summary and index)."""
    import base64
    import json

    from mcap.reader import make_reader

    out = []
    with open(path, "rb") as f:
        for _schema, _channel, message in make_reader(f).iter_messages(topics=["/can/frames"]):
            obj = json.loads(message.data)
            out.append((int(obj["id"]), base64.b64decode(obj["data"])))
    return out


def mcap_topic_count(path: Path, topic: str) -> int:
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        stats = make_reader(f).get_summary()
    ids = [c.id for c in stats.channels.values() if c.topic == topic]
    return sum(stats.statistics.channel_message_counts.get(i, 0) for i in ids)


# ---------------------------------------------------------------- 2. a full bus on the embedded bus

def load_frame(seq: int, timestamp: float = 0.0) -> can.Message:
    """The seq-th frame of the full-bus load: an 8-byte ECU_Internals frame numbered in bytes 0-3."""
    pattern = (seq * 2654435761) & 0xFFFFFFFF  # varying payload bits (and stuff bits), like real signals
    return can.Message(arbitration_id=LOAD_ID, is_extended_id=False, timestamp=timestamp,
                       data=seq.to_bytes(4, "little") + pattern.to_bytes(4, "little"))


def full_bus_rate(sample: int = 2000) -> tuple[float, float]:
    """(frames/s that fill BITRATE, mean bits per frame) for the load frames, exact bits incl. stuffing."""
    from hil.can.busload import frame_bits

    bits = sum(frame_bits(LOAD_ID, bytes(load_frame(k).data), False) for k in range(sample)) / sample
    return BITRATE / bits, bits


def _sender_main(argv: Sequence[str]) -> int:
    """`python -m benchmarks.log_throughput --send URL RATE SECONDS`: paced sender; prints 'SENT n elapsed_s'."""
    from hil.can.bus import BusSpec, open_bus

    ap = argparse.ArgumentParser(prog="python -m benchmarks.log_throughput")
    ap.add_argument("--send", required=True, metavar="URL")
    ap.add_argument("rate", type=float)
    ap.add_argument("seconds", type=float)
    args = ap.parse_args(argv)
    total = int(round(args.rate * args.seconds))
    frames = [load_frame(k) for k in range(total)]
    with open_bus(BusSpec("remote", args.send)) as bus:
        print("READY", flush=True)
        sys.stdin.readline()  # the receiver is listening
        send = bus.send
        sent = 0
        t0 = time.perf_counter()
        while sent < total:
            due = min(total, int((time.perf_counter() - t0) * args.rate) + 1)
            while sent < due:
                send(frames[sent])
                sent += 1
            time.sleep(0.0005)
        elapsed = time.perf_counter() - t0
        time.sleep(0.2)  # let the socket drain before the bus closes
    print(f"SENT {sent} {elapsed:.6f}", flush=True)
    return 0


def full_bus(seconds: float) -> dict[str, float]:
    from hil.bench.record import RunRecord
    from hil.bench.logger import BusLogger
    from hil.can.bus import open_bus
    from hil.can.codec import FrameCodec, load_dbc
    from hil.can.embedded import start_embedded_bus_process
    from hil.log.writer import RunLogWriter

    rate, bits = full_bus_rate()
    codec = FrameCodec(load_dbc())
    lags: list[float] = []

    class LagLogger(BusLogger):
        """The bench's logger, noting how late each frame is handled (wall now - the server's timestamp)."""

        def handle(self, msg: can.Message, sender: str | None = None) -> None:
            lags.append(time.time() - msg.timestamp)
            super().handle(msg, sender)

    out: dict[str, float] = {"rate": rate, "bits": bits}
    with tempfile.TemporaryDirectory(prefix="bench-logging-bus-") as tmp, start_embedded_bus_process() as server:
        path = Path(tmp) / "full_bus.mcap"
        env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH")) if p))
        sender = subprocess.Popen([sys.executable, "-m", "benchmarks.log_throughput", "--send", server.url,
                                   repr(rate), repr(seconds)], cwd=ROOT, env=env, stdin=subprocess.PIPE,
                                  stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            writer = RunLogWriter(path, codec.db, profile_name="bench-logging-full-bus")
            bus = open_bus(server.spec)
            logger = None
            try:
                record = RunRecord()
                logger = LagLogger(bus, codec, writer, record, {LOAD_ID: "ecu"}, threading.Lock())
                logger.start()
                if sender.stdout.readline().strip() != "READY":
                    raise RuntimeError(f"sender did not start: {sender.stderr.read()[-2000:]}")
                cpu0, wall0 = time.process_time(), time.perf_counter()
                sender.stdin.write("go\n")
                sender.stdin.flush()
                line = sender.stdout.readline().split()
                t_done = time.perf_counter()
                if sender.wait(30) != 0 or not line or line[0] != "SENT":
                    raise RuntimeError(f"sender failed: {sender.stderr.read()[-2000:]}")
                sent, elapsed = int(line[1]), float(line[2])
                # the logger drains what is still queued; done when all arrived or nothing comes for 2 s
                last, last_t = -1, time.perf_counter()
                while writer.frames < sent and time.perf_counter() - last_t < 2.0:
                    if writer.frames != last:
                        last, last_t = writer.frames, time.perf_counter()
                    time.sleep(0.01)
                caught_up = time.perf_counter()
                cpu = time.process_time() - cpu0
                wall = caught_up - wall0
            finally:
                if logger is not None:
                    logger.running = False
                    logger.join(5)
                bus.shutdown()
                writer.close()
            if logger.error is not None:
                raise RuntimeError(f"logger failed: {logger.error!r}")
        finally:
            if sender.poll() is None:
                sender.kill()
            sender.wait()
            for f in (sender.stdin, sender.stdout, sender.stderr):
                f.close()
        seqs = [int.from_bytes(data[:4], "little") for fid, data in mcap_frames(path)
                if fid == LOAD_ID and len(data) == 8]
        decoded = mcap_topic_count(path, "/can/ECU_Internals")
    unique = set(seqs)
    p = percentiles(lags, (50, 99, 100))
    out.update({"sent": sent, "logged": len(seqs), "decoded": decoded, "lost": sent - len(unique & set(range(sent))),
                "duplicated": len(seqs) - len(unique), "reordered": sum(1 for a, b in zip(seqs, seqs[1:]) if b < a),
                "send_rate": sent / elapsed, "load": sent / elapsed * bits / BITRATE,
                "catch_up_s": caught_up - t_done, "cpu": cpu / wall if wall > 0 else math.nan,
                "lag_p50": p[50], "lag_p99": p[99], "lag_max": p[100]})
    return out


# ---------------------------------------------------------------- the benchmark

def run(size: str) -> Result:
    from benchmarks.decode import run_frames

    if size not in SIZES:
        raise ValueError(f"size must be one of {sorted(SIZES)}, got {size!r}")
    cfg = SIZES[size]
    r = Result(NAME, TITLE, size)
    frames = run_frames(cfg["ticks"])
    w = writers(frames, cfg["rounds"])
    for k, what in (("mcap", "RunLogWriter.write_frame, decoding on"), ("blf", "can.BLFWriter"),
                    ("asc", "can.ASCWriter")):
        r.add(f"{k}_fps", w[k]["fps"], "frames/s", f"{what}, file finished, {len(frames)} frames")
    r.add("mcap_vs_blf", w["mcap"]["fps"] / w["blf"]["fps"], "x", "MCAP / BLF frames per second")
    r.add("mcap_vs_asc", w["mcap"]["fps"] / w["asc"]["fps"], "x", "MCAP / ASC frames per second")
    for k in ("mcap", "blf", "asc"):
        r.add(f"{k}_bytes_per_frame", w[k]["bytes_per_frame"], "B", "file size / frames")
    r.add("read_back_missing", sum(len(frames) - w[k]["read_back"] for k in w), "frames",
          "frames not read back from the three files")
    n_rec = max(1000, len(frames))
    rec = [_time_mcap_record(n_rec, b'{"id":288,"dlc":8,"data":"AAECAwQFBgc="}' * 3) for _ in range(3)]
    t_mcap, t_struct = min(t for t, _ in rec), min(t for _, t in rec)
    r.add("mcap_add_message_us", t_mcap / n_rec * 1e6, "us", "mcap Writer.add_message per message (~2 a frame)")
    r.add("struct_record_us", t_struct / n_rec * 1e6, "us", "the same record packed by one struct + index entry")

    b = full_bus(cfg["load_s"])
    r.add("bus_sent", b["sent"], "frames", f"8-byte frames at {b['rate']:.0f}/s ({b['bits']:.1f} bits each)")
    r.add("bus_logged", b["logged"], "frames", f"read back from the MCAP file ({b['decoded']:.0f} decoded)")
    r.add("bus_lost", b["lost"], "frames", "sent but not in the log")
    r.add("bus_duplicated", b["duplicated"], "frames")
    r.add("bus_reordered", b["reordered"], "frames", "logged after a frame sent later")
    r.add("bus_load", 100.0 * b["load"], "%", "of 1 Mbit/s, exact bits at the rate the sender achieved")
    r.add("bus_logger_lag_p99", b["lag_p99"], "s", f"handled - server timestamp; p50 {b['lag_p50'] * 1e3:.2f} ms")
    r.add("bus_logger_lag_max", b["lag_max"], "s")
    r.add("bus_catch_up", b["catch_up_s"], "s", "after the sender stopped, until the last frame was logged")
    r.add("bus_bench_cpu", 100.0 * b["cpu"], "%", "of one core: the bench process (logger + flusher threads)")
    r.target("mcap_fps", ">=", round(b["rate"]), "frames/s")  # it keeps up with a full bus
    r.target("read_back_missing", "==", 0.0, "frames")
    r.target("bus_lost", "==", 0.0, "frames")
    r.target("bus_duplicated", "==", 0.0, "frames")
    r.target("bus_load", ">=", 95.0, "%")
    r.notes.append(f"full bus: {cfg['load_s']:g} s at {b['rate']:.0f} frames/s through the embedded bus process; "
                   f"sender achieved {b['send_rate']:.0f} frames/s")
    return r


if __name__ == "__main__":
    sys.exit(_sender_main(sys.argv[1:]))
