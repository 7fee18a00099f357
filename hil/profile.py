"""Bench profiles: strict TOML into the frozen sections of hil/sections.py.

Every key is declared once (hil/sections.py), so every key is known: an unknown key is an
error, not a warning, every quantity carries its unit, paths resolve against the profile's
folder, and an error names the file, the line, the key and what was expected. Station data
(bus, DBC, bitrate) sits apart from the test flow (requests, verdicts).

The bench loads the whole `Profile`; the plant and ECU programs get only their section
and the `RunContext` from their entry (hil/endpoint_main.py). `--set KEY=VALUE`
overrides (hil/overrides.py, see :func:`load_profile`) go into the parsed file before it
is checked, so every process given the same overrides sees the same profile.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from hil.can.codec import DEFAULT_DBC, RoleCodec, bench_labels, load_dbc, merge_bench_frames, raw_range
from hil.can.roles import DEFAULT_ROLES, OPTIONAL_ROLES, MessageRole, RoleMap
from hil.demand import PERIODIC, SHAPES, DemandSignal
from hil.diag.dtc import format_dtc, parse_dtcs
from hil.errors import DbcError, InputError, ProfileError
from hil.fmu_section import check_fmu_faults, fmu_station, read_fmu_section
from hil.faults import GAP_PARAMETER, KINDS, SENSOR_DIMENSIONS, FaultSpec, KindDef, unit_of, unused_ids
from hil.measures import METRICS
from hil.overrides import Applied, apply_overrides
from hil.plant.registry import PLANTS, parameter_dimensions
from hil.sections import (
    CONTROLLER_LABELS,
    REQUEST_LABELS,
    SIGNAL_KEYS,
    TARGET_LIMITS,
    TARGET_TYPES,
    DiagSection,
    EcuSection,
    Key,
    PlantSection,
    ProfileHead,
    RequestStep,
    RestbusEntry,
    RoleSection,
    RunContext,
    SensorSection,
    StationSection,
    VerdictSpec,
    declared,
)
from hil.toml_in import key_line, parse_toml, read_text
from hil.typos import did_you_mean, stray_for
from hil.units import UnitError, parse_quantity

#: the top-level tables of a profile
TABLES = ("profile", "station", "roles", "restbus", "plant", "sensors", "ecu", "diag", "requests", "verdicts",
          "faults")
_REQUEST_KEYS = {k.name: k for k in declared(RequestStep)}
_VERDICT_KEYS = {k.name: k for k in declared(VerdictSpec)}
_SIGNAL_KEYS = {k.name: k for k in SIGNAL_KEYS}
_RESTBUS_KEYS = {k.name: k for k in declared(RestbusEntry)}


@dataclass(frozen=True)
class Profile:
    """A whole profile, for the bench; the plant and the ECU get their section and `run`."""

    name: str
    path: Path
    description: str
    duration: float
    seed: int
    station: StationSection
    plant: PlantSection
    ecu: EcuSection
    requests: tuple[RequestStep, ...]
    verdicts: tuple[VerdictSpec, ...]
    text: str  # the file as read, for the log's attachment
    #: the `--set KEY=VALUE` overrides applied on top of the file, as given (the log's metadata keeps them)
    overrides: tuple[str, ...] = ()
    #: the faults to inject ([[faults]], hil/faults.py), in profile order, windows in run time
    faults: tuple[FaultSpec, ...] = ()
    #: [diag]: the ECU's UDS IDs (None: no [diag] section; the virtual ECU then answers on its defaults)
    diag: DiagSection | None = None

    @property
    def actuator(self) -> str:
        return self.plant.actuator

    @property
    def frame_period(self) -> float:
        return self.plant.frame_period

    @property
    def run(self) -> RunContext:
        """What the plant and the ECU need of the run beyond their section."""
        return RunContext(path=self.path, duration=self.duration, seed=self.seed, frame_period=self.frame_period,
                          requests=self.requests, faults=self.faults)


# ---------------------------------------------------------------- reading tables

class _Reader:
    """Walks one table, consuming keys; whatever is left over is an unknown key."""

    def __init__(self, loader: _Loader, table: Mapping[str, Any], prefix: str):
        self.loader, self.table, self.prefix = loader, dict(table), prefix
        self.used: set[str] = set()
        self.known: set[str] = set()  # keys valid here beyond those read (for the unknown-key message)

    def key(self, k: str) -> str:
        return f"{self.prefix}.{k}" if self.prefix else k

    def err(self, k: str, message: str, expected: str | None = None) -> ProfileError:
        stray = stray_for(k, self.table, self.used | self.known) if message == "missing" else None
        if stray is not None:  # the required key was written with a typo: name the typo (hil/typos.py)
            why = f"required '{self.key(k)}' is missing" + (f": {expected}" if expected else "")
            return self.loader.error(self.key(stray), f"unknown key; did you mean '{k}'? ({why})")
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

    def int_(self, k: str, default: int | None) -> int:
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
        return self.check_range(k, float(v), lo, hi)

    def qty(self, k: str, dimension: str, default: float | None = None, *, lo: float | None = None,
            hi: float | None = None, required: bool = False) -> float | None:
        if k not in self.table:
            if required:
                raise self.err(k, "missing", f"a {dimension} with its unit")
            self.used.add(k)
            return default
        v = self.raw(k)
        if self.loader.si_number(self.key(k), v):  # `--set duration=0.3`: a bare number is in the SI unit
            return self.check_range(k, float(v), lo, hi)
        try:
            q = parse_quantity(v, dimension)
        except UnitError as exc:
            raise self.err(k, str(exc)) from None
        return self.check_range(k, q, lo, hi)

    def check_range(self, k: str, v: float, lo: float | None, hi: float | None) -> float:
        if lo is not None and v < lo:
            raise self.err(k, f"{v:g} is below the allowed minimum", f"at least {lo:g} (SI units)")
        if hi is not None and v > hi:
            raise self.err(k, f"{v:g} is above the allowed maximum", f"at most {hi:g} (SI units)")
        return v

    def read(self, k: Key, ctx: Mapping[str, Any], dims: Mapping[str, str] | None = None,
             default: Any = None) -> Any:
        """A declared scalar key: its kind, default, limits (a limit may name a key in ctx), choices."""
        lo = ctx[k.lo] if isinstance(k.lo, str) else k.lo
        hi = ctx[k.hi] if isinstance(k.hi, str) else k.hi
        dflt = k.default if default is None else default
        if k.kind == "str":
            return self.str_(k.name, None if k.required else dflt, k.choices)
        if k.kind == "bool":
            return self.bool_(k.name, dflt)
        if k.kind == "number":
            return self.number(k.name, dflt, lo=lo, hi=hi)
        if k.kind == "int":
            if dflt is None and k.name not in self.table:  # an optional integer (e.g. [diag] padding)
                self.used.add(k.name)
                return None
            v = self.int_(k.name, dflt)
            if (lo is not None and v < lo) or (hi is not None and v > hi):
                raise self.err(k.name, f"got {v}", k.expected or f"{lo}..{hi}")
            return v
        dim = (dims or {}).get(k.kind, k.kind)
        return self.qty(k.name, dim, dflt, lo=lo, hi=hi, required=k.required)

    def read_declared(self, section: type, ctx: dict[str, Any], prefix: str,
                      dims: Mapping[str, str] | None = None, defaults: Mapping[str, Any] | None = None
                      ) -> dict[str, Any]:
        """Every scalar key a section declares, in order; each value also goes into ctx as prefix.key."""
        out: dict[str, Any] = {}
        self.known.update(k.name for k in declared(section) if k.kind != "tables")  # before any read can fail
        for k in declared(section):
            if k.kind == "tables":
                continue  # [section.<name>] tables: the caller reads them and names them
            if k.kind in ("path", "table", "list"):
                continue  # the caller reads these
            out[k.name] = ctx[f"{prefix}.{k.name}"] = self.read(k, ctx, dims, (defaults or {}).get(k.name))
        return out

    def table_(self, k: str) -> _Reader:
        v = self.raw(k, {})
        if not isinstance(v, dict):
            raise self.err(k, f"got {type(v).__name__}", "a table")
        return _Reader(self.loader, v, self.key(k))

    def array(self, k: str) -> list[_Reader]:
        """[[k]] entries, each a reader named k[i]."""
        raw = self.raw(k, [])
        if not isinstance(raw, list) or not all(isinstance(x, dict) for x in raw):
            raise self.loader.error(k, "must be an array of tables", f"[[{k}]] entries")
        return [_Reader(self.loader, x, f"{k}[{i}]") for i, x in enumerate(raw)]

    def finish(self) -> None:
        unknown = [k for k in self.table if k not in self.used]
        if unknown:
            k = unknown[0]
            known = sorted(self.used | self.known)
            raise self.err(k, "unknown key" + did_you_mean(k, known),
                           f"one of {', '.join(known)}" if known else "no keys here")


def default_dbc() -> Any:
    """The bench's own DBC (dbc/brake_hil.dbc) for the loader's checks, parsed once per process while the
    file is unchanged (a suite checks every case's profile; a warm case has it from its fork server). Only
    read here: the foreign DBCs, which the loader merges the bench's frames into, are parsed per load."""
    st = DEFAULT_DBC.stat()
    return _parsed_default_dbc(st.st_mtime_ns, st.st_size)


@functools.lru_cache(maxsize=1)
def _parsed_default_dbc(mtime_ns: int, size: int) -> Any:
    return load_dbc(DEFAULT_DBC)


class _Loader:
    """One load: the file, what the overrides set, and the station's DBC once a check needs it."""

    def __init__(self, path: Path, text: str, applied: Applied | None = None):
        self.path, self.text = path, text
        self.applied = applied or Applied()
        self.dbc_path: Path = DEFAULT_DBC
        self._db: Any = None

    def db(self) -> Any:
        """The station's DBC, loaded when a check needs it (labels, message lengths, free IDs)."""
        if self._db is None:
            self._db = default_dbc() if self.dbc_path == DEFAULT_DBC else load_dbc(self.dbc_path)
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
                            line=key_line(self.text, key))

    def si_number(self, key: str, value: Any) -> bool:
        """True for a bare number an override gave where a quantity is expected (read in the SI unit)."""
        return (isinstance(value, (int, float)) and not isinstance(value, bool)
                and self.applied.owner(key, exact=True) is not None)


# ---------------------------------------------------------------- [profile], [station], [roles]

def _head(top: _Reader, path: Path, ctx: dict[str, Any]) -> ProfileHead:
    prof = top.table_("profile")
    head = ProfileHead(**prof.read_declared(ProfileHead, ctx, "profile", defaults={"name": path.stem}))
    if head.actuator not in PLANTS:
        raise prof.err("actuator", f"unknown actuator {head.actuator!r}", f"one of {', '.join(sorted(PLANTS))}")
    prof.finish()
    return head


def _station(top: _Reader, ld: _Loader, allow_outside: bool, ctx: dict[str, Any]) -> StationSection:
    st = top.table_("station")
    dbc = ld.dbc_path = _dbc_path(st, ld.path, allow_outside)
    vals = st.read_declared(StationSection, ctx, "station")
    station = StationSection(dbc=dbc, roles=_roles(top.table_("roles"), ld), **vals)
    try:  # a foreign DBC gets the bench's own frames it lacks; an ID clash is refused here
        merge_bench_frames(ld.db(), RoleMap(dict(station.roles)), dbc) if dbc != DEFAULT_DBC else None
    except DbcError as exc:
        text = str(exc).removesuffix(f" (expected {exc.expected})")  # it names the DBC file
        raise st.err("dbc", text, exc.expected) from None
    st.finish()
    return station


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


def _roles(r: _Reader, ld: _Loader) -> dict[str, MessageRole]:
    """[roles.<role>] over the defaults: message, present, signals (field = signal), e2e, data_id, scale, values."""
    roles = dict(DEFAULT_ROLES)
    for name in list(r.table):
        if name not in DEFAULT_ROLES:
            raise r.err(name, "unknown role", "one of " + ", ".join(DEFAULT_ROLES))
        roles[name] = _role(r.table_(name), name, DEFAULT_ROLES[name], ld)
    r.finish()
    return roles


def _role(rr: _Reader, name: str, base: MessageRole, ld: _Loader) -> MessageRole:
    rr.known.update(k.name for k in declared(RoleSection))
    present = rr.bool_("present", True)
    if not present:
        if name not in OPTIONAL_ROLES:
            raise rr.err("present", f"the {name} role cannot be absent",
                         f"present = false only for {', '.join(OPTIONAL_ROLES)}")
        rr.finish()  # an absent role has no message to describe
        return replace(base, present=False)
    message = rr.str_("message", base.message)
    signals = _role_signals(rr, base, message)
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
    values = _role_values(rr.table_("values"), ld, name, message, signals) if rr.has("values") else {}
    rr.finish()
    return MessageRole(message=message, signals=signals, e2e=e2e, data_id=data_id, required=base.required,
                       scale=scale, values=values)


def _role_signals(rr: _Reader, base: MessageRole, message: str) -> dict[str, str]:
    sig_r = rr.table_("signals")
    signals = dict(base.signals) if message == base.message else {}
    known = set(base.signals) | {"counter", "crc"}
    for f in list(sig_r.table):
        if f not in known:
            raise sig_r.err(f, "unknown field", "one of " + ", ".join(sorted(known)))
        signals[f] = sig_r.str_(f)
    sig_r.finish()
    return signals


def _role_values(vr: _Reader, ld: _Loader, role: str, message: str,
                 signals: Mapping[str, str]) -> dict[str, dict[str, int]]:
    """[roles.<role>.values.<field>]: bench label = the ECU's label (of the signal's value table) or integer."""
    out = {}
    for f in list(vr.table):
        if f not in signals:
            raise vr.err(f, "no signal is mapped for this field", "a field of signals: " + ", ".join(sorted(signals)))
        bench = bench_labels(role, f)
        if not bench:
            raise vr.err(f, "the field has no labels to map", "a labelled field: " + ", ".join(
                sorted(x for x in DEFAULT_ROLES[role].signals if bench_labels(role, x))))
        fr = vr.table_(f)
        sig = _dbc_signal(fr, ld, message, signals[f])
        labels = {str(n): int(v) for v, n in (sig.choices or {}).items()}
        offered = ", ".join(labels) if labels else "no labels (integers only)"
        out[f] = {}
        for lab in list(fr.table):
            if lab not in bench:
                raise fr.err(lab, "not a label of the bench", "one of " + ", ".join(bench))
            v = fr.raw(lab)
            if isinstance(v, str):
                if v not in labels:
                    raise fr.err(lab, f"{v!r} is not a label of {message}.{sig.name}", f"one of {offered}")
                out[f][lab] = labels[v]
            elif isinstance(v, int) and not isinstance(v, bool):
                lo, hi = raw_range(sig)
                if not lo <= v <= hi:
                    raise fr.err(lab, f"{v} is out of the range of {message}.{sig.name}",
                                 f"an integer {lo}..{hi}, or one of {offered}")
                out[f][lab] = v
            else:
                raise fr.err(lab, f"got {type(v).__name__} {v!r}", f"a label ({offered}) or an integer")
        fr.finish()
    vr.finish()
    return out


def _dbc_signal(r: _Reader, ld: _Loader, message: str, signal: str) -> Any:
    try:
        return ld.db().get_message_by_name(message).get_signal_by_name(signal)
    except KeyError:
        raise r.err("", f"{message}.{signal} is not in the DBC", "a message and signal of [station] dbc") from None


def _check_request_labels(ld: _Loader, station: StationSection, requests: Sequence[RequestStep]) -> None:
    """Every label the profile's requests need is numbered: by the value map, or by the DBC's own labels."""
    spec = station.roles["request"]
    for f, table in REQUEST_LABELS.items():
        if f not in spec.signals:
            continue  # a field without a signal is not sent
        used = {table[getattr(q, f)] for q in (RequestStep(), *requests)}  # the bench's OFF before the first
        try:
            sig = ld.db().get_message_by_name(spec.message).get_signal_by_name(spec.signals[f])
        except KeyError:
            return  # a role map the DBC does not fit: the codec says so, naming both, when the run starts
        dbc = {str(n) for n in (sig.choices or {}).values()}
        given = spec.values.get(f)
        for lab in sorted(used):
            if lab in (given if given is not None else dbc):
                continue
            key = f"roles.request.values.{f}"
            where = "the value map does not give it" if given is not None else f"{spec.message}.{sig.name} has no such label"
            raise ld.error(key, f"the requests need {lab}, but {where}",
                           f"{lab} = one of {', '.join(sorted(dbc)) or 'no labels: an integer'}")


# ---------------------------------------------------------------- [restbus.<Message>]

def _restbus(r: _Reader, ld: _Loader, station: StationSection) -> dict[str, RestbusEntry]:
    """[restbus.<Message>]: messages of the DBC the bench sends on their cycle, none of them a role's."""
    out: dict[str, RestbusEntry] = {}
    roles = {spec.message: name for name, spec in station.roles.items()}
    for name in list(r.table):
        try:
            msg = ld.db().get_message_by_name(name)
        except KeyError:
            raise r.err(name, "no such message in the DBC", "one of " + ", ".join(m.name for m in ld.db().messages
                                                                               if m.name not in roles)) from None
        if name in roles:
            raise r.err(name, f"{name} is the message of the role {roles[name]!r}", "a message no role maps "
                        f"(the bench sends or receives {name} already)")
        out[name] = _restbus_entry(r.table_(name), msg)
    r.finish()
    return out


def _restbus_entry(rr: _Reader, msg: Any) -> RestbusEntry:
    """One rest-bus message: its keys (cycle, e2e, data_id, counter, crc), then its signals' values."""
    K = _RESTBUS_KEYS
    rr.known.update(K)
    cycle = rr.qty("cycle", "time", None, lo=K["cycle"].lo, hi=K["cycle"].hi)
    if cycle is None:
        if not msg.cycle_time:
            raise rr.err("cycle", f"{msg.name} has no GenMsgCycleTime in the DBC",
                         "a cycle key, e.g. cycle = \"20 ms\"")
        cycle = msg.cycle_time / 1000.0
    names = [s.name for s in msg.signals]
    e2e_sigs = {f: _restbus_signal(rr, f, names) for f in ("counter", "crc") if rr.has(f)}
    e2e = rr.bool_("e2e", False)
    if e2e and len(e2e_sigs) < 2:
        raise rr.err("e2e", "E2E on needs its counter and crc signals named", "counter = SIGNAL and crc = SIGNAL "
                     "(signals of " + msg.name + ": " + ", ".join(names) + ")")
    data_id = rr.raw("data_id")
    if data_id is not None and (isinstance(data_id, bool) or not isinstance(data_id, int)
                                or not 0 <= data_id <= 0xFFFF):
        raise rr.err("data_id", f"got {data_id!r}", "an integer 0..65535")
    values: dict[str, float] = {}
    labels: dict[str, str] = {}
    for k in [k for k in rr.table if k not in K]:
        if k not in names:
            raise rr.err(k, f"no signal {k} in {msg.name}", "a key of " + ", ".join(K) + " or a signal: "
                         + ", ".join(names))
        if k in e2e_sigs.values():
            raise rr.err(k, f"{k} is the message's {'counter' if e2e_sigs.get('counter') == k else 'crc'}",
                         "no value for it: the bench makes it")
        values[k], label = _restbus_value(rr, k, msg.get_signal_by_name(k))
        if label is not None:
            labels[k] = label
    rr.finish()
    entry = RestbusEntry(message=msg.name, cycle=cycle, e2e=e2e, data_id=data_id, counter=e2e_sigs.get("counter"),
                         crc=e2e_sigs.get("crc"), values=values, labels=labels)
    try:  # what the bench's encoder needs of it (a CRC on one whole byte, a data ID)
        RoleCodec(msg.name, entry.role(), msg)
    except DbcError as exc:
        text = exc.args[0].removesuffix(f" (expected {exc.expected})")
        raise rr.err("crc" if "CRC" in text else "data_id", text, exc.expected or "a data_id 0..65535") from None
    return entry


def _restbus_signal(rr: _Reader, k: str, names: list[str]) -> str:
    v = rr.str_(k)
    if v not in names:
        raise rr.err(k, f"no signal {v!r} in the message", "one of " + ", ".join(names))
    return v


def _restbus_value(rr: _Reader, k: str, sig: Any) -> tuple[float, str | None]:
    """A signal's value: a label of its value table, or a physical number within its DBC range."""
    v = rr.raw(k)
    choices = {str(n): int(raw) for raw, n in (sig.choices or {}).items()}
    if isinstance(v, str):
        if v not in choices:
            raise rr.err(k, f"{v!r} is not a label of {sig.name}",
                         "one of " + ", ".join(choices) if choices else "a number (it has no value table)")
        return float(sig.conversion.raw_to_scaled(choices[v], False)), v
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise rr.err(k, f"got {type(v).__name__} {v!r}", "a number or a label of its value table")
    lo, hi = sig.minimum, sig.maximum
    if (lo is not None and v < lo) or (hi is not None and v > hi):
        raise rr.err(k, f"{v:g} is outside {sig.name}'s range", f"{lo:g}..{hi:g}" + (
            f" (or one of {', '.join(choices)})" if choices else ""))
    return float(v), None


# ---------------------------------------------------------------- [plant], [sensors], [ecu]

def _plant(top: _Reader, actuator: str, ctx: dict[str, Any], path: Path, allow_outside: bool) -> PlantSection:
    pl = top.table_("plant")
    vals = pl.read_declared(PlantSection, ctx, "plant")
    if vals.get("wedge_model", "gs") != "gs" and actuator != "fixewb":
        raise pl.err("wedge_model", f"the {actuator} plant has no wedge", "gs, or actuator fixewb")
    params = _plant_params(pl, actuator)
    if actuator == "fmu":  # [plant.fmu]: checked against the FMU's model description (hil/fmu_section.py)
        pl.known.add("fmu")
        vals["fmu"] = read_fmu_section(pl.table_("fmu"), path, allow_outside, ctx)
    elif pl.has("fmu"):
        raise pl.err("fmu", f"the {actuator} plant is a built-in model", 'actuator = "fmu" in [profile] for an FMU')
    pl.finish()
    se = top.table_("sensors")
    se.known.update(SENSOR_DIMENSIONS)
    sensors = {name: _sensor(se.table_(name), dim) for name, dim in SENSOR_DIMENSIONS.items() if se.has(name)}
    se.finish()
    return PlantSection(actuator=actuator, params=params, sensors=sensors, **vals)


def _plant_params(r: _Reader, actuator: str) -> dict[str, Any]:
    """Model parameter overrides, converted with the unit each model parameter declares."""
    dims = parameter_dimensions(actuator)  # name -> dimension, or None for a plain SI number
    r.known.update(dims)
    out: dict[str, Any] = {}
    for k in list(r.table):
        if k in dims:
            out[k] = r.number(k) if dims[k] is None else r.qty(k, dims[k])
    return out


def _sensor(r: _Reader, dimension: str) -> SensorSection:
    rng = r.raw("range")
    bounds = None
    if rng is not None:
        if not (isinstance(rng, list) and len(rng) == 2):
            raise r.err("range", f"got {rng!r}", "[min, max] with units, e.g. ['-100 rad', '1000 rad']")
        try:
            bounds = parse_quantity(rng[0], dimension), parse_quantity(rng[1], dimension)
        except UnitError as exc:
            raise r.err("range", str(exc)) from None
        if bounds[0] >= bounds[1]:
            raise r.err("range", f"min {rng[0]} is not below max {rng[1]}", "min < max")
    cfg = SensorSection(range=bounds, **r.read_declared(SensorSection, {}, "sensor", {"@sensor": dimension}))
    r.finish()
    return cfg


def _ecu(top: _Reader, ctx: dict[str, Any]) -> EcuSection:
    ec = top.table_("ecu")
    vals = ec.read_declared(EcuSection, ctx, "ecu")
    gains = declared(EcuSection)[1]
    ec.known.update(gains.choices or ())
    cparams = {name: _gains(ec.table_(name)) for name in gains.choices or () if ec.has(name)}
    ec.finish()
    return EcuSection(controller_params=cparams, **vals)


def _gains(cr: _Reader) -> dict[str, float]:
    """[ecu.<controller>]: plain numbers, checked by the ECU program against the controller's parameters."""
    vals = {}
    for k in list(cr.table):
        v = cr.raw(k)
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise cr.err(k, f"got {type(v).__name__} {v!r}", "a plain number in the parameter's SI unit "
                         "(docs/parameters.md)")
        vals[k] = float(v)
    return vals


# ---------------------------------------------------------------- [diag]

def _diag(top: _Reader, ctx: dict[str, Any]) -> DiagSection | None:
    """[diag]: the ECU's UDS IDs (each above 0x7FF is 29-bit), padding, fd, timeout; None without the table."""
    if not top.has("diag"):
        top.used.add("diag")
        return None
    dr = top.table_("diag")
    diag = DiagSection(**dr.read_declared(DiagSection, ctx, "diag"))
    if diag.request_id == diag.response_id:
        raise dr.err("response_id", f"{diag.response_id:#x} is the request ID too", "two different CAN IDs")
    dr.finish()  # a DBC may declare the diagnostic messages on these IDs (tests/byo_ecu's does): no clash
    return diag


# ---------------------------------------------------------------- [[requests]]

def _requests(top: _Reader, ld: _Loader, duration: float) -> tuple[RequestStep, ...]:
    requests: list[RequestStep] = []
    for i, rr in enumerate(top.array("requests")):
        rq = _request(rr, ld, i)
        if rq.at > duration:
            raise rr.err("at", f"{rq.at:g} s is after the end of the run ({duration:g} s)", "a time within the run")
        if requests and rq.at < requests[-1].at:
            raise rr.err("at", f"{rq.at:g} s is before the previous request's {requests[-1].at:g} s",
                         "requests in time order")
        rr.finish()
        requests.append(rq)
    return tuple(requests)


def _request(rr: _Reader, ld: _Loader, i: int) -> RequestStep:
    K = _REQUEST_KEYS
    rr.known.update(K)
    mode = rr.read(K["mode"], {})
    ttype = rr.read(K["target_type"], {})
    dim, limit = TARGET_TYPES[ttype], TARGET_LIMITS[ttype]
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
    at = rr.read(K["at"], {})
    text = rr.table.get("target")
    return RequestStep(at=at, mode=mode, target=target, target_type=ttype, controller=ctrl, signal=signal,
                       target_text=text if isinstance(text, str) else None)


def _signal(r: _Reader, dimension: str, limit: float) -> DemandSignal:
    K = _SIGNAL_KEYS  # the keys a shape does not take are unknown to it: known = what was read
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
        kw["step_time"] = r.qty("step_time", "time", required=True, lo=K["step_time"].lo)
    else:
        kw["amplitude"] = r.qty("amplitude", dimension, required=True, lo=-limit, hi=limit)
        kw["offset"] = r.qty("offset", dimension, K["offset"].default, lo=-limit, hi=limit)
        if shape in PERIODIC:
            kw["period"] = r.qty("period", "time", required=True, lo=K["period"].lo, hi=K["period"].hi)
            kw["phase"] = r.qty("phase", "angle", K["phase"].default)
    kw["duration"] = r.qty("duration", "time", None, lo=K["duration"].lo)
    kw["end_value"] = r.qty("end_value", dimension, K["end_value"].default, lo=-limit, hi=limit)
    r.finish()
    sig = DemandSignal(**kw)
    for v in (sig.peak(), sig.trough()):
        if abs(v) > limit:
            raise r.err("amplitude" if shape != "multistep" else "levels",
                        f"the signal reaches {v:g}, beyond the limit", f"|demand| <= {limit:g} (SI units)")
    return sig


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


# ---------------------------------------------------------------- [[verdicts]]

def _verdicts(top: _Reader, ld: _Loader, station: StationSection) -> tuple[VerdictSpec, ...]:
    out = []
    for vr in top.array("verdicts"):
        vr.known.update(_VERDICT_KEYS)
        metric = vr.str_("metric", None)
        if metric not in METRICS:
            raise vr.err("metric", f"unknown metric {metric!r}", f"one of {', '.join(sorted(METRICS))}")
        if METRICS[metric].kind == "dtcs":
            out.append(_dtcs_verdict(vr, metric))
            continue
        for k in ("includes", "includes_any", "excludes"):
            if vr.has(k):
                raise vr.err(k, f"{metric} is not a list of DTCs", 'includes/excludes on metric = "dtcs" only; '
                             "min, max or equals here")
        missing = METRICS[metric].missing(station.has)
        if missing is not None:
            raise vr.err("metric", f"{metric} is not measured: it needs the {missing} role, and the profile's "
                         f"[roles.{missing.split()[0]}] has present = false",
                         "a metric the present roles give (hil/measures.py needs)")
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
        out.append(VerdictSpec(metric=metric, min=lo, max=hi, description=desc, equals=equals,
                               equals_labels=labels))
    return tuple(out)


def _dtcs_verdict(vr: _Reader, metric: str) -> VerdictSpec:
    """metric = "dtcs": includes and/or excludes, each a DTC or a list (integers, TOML hex, "C1100-87")."""
    for k in ("min", "max", "equals"):
        if vr.has(k):
            raise vr.err(k, f"a {metric} verdict has no {k}", "includes and/or excludes (DTCs)")
    codes = {k: _dtc_list(vr, k) for k in ("includes", "includes_any", "excludes")}
    if all(v is None for v in codes.values()):
        raise vr.err("includes", "a dtcs verdict needs the DTCs it checks", "includes and/or excludes (DTCs)")
    both = set(codes["includes"] or ()) | set(codes["includes_any"] or ())
    both &= set(codes["excludes"] or ())
    if both:
        raise vr.err("excludes", f"{format_dtc(min(both))} is in includes too", "a DTC in one of them")
    desc = vr.str_("description", "")
    vr.finish()
    return VerdictSpec(metric=metric, description=desc, **codes)


def _dtc_list(vr: _Reader, k: str) -> tuple[int, ...] | None:
    v = vr.raw(k)
    if v is None:
        return None
    if isinstance(v, list) and not v:
        raise vr.err(k, "an empty list", "a DTC or a list of them")
    try:
        return parse_dtcs(v)
    except InputError as exc:
        raise vr.err(k, str(exc).split(" (expected")[0], exc.expected) from None


def value_labels(db: Any, station: StationSection, role: str, field_: str) -> dict[int, str]:
    """The DBC value table of a role's field: number -> label ({} if it has none)."""
    spec = station.roles.get(role)
    if spec is None or field_ not in spec.signals:
        return {}
    try:
        sig = db.get_message_by_name(spec.message).get_signal_by_name(spec.signals[field_])
    except KeyError:
        return {}
    return {int(v): str(n) for v, n in (sig.choices or {}).items()}


def _equals(vr: _Reader, ld: _Loader, station: StationSection,
            metric: str) -> tuple[tuple[float, ...] | None, tuple[str, ...]]:
    """`equals = "SENSOR_TIMEOUT"` (a label of the metric's DBC value table), a plain number, or a list of
    either (the metric must equal one of them: `equals = ["SENSOR_TIMEOUT", "FORCE_TIMEOUT"]`)."""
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


# ---------------------------------------------------------------- [[faults]]

def _faults(top: _Reader, ld: _Loader, duration: float, requests: Sequence[RequestStep], actuator: str,
            station: StationSection) -> tuple[FaultSpec, ...]:
    """[[faults]]: kind, target, start (+ stop or duration, when) and the kind's parameters (hil/faults.py)."""
    out = []
    for i, r in enumerate(top.array("faults")):
        kind = r.str_("kind", None, tuple(KINDS))
        kd = KINDS[kind]
        targets = (*kd.targets, *station.restbus) if kd.klass == "frames" else kd.targets  # rest bus: by name
        target = r.str_("target", kd.targets[0] if len(kd.targets) == 1 else None, targets)
        if kd.actuators is not None and actuator not in kd.actuators and actuator != "fmu":  # fmu: if mapped
            raise r.err("kind", f"the {actuator} plant has no {kind}", f"a fault of the {actuator} plant "
                        f"({kind} is for {', '.join(kd.actuators)})")
        when, start, stop = _fault_window(r, kd, duration, requests)
        params, units = _fault_params(r, kd, target, actuator)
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


def _fault_window(r: _Reader, kd: KindDef, duration: float,
                  requests: Sequence[RequestStep]) -> tuple[str | None, float, float | None]:
    """(when, start, stop) in run time: start/stop (or duration) after the run's start or the first `when`."""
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
    end_key = "stop" if stop_ is not None else "duration"
    if kd.window == "forbidden" and stop is not None:
        raise r.err(end_key, f"a {kd.name} has no end", "no stop or duration")
    if kd.window == "required" and stop is None:
        raise r.err("duration", "missing", f"a stop or a duration: a {kd.name} ends")
    if start >= duration:
        raise r.err("start", f"{start:g} s is at or after the end of the run ({duration:g} s)",
                    "a time within the run")
    if stop is not None and stop <= start:
        raise r.err("stop", f"{stop:g} s is not after the start {start:g} s", "stop > start")
    if stop is not None and stop > duration + 1e-9:
        raise r.err(end_key, f"the fault ends at {stop:g} s, after the end of the run ({duration:g} s)",
                    "a fault that ends within the run (or no end)")
    return when, start, stop


def _fault_params(r: _Reader, kd: KindDef, target: str, actuator: str) -> tuple[dict[str, float], dict[str, str]]:
    """The kind's parameters (SI) and their units, checked against the kind's declaration."""
    tdim = SENSOR_DIMENSIONS.get(target) if kd.klass == "sensor" else (
        GAP_PARAMETER[actuator][1] if kd.name == "gap_change" else None)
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
                r.check_range(pd.name, float(v), pd.lo, pd.hi)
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
    if kd.klass == "sensor" and kd.name == "saturation" and "min" in params and "max" in params \
            and params["min"] >= params["max"]:
        raise r.err("max", f"max {params['max']:g} is not above min {params['min']:g}", "min < max")
    return params, units


def _check_frame_fault(r: _Reader, ld: _Loader, station: StationSection, kind: str, target: str,
                       params: Mapping[str, Any]) -> None:
    role = station.roles.get(target) or (station.restbus[target].role() if target in station.restbus else None)
    if role is None:  # every frame target is a required role or a rest-bus message: cannot happen
        raise r.err("target", f"no role {target!r}", "a role of the station")
    if not role.present:
        raise r.err("target", f"the {target} role is absent ([roles.{target}] present = false): no frames to fault",
                    "a role the ECU has")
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


# ---------------------------------------------------------------- the whole

def load_profile(path: str | Path, overrides: Sequence[str] = (), *, allow_outside_paths: bool = False) -> Profile:
    """Read and validate a profile; any problem is a ProfileError (exit 2) naming file, key and expectation.

    overrides: "KEY=VALUE" strings (`hil run --set`), applied in order (a later one wins) to the
    parsed file before it is checked, so an override is validated exactly as the file is: same
    keys, same units, same limits; an error names the override (`--set KEY=VALUE: key '...': ...`).

    - KEY is dotted into the profile's tables: `plant.screw_friction`, `plant.supply_voltage`,
      `plant.pad_friction` (any parameter of the actuator's model), `sensors.shaft_angle.noise`,
      `ecu.overcurrent`, `ecu.smc.<gain>`, `profile.duration`, `requests[0].at`,
      `verdicts[1].max` (every key: docs/profile-reference.md). Short forms: `target` =
      `request.target`, `controller` = `ecu.controller`, `seed` = `profile.seed`,
      `duration` = `profile.duration`.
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
    text = read_text(path, ProfileError, what="profile", example="bench_profiles/iepb_smc_492.toml")
    return _load(path.resolve(), text, tuple(overrides), allow_outside_paths)


def _load(path: Path, text: str, overrides: Sequence[str] = (), allow_outside_paths: bool = False) -> Profile:
    data = parse_toml(text, path, ProfileError)
    ld = _Loader(path, text, apply_overrides(path, data, overrides))
    top = _Reader(ld, data, "")
    ctx: dict[str, Any] = {}  # dotted key -> value read, for limits that name another key
    head = _head(top, path, ctx)
    station = _station(top, ld, allow_outside_paths, ctx)
    station = replace(station, restbus=_restbus(top.table_("restbus"), ld, station))
    plant = _plant(top, head.actuator, ctx, path, allow_outside_paths)
    if plant.fmu is not None:
        station = fmu_station(station, plant.fmu)
    ecu = _ecu(top, ctx)
    diag = _diag(top, ctx)
    requests = _requests(top, ld, head.duration)
    _check_request_labels(ld, station, requests)
    verdicts = _verdicts(top, ld, station)
    faults = _faults(top, ld, head.duration, requests, head.actuator, station)
    if plant.fmu is not None:
        check_fmu_faults(faults, plant.fmu, ld.error)
    top.finish()
    return Profile(name=head.name, path=path, description=head.description, duration=head.duration,
                   seed=head.seed, station=station, plant=plant, ecu=ecu, requests=requests, verdicts=verdicts,
                   text=text, overrides=tuple(overrides), faults=faults, diag=diag)


__all__ = ["TABLES", "Profile", "load_profile", "value_labels"]
