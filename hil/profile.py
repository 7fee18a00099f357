"""Bench profiles: strict TOML into frozen dataclasses.

Every key is known (an unknown key is an error, not a warning), every quantity
carries its unit, paths resolve against the profile's folder, and an error names
the file, the line, the key and what was expected. Station data (bus, DBC,
bitrate) sits apart from the test flow (requests, verdicts).

The same loader is used by the bench, the plant process and the ECU process, so
all three read one file the same way; `--set KEY=VALUE` overrides (see
:func:`load_profile`) go into the parsed file before it is checked, so the three
processes given the same overrides see the same profile.
"""

from __future__ import annotations

import re
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from hil.can.codec import DEFAULT_DBC
from hil.can.roles import DEFAULT_ROLES, MessageRole, RoleMap
from hil.demand import PERIODIC, SHAPES, DemandSignal
from hil.errors import InputError, ProfileError
from hil.faults import (
    GAP_PARAMETER,
    KINDS,
    SENSOR_DIMENSIONS,
    FaultSpec,
    unit_of,
    unused_ids,
)
from hil.units import UnitError, parse_quantity

MODES = ("off", "apply", "hold", "release")
#: largest |demand| accepted per target type (SI): beyond it a profile is refused
TARGET_LIMITS = {"motor_angle": 2000.0, "shaft_angle": 2000.0, "clamp_force": 100e3, "brake_torque": 5000.0}
#: controllers a brake request can name -> the label in the DBC's Controller value table.
#: Their gains are the ECU's business: `[ecu.<name>]` tables go to the ECU program, which
#: checks them when it starts (a virtual ECU exits 2 naming the key).
CONTROLLER_LABELS = {"smc": "SMC", "bangbang": "BANGBANG", "np": "NONLINEAR_P", "cascade": "CASCADE_PID",
                     "position": "POSITION_PID", "relay": "RELAY_TUNE"}
#: [ecu.<name>] tables the virtual ECU also reads (controllers no request names)
ECU_ONLY_CONTROLLERS = ("release",)
TARGET_TYPES = {"motor_angle": "angle", "shaft_angle": "angle", "clamp_force": "force", "brake_torque": "torque"}


@dataclass(frozen=True)
class SensorConfig:
    """One sensor's quality on the bench (SI units)."""

    resolution: float | None = None  # None: the model's default
    range_min: float | None = None
    range_max: float | None = None
    noise_std: float = 0.0
    lag: float = 0.0  # first-order time constant [s]


@dataclass(frozen=True)
class RequestStep:
    """A brake request the bench sends from time `at` on (until the next one)."""

    at: float  # s after the run starts
    mode: str  # off | apply | hold | release
    target: float = 0.0  # SI unit of target_type
    target_type: str = "motor_angle"
    controller: str | None = None  # None: the ECU's default
    signal: DemandSignal | None = None  # a demand waveform instead of the constant target

    def target_at(self, t: float) -> float:
        """The demand t seconds after the run started (this request in force)."""
        return self.signal.value(t - self.at) if self.signal is not None else self.target


@dataclass(frozen=True)
class VerdictSpec:
    """A metric's limits (or the value it must equal); the run passes when every verdict holds."""

    metric: str
    min: float | None = None
    max: float | None = None
    description: str = ""
    #: the value(s) the metric must have, any one of them (a DBC label's number for a labelled metric)
    equals: tuple[float, ...] | None = None
    #: the DBC labels `equals` was given as (e.g. ("SENSOR_TIMEOUT",)), for messages
    equals_labels: tuple[str, ...] = ()


@dataclass(frozen=True)
class StationConfig:
    dbc: Path = DEFAULT_DBC
    bitrate: float = 1_000_000.0
    e2e: bool = True
    #: role -> message map; the bench's defaults with the profile's [roles.*] over them
    roles: Mapping[str, MessageRole] = field(default_factory=lambda: dict(DEFAULT_ROLES))

    def role_map(self, e2e: bool | None = None) -> RoleMap:
        """The role map this station's frames are found by (E2E as the station says, or as asked)."""
        return RoleMap(dict(self.roles)).with_e2e(self.e2e if e2e is None else e2e)


@dataclass(frozen=True)
class PlantConfig:
    actuator: str = "iepb"
    params: Mapping[str, Any] = field(default_factory=dict)  # overrides of the model's parameters (SI)
    sensors: Mapping[str, SensorConfig] = field(default_factory=dict)
    frame_period: float = 1e-3
    truth_period: float = 10e-3
    command_timeout: float = 20e-3  # no valid command for this long -> duty 0
    #: after a stall of the machine, step at most this many periods at once (the rest of the
    #: stall is dropped from simulated time, counted in the plant's report)
    max_catch_up: int = 5


@dataclass(frozen=True)
class EcuConfig:
    controller: str = "smc"
    controller_params: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    sensor_timeout: float = 20e-3
    request_timeout: float = 100e-3
    status_period: float = 10e-3
    overcurrent: float = 40.0  # A
    overcurrent_time: float = 20e-3  # s above the limit before FAULT
    max_e2e_errors: int = 10  # rejected frames in a row on one input stream before FAULT
    #: sensor plausibility monitor (ecu_sim/core.py, docs/design-notes.md "ECU states and recovery")
    plausibility: bool = True
    plausibility_window: float = 50e-3  # s the rules look back over
    plausibility_duty: float = 0.5  # |duty| (fraction) at or above which the motor counts as driven
    plausibility_angle: float = 0.01  # rad: an angle span below this counts as not moving
    plausibility_force: float = 2000.0  # N: a force change beyond this needs the angle to move
    plausibility_current: float = 0.05  # A: a driven motor draws more than this
    plausibility_speed: float = 5000.0  # rad/s: an angle step faster than this is a spike, not motion
    plausibility_samples: int = 3  # spikes in a row before FAULT


@dataclass(frozen=True)
class Profile:
    name: str
    path: Path
    description: str
    duration: float
    seed: int
    station: StationConfig
    plant: PlantConfig
    ecu: EcuConfig
    requests: tuple[RequestStep, ...]
    verdicts: tuple[VerdictSpec, ...]
    text: str  # the file as read, for the log's attachment
    #: the `--set KEY=VALUE` overrides applied on top of the file, as given (the log's metadata keeps them)
    overrides: tuple[str, ...] = ()
    #: the faults to inject ([[faults]], hil/faults.py), in profile order, windows in run time
    faults: tuple[FaultSpec, ...] = ()

    @property
    def actuator(self) -> str:
        return self.plant.actuator


# ---------------------------------------------------------------- locating keys

def _key_line(text: str, dotted: str) -> int | None:
    """Best-effort line number of a dotted key in TOML text (tomllib gives none)."""
    parts = dotted.split(".")
    leaf = re.sub(r"\[\d+\]$", "", parts[-1])
    section = ".".join(re.sub(r"\[\d+\]$", "", p) for p in parts[:-1])
    index = None
    m = re.search(r"\[(\d+)\]", dotted)
    if m:
        index = int(m.group(1))
    current, seen = "", -1
    for no, line in enumerate(text.splitlines(), 1):
        s = line.strip()
        h = re.match(r"^\[\[?\s*([^\]]+?)\s*\]\]?", s)
        if h:
            current = h.group(1)
            if s.startswith("[[") and section.startswith(current):
                seen += 1
            continue
        if re.match(rf"^{re.escape(leaf)}\s*=", s) or re.match(rf'^"{re.escape(leaf)}"\s*=', s):
            if current == section and (index is None or seen == index):
                return no
            if not section and not current:
                return no
    return None


class _Reader:
    """Walks one table, consuming keys; whatever is left over is an unknown key."""

    def __init__(self, loader: _Loader, table: Mapping[str, Any], prefix: str):
        self.loader, self.table, self.prefix = loader, dict(table), prefix
        self.used: set[str] = set()
        self.known: set[str] = set()  # keys valid here beyond those read (for the unknown-key message)

    def key(self, k: str) -> str:
        return f"{self.prefix}.{k}" if self.prefix else k

    def err(self, k: str, message: str, expected: str | None = None) -> ProfileError:
        return self.loader.error(self.key(k), message, expected)

    def has(self, k: str) -> bool:
        return k in self.table

    def raw(self, k: str, default: Any = None) -> Any:
        self.used.add(k)
        return self.table.get(k, default)

    def str_(self, k: str, default: str | None = None, choices: tuple[str, ...] | None = None) -> str:
        v = self.raw(k, default)
        if v is None:
            raise self.err(k, "missing", "a string")
        if not isinstance(v, str):
            raise self.err(k, f"got {type(v).__name__} {v!r}", "a string")
        if choices is not None and v not in choices:
            raise self.err(k, f"got {v!r}", f"one of {', '.join(choices)}")
        return v

    def int_(self, k: str, default: int) -> int:
        v = self.raw(k, default)
        if isinstance(v, bool) or not isinstance(v, int):
            raise self.err(k, f"got {type(v).__name__} {v!r}", "an integer")
        return v

    def bool_(self, k: str, default: bool) -> bool:
        v = self.raw(k, default)
        if not isinstance(v, bool):
            raise self.err(k, f"got {type(v).__name__} {v!r}", "true or false")
        return v

    def number(self, k: str, default: float | None = None, *, lo: float | None = None,
               hi: float | None = None) -> float | None:
        v = self.raw(k, default)
        if v is None:
            return None
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise self.err(k, f"got {type(v).__name__} {v!r}", "a plain number")
        return self._check_range(k, float(v), lo, hi)

    def qty(self, k: str, dimension: str, default: float | None = None, *, lo: float | None = None,
            hi: float | None = None, required: bool = False) -> float | None:
        if k not in self.table:
            if required:
                raise self.err(k, "missing", f"a {dimension} with its unit")
            self.used.add(k)
            return default
        v = self.raw(k)
        if self.loader.si_number(self.key(k), v):  # `--set duration=0.3`: a bare number is in the SI unit
            return self._check_range(k, float(v), lo, hi)
        try:
            q = parse_quantity(v, dimension)
        except UnitError as exc:
            raise self.err(k, str(exc)) from None
        return self._check_range(k, q, lo, hi)

    def _check_range(self, k: str, v: float, lo: float | None, hi: float | None) -> float:
        if lo is not None and v < lo:
            raise self.err(k, f"{v:g} is below the allowed minimum", f"at least {lo:g} (SI units)")
        if hi is not None and v > hi:
            raise self.err(k, f"{v:g} is above the allowed maximum", f"at most {hi:g} (SI units)")
        return v

    def table_(self, k: str) -> _Reader:
        v = self.raw(k, {})
        if not isinstance(v, dict):
            raise self.err(k, f"got {type(v).__name__}", "a table")
        return _Reader(self.loader, v, self.key(k))

    def finish(self) -> None:
        unknown = [k for k in self.table if k not in self.used]
        if unknown:
            k = unknown[0]
            known = sorted(self.used | self.known)
            raise self.err(k, "unknown key", f"one of {', '.join(known)}" if known else "no keys here")


class _Loader:
    def __init__(self, path: Path, text: str, applied: _Applied | None = None):
        self.path, self.text = path, text
        self.applied = applied or _Applied()
        self.dbc_path: Path = DEFAULT_DBC
        self._db: Any = None

    def db(self) -> Any:
        """The station's DBC, loaded when a check needs it (labels, message lengths, free IDs)."""
        if self._db is None:
            from hil.can.codec import load_dbc

            self._db = load_dbc(self.dbc_path)
        return self._db

    def error(self, key: str, message: str, expected: str | None = None) -> ProfileError:
        ov = self.applied.owner(key)
        if ov is not None:  # the key came from the command line: name the override, not a line of the file
            err = ProfileError(f"--set {ov.item}: key '{key}': {message}", file=str(self.path), expected=expected)
            err.key = key
            return err
        if self.applied.items:
            message += " (with --set " + ", --set ".join(self.applied.items) + ")"
        return ProfileError(message, file=str(self.path), key=key, expected=expected,
                            line=_key_line(self.text, key))

    def si_number(self, key: str, value: Any) -> bool:
        """True for a bare number an override gave where a quantity is expected (read in the SI unit)."""
        return (isinstance(value, (int, float)) and not isinstance(value, bool)
                and self.applied.owner(key, exact=True) is not None)


# ---------------------------------------------------------------- --set overrides

#: short forms of `--set` keys
OVERRIDE_ALIASES = {"target": "request.target", "controller": "ecu.controller", "seed": "profile.seed",
                    "duration": "profile.duration"}
_KEY_PART = re.compile(r"^([A-Za-z_][A-Za-z0-9_-]*)(?:\[(\d+)\])?$")


@dataclass(frozen=True)
class _Override:
    item: str  # "KEY=VALUE" as given
    key: str  # the dotted key after aliases
    value: Any  # the VALUE as TOML, else the bare string


@dataclass
class _Applied:
    """What the overrides changed in the parsed file, so that errors can name the override."""

    items: list[str] = field(default_factory=list)
    #: (key the loader will name, key of the first table/key the override created, override)
    paths: list[tuple[str, str, _Override]] = field(default_factory=list)
    #: request index -> the target its demand signal is scaled to (`request.target` on a [requests.signal])
    peaks: dict[int, _Override] = field(default_factory=dict)

    def owner(self, key: str, exact: bool = False) -> _Override | None:
        """The (latest) override that set `key`, or created the table it is in."""
        for path, root, ov in reversed(self.paths):
            if key == path or (not exact and _within(key, path) and _within(root, key)):
                return ov
        return None


def _within(outer: str, inner: str) -> bool:
    """inner is outer or a key inside it ("plant" holds "plant.x", "requests[0]" holds "requests[0].at")."""
    return inner == outer or inner.startswith(outer + ".") or inner.startswith(outer + "[")


def _parse_value(text: str) -> Any:
    """VALUE as a TOML value if it is one (450, 0.4, "smc", true, [1, 2], {k = 1}), else the bare string."""
    try:
        doc = tomllib.loads(f"v = {text}")
    except tomllib.TOMLDecodeError:
        return text.strip()
    return doc["v"] if len(doc) == 1 else text.strip()


def parse_override(item: str, path: Path | str | None = None) -> tuple[str, Any]:
    """'KEY=VALUE' -> (dotted key after aliases, value); a malformed item is a ProfileError."""
    file = None if path is None else str(path)
    if not isinstance(item, str) or "=" not in item:
        raise ProfileError(f"--set {item!r}: no '='", file=file,
                           expected="KEY=VALUE, e.g. --set plant.screw_friction=0.4")
    key, _, text = item.partition("=")
    key = key.strip()
    key = OVERRIDE_ALIASES.get(key, key)
    if not key or not all(_KEY_PART.match(part) for part in key.split(".")):
        raise ProfileError(f"--set {item}: {key!r} is not a profile key", file=file,
                           expected="a dotted key such as plant.screw_friction, ecu.controller or requests[0].at")
    return key, _parse_value(text)


def _apply_overrides(path: Path, data: dict[str, Any], items: Sequence[str]) -> _Applied:
    """Write each override into the parsed file (in order: a later one wins); returns what was set."""
    applied = _Applied(items=list(items))

    def fail(ov: _Override, key: str, message: str, expected: str | None = None) -> ProfileError:
        err = ProfileError(f"--set {ov.item}: {message}", file=str(path), expected=expected)
        err.key = key
        return err

    for item in items:
        key, value = parse_override(item, path)
        ov = _Override(item=item, key=key, value=value)
        parts = key.split(".")
        reqs = data.get("requests")
        reqs = reqs if isinstance(reqs, list) else []
        if parts[0] == "request":
            if key != "request.target":
                raise fail(ov, key, "unknown key", "request.target, or requests[N].KEY for one request")
            applies = [i for i, rq in enumerate(reqs) if isinstance(rq, dict) and rq.get("mode") == "apply"]
            if not applies:
                raise fail(ov, key, "the profile has no apply request to set the target of",
                           "a profile with a [[requests]] mode = \"apply\" (or requests[N].target)")
            for i in applies:
                if isinstance(reqs[i].get("signal"), dict):
                    applied.peaks[i] = ov
                else:
                    reqs[i]["target"] = value
                    applied.paths.append((f"requests[{i}].target", f"requests[{i}].target", ov))
            continue
        applied.paths.append(_set_key(data, parts, value, lambda m, e=None, ov=ov: fail(ov, key, m, e)) + (ov,))
        if key == "ecu.controller":  # and every request that names its own controller: the run uses this one
            for i, rq in enumerate(reqs):
                if isinstance(rq, dict) and "controller" in rq:
                    rq["controller"] = value
                    applied.paths.append((f"requests[{i}].controller", f"requests[{i}].controller", ov))
    return applied


def _set_key(data: dict[str, Any], parts: list[str], value: Any, fail: Any) -> tuple[str, str]:
    """data[a][b][i]... = value, making missing tables; returns (the loader's key, the first key created)."""
    node: Any = data
    key, root = "", None
    for n, part in enumerate(parts):
        m = _KEY_PART.match(part)
        name, index = m.group(1), m.group(2)
        last = n == len(parts) - 1
        here = f"{key}.{name}" if key else name
        if not isinstance(node, dict):
            raise fail(f"'{key}' is not a table in the profile", "a key inside a table")
        if index is None:
            if name not in node and root is None:
                root = here
            if last:
                node[name] = value
            else:
                node = node.setdefault(name, {})
        else:
            arr = node.get(name)
            if not isinstance(arr, list):
                raise fail(f"the profile has no array '{here}'", "an index into an array of tables, e.g. "
                           "requests[0].at")
            i = int(index)
            if i >= len(arr):
                raise fail(f"the profile has {len(arr)} entr{'y' if len(arr) == 1 else 'ies'} in '{here}'",
                           f"an index 0..{len(arr) - 1}" if arr else "an existing entry")
            here += f"[{i}]"
            if last:
                arr[i] = value
            else:
                node = arr[i]
        key = here
    return key, root or key


def _scale_signal(ld: _Loader, i: int, sig: DemandSignal, dim: str, limit: float) -> DemandSignal:
    """`request.target` on a request with a demand signal: the waveform scaled so its largest demand is the target."""
    ov = ld.applied.peaks[i]
    key = f"requests[{i}].signal"

    def fail(message: str, expected: str | None = None) -> ProfileError:
        err = ProfileError(f"--set {ov.item}: key '{key}': {message}", file=str(ld.path), expected=expected)
        err.key = key
        return err

    v = ov.value
    if isinstance(v, (int, float)) and not isinstance(v, bool):
        target = float(v)
    else:
        try:
            target = parse_quantity(v, dim)
        except UnitError as exc:
            raise fail(str(exc)) from None
    if not -limit <= target <= limit:
        raise fail(f"{target:g} is beyond the limit", f"|target| <= {limit:g} (SI units)")
    hi, lo = sig.peak(), sig.trough()
    extreme = hi if abs(hi) >= abs(lo) else lo
    if extreme == 0.0:
        raise fail("the demand signal is 0 throughout: it cannot be scaled to a target",
                   f"{key}.amplitude (or offset, levels) set directly")
    k = target / extreme
    return replace(sig, amplitude=sig.amplitude * k, offset=sig.offset * k, levels=tuple(x * k for x in sig.levels))


# ---------------------------------------------------------------- the schema

def _sensor(r: _Reader, dimension: str) -> SensorConfig:
    rng = r.raw("range")
    lo = hi = None
    if rng is not None:
        if not (isinstance(rng, list) and len(rng) == 2):
            raise r.err("range", f"got {rng!r}", "[min, max] with units, e.g. ['-100 rad', '1000 rad']")
        try:
            lo, hi = parse_quantity(rng[0], dimension), parse_quantity(rng[1], dimension)
        except UnitError as exc:
            raise r.err("range", str(exc)) from None
        if lo >= hi:
            raise r.err("range", f"min {rng[0]} is not below max {rng[1]}", "min < max")
    cfg = SensorConfig(
        resolution=r.qty("resolution", dimension, None, lo=1e-12),
        range_min=lo, range_max=hi,
        noise_std=r.qty("noise", dimension, 0.0, lo=0.0),
        lag=r.qty("lag", "time", 0.0, lo=0.0, hi=1.0),
    )
    r.finish()
    return cfg


def _roles(r: _Reader) -> dict[str, MessageRole]:
    """[roles.<role>] over the defaults: message, signals (field = signal), e2e, data_id, scale."""
    roles = dict(DEFAULT_ROLES)
    for name in list(r.table):
        if name not in DEFAULT_ROLES:
            raise r.err(name, "unknown role", "one of " + ", ".join(DEFAULT_ROLES))
        base = DEFAULT_ROLES[name]
        rr = r.table_(name)
        message = rr.str_("message", base.message)
        sig_r = rr.table_("signals")
        signals = dict(base.signals) if message == base.message else {}
        known = set(base.signals) | {"counter", "crc"}
        for f in list(sig_r.table):
            if f not in known:
                raise sig_r.err(f, "unknown field", "one of " + ", ".join(sorted(known)))
            signals[f] = sig_r.str_(f)
        sig_r.finish()
        e2e = rr.bool_("e2e", base.e2e and "counter" in signals and "crc" in signals)
        if e2e and not ("counter" in signals and "crc" in signals):
            raise rr.err("e2e", "E2E on needs the counter and crc fields mapped", "signals.counter and signals.crc")
        data_id = rr.raw("data_id")
        if data_id is not None and (isinstance(data_id, bool) or not isinstance(data_id, int)
                                    or not 0 <= data_id <= 0xFFFF):
            raise rr.err("data_id", f"got {data_id!r}", "an integer 0..65535")
        sc = rr.table_("scale")
        scale = {f: sc.number(f) for f in list(sc.table) if f in signals}
        for f in sc.table:
            if f not in signals:
                raise sc.err(f, "no signal is mapped for this field", "one of " + ", ".join(sorted(signals)))
            if scale[f] == 0.0:
                raise sc.err(f, "a scale of 0", "a non-zero factor")
        sc.finish()
        rr.finish()
        roles[name] = MessageRole(message=message, signals=signals, e2e=e2e, data_id=data_id,
                                  required=base.required, scale=scale)
    r.finish()
    return roles


def _signal(r: _Reader, dimension: str, limit: float) -> DemandSignal:
    shape = r.str_("shape", None, SHAPES)
    kw: dict[str, Any] = {"shape": shape}
    if shape == "multistep":
        levels = r.raw("levels")
        if not isinstance(levels, list) or not levels:
            raise r.err("levels", f"got {levels!r}", f"a list of {dimension}s with units, e.g. ['200 deg', '400 deg']")
        try:
            kw["levels"] = tuple(parse_quantity(v, dimension) for v in levels)
        except UnitError as exc:
            raise r.err("levels", str(exc)) from None
        kw["step_time"] = r.qty("step_time", "time", required=True, lo=1e-3)
    else:
        kw["amplitude"] = r.qty("amplitude", dimension, required=True, lo=-limit, hi=limit)
        kw["offset"] = r.qty("offset", dimension, 0.0, lo=-limit, hi=limit)
        if shape in PERIODIC:
            kw["period"] = r.qty("period", "time", required=True, lo=1e-2, hi=3600.0)
            kw["phase"] = r.qty("phase", "angle", 0.0)
    kw["duration"] = r.qty("duration", "time", None, lo=1e-3)
    kw["end_value"] = r.qty("end_value", dimension, 0.0, lo=-limit, hi=limit)
    r.finish()
    sig = DemandSignal(**kw)
    for v in (sig.peak(), sig.trough()):
        if abs(v) > limit:
            raise r.err("amplitude" if shape != "multistep" else "levels",
                        f"the signal reaches {v:g}, beyond the limit", f"|demand| <= {limit:g} (SI units)")
    return sig


def _plant_params(r: _Reader, actuator: str) -> dict[str, Any]:
    """Model parameter overrides, converted with the unit each model parameter declares."""
    from hil.plant.registry import parameter_dimensions

    dims = parameter_dimensions(actuator)  # name -> dimension, or None for a plain SI number
    r.known.update(dims)
    out: dict[str, Any] = {}
    for k in list(r.table):
        if k not in dims:
            continue
        dim = dims[k]
        if dim is None:
            out[k] = r.number(k)
        else:
            out[k] = r.qty(k, dim)
    return out


def _dbc_path(st: _Reader, profile: Path, allow_outside: bool) -> Path:
    """[station] dbc: resolved against the profile's folder and confined to it.

    A path that resolves (symlinks followed) outside the profile's folder, or an absolute
    one, is refused unless `allow_outside` (`hil run --allow-outside-paths`); the DBC
    shipped with the package is always allowed. A profile is data: it names files, and
    only the ones it may.
    """
    raw = st.raw("dbc")
    if raw is None:
        return DEFAULT_DBC
    if not isinstance(raw, str) or not raw.strip():
        raise st.err("dbc", f"got {type(raw).__name__} {raw!r}", "a path string")
    folder = profile.parent.resolve()
    dbc = (folder / raw).resolve()
    if dbc != DEFAULT_DBC.resolve() and not allow_outside and not dbc.is_relative_to(folder):
        raise st.err("dbc", f"{raw!r} resolves to {dbc}, outside the profile's folder {folder}",
                     "a path inside the profile's folder, the bench's own DBC, or --allow-outside-paths")
    if not dbc.is_file():
        raise st.err("dbc", f"file {dbc} does not exist", "a path to a DBC file, relative to the profile")
    return dbc


def _load(path: Path, text: str, overrides: Sequence[str] = (), allow_outside_paths: bool = False) -> Profile:
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        m = re.search(r"line (\d+)", str(exc))
        raise ProfileError(f"not valid TOML: {exc}", file=str(path), line=int(m.group(1)) if m else None) from None
    ld = _Loader(path, text, _apply_overrides(path, data, overrides))
    top = _Reader(ld, data, "")

    prof = top.table_("profile")
    name = prof.str_("name", path.stem)
    description = prof.str_("description", "")
    actuator = prof.str_("actuator", "iepb")
    duration = prof.qty("duration", "time", required=True, lo=1e-3, hi=3600.0)
    seed = prof.int_("seed", 0)
    prof.finish()

    st = top.table_("station")
    dbc = ld.dbc_path = _dbc_path(st, path, allow_outside_paths)
    station = StationConfig(dbc=dbc, bitrate=st.qty("bitrate", "bitrate", 1e6, lo=10e3, hi=8e6),
                            e2e=st.bool_("e2e", True), roles=_roles(top.table_("roles")))
    st.finish()

    from hil.plant.registry import PLANTS

    pl = top.table_("plant")
    if actuator not in PLANTS:
        raise prof.err("actuator", f"unknown actuator {actuator!r}", f"one of {', '.join(sorted(PLANTS))}")
    frame_period = pl.qty("frame_period", "time", 1e-3, lo=1e-4, hi=0.1)
    truth_period = pl.qty("truth_period", "time", 10e-3, lo=frame_period, hi=1.0)
    command_timeout = pl.qty("command_timeout", "time", 20e-3, lo=frame_period, hi=10.0)
    max_catch_up = pl.int_("max_catch_up", 5)
    if max_catch_up < 1:
        raise pl.err("max_catch_up", f"got {max_catch_up}", "at least 1 period")
    params = _plant_params(pl, actuator)
    pl.finish()

    se = top.table_("sensors")
    se.known.update(SENSOR_DIMENSIONS)
    sensors = {}
    for sname, dim in SENSOR_DIMENSIONS.items():
        if se.has(sname):
            sensors[sname] = _sensor(se.table_(sname), dim)
    se.finish()
    plant = PlantConfig(actuator=actuator, params=params, sensors=sensors, frame_period=frame_period,
                        truth_period=truth_period, command_timeout=command_timeout, max_catch_up=max_catch_up)

    ec = top.table_("ecu")
    controller = ec.str_("controller", "smc", tuple(CONTROLLER_LABELS))
    cparams: dict[str, dict[str, Any]] = {}
    for cname in (*CONTROLLER_LABELS, *ECU_ONLY_CONTROLLERS):
        if ec.has(cname):
            cr = ec.table_(cname)
            vals = {}
            for k in list(cr.table):
                v = cr.raw(k)
                if isinstance(v, bool) or not isinstance(v, (int, float)):
                    raise cr.err(k, f"got {type(v).__name__} {v!r}", "a plain number in the parameter's SI unit "
                                 "(docs/parameters.md)")
                vals[k] = float(v)
            cparams[cname] = vals
    ecu = EcuConfig(
        controller=controller, controller_params=cparams,
        sensor_timeout=ec.qty("sensor_timeout", "time", 20e-3, lo=frame_period, hi=10.0),
        request_timeout=ec.qty("request_timeout", "time", 100e-3, lo=1e-3, hi=60.0),
        status_period=ec.qty("status_period", "time", 10e-3, lo=1e-3, hi=1.0),
        overcurrent=ec.qty("overcurrent", "current", 40.0, lo=0.1),
        overcurrent_time=ec.qty("overcurrent_time", "time", 20e-3, lo=0.0, hi=10.0),
        max_e2e_errors=ec.int_("max_e2e_errors", 10),
        plausibility=ec.bool_("plausibility", True),
        plausibility_window=ec.qty("plausibility_window", "time", 50e-3, lo=frame_period, hi=10.0),
        plausibility_duty=ec.qty("plausibility_duty", "ratio", 0.5, lo=0.01, hi=1.0),
        plausibility_angle=ec.qty("plausibility_angle", "angle", 0.01, lo=0.0),
        plausibility_force=ec.qty("plausibility_force", "force", 2000.0, lo=0.0),
        plausibility_current=ec.qty("plausibility_current", "current", 0.05, lo=0.0),
        plausibility_speed=ec.qty("plausibility_speed", "speed", 5000.0, lo=1.0),
        plausibility_samples=ec.int_("plausibility_samples", 3),
    )
    if ecu.plausibility_samples < 0:
        raise ec.err("plausibility_samples", f"got {ecu.plausibility_samples}", "0 or more frames")
    ec.finish()

    reqs_raw = top.raw("requests", [])
    if not isinstance(reqs_raw, list) or not all(isinstance(x, dict) for x in reqs_raw):
        raise ld.error("requests", "must be an array of tables", "[[requests]] entries")
    requests = []
    for i, rq in enumerate(reqs_raw):
        rr = _Reader(ld, rq, f"requests[{i}]")
        mode = rr.str_("mode", None, MODES)
        ttype = rr.str_("target_type", "motor_angle", tuple(TARGET_TYPES))
        dim = TARGET_TYPES[ttype]
        limit = TARGET_LIMITS[ttype]
        signal = None
        if rr.has("signal"):
            if rr.has("target"):
                raise rr.err("target", "a request has either a target or a [signal], not both", "one of them")
            signal = _signal(rr.table_("signal"), dim, limit)
            if i in ld.applied.peaks:
                signal = _scale_signal(ld, i, signal, dim, limit)
            target = signal.value(0.0)
        else:
            target = rr.qty("target", dim, 0.0, required=mode == "apply", lo=-limit, hi=limit)
        ctrl = rr.raw("controller")
        if ctrl is not None and (not isinstance(ctrl, str) or ctrl not in CONTROLLER_LABELS):
            raise rr.err("controller", f"got {ctrl!r}", f"one of {', '.join(CONTROLLER_LABELS)}")
        at = rr.qty("at", "time", required=True, lo=0.0)
        if at > duration:
            raise rr.err("at", f"{at:g} s is after the end of the run ({duration:g} s)", "a time within the run")
        if requests and at < requests[-1].at:
            raise rr.err("at", f"{at:g} s is before the previous request's {requests[-1].at:g} s",
                         "requests in time order")
        rr.finish()
        requests.append(RequestStep(at=at, mode=mode, target=target, target_type=ttype, controller=ctrl,
                                    signal=signal))

    from hil.measures import METRICS

    verd_raw = top.raw("verdicts", [])
    if not isinstance(verd_raw, list) or not all(isinstance(x, dict) for x in verd_raw):
        raise ld.error("verdicts", "must be an array of tables", "[[verdicts]] entries")
    verdicts = []
    for i, vd in enumerate(verd_raw):
        vr = _Reader(ld, vd, f"verdicts[{i}]")
        metric = vr.str_("metric", None)
        if metric not in METRICS:
            raise vr.err("metric", f"unknown metric {metric!r}", f"one of {', '.join(sorted(METRICS))}")
        dim = METRICS[metric].dimension
        if dim is None:
            lo, hi = vr.number("min"), vr.number("max")
        else:
            lo, hi = vr.qty("min", dim), vr.qty("max", dim)
        equals, labels = _equals(vr, ld, station, metric)
        if equals is not None and (lo is not None or hi is not None):
            raise vr.err("equals", "a verdict has either equals or limits, not both", "equals, or min and/or max")
        if lo is None and hi is None and equals is None:
            raise vr.err("max", "a verdict needs a limit", "min and/or max, or equals")
        desc = vr.str_("description", "")
        vr.finish()
        verdicts.append(VerdictSpec(metric=metric, min=lo, max=hi, description=desc, equals=equals,
                                    equals_labels=labels))
    faults = _faults(top, ld, duration, requests, actuator, station)
    top.finish()
    return Profile(name=name, path=path, description=description, duration=duration, seed=seed,
                   station=station, plant=plant, ecu=ecu, requests=tuple(requests), verdicts=tuple(verdicts),
                   text=text, overrides=tuple(overrides), faults=faults)


def value_labels(db: Any, station: StationConfig, role: str, field_: str) -> dict[int, str]:
    """The DBC value table of a role's field: number -> label ({} if it has none)."""
    spec = station.roles.get(role)
    if spec is None or field_ not in spec.signals:
        return {}
    try:
        sig = db.get_message_by_name(spec.message).get_signal_by_name(spec.signals[field_])
    except KeyError:
        return {}
    return {int(v): str(n) for v, n in (sig.choices or {}).items()}


def _equals(vr: _Reader, ld: _Loader, station: StationConfig,
            metric: str) -> tuple[tuple[float, ...] | None, tuple[str, ...]]:
    """`equals = "SENSOR_TIMEOUT"` (a label of the metric's DBC value table), a plain number, or a list of
    either (the metric must equal one of them: `equals = ["SENSOR_TIMEOUT", "FORCE_TIMEOUT"]`)."""
    from hil.measures import METRICS

    v = vr.raw("equals")
    if v is None:
        return None, ()
    m = METRICS[metric]
    items = v if isinstance(v, list) else [v]
    if not items:
        raise vr.err("equals", "an empty list", "a value, a DBC label, or a list of them")
    values, labels = [], []
    for x in items:
        if isinstance(x, str):
            if m.labels is None:
                raise vr.err("equals", f"got {x!r}, but {metric} has no value table", "a plain number")
            table = value_labels(ld.db(), station, *m.labels)
            by_label = {name: num for num, name in table.items()}
            if x not in by_label:
                raise vr.err("equals", f"{x!r} is not a label of {metric}",
                             "one of " + ", ".join(by_label) if by_label else "a number")
            values.append(float(by_label[x]))
            labels.append(x)
        elif isinstance(x, bool) or not isinstance(x, (int, float)) or m.dimension is not None:
            raise vr.err("equals", f"got {type(x).__name__} {x!r}",
                         "a plain number or a DBC label" if m.dimension is None else "min and/or max with units")
        else:
            values.append(float(x))
    return tuple(values), tuple(labels)


def _faults(top: _Reader, ld: _Loader, duration: float, requests: Sequence[RequestStep], actuator: str,
            station: StationConfig) -> tuple[FaultSpec, ...]:
    """[[faults]]: kind, target, start (+ stop or duration, when) and the kind's parameters (hil/faults.py)."""
    raw = top.raw("faults", [])
    if not isinstance(raw, list) or not all(isinstance(x, dict) for x in raw):
        raise ld.error("faults", "must be an array of tables", "[[faults]] entries")
    out = []
    for i, fd in enumerate(raw):
        r = _Reader(ld, fd, f"faults[{i}]")
        kind = r.str_("kind", None, tuple(KINDS))
        kd = KINDS[kind]
        target = r.str_("target", kd.targets[0] if len(kd.targets) == 1 else None, kd.targets)
        if kd.actuators is not None and actuator not in kd.actuators:
            raise r.err("kind", f"the {actuator} plant has no {kind}", f"a fault of the {actuator} plant "
                        f"({kind} is for {', '.join(kd.actuators)})")
        when = r.raw("when")
        offset = 0.0
        if when is not None:
            when = r.str_("when", None, ("apply", "release"))
            first = next((q for q in requests if q.mode == when), None)
            if first is None:
                raise r.err("when", f"the profile has no {when} request", f"a [[requests]] with mode = \"{when}\"")
            offset = first.at
        start = r.qty("start", "time", required=True, lo=0.0) + offset
        stop_ = r.qty("stop", "time", None, lo=0.0)
        dur = r.qty("duration", "time", None, lo=1e-6)
        if stop_ is not None and dur is not None:
            raise r.err("duration", "a fault has either a stop or a duration, not both", "one of them")
        stop = start + dur if dur is not None else (stop_ + offset if stop_ is not None else None)
        if kd.window == "forbidden" and stop is not None:
            raise r.err("stop" if stop_ is not None else "duration", f"a {kind} has no end", "no stop or duration")
        if kd.window == "required" and stop is None:
            raise r.err("duration", "missing", f"a stop or a duration: a {kind} ends")
        if start >= duration:
            raise r.err("start", f"{start:g} s is at or after the end of the run ({duration:g} s)",
                        "a time within the run")
        if stop is not None and stop <= start:
            raise r.err("stop", f"{stop:g} s is not after the start {start:g} s", "stop > start")
        if stop is not None and stop > duration + 1e-9:
            raise r.err("stop" if stop_ is not None else "duration", f"the fault ends at {stop:g} s, after the "
                        f"end of the run ({duration:g} s)", "a fault that ends within the run (or no end)")
        tdim = SENSOR_DIMENSIONS.get(target) if kd.klass == "sensor" else (
            GAP_PARAMETER[actuator][1] if kind == "gap_change" else None)
        params: dict[str, float] = {}
        units: dict[str, str] = {}
        for pd in kd.params:
            given = r.has(pd.name)
            if pd.type == "qty":
                dim = tdim if pd.dimension in ("@target", "@gap") else pd.dimension
                v = r.qty(pd.name, dim, pd.default, lo=pd.lo, hi=pd.hi)
            elif pd.type == "number":
                v = r.number(pd.name, pd.default, lo=pd.lo, hi=pd.hi)
            else:
                v = r.raw(pd.name, pd.default)
                if v is not None:
                    v = r.int_(pd.name, pd.default)
                    r._check_range(pd.name, float(v), pd.lo, pd.hi)
            if v is not None:
                params[pd.name] = v
                units[pd.name] = unit_of(pd, tdim)
            elif given:
                raise r.err(pd.name, "no value", pd.doc or "a value")
        for group in kd.one_of:
            n = sum(r.has(k) for k in group)
            if n != 1:
                raise r.err(group[n and 1], "given both" if n > 1 else "missing", f"exactly one of {', '.join(group)}")
        for group in kd.any_of:
            if not any(r.has(k) for k in group):
                raise r.err(group[0], "missing", f"{' and/or '.join(group)} ({kd.doc})")
        if kd.klass == "sensor" and kind == "saturation" and "min" in params and "max" in params \
                and params["min"] >= params["max"]:
            raise r.err("max", f"max {params['max']:g} is not above min {params['min']:g}", "min < max")
        if kd.klass == "frames":
            _check_frame_fault(r, ld, station, kind, target, params)
        if kind == "flood":
            free = unused_ids(ld.db())
            if "id" not in params:
                params["id"] = free[0]
                units["id"] = "1"
            elif params["id"] not in free:
                raise r.err("id", f"0x{int(params['id']):X} is a message of the DBC", "an ID the DBC does not use")
        r.finish()
        out.append(FaultSpec(index=i, kind=kind, target=target, start=round(start, 9),
                             stop=None if stop is None else round(stop, 9), params=params,
                             when=when, units=units))
    return tuple(out)


def _check_frame_fault(r: _Reader, ld: _Loader, station: StationConfig, kind: str, target: str,
                       params: Mapping[str, Any]) -> None:
    role = station.roles.get(target)
    if role is None:  # every frame target is a required role: cannot happen with the bench's roles
        raise r.err("target", f"no role {target!r}", "a role of the station")
    need = KINDS[kind].needs
    if need is not None and need not in role.signals:
        raise r.err("kind", f"{role.message} has no {'alive counter' if need == 'counter' else 'CRC'} mapped",
                    f"a message with signals.{need} in [roles.{target}]")
    if kind == "corrupt_byte":
        try:
            length = ld.db().get_message_by_name(role.message).length
        except (KeyError, InputError):
            return
        if params["byte"] >= length:
            raise r.err("byte", f"{role.message} has {length} bytes", f"a byte index 0..{length - 1}")


def load_profile(path: str | Path, overrides: Sequence[str] = (), *, allow_outside_paths: bool = False) -> Profile:
    """Read and validate a profile; any problem is a ProfileError (exit 2) naming file, key and expectation.

    overrides: "KEY=VALUE" strings (`hil run --set`), applied in order (a later one wins) to the
    parsed file before it is checked, so an override is validated exactly as the file is: same
    keys, same units, same limits; an error names the override (`--set KEY=VALUE: key '...': ...`).

    - KEY is dotted into the profile's tables: `plant.screw_friction`, `plant.supply_voltage`,
      `plant.pad_friction` (any parameter of the actuator's model), `sensors.shaft_angle.noise`,
      `ecu.overcurrent`, `ecu.smc.<gain>`, `profile.duration`, `requests[0].at`,
      `verdicts[1].max`. Short forms: `target` = `request.target`, `controller` =
      `ecu.controller`, `seed` = `profile.seed`, `duration` = `profile.duration`.
    - VALUE is read as a TOML value if it is one (`450`, `0.4`, `"smc"`, `true`), else as
      the bare string (`450rad`, `450 rad`, `smc`). A quantity takes its unit as in the
      file (`"450 rad"`, `12V`); a bare number where a quantity is expected is read in the
      SI unit of that key (rad, N, Nm, V, A, s; ratios as fractions), so `--set duration=0.3`
      is 0.3 s and `--set request.target=450` is 450 rad on an IEPB (motor angle), 450 Nm
      on a FIXEWB torque profile.
    - `request.target` sets the target of every apply request of the profile (in the unit of
      its target type: rad for motor_angle, Nm for brake_torque, ...). An apply request with
      a demand signal (`[requests.signal]`) has its waveform scaled so that its largest demand
      becomes the target: a step, square or sawtooth "0 to 400 Nm" becomes "0 to 800 Nm" with
      `request.target=800` (amplitude, offset and levels scaled alike; period, phase and
      end_value kept). A profile without an apply request refuses it.
    - `ecu.controller` (`controller`) sets the ECU's default controller and the controller
      of every request that names its own, so the run uses that controller.

    Profile.text stays the file as read; Profile.overrides holds the items as given.

    Paths in the profile ([station] dbc) resolve against the profile's folder and must stay
    in it; allow_outside_paths lifts that (`hil run --allow-outside-paths`). The bench's own
    DBC is always allowed.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ProfileError("profile not found", file=str(path), expected="a TOML file, e.g. "
                           "bench_profiles/iepb_smc_492.toml") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ProfileError(f"cannot read profile: {exc}", file=str(path)) from None
    return _load(path.resolve(), text, tuple(overrides), allow_outside_paths)
