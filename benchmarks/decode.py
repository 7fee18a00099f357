"""Decode path: frames decoded per second by the bench's hot path, against cantools' generic decode.

The frames are those of a real run, made the way the bench's processes make them:
the IEPB plant stepped at 1 ms through apply / hold / release cycles, its states
encoded with `FrameCodec` (alive counters and CRCs included) in the bus's mix per
10 ms: 10 x ECU_MotorCommand, PLANT_Sensors, PLANT_ClampForce and 1 x
BENCH_BrakeRequest, ECU_Status, ECU_Internals, PLANT_Truth (3,400 frames/s, as
`hil run bench_profiles/iepb_smc_492.toml` logs them).

On the same frames, side by side in each round (fastest round kept):
- `cantools`: `Database.decode_message(frame_id, data)`, the generic decode;
- `codec`: `FrameCodec.decode(msg)`, the bench's decode (lookup by ID, cantools'
  `Message.decode`, field names of the role map, E2E counter and CRC check);
- `logger`: the bench logger's whole per-frame path, `hil.bench.runner._Logger.handle`
  with a real `RunLogWriter` (MCAP file: raw frame JSON, a second decode to the
  decoded channel's JSON) and a `RunRecord` (series, E2E receivers);
- `compiled`: a prototype of a precompiled decoder (`CompiledDecoder` below: one
  integer from the payload, then a shift, a mask, a range check and a scale per signal,
  the CRC through the same table from a per-message start value), checked field for
  field against FrameCodec on every frame as sent, corrupted, out of range and too
  short: what a precompiled codec in hil/can/codec.py would gain.
"""

from __future__ import annotations

import itertools
import math
import tempfile
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import can

from benchmarks.core import Result
from hil.can.codec import DecodedFrame, FrameCodec, enum_value, load_dbc
from hil.can.e2e import _TABLE, AliveCounter

NAME = "decode"
TITLE = "decode path: frames/s of the bench's decode and logger path vs cantools decode_message"

SIZES = {"full": {"ticks": 2000, "rounds": 7}, "smoke": {"ticks": 100, "rounds": 1}}
#: log times start here (a wall-clock-like epoch in s, as real frames have)
T0 = 1_700_000_000.0


# ---------------------------------------------------------------- the frames of a run

def run_frames(ticks: int, codec: FrameCodec | None = None, t0: float = T0) -> list[can.Message]:
    """The frames `ticks` ms of a closed IEPB apply / hold / release cycle put on the bus, in bus order."""
    from hil.plant.base import PlantInput
    from hil.plant.registry import make_plant

    codec = codec or FrameCodec(load_dbc())
    db = codec.db
    plant = make_plant("iepb")
    counters = {role: AliveCounter() for role in codec.by_role}
    req, st = codec["request"], codec["status"]
    modes = {m: enum_value(db, req.name, req.spec.signals["mode"], m) for m in ("APPLY", "HOLD", "RELEASE")}
    states = {m: enum_value(db, st.name, st.spec.signals["state"], m) for m in ("APPLY", "HOLD", "RELEASE")}
    smc = enum_value(db, req.name, req.spec.signals["controller"], "SMC")

    def enc(role: str, values: dict, t: float) -> can.Message:
        rc = codec[role]
        return rc.encode(values, counters[role].next() if rc.e2e else None, timestamp=t)

    frames: list[can.Message] = []
    mode = "APPLY"
    target = 492.0
    duty = 0.0
    for k in range(ticks):
        t = t0 + k * 1e-3
        phase = (k % 2000) / 1000.0  # a 2 s cycle: apply to 492 rad, hold, release to 0
        s = plant.state
        if phase < 0.9:
            mode, duty = "APPLY", (100.0 if s.shaft_angle < target else 0.0)
        elif phase < 1.3:
            mode, duty = "HOLD", 0.0
        else:
            mode, duty = "RELEASE", (-60.0 if s.shaft_angle > 2.0 else 0.0)
        s = plant.step(PlantInput(duty / 100.0, True), 1e-3)
        frames.append(enc("sensors", {"angle": s.shaft_angle, "current": s.current}, t))
        frames.append(enc("force", {"force": s.clamp_force}, t + 20e-6))
        if k % 10 == 0:
            frames.append(enc("request", {"mode": modes[mode], "target_type": 0, "target": target,
                                          "controller": smc}, t + 60e-6))
        frames.append(enc("command", {"duty": duty, "enable": 1}, t + 150e-6))
        if k % 10 == 5:
            err = target - s.shaft_angle if mode == "APPLY" else -s.shaft_angle
            frames.append(enc("status", {"state": states[mode], "fault_code": 0, "active_controller": 1,
                                         "rejected": 0, "tracking_error": err}, t + 200e-6))
            frames.append(enc("internals", {"s1": err - 0.03 * s.speed, "s2": 0.5, "i_desired": s.current + 0.5,
                                            "speed": s.speed}, t + 220e-6))
            frames.append(enc("truth", {"stage": s.stage, "angle": s.shaft_angle, "force": s.clamp_force,
                                        "speed": s.speed}, t + 240e-6))
    return frames


# ---------------------------------------------------------------- a precompiled decoder (prototype)

class _Compiled:
    """One message: each role field as (field, shift, mask, sign bit, DBC scale, offset, role scale, min, max)
    on the payload read as one little-endian integer."""

    __slots__ = ("role", "length", "fields", "e2e", "counter", "crc_byte", "crc_init")

    def __init__(self, rc) -> None:
        self.role = rc.role
        self.length = rc.length
        fields = []
        # the role map's order: DecodedFrame.out_of_range lists fields in it
        for f, sig_name in rc.spec.signals.items():
            sig = rc.dbc_message.get_signal_by_name(sig_name)
            if sig.byte_order != "little_endian" or sig.multiplexer_ids or sig.is_float:
                raise ValueError(f"{rc.name}.{sig.name}: only plain little-endian integer signals are compiled")
            sign = 1 << (sig.length - 1) if sig.is_signed else 0
            fields.append((f, sig.start, (1 << sig.length) - 1, sign, sig.scale, sig.offset,
                           rc.spec.scale.get(f), sig.minimum, sig.maximum))
        self.fields = tuple(fields)
        self.e2e = rc.e2e
        self.crc_byte = rc.crc_byte
        # the CRC over the data ID (low, high byte) is the same for every frame of the message
        self.crc_init = _TABLE[_TABLE[0xFF ^ (rc.data_id & 0xFF)] ^ ((rc.data_id >> 8) & 0xFF)]

    def decode(self, data: bytes | bytearray) -> DecodedFrame:
        raw = int.from_bytes(data, "little")
        values = {}
        oor = []
        for f, shift, mask, sign, scale, offset, k, lo, hi in self.fields:
            v = (raw >> shift) & mask
            if sign and v & sign:
                v -= sign << 1
            if scale != 1 or offset != 0:
                v = v * scale + offset
            if (lo is not None and v < lo) or (hi is not None and v > hi):
                oor.append(f)
            values[f] = v if k is None else v * k
        if not self.e2e:
            return DecodedFrame(self.role, values, None, True, tuple(oor))
        counter = int(values.pop("counter"))
        values.pop("crc", None)
        table = _TABLE
        crc = self.crc_init
        cb = self.crc_byte
        for b in data[:cb]:
            crc = table[crc ^ b]
        for b in data[cb + 1:]:
            crc = table[crc ^ b]
        return DecodedFrame(self.role, values, counter, (crc ^ 0xFF) == data[cb], tuple(oor))


class CompiledDecoder:
    """FrameCodec.decode's contract (DecodedFrame, or None for an unknown ID or a frame that is not its
    message) with the signal layout compiled once."""

    def __init__(self, codec: FrameCodec) -> None:
        self.by_id = {key: _Compiled(rc) for key, rc in codec.by_id.items()}

    def decode(self, msg: can.Message) -> DecodedFrame | None:
        c = self.by_id.get((msg.arbitration_id, msg.is_extended_id))
        if c is None or len(msg.data) != c.length or msg.is_remote_frame or msg.is_error_frame:
            return None
        return c.decode(msg.data)


class _CompiledCodec:
    """The FrameCodec with its decode replaced by the compiled one (everything else delegated): the logger what-if."""

    def __init__(self, codec: FrameCodec, compiled: CompiledDecoder) -> None:
        self._codec = codec
        self.decode = compiled.decode

    def __getattr__(self, name: str):
        return getattr(self._codec, name)


def _variants(m: can.Message) -> list[can.Message]:
    """The frame as sent, with a corrupted CRC-covered byte, with a high byte flipped (values out of range,
    most likely) and one byte short."""
    out = [m]
    for i, x in ((-1, 0x41), (len(m.data) - 2, 0x80)):
        data = bytearray(m.data)
        data[i] ^= x
        out.append(can.Message(arbitration_id=m.arbitration_id, is_extended_id=m.is_extended_id, data=data,
                               timestamp=m.timestamp))
    out.append(can.Message(arbitration_id=m.arbitration_id, is_extended_id=m.is_extended_id, data=m.data[:-1],
                           timestamp=m.timestamp))
    return out


def check_compiled(codec: FrameCodec, compiled: CompiledDecoder, frames: Sequence[can.Message]) -> int:
    """Frames (each in the `_variants`) on which the compiled decoder and FrameCodec disagree:
    values within 1e-9, counter, CRC verdict, out-of-range fields, None."""
    bad = 0
    for m in itertools.chain.from_iterable(map(_variants, frames)):
        a, b = codec.decode(m), compiled.decode(m)
        if a is None or b is None:
            bad += (a is None) != (b is None)
            continue
        same = (a.role, a.counter, a.crc_ok, sorted(a.values)) == (b.role, b.counter, b.crc_ok, sorted(b.values))
        same = same and tuple(getattr(a, "out_of_range", ())) == tuple(getattr(b, "out_of_range", ()))
        if not same or any(not math.isclose(a.values[k], b.values[k], rel_tol=1e-12, abs_tol=1e-9) for k in a.values):
            bad += 1
    return bad


# ---------------------------------------------------------------- the paths, timed

def _senders(db) -> dict[int, str]:
    """As BenchRun._senders: frame ID -> the DBC's first sender, lower case."""
    return {m.frame_id: m.senders[0].lower() for m in db.messages if m.senders}


def make_logger(codec: FrameCodec, path: Path, decoder=None):
    """The bench's logger (`_Logger`, never started: its handle() is called directly) on a real MCAP writer.

    decoder: what the logger decodes with (default: the codec itself)."""
    from hil.bench.record import RunRecord
    from hil.bench.runner import _Logger
    from hil.log.writer import RunLogWriter

    aliases = {codec[r].name: topic for r, topic in (("truth", "/plant/truth"), ("internals", "/ecu/internals"))
               if codec.get(r)}
    writer = RunLogWriter(path, codec.db, topic_aliases=aliases, profile_name="bench-decode")
    record = RunRecord()
    record.t0 = T0
    return _Logger(None, decoder or codec, writer, record, _senders(codec.db), threading.Lock()), writer


def time_cantools(db, frames: Sequence[can.Message]) -> float:
    decode = db.decode_message
    t0 = time.perf_counter()
    for m in frames:
        decode(m.arbitration_id, m.data)
    return time.perf_counter() - t0


def time_codec(codec: FrameCodec, frames: Sequence[can.Message]) -> float:
    decode = codec.decode
    t0 = time.perf_counter()
    for m in frames:
        decode(m)
    return time.perf_counter() - t0


def time_logger(codec: FrameCodec, frames: Sequence[can.Message], tmp: Path, decoder=None) -> float:
    """The whole per-frame path, the file finished (close) included."""
    logger, writer = make_logger(codec, tmp / "decode.mcap", decoder)
    handle = logger.handle
    try:
        t0 = time.perf_counter()
        for m in frames:
            handle(m)
        writer.close()
        return time.perf_counter() - t0
    finally:
        writer.close()


def time_writer(codec: FrameCodec, frames: Sequence[can.Message], tmp: Path) -> float:
    """RunLogWriter.write_frame alone (its own decode included), close included."""
    logger, writer = make_logger(codec, tmp / "writer.mcap")
    senders = logger.senders
    write = writer.write_frame
    try:
        t0 = time.perf_counter()
        for m in frames:
            write(m, senders.get(m.arbitration_id))
        writer.close()
        return time.perf_counter() - t0
    finally:
        writer.close()


def time_compiled(compiled: CompiledDecoder, frames: Sequence[can.Message]) -> float:
    decode = compiled.decode
    t0 = time.perf_counter()
    for m in frames:
        decode(m)
    return time.perf_counter() - t0


def best_of(rounds: int, fns: dict[str, Callable[[], float]]) -> dict[str, float]:
    """Each fn once per round, side by side; per key its fastest round [s]."""
    best = {k: math.inf for k in fns}
    for _ in range(max(1, rounds)):
        for k, fn in fns.items():
            best[k] = min(best[k], fn())
    return best


def run(size: str) -> Result:
    if size not in SIZES:
        raise ValueError(f"size must be one of {sorted(SIZES)}, got {size!r}")
    cfg = SIZES[size]
    r = Result(NAME, TITLE, size)
    codec = FrameCodec(load_dbc())
    frames = run_frames(cfg["ticks"], codec)
    n = len(frames)
    compiled = CompiledDecoder(codec)
    mismatches = check_compiled(codec, compiled, frames)
    with tempfile.TemporaryDirectory(prefix="bench-decode-") as tmp:
        best = best_of(cfg["rounds"], {
            "cantools": lambda: time_cantools(codec.db, frames),
            "codec": lambda: time_codec(codec, frames),
            "compiled": lambda: time_compiled(compiled, frames),
            "writer": lambda: time_writer(codec, frames, Path(tmp)),
            "logger": lambda: time_logger(codec, frames, Path(tmp)),
            "logger_compiled": lambda: time_logger(codec, frames, Path(tmp), _CompiledCodec(codec, compiled)),
        })
    rate = {k: n / v for k, v in best.items()}
    r.add("cantools_fps", rate["cantools"], "frames/s", "Database.decode_message(frame_id, data)")
    r.add("codec_fps", rate["codec"], "frames/s", "FrameCodec.decode(msg): the bench's decode")
    r.add("codec_vs_cantools", rate["codec"] / rate["cantools"], "x", "codec / cantools frames per second")
    r.add("logger_fps", rate["logger"], "frames/s",
          "_Logger.handle: decode + RunLogWriter.write_frame (MCAP) + RunRecord.add, file finished")
    r.add("logger_vs_cantools", rate["logger"] / rate["cantools"], "x", "logger path / cantools frames per second")
    r.add("logger_us_per_frame", 1e6 / rate["logger"], "us", "the logger's CPU per frame")
    r.add("writer_fps", rate["writer"], "frames/s", "RunLogWriter.write_frame alone (its own decode), finished")
    r.add("compiled_fps", rate["compiled"], "frames/s", "prototype precompiled decoder, same DecodedFrame")
    r.add("compiled_vs_codec", rate["compiled"] / rate["codec"], "x", "compiled / FrameCodec.decode")
    r.add("compiled_mismatches", mismatches, "frames",
          f"of {4 * n} (each frame as sent, with a corrupted byte, out of range, one byte short) "
          "where the prototype disagrees with FrameCodec")
    r.add("logger_compiled_fps", rate["logger_compiled"], "frames/s", "_Logger.handle with the prototype's decode")
    # the bench's bus carries 3,400 frames/s; a 1 Mbit/s bus full of 8-byte frames ~7,400
    r.add("logger_headroom_full_bus", rate["logger"] / 7400.0, "x", "logger frames/s over a full 1 Mbit/s bus")
    r.target("codec_vs_cantools", ">=", 1.0, "x")
    r.target("logger_headroom_full_bus", ">=", 1.0, "x")
    r.target("compiled_mismatches", "==", 0.0, "frames")
    r.notes.append(f"{n} frames ({cfg['ticks']} ms of an IEPB apply/hold/release run, 7 messages); "
                   f"best of {cfg['rounds']} rounds, side by side")
    return r
