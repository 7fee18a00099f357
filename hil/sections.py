"""The profile's sections as frozen types, each key declared once with its unit, limits and reader.

A low module: the plant process and the ECU get their own section from here without
importing the loader (`hil.profile`, which sits above the plants it checks parameters
against). Every key of a section is a dataclass field made by :func:`key`, in the
style of the plants' `param(...)`: the loader reads the fields, the unknown-key errors
list them, and `hil.profile_reference` writes `docs/profile-reference.md` from them.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hil.can.codec import DEFAULT_DBC
from hil.can.roles import DEFAULT_ROLES, MessageRole, RoleMap
from hil.demand import DemandSignal
from hil.faults import FaultSpec

MODES = ("off", "apply", "hold", "release")
#: largest |demand| accepted per target type (SI): beyond it a profile is refused, and the ECU too
TARGET_LIMITS = {"motor_angle": 2000.0, "shaft_angle": 2000.0, "clamp_force": 100e3, "brake_torque": 5000.0}
TARGET_TYPES = {"motor_angle": "angle", "shaft_angle": "angle", "clamp_force": "force", "brake_torque": "torque"}
#: controllers a brake request can name -> the label in the DBC's Controller value table.
#: Their gains are the ECU's business: `[ecu.<name>]` tables go to the ECU program, which
#: checks them when it starts (a virtual ECU exits 2 naming the key).
CONTROLLER_LABELS = {"smc": "SMC", "bangbang": "BANGBANG", "np": "NONLINEAR_P", "cascade": "CASCADE_PID",
                     "position": "POSITION_PID", "relay": "RELAY_TUNE"}
#: [ecu.<name>] tables the virtual ECU also reads (controllers no request names)
ECU_ONLY_CONTROLLERS = ("release",)
#: who reads a key (the reference's "read by" column)
READERS = ("bench", "station", "plant", "ecu", "requests", "faults", "verdicts", "roles")
#: the virtual ECU's UDS IDs (ecu_sim/uds.py): tester 0xF1 -> ECU 0x10, 29-bit normal fixed addressing
VIRTUAL_ECU_REQUEST_ID = 0x18DA10F1
VIRTUAL_ECU_RESPONSE_ID = 0x18DAF110
#: key kinds that are not a quantity's dimension
PLAIN_KINDS = ("str", "int", "bool", "number", "path", "table", "tables", "list")


@dataclass(frozen=True)
class Key:
    """One profile key: its kind (a dimension of hil.units, or one of PLAIN_KINDS), default, limits, doc.

    lo/hi may name a key read before this one ("plant.frame_period"): the limit is its value.
    """

    name: str
    kind: str
    default: Any
    doc: str
    readers: tuple[str, ...]
    lo: float | str | None = None
    hi: float | str | None = None
    choices: tuple[str, ...] | None = None
    required: bool = False
    #: what the error says is expected when an integer is out of range
    expected: str | None = None


def key(default: Any, kind: str, doc: str, *, readers: tuple[str, ...], lo: float | str | None = None,
        hi: float | str | None = None, choices: tuple[str, ...] | None = None, required: bool = False,
        expected: str | None = None, factory: Any = None) -> Any:
    """A section field that is a profile key (read by `declared`)."""
    for r in readers:
        if r not in READERS:
            raise ValueError(f"unknown reader {r!r}")
    meta = {"key": Key("", kind, default if factory is None else factory(), doc, readers, lo, hi, choices,
                       required, expected)}
    if factory is not None:
        return field(default_factory=factory, metadata=meta)
    return field(default=default, metadata=meta)


def declared(section: type) -> tuple[Key, ...]:
    """The profile keys of a section type, in declaration order (the order the loader reads them)."""
    return tuple(dataclasses.replace(f.metadata["key"], name=f.name)
                 for f in dataclasses.fields(section) if "key" in f.metadata)


@dataclass(frozen=True)
class ProfileHead:
    """[profile]: what the run is."""

    name: str = key("", "str", "the run's name (default: the file's stem)", readers=("bench",))
    description: str = key("", "str", "one line for reports", readers=("bench",))
    actuator: str = key("iepb", "str", "the plant model (hil/plant/registry.py)", readers=("plant", "bench"))
    duration: float = key(0.0, "time", "length of the run", readers=("bench", "plant", "ecu"), lo=1e-3,
                          hi=3600.0, required=True)
    seed: int = key(0, "int", "seed of the sensor noise and random faults", readers=("plant",))


@dataclass(frozen=True)
class RestbusEntry:
    """[restbus.<Message>]: a DBC message the bench sends on its cycle for the whole run (the rest bus).

    Every other key of the table is a signal of the message: a physical number, or a label of its
    value table; the signals not given go out at their GenSigStartValue, or 0.
    """

    message: str = ""
    cycle: float | None = key(None, "time", "send period (default: the message's GenMsgCycleTime)",
                              readers=("bench",), lo=1e-4, hi=10.0)
    e2e: bool = key(False, "bool", "alive counter and CRC-8 on the message (needs counter and crc)",
                    readers=("bench",))
    data_id: int | None = key(None, "int", "the CRC's data ID (default: the DBC's E2EDataID)", readers=("bench",),
                              lo=0, hi=0xFFFF)
    counter: str | None = key(None, "str", "the signal that is its alive counter", readers=("bench",))
    crc: str | None = key(None, "str", "the signal that is its CRC", readers=("bench",))
    #: signal -> physical value (a label resolved to its value), in profile order
    values: Mapping[str, float] = field(default_factory=dict)
    #: the labels given, signal -> label (for `hil check`)
    labels: Mapping[str, str] = field(default_factory=dict)

    def role(self, e2e: bool = True) -> MessageRole:
        """The message as a role: its fields are its signals' names, with counter and crc (E2E as asked too)."""
        signals = {s: s for s in self.values}
        signals.update({f: s for f, s in (("counter", self.counter), ("crc", self.crc)) if s})
        return MessageRole(message=self.message, signals=signals, e2e=self.e2e and e2e, data_id=self.data_id)


@dataclass(frozen=True)
class StationSection:
    """[station] (and [roles]): the bus and the frames, apart from the test flow."""

    dbc: Path = key(DEFAULT_DBC, "path", "the DBC, relative to the profile's folder (default: the bench's)",
                    readers=("station", "plant", "ecu"))
    bitrate: float = key(1_000_000.0, "bitrate", "nominal bitrate (bus-load warning)", readers=("station",),
                         lo=10e3, hi=8e6)
    e2e: bool = key(True, "bool", "alive counters and CRCs on the safety frames", readers=("station",))
    fd: bool = key(False, "bool", "open every bus with CAN FD (as python-can's --fd): the bench's, the children's, "
                   "the embedded bus", readers=("station",))
    #: [restbus.<Message>] entries, by message name, in profile order
    restbus: Mapping[str, RestbusEntry] = field(default_factory=dict)
    #: role -> message map; the bench's defaults with the profile's [roles.*] over them
    roles: Mapping[str, MessageRole] = field(default_factory=lambda: dict(DEFAULT_ROLES))

    def role_map(self, e2e: bool | None = None) -> RoleMap:
        """The role map this station's frames are found by (E2E as the station says, or as asked)."""
        return RoleMap(dict(self.roles)).with_e2e(self.e2e if e2e is None else e2e).present()

    def has(self, role: str) -> bool:
        """Whether the ECU under test has this role's frame (not `[roles.<role>] present = false`)."""
        spec = self.roles.get(role)
        return spec is not None and spec.present


@dataclass(frozen=True)
class RoleSection:
    """[roles.<role>]: which DBC message and signals carry a role (hil/can/roles.py MessageRole)."""

    message: str = key("", "str", "the DBC message (default: the bench's, for its own DBC)", readers=("roles",))
    present: bool = key(True, "bool", "false: the ECU has no such frame (force, status, internals, truth "
                        "only): nobody sends it or waits for it, the metrics that need it are not measured, a "
                        "verdict on one is refused", readers=("roles",))
    e2e: bool = key(True, "bool", "alive counter and CRC on this message (needs signals.counter and crc)",
                    readers=("roles",))
    data_id: int | None = key(None, "int", "the CRC's data ID, 0..65535 (default: the DBC's E2EDataID)",
                              readers=("roles",), lo=0, hi=0xFFFF)
    signals: Mapping[str, str] = key(None, "table", "`[roles.<role>.signals]` field = the DBC signal",
                                     readers=("roles",), factory=dict)
    scale: Mapping[str, float] = key(None, "table", "`[roles.<role>.scale]` field = factor from the signal's "
                                     "physical value to the bench's unit (non-zero)", readers=("roles",),
                                     factory=dict)
    values: Mapping[str, Mapping[str, int]] = key(
        None, "tables", "`[roles.<role>.values.<field>]` bench label = the ECU's value (a label of the "
        "signal's DBC value table, or an integer in its range): how a labelled field (request mode, "
        "status state, ...) is numbered on this ECU's bus; a field without a signal is not mapped",
        readers=("roles",), factory=dict)


#: the labels the bench encodes into the request's labelled fields (its own DBC's value tables)
REQUEST_LABELS: dict[str, dict[str | None, str]] = {
    "mode": {"off": "OFF", "apply": "APPLY", "hold": "HOLD", "release": "RELEASE"},
    "target_type": {"motor_angle": "MOTOR_ANGLE", "shaft_angle": "SHAFT_ANGLE", "clamp_force": "CLAMP_FORCE",
                    "brake_torque": "BRAKE_TORQUE"},
    "controller": {None: "DEFAULT", **CONTROLLER_LABELS},
}


@dataclass(frozen=True)
class SensorSection:
    """[sensors.<name>]: one sensor's quality on the bench (SI units; the dimension is the sensor's)."""

    resolution: float | None = key(None, "@sensor", "quantisation step (default: the model's)",
                                   readers=("plant",), lo=1e-12)
    range: tuple[float, float] | None = key(None, "list", "[min, max] with units: the output saturates there "
                                            "(default: the model's)", readers=("plant",))
    noise: float = key(0.0, "@sensor", "white noise, standard deviation", readers=("plant",), lo=0.0)
    lag: float = key(0.0, "time", "first-order lag time constant", readers=("plant",), lo=0.0, hi=1.0)

    @property
    def noise_std(self) -> float:
        return self.noise

    @property
    def range_min(self) -> float | None:
        return None if self.range is None else self.range[0]

    @property
    def range_max(self) -> float | None:
        return None if self.range is None else self.range[1]


@dataclass(frozen=True)
class PlantSection:
    """[plant] (with [profile] actuator and [sensors]): what the plant process runs."""

    actuator: str = "iepb"
    #: overrides of the model's parameters (SI), declared by the model (hil/plant/*.py param(...))
    params: Mapping[str, Any] = field(default_factory=dict)
    sensors: Mapping[str, SensorSection] = field(default_factory=dict)
    frame_period: float = key(1e-3, "time", "period of the sensor/command frames (the control period)",
                              readers=("plant", "ecu", "bench"), lo=1e-4, hi=0.1)
    truth_period: float = key(10e-3, "time", "period of PLANT_Truth", readers=("plant",),
                              lo="plant.frame_period", hi=1.0)
    command_timeout: float = key(20e-3, "time", "no valid command for this long: duty 0", readers=("plant",),
                                 lo="plant.frame_period", hi=10.0)
    max_catch_up: int = key(5, "int", "after a stall, periods stepped at once at most (the rest is dropped)",
                            readers=("plant",), lo=1, expected="at least 1 period")
    wedge_model: str = key("gs", "str", "FIXEWB only: the clamp force from the paper's identified G(s), or "
                           "`physical`, from the wedge's angle and the pad and calliper stiffness (docs/fixewb.md)",
                           readers=("plant",), choices=("gs", "physical"))
    #: [plant.fmu]: the FMU an `actuator = "fmu"` runs (hil/fmu_section.py FmuSection), else None
    fmu: Any = None


@dataclass(frozen=True)
class EcuSection:
    """[ecu]: the virtual ECU's settings, the one definition (ecu_sim/core.py runs on it)."""

    controller: str = key("smc", "str", "default controller (a request may name another)", readers=("ecu",),
                          choices=tuple(CONTROLLER_LABELS))
    #: [ecu.<controller>] gains, plain numbers in SI units, checked by the ECU program
    controller_params: Mapping[str, Mapping[str, Any]] = key(
        None, "tables", "[ecu.<controller>] gains, plain SI numbers (docs/parameters.md)", readers=("ecu",),
        choices=(*CONTROLLER_LABELS, *ECU_ONLY_CONTROLLERS), factory=dict)
    sensor_timeout: float = key(20e-3, "time", "no valid sensor/force frame for this long: FAULT",
                                readers=("ecu",), lo="plant.frame_period", hi=10.0)
    request_timeout: float = key(100e-3, "time", "no valid request for this long: FAULT", readers=("ecu",),
                                 lo=1e-3, hi=60.0)
    status_period: float = key(10e-3, "time", "period of ECU_Status and ECU_Internals", readers=("ecu",),
                               lo=1e-3, hi=1.0)
    overcurrent: float = key(40.0, "current", "over-current limit", readers=("ecu",), lo=0.1)
    overcurrent_time: float = key(20e-3, "time", "time above the limit before FAULT", readers=("ecu",),
                                  lo=0.0, hi=10.0)
    max_e2e_errors: int = key(10, "int", "rejected frames in a row on one input stream before FAULT",
                              readers=("ecu",))
    plausibility: bool = key(True, "bool", "the sensor plausibility monitor (ecu_sim/core.py)", readers=("ecu",))
    plausibility_window: float = key(50e-3, "time", "how far the plausibility rules look back", readers=("ecu",),
                                     lo="plant.frame_period", hi=10.0)
    plausibility_duty: float = key(0.5, "ratio", "duty magnitude at or above which the motor counts as driven",
                                   readers=("ecu",), lo=0.01, hi=1.0)
    plausibility_angle: float = key(0.01, "angle", "an angle span below this counts as not moving",
                                    readers=("ecu",), lo=0.0)
    plausibility_force: float = key(2000.0, "force", "a force change beyond this needs the angle to move",
                                    readers=("ecu",), lo=0.0)
    plausibility_current: float = key(0.05, "current", "a driven motor draws more than this", readers=("ecu",),
                                      lo=0.0)
    plausibility_speed: float = key(5000.0, "speed", "an angle step faster than this is a spike, not motion",
                                    readers=("ecu",), lo=1.0)
    plausibility_samples: int = key(3, "int", "spikes in a row before FAULT", readers=("ecu",), lo=0,
                                    expected="0 or more frames")
    #: beyond these a target is refused (TARGET_OUT_OF_RANGE): the profile's own limits
    max_target: float = TARGET_LIMITS["motor_angle"]  # rad
    max_torque: float = TARGET_LIMITS["brake_torque"]  # N m
    release_target: float = 0.0  # rad


@dataclass(frozen=True)
class DiagSection:
    """[diag]: how the bench asks the ECU for its DTCs over UDS at the end of a run (docs/diagnostics.md).

    Without [diag] the virtual ECU is asked on its own IDs (the defaults); an external ECU is not asked.
    """

    request_id: int = key(VIRTUAL_ECU_REQUEST_ID, "int", "the tester's CAN ID (above 0x7FF: 29-bit)",
                          readers=("bench", "ecu"), lo=0, hi=0x1FFFFFFF, expected="a CAN ID 0..0x1FFFFFFF")
    response_id: int = key(VIRTUAL_ECU_RESPONSE_ID, "int", "the ECU's CAN ID (above 0x7FF: 29-bit)",
                           readers=("bench", "ecu"), lo=0, hi=0x1FFFFFFF, expected="a CAN ID 0..0x1FFFFFFF")
    padding: int | None = key(None, "int", "pad every ISO-TP frame to its full length with this byte "
                              "(default: no padding)", readers=("bench",), lo=0, hi=0xFF,
                              expected="a byte 0..0xFF")
    fd: bool = key(False, "bool", "ISO-TP frames as CAN FD (up to 64 bytes)", readers=("bench",))
    timeout: float = key(2.0, "time", "how long to wait for each UDS answer", readers=("bench",), lo=1e-3,
                         hi=60.0)
    clear_at_start: bool = key(True, "bool", "clear an external ECU's DTCs (0x14) 50 ms into the run, its "
                               "streams running, so the verdicts judge this run's DTCs (the virtual ECU starts "
                               "empty and is not asked)", readers=("bench",))

    def frames(self) -> dict[tuple[int, bool], str]:
        """The UDS link's frames by (CAN ID, 29-bit): the bench's own diagnostics, which no DBC describes, so
        the log, the record and the monitor name them instead of counting them as unknown."""
        return {(self.request_id, self.request_id > 0x7FF): "UDS request",
                (self.response_id, self.response_id > 0x7FF): "UDS response"}


def uds_ids(diag: DiagSection | None) -> dict[str, int]:
    """The virtual ECU's UDS IDs as EcuProcess takes them: the profile's [diag], its defaults without one."""
    d = diag or DiagSection()
    return {"uds_request_id": d.request_id, "uds_response_id": d.response_id}


@dataclass(frozen=True)
class RequestStep:
    """[[requests]]: a brake request the bench sends from time `at` on (until the next one)."""

    at: float = key(0.0, "time", "when the request starts, after the run's start", readers=("requests",),
                    lo=0.0, required=True)
    mode: str = key("off", "str", "what the brake does", readers=("requests", "ecu"), choices=MODES,
                    required=True)
    target: float = key(0.0, "@target_type", "the demand, in the target type's unit (required for apply)",
                        readers=("requests", "ecu"))
    target_type: str = key("motor_angle", "str", "what the target is", readers=("requests", "ecu"),
                           choices=tuple(TARGET_TYPES))
    controller: str | None = key(None, "str", "the controller (default: [ecu] controller)",
                                 readers=("requests", "ecu"), choices=tuple(CONTROLLER_LABELS))
    signal: DemandSignal | None = key(None, "table", "a demand waveform instead of the constant target "
                                      "([requests.signal], below)", readers=("requests",))
    #: the target as the profile wrote it ("492 deg"; None: not a string), so `hil check` can say what it became
    target_text: str | None = field(default=None, compare=False)

    def target_at(self, t: float) -> float:
        """The demand t seconds after the run started (this request in force)."""
        return self.signal.value(t - self.at) if self.signal is not None else self.target


#: [requests.signal] keys (hil/demand.py DemandSignal); "@target_type" is the request's dimension
SIGNAL_KEYS = (
    Key("shape", "str", None, "the waveform (hil/demand.py SHAPES)", ("requests",), required=True),
    Key("amplitude", "@target_type", None, "peak of the waveform (not multistep)", ("requests",)),
    Key("offset", "@target_type", 0.0, "added to the waveform (not multistep)", ("requests",)),
    Key("period", "time", None, "period of a periodic shape", ("requests",), lo=1e-2, hi=3600.0),
    Key("phase", "angle", 0.0, "phase of a periodic shape", ("requests",)),
    Key("levels", "list", None, "multistep: the levels, with units", ("requests",)),
    Key("step_time", "time", None, "multistep: time per level", ("requests",), lo=1e-3),
    Key("duration", "time", None, "the waveform ends after this (default: with the request)", ("requests",),
        lo=1e-3),
    Key("end_value", "@target_type", 0.0, "the demand after the waveform ends", ("requests",)),
)


@dataclass(frozen=True)
class VerdictSpec:
    """[[verdicts]]: a metric's limits (or the value it must equal); the run passes when every verdict holds."""

    metric: str = key("", "str", "a metric of hil/measures.py", readers=("verdicts",), required=True)
    min: float | None = key(None, "@metric", "lower limit, in the metric's unit", readers=("verdicts",))
    max: float | None = key(None, "@metric", "upper limit, in the metric's unit", readers=("verdicts",))
    description: str = key("", "str", "what the verdict checks, for reports", readers=("verdicts",))
    #: the value(s) the metric must have, any one of them (a DBC label's number for a labelled metric)
    equals: tuple[float, ...] | None = key(None, "list", "a value, a DBC label, or a list of them (instead of "
                                           "limits)", readers=("verdicts",))
    #: the DBC labels `equals` was given as (e.g. ("SENSOR_TIMEOUT",)), for messages
    equals_labels: tuple[str, ...] = ()
    #: the DTCs a `dtcs` verdict needs among the ECU's (all of them) or must not find there (none of them)
    includes: tuple[int, ...] | None = key(None, "list", "dtcs only: a DTC or a list of them that must all be "
                                           "reported (0xC11100, \"C1100-87\")", readers=("verdicts",))
    excludes: tuple[int, ...] | None = key(None, "list", "dtcs only: a DTC or a list of them none of which may "
                                           "be reported", readers=("verdicts",))
    includes_any: tuple[int, ...] | None = key(None, "list", "dtcs only: DTCs at least one of which must be "
                                               "reported (a fault that shows as either of two)",
                                               readers=("verdicts",))


@dataclass(frozen=True)
class RunContext:
    """What the plant and the ECU need of the run beyond their own section."""

    path: Path  # the profile, for messages
    duration: float
    seed: int
    frame_period: float
    requests: tuple[RequestStep, ...] = ()  # the lockstep request schedule
    faults: tuple[FaultSpec, ...] = ()


__all__ = ["CONTROLLER_LABELS", "VIRTUAL_ECU_REQUEST_ID", "VIRTUAL_ECU_RESPONSE_ID", "DiagSection",
           "ECU_ONLY_CONTROLLERS", "MODES", "READERS", "REQUEST_LABELS", "RoleSection", "SIGNAL_KEYS", "TARGET_LIMITS",
           "TARGET_TYPES", "EcuSection", "Key", "PlantSection", "ProfileHead", "RequestStep", "RestbusEntry",
           "RunContext",
           "SensorSection", "StationSection", "VerdictSpec", "declared", "key"]
