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
- `logger`: the bench logger's whole per-frame path, `hil.bench.logger.BusLogger.handle`
  with a real `RunLogWriter` (MCAP file: raw frame JSON, the decoded channel's JSON
  from its own compiled function) and a `RunRecord` (series, E2E receivers);
  `logger_generic`: the same with the generic decode in the codec;
- `writer`: `RunLogWriter.write_frame` alone.

The encode path, on the same run's calls (each role's values, counter and timestamp as
the plant, the ECU and the bench pass them to `RoleCodec.encode`), side by side:
- `encode`: `RoleCodec.encode`, the function compiled for the role's message
  (hil/can/codec.py, "compiled encoding"): the clip, the raw values, the alive
  counter, the CRC and the python-can Message;
- `encode_generic`: `RoleCodec._encode_generic`, the encode before it was compiled and
  the path of what is not compiled: the clip, cantools' `Message.encode(strict=False)`,
  `e2e_crc` and `can.Message(...)`. Checked against `encode` on every call: the same
  Message, every slot and byte (`encode_mismatches`);
- `cantools_message_encode`: `Message.encode(signals, strict=False)` alone on the signal
  values the generic path hands it (clipped, the others 0, the counter; no CRC, no
  can.Message), and `cantools_encode_message`: `Database.encode_message(frame_id,
  signals)` with its defaults (strict: the range checks), on the same values.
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
TITLE = ("decode path: frames/s of the bench's decode and logger path vs cantools decode_message; "
         "encode: us per frame of RoleCodec.encode vs its generic path and cantools encode")

SIZES = {"full": {"ticks": 2000, "rounds": 7}, "smoke": {"ticks": 100, "rounds": 1}}
#: log times start here (a wall-clock-like epoch in s, as real frames have)
T0 = 1_700_000_000.0


# ---------------------------------------------------------------- the frames of a run

def run_calls(ticks: int, codec: FrameCodec | None = None,
              t0: float = T0) -> list[tuple[str, dict, int | None, float]]:
    """The encode calls `ticks` ms of a closed IEPB apply / hold / release cycle make, in bus order:
    (role, values, counter, timestamp), as the plant, the ECU and the bench pass them to RoleCodec.encode."""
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
    calls: list[tuple[str, dict, int | None, float]] = []

    def enc(role: str, values: dict, t: float) -> None:
        calls.append((role, values, counters[role].next() if codec[role].e2e else None, t))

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
        enc("sensors", {"angle": s.shaft_angle, "current": s.current}, t)
        enc("force", {"force": s.clamp_force}, t + 20e-6)
        if k % 10 == 0:
            enc("request", {"mode": modes[mode], "target_type": 0, "target": target, "controller": smc}, t + 60e-6)
        enc("command", {"duty": duty, "enable": 1}, t + 150e-6)
        if k % 10 == 5:
            err = target - s.shaft_angle if mode == "APPLY" else -s.shaft_angle
            enc("status", {"state": states[mode], "fault_code": 0, "active_controller": 1, "rejected": 0,
                           "tracking_error": err}, t + 200e-6)
            enc("internals", {"s1": err - 0.03 * s.speed, "s2": 0.5, "i_desired": s.current + 0.5,
                              "speed": s.speed}, t + 220e-6)
            enc("truth", {"stage": s.stage, "angle": s.shaft_angle, "force": s.clamp_force, "speed": s.speed},
                t + 240e-6)
    return calls


def run_frames(ticks: int, codec: FrameCodec | None = None, t0: float = T0) -> list[can.Message]:
    """The frames `ticks` ms of a closed IEPB apply / hold / release cycle put on the bus, in bus order."""
    codec = codec or FrameCodec(load_dbc())
    return [codec[role].encode(values, counter, timestamp=t) for role, values, counter, t in run_calls(ticks, codec, t0)]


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
    """The bench's logger (`BusLogger`, never started: its handle() is called directly) on a real MCAP writer.

    decoder: what the logger decodes with (default: the codec itself)."""
    from hil.bench.record import RunRecord
    from hil.bench.logger import BusLogger
    from hil.log.writer import RunLogWriter

    aliases = {codec[r].name: topic for r, topic in (("truth", "/plant/truth"), ("internals", "/ecu/internals"))
               if codec.get(r)}
    writer = RunLogWriter(path, codec.db, topic_aliases=aliases, profile_name="bench-decode")
    record = RunRecord()
    record.t0 = T0
    return BusLogger(None, decoder or codec, writer, record, _senders(codec.db), threading.Lock()), writer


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


# ---------------------------------------------------------------- the encode path

def cantools_signals(codec: FrameCodec, calls: Sequence[tuple[str, dict, int | None, float]]) -> list[tuple]:
    """Per call, (message, frame ID, the signal values): what `_encode_generic` hands cantools' Message.encode
    (each field clipped to its DBC range, the signals not given 0, the counter)."""
    out = []
    for role, values, counter, _ in calls:
        rc = codec[role]
        sigs = dict.fromkeys((s.name for s in rc.dbc_message.signals), 0)
        for f, v in values.items():
            sig = rc.spec.signals[f]
            if f in rc.spec.scale:
                v = v / rc.spec.scale[f]
            lo, hi = rc._limits[sig]
            sigs[sig] = lo if lo is not None and v < lo else hi if hi is not None and v > hi else v
        if rc.e2e:
            sigs[rc.spec.signals["counter"]] = counter if counter is not None else 0
        out.append((rc.dbc_message, rc.frame_id, sigs))
    return out


def _message_fields(m: can.Message) -> list:
    return [(k, type(getattr(m, k)), getattr(m, k)) for k in can.Message.__slots__ if k != "__weakref__"]


def check_encode(codec: FrameCodec, calls: Sequence[tuple[str, dict, int | None, float]]) -> tuple[int, int]:
    """(calls on which RoleCodec.encode and the generic path give different Messages: any slot, its type, any
    byte; calls the compiled encode handed to the generic path). The second is counted through the compiled
    functions' reference to the generic path, swapped for a counting one while this runs."""
    handed = [0]
    swapped = {}
    for rc in codec.by_role.values():
        if rc.encode_not_compiled is None:
            namespace = rc.encode.__globals__
            swapped[id(namespace)] = (namespace, namespace["_slow"])

            def counting(*args, _slow=namespace["_slow"]):
                handed[0] += 1
                return _slow(*args)

            namespace["_slow"] = counting
    try:
        bad = 0
        for role, values, counter, t in calls:
            rc = codec[role]
            bad += _message_fields(rc.encode(values, counter, t)) != _message_fields(rc._encode_generic(values, counter, t))
    finally:
        for namespace, slow in swapped.values():
            namespace["_slow"] = slow
    return bad, handed[0]


def time_encode(fns: Sequence[tuple[Callable, dict, int | None, float]]) -> float:
    t0 = time.process_time()
    for encode, values, counter, t in fns:
        encode(values, counter, t)
    return time.process_time() - t0


def time_cantools_message_encode(signals: Sequence[tuple]) -> float:
    t0 = time.process_time()
    for message, _, sigs in signals:
        message.encode(sigs, scaling=True, padding=False, strict=False)
    return time.process_time() - t0


def time_cantools_encode_message(db, signals: Sequence[tuple]) -> float:
    encode = db.encode_message
    t0 = time.process_time()
    for _, frame_id, sigs in signals:
        encode(frame_id, sigs)
    return time.process_time() - t0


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
    calls = run_calls(cfg["ticks"], codec)
    frames = [codec[role].encode(values, counter, timestamp=t) for role, values, counter, t in calls]
    n = len(frames)
    generic = GenericDecoder(codec)
    mismatches = check_codec(codec, frames)
    encode_mismatches, encode_handed = check_encode(codec, calls)
    compiled_calls = [(codec[role].encode, values, counter, t) for role, values, counter, t in calls]
    generic_calls = [(codec[role]._encode_generic, values, counter, t) for role, values, counter, t in calls]
    signals = cantools_signals(codec, calls)
    with tempfile.TemporaryDirectory(prefix="bench-decode-") as tmp:
        best = best_of(cfg["rounds"], {
            "cantools": lambda: time_cantools(codec.db, frames),
            "codec": lambda: time_codec(codec, frames),
            "generic": lambda: time_codec(generic, frames),
            "writer": lambda: time_writer(codec, frames, Path(tmp)),
            "logger": lambda: time_logger(codec, frames, Path(tmp)),
            "logger_generic": lambda: time_logger(codec, frames, Path(tmp), _GenericCodec(codec)),
            "encode": lambda: time_encode(compiled_calls),
            "encode_generic": lambda: time_encode(generic_calls),
            "cantools_message_encode": lambda: time_cantools_message_encode(signals),
            "cantools_encode_message": lambda: time_cantools_encode_message(codec.db, signals),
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
          "BusLogger.handle: decode + RunLogWriter.write_frame (MCAP) + RunRecord.add, file finished")
    r.add("logger_vs_cantools", rate["logger"] / rate["cantools"], "x", "logger path / cantools frames per second")
    r.add("logger_us_per_frame", 1e6 / rate["logger"], "us", "the logger's CPU per frame")
    r.add("logger_generic_fps", rate["logger_generic"], "frames/s",
          "BusLogger.handle with FrameCodec's generic decode (the writer's compiled JSON kept)")
    r.add("writer_fps", rate["writer"], "frames/s", "RunLogWriter.write_frame alone (its own decode), finished")
    # the bench's bus carries 3,400 frames/s; a 1 Mbit/s bus full of 8-byte frames ~7,400
    r.add("logger_headroom_full_bus", rate["logger"] / 7400.0, "x", "logger frames/s over a full 1 Mbit/s bus")
    us = {k: 1e6 / rate[k] for k in ("encode", "encode_generic", "cantools_message_encode", "cantools_encode_message")}
    r.add("encode_us_per_frame", us["encode"], "us", "RoleCodec.encode: the compiled encode, Message included")
    r.add("encode_generic_us_per_frame", us["encode_generic"], "us",
          "RoleCodec._encode_generic: clip + cantools Message.encode + e2e_crc + can.Message (the encode before)")
    r.add("cantools_message_encode_us_per_frame", us["cantools_message_encode"], "us",
          "Message.encode(signals, strict=False) alone, on the values the generic path hands it (no CRC, no Message)")
    r.add("cantools_encode_message_us_per_frame", us["cantools_encode_message"], "us",
          "Database.encode_message(frame_id, signals), strict (range checks), on the same values")
    r.add("encode_vs_generic", us["encode_generic"] / us["encode"], "x", "generic / compiled encode CPU per frame")
    r.add("encode_vs_cantools", us["cantools_message_encode"] / us["encode"], "x",
          "cantools Message.encode alone / the whole compiled encode, CPU per frame")
    r.add("encode_mismatches", encode_mismatches, "frames",
          f"of {n} encode calls where the compiled encode and the generic path give different Messages "
          "(every slot, its type, every byte)")
    r.add("encode_handed_to_generic", encode_handed, "calls",
          f"of {n} encode calls the compiled encode handed to the generic path (a value it does not handle)")
    encode_not_compiled = {role: rc.encode_not_compiled for role, rc in codec.by_role.items() if rc.encode_not_compiled}
    r.add("encode_not_compiled", len(encode_not_compiled), "roles",
          "roles whose encode is the generic path" + (f": {encode_not_compiled}" if encode_not_compiled else ""))
    r.target("codec_vs_cantools", ">=", 1.0, "x")
    r.target("encode_mismatches", "==", 0.0, "frames")
    r.target("encode_vs_cantools", ">=", 1.0, "x")
    r.target("logger_headroom_full_bus", ">=", 1.0, "x")
    r.target("codec_mismatches", "==", 0.0, "frames")
    r.notes.append(f"{n} frames ({cfg['ticks']} ms of an IEPB apply/hold/release run, 7 messages); "
                   f"CPU time (process_time), best of {cfg['rounds']} rounds, side by side")
    return r
