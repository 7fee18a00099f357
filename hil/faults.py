"""Fault injection: the `[[faults]]` of a profile and the bus-free code that applies them.

A fault has a kind, a target, a window in run time (`start`, then `stop` or `duration`,
else to the end of the run; `when = "apply"` counts `start` from the profile's first
apply request) and kind-specific parameters with units. The profile loader reads them
against `KINDS` (unknown kind, target or key: a ProfileError naming file, line, key and
what was expected); what applies them depends on the class, as a real bench would have it:

| class   | kinds | applied by |
| ---     | ---   | ---        |
| frames  | drop, delay, duplicate, reorder, corrupt_byte, corrupt_crc, freeze_counter, stop | the sender of the stream: the plant for `sensors`/`force` (before sending), the plant's receive side for `command` (a gateway in front of the plant: the bus shows the ECU's frames as sent), the bench for `request` and for a rest-bus message (`target` = its name, `[restbus.<Message>]`) |
| bus     | flood | the bench (a thread sending a high-priority ID the DBC does not use) |
| sensor  | stuck, offset, gain, noise, spikes, dropout, saturation | the plant, on the sensor's output (after its lag, noise, range and resolution) |
| plant   | screw_friction, supply_sag, demagnetisation, gap_change, pad_fade | the plant, through `Plant.set_params` (the state is kept) |
| process | kill, stall | the bench (SIGKILL, SIGSTOP/SIGCONT by PID) |

Everything here takes times as arguments (run time, seconds from the bench's t0) and
frames as python-can Messages with the role's `RoleCodec`: no bus, no clock. The plant
process, the bench and the tests drive it (docs/design-notes.md, "Faults").
"""

from __future__ import annotations

import heapq
import itertools
import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import can
import numpy as np

from hil.can.codec import RoleCodec
from hil.can.e2e import e2e_crc

# ------------------------------------------------------------------ the schema

FRAME_TARGETS = ("sensors", "force", "command", "request")
SENSOR_DIMENSIONS = {"shaft_angle": "angle", "motor_current": "current", "clamp_force": "force"}
PROCESS_TARGETS = ("plant", "ecu")
#: the plant parameter a gap change moves, per actuator, and its dimension
GAP_PARAMETER = {"iepb": ("gap_angle", "angle"), "fixewb": ("pad_gap", "length"), "fmu": ("gap_angle", "angle")}
SI = {"angle": "rad", "time": "s", "voltage": "V", "current": "A", "force": "N", "ratio": "1", "length": "m",
      "frequency": "Hz"}


@dataclass(frozen=True)
class ParamDef:
    """One parameter of a fault kind.

    type: "qty" (a quantity with its unit, in `dimension`; "@target" is the target sensor's
    dimension, "@gap" the actuator's gap parameter's), "number" (a plain number) or "int".
    """

    name: str
    type: str
    dimension: str | None = None
    default: Any = None
    lo: float | None = None
    hi: float | None = None
    doc: str = ""


@dataclass(frozen=True)
class KindDef:
    name: str
    klass: str  # frames | bus | sensor | plant | process
    targets: tuple[str, ...]
    params: tuple[ParamDef, ...] = ()
    #: groups of parameters of which exactly one must be given
    one_of: tuple[tuple[str, ...], ...] = ()
    #: groups of parameters of which at least one must be given
    any_of: tuple[tuple[str, ...], ...] = ()
    #: "optional" (stop/duration may be given), "required", "forbidden"
    window: str = "optional"
    #: only in real time (a lockstep run has no wall clock to kill, stall or flood against)
    realtime_only: bool = False
    #: the plants it exists on (None: every plant)
    actuators: tuple[str, ...] | None = None
    #: a field the target role must map ("counter", "crc")
    needs: str | None = None
    doc: str = ""


def _p(name: str, type_: str, dimension: str | None = None, default: Any = None, lo: float | None = None,
       hi: float | None = None, doc: str = "") -> ParamDef:
    return ParamDef(name, type_, dimension, default, lo, hi, doc)


_RATE = _p("rate", "qty", "ratio", 1.0, 0.0, 1.0, "share of the frames in the window it hits, e.g. '20 %'")
_SENSORS = tuple(SENSOR_DIMENSIONS)

KINDS: dict[str, KindDef] = {k.name: k for k in (
    # frames
    KindDef("drop", "frames", FRAME_TARGETS,
            (_p("rate", "qty", "ratio", None, 0.0, 1.0, "share of the frames dropped at random, e.g. '20 %'"),
             _p("burst", "int", None, None, 1, 100000, "frames dropped in a row from the start")),
            one_of=(("rate", "burst"),), doc="frames lost (at random, or a burst)"),
    KindDef("delay", "frames", FRAME_TARGETS, (_p("delay", "qty", "time", None, 1e-6, 1.0, "added latency"),),
            any_of=(("delay",),), doc="every frame sent `delay` later (frames after the window are not delayed)"),
    KindDef("duplicate", "frames", FRAME_TARGETS, (_p("copies", "int", None, 1, 1, 10, "extra copies"),),
            doc="every frame sent 1 + copies times"),
    KindDef("reorder", "frames", FRAME_TARGETS, (), doc="each pair of consecutive frames swapped"),
    KindDef("corrupt_byte", "frames", FRAME_TARGETS,
            (_p("byte", "int", None, None, 0, 63, "payload byte index"),
             _p("xor", "int", None, 0xFF, 1, 255, "bits flipped in it"), _RATE),
            any_of=(("byte",),), doc="a payload byte flipped after the CRC was computed"),
    KindDef("corrupt_crc", "frames", FRAME_TARGETS, (_RATE,), needs="crc", doc="the CRC byte inverted"),
    KindDef("freeze_counter", "frames", FRAME_TARGETS, (), needs="counter",
            doc="the alive counter stays at its value at the start (the CRC is valid for it)"),
    KindDef("stop", "frames", FRAME_TARGETS, (), doc="no frame of the stream in the window"),
    KindDef("flood", "bus", ("bus",),
            (_p("rate", "qty", "frequency", None, 1.0, 20000.0, "frames per second"),
             _p("id", "int", None, None, 0, 0x7FF, "standard CAN ID (default: the lowest the DBC does not use)"),
             _p("dlc", "int", None, 8, 0, 8, "data bytes")),
            any_of=(("rate",),), realtime_only=True, doc="a high-priority ID sent at a rate (bus-load attack)"),
    # sensors
    KindDef("stuck", "sensor", _SENSORS, (_p("value", "qty", "@target", None, doc="the value it sticks at "
                                                                                   "(default: its output at the start)"),),
            doc="the output frozen"),
    KindDef("offset", "sensor", _SENSORS, (_p("offset", "qty", "@target"),), any_of=(("offset",),),
            doc="a constant added"),
    KindDef("gain", "sensor", _SENSORS, (_p("gain", "number", None, None, 0.0, 100.0, "factor on the output"),),
            any_of=(("gain",),), doc="a gain error"),
    KindDef("noise", "sensor", _SENSORS, (_p("std", "qty", "@target", None, 0.0),), any_of=(("std",),),
            doc="white Gaussian noise added"),
    KindDef("spikes", "sensor", _SENSORS,
            (_p("amplitude", "qty", "@target"), _p("rate", "qty", "frequency", None, 1e-3, 1e4, "spikes per second")),
            any_of=(("amplitude",), ("rate",)), doc="single-frame spikes of +-amplitude at random"),
    KindDef("dropout", "sensor", _SENSORS, (_p("value", "qty", "@target", 0.0, doc="what it reads (a broken wire)"),),
            doc="the output reads `value` (0)"),
    KindDef("saturation", "sensor", _SENSORS, (_p("min", "qty", "@target"), _p("max", "qty", "@target")),
            any_of=(("min", "max"),), doc="the output clipped"),
    # plant
    KindDef("screw_friction", "plant", ("plant",),
            (_p("value", "number", None, None, 0.0, 2.0, "the new screw friction coefficient"),
             _p("drift", "number", None, None, -10.0, 10.0, "change of the coefficient per second (wear)")),
            one_of=(("value", "drift"),), actuators=("iepb",), doc="screw friction step or drift"),
    KindDef("supply_sag", "plant", ("plant",),
            (_p("voltage", "qty", "voltage", None, 9.0, 16.0, "the supply during the fault"),
             _p("ramp", "qty", "time", 0.0, 0.0, 10.0, "time to get there")),
            any_of=(("voltage",),), doc="supply voltage change (9-16 V)"),
    KindDef("demagnetisation", "plant", ("plant",),
            (_p("kt_drop", "qty", "ratio", None, 0.0, 0.9, "loss of flux: Kt and Kemf both drop by it"),),
            any_of=(("kt_drop",),), doc="motor demagnetisation"),
    KindDef("gap_change", "plant", ("plant",),
            (_p("delta", "qty", "@gap", None, doc="change of the clearance (IEPB: motor angle, FIXEWB: pad gap)"),),
            any_of=(("delta",),), doc="the clearance grows (wear) or shrinks"),
    KindDef("pad_fade", "plant", ("plant",),
            (_p("mu", "number", None, None, 0.01, 1.0, "the new pad friction coefficient"),
             _p("drop", "qty", "ratio", None, 0.0, 0.95, "relative loss of pad friction")),
            one_of=(("mu", "drop"),), actuators=("fixewb",), doc="pad friction fade"),
    # processes
    KindDef("kill", "process", PROCESS_TARGETS, (), window="forbidden", realtime_only=True,
            doc="SIGKILL at start"),
    KindDef("stall", "process", PROCESS_TARGETS, (), window="required", realtime_only=True,
            doc="SIGSTOP at start, SIGCONT at stop"),
)}


@dataclass(frozen=True)
class FaultSpec:
    """One fault of a profile, its window resolved to run time (s from the bench's t0)."""

    index: int
    kind: str
    target: str
    start: float
    stop: float | None  # None: to the end of the run
    params: Mapping[str, float] = field(default_factory=dict)  # SI units
    when: str | None = None
    #: the parameters' units as the event logs them
    units: Mapping[str, str] = field(default_factory=dict)

    @property
    def klass(self) -> str:
        return KINDS[self.kind].klass

    @property
    def applied_by(self) -> str:
        return applied_by(self)

    def active(self, t: float) -> bool:
        return self.start <= t + 1e-9 and (self.stop is None or t + 1e-9 < self.stop)

    def event(self, t: float | None = None) -> dict[str, Any]:
        """The `/bench/events` record of this fault (kind "fault")."""
        return {"kind": "fault", "t": self.start if t is None else t, "fault": self.kind, "class": self.klass,
                "target": self.target, "index": self.index, "start": self.start, "stop": self.stop,
                "when": self.when, "params": dict(self.params), "units": dict(self.units),
                "applied_by": self.applied_by}


def applied_by(spec: FaultSpec) -> str:
    k = spec.klass
    if k == "frames":
        return {"sensors": "plant", "force": "plant", "command": "plant receive side (gateway)",
                "request": "bench"}.get(spec.target, "bench")  # a rest-bus message, by name: the bench sends it
    return {"bus": "bench", "sensor": "plant", "plant": "plant", "process": "bench"}[k]


def unit_of(param: ParamDef, target_dimension: str | None) -> str:
    if param.type != "qty":
        return "1"
    dim = target_dimension if param.dimension in ("@target", "@gap") else param.dimension
    return SI.get(dim or "", "1")


def realtime_only(faults: Iterable[FaultSpec]) -> list[FaultSpec]:
    """The faults a lockstep run cannot have (kill, stall, flood)."""
    return [f for f in faults if KINDS[f.kind].realtime_only]


# ------------------------------------------------------------------ free IDs

def unused_ids(db: Any) -> list[int]:
    """The standard IDs the DBC leaves free (a flood's ID, the lockstep sync frame's: hil.lockstep)."""
    used = {m.frame_id for m in db.messages if not m.is_extended_frame}
    return [i for i in range(0x800) if i not in used]


# ------------------------------------------------------------------ frame appliers

def _copy(msg: can.Message, data: bytes | bytearray | None = None) -> can.Message:
    return can.Message(arbitration_id=msg.arbitration_id, is_extended_id=msg.is_extended_id,
                       data=bytearray(msg.data if data is None else data), timestamp=msg.timestamp,
                       is_fd=msg.is_fd, bitrate_switch=msg.bitrate_switch)


def frame_counter(rc: RoleCodec, data: bytes | bytearray) -> int | None:
    if "counter" not in rc.spec.signals:
        return None
    raw = rc.dbc_message.decode(bytes(data), decode_choices=False, scaling=False)
    return int(raw[rc.spec.signals["counter"]])


def with_counter(rc: RoleCodec, data: bytes | bytearray, counter: int) -> bytearray:
    """The payload with its alive counter set (and the CRC made valid for it, if E2E is on)."""
    raw = dict(rc.dbc_message.decode(bytes(data), decode_choices=False, scaling=False))
    raw[rc.spec.signals["counter"]] = counter
    out = bytearray(rc.dbc_message.encode(raw, scaling=False, padding=False, strict=False))
    if rc.e2e:
        out[rc.crc_byte] = e2e_crc(rc.data_id, out, rc.crc_byte)
    return out


def crc_byte_of(rc: RoleCodec) -> int | None:
    """Where the role's CRC sits (also with E2E switched off: the byte the DBC gives it)."""
    if rc.e2e:
        return rc.crc_byte
    name = rc.spec.signals.get("crc")
    if name is None:
        return None
    return rc.dbc_message.get_signal_by_name(name).start // 8


class FrameFault:
    """One frame fault on one stream. `apply` maps a frame to the frames that go on (each with
    the delay it gets); `flush` gives up what it still holds once its window is over."""

    def __init__(self, spec: FaultSpec, rc: RoleCodec, rng: np.random.Generator):
        self.spec, self.rc, self.rng = spec, rc, rng
        self.affected = 0

    def active(self, t: float) -> bool:
        return self.spec.active(t)

    def apply(self, msg: can.Message, t: float) -> list[tuple[can.Message, float]]:
        raise NotImplementedError

    def flush(self, t: float) -> list[can.Message]:
        return []

    def _hit(self, rate: float) -> bool:
        return rate >= 1.0 or float(self.rng.random()) < rate


class Drop(FrameFault):
    def __init__(self, *a: Any) -> None:
        super().__init__(*a)
        self.left = int(self.spec.params["burst"]) if "burst" in self.spec.params else None

    def apply(self, msg, t):
        if self.left is not None:
            if self.left <= 0:
                return [(msg, 0.0)]
            self.left -= 1
        elif not self._hit(float(self.spec.params["rate"])):
            return [(msg, 0.0)]
        self.affected += 1
        return []


class Stop(FrameFault):
    def apply(self, msg, t):
        self.affected += 1
        return []


class Delay(FrameFault):
    def apply(self, msg, t):
        self.affected += 1
        return [(msg, float(self.spec.params["delay"]))]


class Duplicate(FrameFault):
    def apply(self, msg, t):
        self.affected += 1
        return [(_copy(msg), 0.0) for _ in range(1 + int(self.spec.params.get("copies", 1)))]


class Reorder(FrameFault):
    def __init__(self, *a: Any) -> None:
        super().__init__(*a)
        self.held: can.Message | None = None

    def apply(self, msg, t):
        self.affected += 1
        if self.held is None:
            self.held = msg
            return []
        first, self.held = self.held, None
        return [(msg, 0.0), (first, 0.0)]

    def flush(self, t):
        held, self.held = self.held, None
        return [] if held is None else [held]


class CorruptByte(FrameFault):
    def apply(self, msg, t):
        i = int(self.spec.params["byte"])
        if i >= len(msg.data) or not self._hit(float(self.spec.params.get("rate", 1.0))):
            return [(msg, 0.0)]
        data = bytearray(msg.data)
        data[i] ^= int(self.spec.params.get("xor", 0xFF))
        self.affected += 1
        return [(_copy(msg, data), 0.0)]


class CorruptCrc(FrameFault):
    def apply(self, msg, t):
        i = crc_byte_of(self.rc)
        if i is None or i >= len(msg.data) or not self._hit(float(self.spec.params.get("rate", 1.0))):
            return [(msg, 0.0)]
        data = bytearray(msg.data)
        data[i] ^= 0xFF
        self.affected += 1
        return [(_copy(msg, data), 0.0)]


class FreezeCounter(FrameFault):
    def __init__(self, *a: Any) -> None:
        super().__init__(*a)
        self.frozen: int | None = None

    def apply(self, msg, t):
        counter = frame_counter(self.rc, msg.data)
        if counter is None:
            return [(msg, 0.0)]
        if self.frozen is None:
            self.frozen = counter
            return [(msg, 0.0)]
        self.affected += 1
        return [(_copy(msg, with_counter(self.rc, msg.data, self.frozen)), 0.0)]


FRAME_APPLIERS: dict[str, type[FrameFault]] = {
    "drop": Drop, "stop": Stop, "delay": Delay, "duplicate": Duplicate, "reorder": Reorder,
    "corrupt_byte": CorruptByte, "corrupt_crc": CorruptCrc, "freeze_counter": FreezeCounter,
}


def fault_rng(seed: int, index: int) -> np.random.Generator:
    """Each fault's own random stream: the same run after run, whatever other faults there are."""
    return np.random.default_rng([int(seed) & 0xFFFFFFFF, 6, index])


class FrameGate:
    """The frame faults of one stream, in profile order, between the sender (or receiver) and the bus.

    push(frame, t) -> the frames that go on now (delayed ones whose time has come first);
    due(t) -> those that come due between frames; next_due() -> when the next one does.
    """

    def __init__(self, faults: Sequence[FrameFault] = ()):
        self.faults = list(faults)
        self._later: list[tuple[float, int, can.Message]] = []
        self._seq = itertools.count()

    def __bool__(self) -> bool:
        return bool(self.faults)

    def push(self, msg: can.Message, t: float) -> list[can.Message]:
        out = self.due(t)
        frames = [(msg, 0.0)]
        for f in self.faults:
            if f.active(t):
                frames = [(m2, d + d2) for m, d in frames for m2, d2 in f.apply(m, t)]
        for m, d in frames:
            if d > 0.0:
                heapq.heappush(self._later, (t + d, next(self._seq), m))
            else:
                out.append(m)
        return out

    def due(self, t: float) -> list[can.Message]:
        out: list[can.Message] = []
        for f in self.faults:
            if not f.active(t):
                out += f.flush(t)
        later = self._later
        while later and later[0][0] <= t + 1e-9:
            out.append(heapq.heappop(later)[2])
        return out

    def next_due(self) -> float | None:
        return self._later[0][0] if self._later else None

    def stats(self) -> dict[str, int]:
        return {f"{f.spec.index}:{f.spec.kind}": f.affected for f in self.faults}


def frame_gate(faults: Iterable[FaultSpec], target: str, rc: RoleCodec, seed: int) -> FrameGate:
    """The gate of one stream (role `target`) from a profile's faults."""
    return FrameGate([FRAME_APPLIERS[f.kind](f, rc, fault_rng(seed, f.index)) for f in faults
                      if f.klass == "frames" and f.target == target])


# ------------------------------------------------------------------ the flood

class Flood:
    """Frames of a high-priority ID at a rate, on an absolute schedule: `due(t)` -> frames to send now.

    Bus-free: the bench's thread asks it at its own pace and sends what it returns.
    """

    def __init__(self, spec: FaultSpec):
        self.spec = spec
        self.rate = float(spec.params["rate"])
        self.id = int(spec.params["id"])
        self.dlc = int(spec.params.get("dlc", 8))
        self.sent = 0

    def due(self, t: float, max_burst: int = 50) -> list[can.Message]:
        if t < self.spec.start:
            return []
        end = t if self.spec.stop is None else min(t, self.spec.stop)
        should = int(math.floor((end - self.spec.start) * self.rate)) + 1
        n = max(0, min(should - self.sent, max_burst))
        if should - self.sent > max_burst:  # fell behind (a stalled thread): skip rather than burst
            self.sent = should - max_burst
        out = [can.Message(arbitration_id=self.id, is_extended_id=False,
                           data=bytes([(self.sent + i) & 0xFF] * self.dlc)) for i in range(n)]
        self.sent += n
        return out

    def finished(self, t: float) -> bool:
        return self.spec.stop is not None and t >= self.spec.stop


# ------------------------------------------------------------------ sensor appliers

class SensorFault:
    """One sensor fault: output value -> faulty output value, at run time t."""

    def __init__(self, spec: FaultSpec, rng: np.random.Generator, frame_period: float):
        self.spec, self.rng, self.dt = spec, rng, frame_period
        self.affected = 0
        self._stuck: float | None = spec.params.get("value") if spec.kind == "stuck" else None

    def apply(self, value: float, t: float) -> float:
        if not self.spec.active(t):
            return value
        self.affected += 1
        p, kind = self.spec.params, self.spec.kind
        if kind == "stuck":
            if self._stuck is None:
                self._stuck = value
            return float(self._stuck)
        if kind == "offset":
            return value + float(p["offset"])
        if kind == "gain":
            return value * float(p["gain"])
        if kind == "noise":
            return value + float(p["std"]) * float(self.rng.standard_normal())
        if kind == "spikes":
            if float(self.rng.random()) < float(p["rate"]) * self.dt:
                return value + float(p["amplitude"]) * (1.0 if self.rng.random() < 0.5 else -1.0)
            self.affected -= 1
            return value
        if kind == "dropout":
            return float(p.get("value", 0.0))
        if kind == "saturation":
            lo, hi = p.get("min"), p.get("max")
            if hi is not None and value > hi:
                return float(hi)
            if lo is not None and value < lo:
                return float(lo)
            return value
        raise ValueError(f"not a sensor fault: {kind}")


class SensorChain:
    """The sensor faults of a profile per sensor name, in profile order."""

    def __init__(self, faults: Iterable[FaultSpec], seed: int, frame_period: float):
        self.by_sensor: dict[str, list[SensorFault]] = {}
        for f in faults:
            if f.klass == "sensor":
                self.by_sensor.setdefault(f.target, []).append(SensorFault(f, fault_rng(seed, f.index), frame_period))

    def __bool__(self) -> bool:
        return bool(self.by_sensor)

    def apply(self, sensor: str, value: float, t: float) -> float:
        for f in self.by_sensor.get(sensor, ()):
            value = f.apply(value, t)
        return value

    def stats(self) -> dict[str, int]:
        return {f"{f.spec.index}:{f.spec.kind}": f.affected for fs in self.by_sensor.values() for f in fs}


# ------------------------------------------------------------------ plant appliers

class PlantFault:
    """One plant fault: the parameters it sets at run time t, from those the plant had at its start.

    A step (a value, a sag, a Kt drop, a gap change, a fade) holds in the window and is
    undone at its stop; a drift (wear) changes the value linearly in the window and stays.
    """

    def __init__(self, spec: FaultSpec, actuator: str):
        self.spec, self.actuator = spec, actuator
        self.base: dict[str, float] | None = None
        self.done = False
        self.applied: dict[str, float] = {}

    def names(self) -> tuple[str, ...]:
        kind = self.spec.kind
        return {"screw_friction": ("screw_friction",), "supply_sag": ("supply_voltage",),
                "demagnetisation": ("torque_constant", "emf_constant"),
                "gap_change": (GAP_PARAMETER[self.actuator][0],), "pad_fade": ("pad_friction",)}[kind]

    def changes(self, params: Any, t: float) -> dict[str, float]:
        """The parameter values to set now ({} for no change)."""
        s = self.spec
        if self.done or t + 1e-9 < s.start:
            return {}
        if self.base is None:
            self.base = {n: float(getattr(params, n)) for n in self.names()}
        b, p = self.base, s.params
        drift = s.kind == "screw_friction" and "drift" in p
        if s.stop is not None and t + 1e-9 >= s.stop:
            self.done = True
            if drift:
                return self._set({"screw_friction": max(0.0, b["screw_friction"] + p["drift"] * (s.stop - s.start))})
            return self._set(dict(b))  # the step is over: back to what it was
        dt = t - s.start
        if s.kind == "screw_friction":
            mu = b["screw_friction"] + p["drift"] * dt if drift else p["value"]
            return self._set({"screw_friction": max(0.0, mu)})
        if s.kind == "supply_sag":
            ramp = float(p.get("ramp", 0.0))
            x = 1.0 if ramp <= 0.0 else min(1.0, dt / ramp)
            return self._set({"supply_voltage": b["supply_voltage"] + x * (p["voltage"] - b["supply_voltage"])})
        if s.kind == "demagnetisation":
            k = 1.0 - p["kt_drop"]
            return self._set({"torque_constant": b["torque_constant"] * k, "emf_constant": b["emf_constant"] * k})
        if s.kind == "gap_change":
            name = GAP_PARAMETER[self.actuator][0]
            return self._set({name: b[name] + p["delta"]})
        if s.kind == "pad_fade":
            mu = p["mu"] if "mu" in p else b["pad_friction"] * (1.0 - p["drop"])
            return self._set({"pad_friction": mu})
        raise ValueError(f"not a plant fault: {s.kind}")

    def _set(self, values: dict[str, float]) -> dict[str, float]:
        new = {k: v for k, v in values.items() if self.applied.get(k) != v}
        self.applied.update(values)
        return new


class PlantFaults:
    """The plant process's share of a profile's faults: sensor faults, plant faults and the
    frame gates of the plant's own streams (sending) and of the ECU's commands (receiving)."""

    def __init__(self, faults: Sequence[FaultSpec], actuator: str, codec_of: Callable[[str], RoleCodec],
                 seed: int, frame_period: float):
        self.specs = list(faults)
        self.sensors = SensorChain(faults, seed, frame_period)
        self.plant = [PlantFault(f, actuator) for f in faults if f.klass == "plant"]
        self.out = {role: frame_gate(faults, role, codec_of(role), seed) for role in ("force", "sensors")}
        self.command = frame_gate(faults, "command", codec_of("command"), seed)
        self.param_changes: list[tuple[float, dict[str, float]]] = []

    def __bool__(self) -> bool:
        return bool(self.specs)

    def update_plant(self, plant: Any, t: float) -> None:
        """Set the parameters the plant faults ask for at run time t (the state is kept)."""
        for f in self.plant:
            ch = f.changes(plant.params, t)
            if ch:
                plant.set_params(**ch)
                if len(self.param_changes) < 200:
                    self.param_changes.append((t, ch))

    def next_due(self) -> float | None:
        dues = [d for g in (*self.out.values(), self.command) if (d := g.next_due()) is not None]
        return min(dues) if dues else None

    def stats(self) -> dict[str, Any]:
        frames: dict[str, int] = {}
        for g in (*self.out.values(), self.command):
            frames.update(g.stats())
        return {"frames_affected": frames, "sensor_values_affected": self.sensors.stats(),
                "param_changes": [[t, ch] for t, ch in self.param_changes[:20]]}


__all__ = ["KINDS", "FaultSpec", "FrameGate", "frame_gate", "SensorChain", "PlantFault", "PlantFaults", "Flood",
           "realtime_only", "unused_ids"]
