"""Decode path: frames decoded per second by the bench's hot path, against cantools' generic decode.

The frames are those of a real run, made the way the bench's processes make them:
the IEPB plant stepped at 1 ms through apply / hold / release cycles, its states
encoded with `FrameCodec` (alive counters and CRCs included) in the bus's mix per
10 ms: 10 x ECU_MotorCommand, PLANT_Sensors, PLANT_ClampForce and 1 x
BENCH_BrakeRequest, ECU_Status, ECU_Internals, PLANT_Truth (3,400 frames/s, as
`hil run bench_profiles/iepb_smc_492.toml` logs them).

On the same frames, side by side in each round (CPU time, fastest round kept):
- `cantools`: `Database.decode_message(frame_id, data)`, the generic decode;
- `codec`: `FrameCodec.decode(msg)`, the bench's decode: lookup by ID, then the
  function compiled for the role's message (hil/can/codec.py, "compiled decoding"):
  the role map's fields, range check, E2E counter and CRC check;
- `generic`: the same checks and cantools' `Message.decode` (`GenericDecoder` below:
  `RoleCodec._decode_generic`, the decode before it was compiled and the path of what
  is not compiled). Checked against `codec` on every frame as sent, corrupted, out of
  range and too short: the same DecodedFrame, each value's type and repr included
  (`codec_mismatches`);
- `logger`: the bench logger's whole per-frame path, `hil.bench.runner._Logger.handle`
  with a real `RunLogWriter` (MCAP file: raw frame JSON, the decoded channel's JSON
  from its own compiled function) and a `RunRecord` (series, E2E receivers);
  `logger_generic`: the same with the generic decode in the codec;
- `writer`: `RunLogWriter.write_frame` alone.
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
from hil.can.codec import BadFrame, DecodedFrame, FrameCodec, enum_value, load_dbc
from hil.can.e2e import AliveCounter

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


# ---------------------------------------------------------------- the generic path, and the check

class GenericDecoder:
    """FrameCodec.decode as it was before it was compiled: the same checks, then cantools' Message.decode
    and the role map's fields, range, scale and E2E (`RoleCodec._decode_generic`, which the codec keeps
    for what it does not compile)."""

    def __init__(self, codec: FrameCodec) -> None:
        self.by_id = {key: (rc.length, rc._decode_generic) for key, rc in codec.by_id.items()}

    def decode(self, msg: can.Message) -> DecodedFrame | None:
        entry = self.by_id.get((msg.arbitration_id, msg.is_extended_id))
        if entry is None:
            return None
        length, decode = entry
        if len(msg.data) != length or msg.is_remote_frame or msg.is_error_frame:
            return None
        try:
            return decode(msg.data)
        except BadFrame:
            return None


class _GenericCodec:
    """The FrameCodec with its decode replaced by the generic one (everything else delegated): the logger
    as it decoded before."""

    def __init__(self, codec: FrameCodec) -> None:
        self._codec = codec
        self.decode = GenericDecoder(codec).decode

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


def _same(a, b) -> bool:
    """The same value of the same type (1 is not 1.0, -0.0 is not 0.0)."""
    return type(a) is type(b) and repr(a) == repr(b)


def check_codec(codec: FrameCodec, frames: Sequence[can.Message]) -> int:
    """Frames (each in the `_variants`) on which FrameCodec.decode and the generic path disagree: role,
    values (keys in order, types, repr), counter, CRC verdict, out-of-range fields, None."""
    generic = GenericDecoder(codec)
    bad = 0
    for m in itertools.chain.from_iterable(map(_variants, frames)):
        a, b = codec.decode(m), generic.decode(m)
        if a is None or b is None:
            bad += (a is None) != (b is None)
            continue
        same = (a.role, a.out_of_range, list(a.values)) == (b.role, b.out_of_range, list(b.values))
        same = same and _same(a.counter, b.counter) and _same(a.crc_ok, b.crc_ok)
        bad += not (same and all(_same(a.values[k], b.values[k]) for k in a.values))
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
    t0 = time.process_time()
    for m in frames:
        decode(m.arbitration_id, m.data)
    return time.process_time() - t0


def time_codec(codec: FrameCodec | GenericDecoder, frames: Sequence[can.Message]) -> float:
    decode = codec.decode
    t0 = time.process_time()
    for m in frames:
        decode(m)
    return time.process_time() - t0


def time_logger(codec: FrameCodec, frames: Sequence[can.Message], tmp: Path, decoder=None) -> float:
    """The whole per-frame path, the file finished (close) included."""
    logger, writer = make_logger(codec, tmp / "decode.mcap", decoder)
    handle = logger.handle
    try:
        t0 = time.process_time()
        for m in frames:
            handle(m)
        writer.close()
        return time.process_time() - t0
    finally:
        writer.close()


def time_writer(codec: FrameCodec, frames: Sequence[can.Message], tmp: Path) -> float:
    """RunLogWriter.write_frame alone (its own decode included), close included."""
    logger, writer = make_logger(codec, tmp / "writer.mcap")
    senders = logger.senders
    write = writer.write_frame
    try:
        t0 = time.process_time()
        for m in frames:
            write(m, senders.get(m.arbitration_id))
        writer.close()
        return time.process_time() - t0
    finally:
        writer.close()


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
    generic = GenericDecoder(codec)
    mismatches = check_codec(codec, frames)
    with tempfile.TemporaryDirectory(prefix="bench-decode-") as tmp:
        best = best_of(cfg["rounds"], {
            "cantools": lambda: time_cantools(codec.db, frames),
            "codec": lambda: time_codec(codec, frames),
            "generic": lambda: time_codec(generic, frames),
            "writer": lambda: time_writer(codec, frames, Path(tmp)),
            "logger": lambda: time_logger(codec, frames, Path(tmp)),
            "logger_generic": lambda: time_logger(codec, frames, Path(tmp), _GenericCodec(codec)),
        })
    rate = {k: n / v for k, v in best.items()}
    not_compiled = {role: rc.not_compiled for role, rc in codec.by_role.items() if rc.not_compiled}
    r.add("cantools_fps", rate["cantools"], "frames/s", "Database.decode_message(frame_id, data)")
    r.add("codec_fps", rate["codec"], "frames/s", "FrameCodec.decode(msg): the bench's decode, compiled")
    r.add("codec_vs_cantools", rate["codec"] / rate["cantools"], "x", "codec / cantools frames per second")
    r.add("generic_fps", rate["generic"], "frames/s",
          "FrameCodec.decode's generic path (cantools Message.decode + the checks): the decode before it was compiled")
    r.add("codec_vs_generic", rate["codec"] / rate["generic"], "x", "compiled / generic FrameCodec decode")
    r.add("codec_mismatches", mismatches, "frames",
          f"of {4 * n} (each frame as sent, with a corrupted byte, out of range, one byte short) "
          "where the compiled decode and the generic path disagree (types and repr of every value)")
    r.add("codec_not_compiled", len(not_compiled), "roles",
          "roles whose message takes the generic path" + (f": {not_compiled}" if not_compiled else ""))
    r.add("logger_fps", rate["logger"], "frames/s",
          "_Logger.handle: decode + RunLogWriter.write_frame (MCAP) + RunRecord.add, file finished")
    r.add("logger_vs_cantools", rate["logger"] / rate["cantools"], "x", "logger path / cantools frames per second")
    r.add("logger_us_per_frame", 1e6 / rate["logger"], "us", "the logger's CPU per frame")
    r.add("logger_generic_fps", rate["logger_generic"], "frames/s",
          "_Logger.handle with FrameCodec's generic decode (the writer's compiled JSON kept)")
    r.add("writer_fps", rate["writer"], "frames/s", "RunLogWriter.write_frame alone (its own decode), finished")
    # the bench's bus carries 3,400 frames/s; a 1 Mbit/s bus full of 8-byte frames ~7,400
    r.add("logger_headroom_full_bus", rate["logger"] / 7400.0, "x", "logger frames/s over a full 1 Mbit/s bus")
    r.target("codec_vs_cantools", ">=", 1.0, "x")
    r.target("logger_headroom_full_bus", ">=", 1.0, "x")
    r.target("codec_mismatches", "==", 0.0, "frames")
    r.notes.append(f"{n} frames ({cfg['ticks']} ms of an IEPB apply/hold/release run, 7 messages); "
                   f"CPU time (process_time), best of {cfg['rounds']} rounds, side by side")
    return r
