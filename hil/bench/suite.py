"""Suites: many bench runs from one file, N at a time, one MCAP per case and one summary.

A suite file (TOML) lists cases and/or grids of cases::

    [suite]
    name = "iepb_sweep"                  # default: the file's name
    description = "SMC, bang-bang and NP over the target"
    set = { duration = "1.6 s" }         # overrides for every case (optional)

    [[cases]]                            # one case
    profile = "../bench_profiles/iepb_smc_492.toml"   # relative to this file's folder
    name = "smc_492_mu04"                # optional; default: the profile's name + the set values
    set = { "plant.screw_friction" = 0.4 }

    [[grids]]                            # the cartesian product of its axes
    profile = "../bench_profiles/iepb_smc_492.toml"   # or a list of profiles: one more axis
    name = "sweep"                       # optional prefix of the case names (default: the profile's name)
    set = { "plant.supply_voltage" = "12 V" }          # fixed for every case of the grid (optional)
    [grids.axes]
    "request.target" = [300, 350, 400, 450, 500]
    controller = ["smc", "bangbang", "np"]
    seed = [1, 2, 3]                     # replicates

    [[montecarlo]]                       # `samples` cases drawn from distributions (hil.bench.montecarlo)
    profile = "../bench_profiles/iepb_smc_492.toml"
    name = "mc"                          # the cases are mc-000, mc-001, ...
    samples = 200
    seed = 7
    [montecarlo.vary]
    "plant.screw_friction" = { dist = "normal", mean = 0.25, sd = 0.03, min = 0.15, max = 0.40 }

Keys and values are `hil run --set` overrides (see :func:`hil.profile.load_profile`):
dotted profile keys with their short forms (`target`, `controller`, `seed`, `duration`),
values as in a profile (`"450 rad"`) or bare numbers in the key's SI unit (`450` is rad on
an IEPB, Nm on a FIXEWB torque profile). A case's overrides are, in this order (a later
one wins): the suite's `set`, the case's or grid's `set`, the grid's axes, then `hil suite
--set`. Grid cases are named `<prefix>-<key>=<value>-...` with the last part of each axis
key (`sweep-target=300-controller=np-seed=1`); names are file names, unique in the suite.
A grid without axes is one case per profile of its list (`<name>-<profile>`).

Every case is checked (its profile loaded with its overrides) before anything runs; bad
input is an InputError (exit 2) naming the suite file, the case and the key. Each case is
then one `hil run PROFILE --lockstep --no-live --set ... --log OUT/cases/<case>.mcap`
subprocess in its own process group, `jobs` at a time, each on its own bus (with no bus
given every `hil run` starts its own embedded bus on a free port; where vcan0 is the
default and several run at once the suite hosts one embedded bus per case). A failed case
never stops the others. A case still running far past its profile's duration
(`case_timeout`, default 60 s + 5 x the duration) gets SIGINT, then SIGTERM, then SIGKILL
to its process group and is an ERROR "timed out". Ctrl-C (SIGINT to the suite) sends SIGINT
to the process group of every running case (they finish their logs as ABORTED), starts no
more cases (NOT_RUN) and writes the summary; a second Ctrl-C sends SIGTERM. SIGTERM to the
suite is handled as Ctrl-C; a suite killed outright interrupts its running cases through
the kernel (Linux PR_SET_PDEATHSIG), so nothing runs on without it.

Results come from each case's log (`/bench/verdict`), else from its exit code and the tail
of its stderr (kept in OUT/cases/<case>.stderr.txt). OUT/summary.json (rewritten after
every case, so a killed suite keeps what finished), OUT/summary.csv; the format of
summary.json is the contract `hil report` reads (hil/report/summary.py).
"""

from __future__ import annotations

import contextlib
import csv
import io
import itertools
import json
import math
import os
import re
import signal
import threading
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

from hil import rt
from hil.affinity import plan
from hil.bench import dask_cases  # noqa: F401  (registers the "dask" executor; distributed only when used)
from hil.bench.case_launch import LAUNCHERS, CaseFiles, Launcher, RunningCase
from hil.bench import warm_launch  # noqa: F401  (registers the "local" executor in LAUNCHERS)
from hil.can.embedded_process import start_embedded_bus_process
from hil.errors import (
    EXIT_BENCH,
    EXIT_FAIL,
    EXIT_INTERRUPTED,
    EXIT_PASS,
    InputError,
    LogError,
    ProfileError,
)
from hil.bench.montecarlo import MonteCarlo, read_vary, summary_block, vary_line
from hil.format import verdict_line
from hil.log.reader import RunLogReader
from hil.overrides import parse_override
from hil.profile import load_profile
from hil.toml_in import key_line, read_toml

PASS, FAIL, ERROR, ABORTED, NOT_RUN = "PASS", "FAIL", "ERROR", "ABORTED", "NOT_RUN"
#: s, the longest the suite's loop waits before it looks at its cases again
POLL = 0.05
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._+=-]*$")
_SCALARS = (str, int, float, bool)


class SuiteError(InputError):
    """A suite file that does not validate (exit 2)."""


# ---------------------------------------------------------------- the suite file

@dataclass(frozen=True)
class Case:
    name: str
    profile: Path  # resolved
    params: dict[str, Any]  # the suite's own keys for this case, values as written (for tables and plots)
    overrides: tuple[str, ...]  # every "KEY=VALUE" handed to `hil run --set`, in order
    profile_name: str = ""
    actuator: str = ""
    duration: float = 0.0  # the profile's, with the overrides
    group: str = ""  # the [[montecarlo]] entry it was drawn for ("" for none)


@dataclass(frozen=True)
class Suite:
    name: str
    path: Path
    description: str
    cases: tuple[Case, ...]
    montecarlo: tuple[MonteCarlo, ...] = ()  # its [[montecarlo]] entries (their cases are in cases)


def value_text(v: Any) -> str:
    """A suite value as the VALUE of a `--set KEY=VALUE` that reads back to the same value."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, str):
        bare = v == v.strip() and "\n" not in v and parse_override(f"k={v}")[1] == v
        return v if bare else json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(json.dumps(x) if isinstance(x, str) else value_text(x) for x in v) + "]"
    raise TypeError(f"cannot pass {type(v).__name__} {v!r} as an override")


def _param(v: Any) -> Any:
    """A value for summary.json's params: numbers and strings as written, anything else as its TOML text."""
    return v if isinstance(v, (int, float, str)) and not isinstance(v, bool) else value_text(v)


def _slug(v: Any) -> str:
    text = value_text(v) if not isinstance(v, str) else v
    return re.sub(r"[^A-Za-z0-9._+=-]", "_", text.replace(" ", "")) or "_"


class _SuiteReader:
    def __init__(self, path: Path, text: str):
        self.path, self.text = path, text

    def err(self, key: str, message: str, expected: str | None = None, line: int | None = None) -> SuiteError:
        return SuiteError(message, file=str(self.path), key=key, expected=expected,
                          line=line or key_line(self.text, key))

    def integer(self, obj: dict, key: str, k: str, lo: int) -> int:
        v = obj.get(k)
        if isinstance(v, bool) or not isinstance(v, int) or v < lo:
            raise self.err(f"{key}.{k}", "missing" if v is None else f"got {type(v).__name__} {v!r}",
                           f"an integer >= {lo}")
        return v

    def table(self, obj: Any, key: str, allowed: tuple[str, ...]) -> dict[str, Any]:
        if not isinstance(obj, dict):
            raise self.err(key, f"got {type(obj).__name__}", "a table")
        for k in obj:
            if k not in allowed:
                raise self.err(f"{key}.{k}" if key else k, "unknown key", "one of " + ", ".join(allowed))
        return obj

    def string(self, obj: dict, key: str, k: str, default: str | None = None) -> str:
        v = obj.get(k, default)
        if not isinstance(v, str):
            raise self.err(f"{key}.{k}", "missing" if v is None else f"got {type(v).__name__} {v!r}", "a string")
        return v

    def overrides(self, obj: dict, key: str) -> dict[str, Any]:
        raw = obj.get("set", {})
        sets = self.table(raw, f"{key}.set", tuple(raw) if isinstance(raw, dict) else ())
        for k, v in sets.items():
            self.value(v, f"{key}.set.{k}")
        return dict(sets)

    def value(self, v: Any, key: str) -> None:
        if isinstance(v, _SCALARS) or (isinstance(v, list) and all(isinstance(x, _SCALARS) for x in v)):
            return
        raise self.err(key, f"got {type(v).__name__} {v!r}", "a number, a string (e.g. \"450 rad\"), true/false "
                       "or a list of them")

    def array(self, data: dict, key: str) -> list[Any]:
        """The array of tables `key` ([[cases]], [[grids]]); none: empty."""
        raw = data.get(key, [])
        if not isinstance(raw, list):
            raise self.err(key, "must be an array of tables", f"[[{key}]] entries")
        return raw

    def profiles(self, obj: dict, key: str) -> list[Path]:
        raw = obj.get("profile")
        items = raw if isinstance(raw, list) and raw else [raw]
        out = []
        for p in items:
            if not isinstance(p, str) or not p:
                raise self.err(f"{key}.profile", "missing" if p is None else f"got {p!r}",
                               "a profile path relative to the suite file (or a list of them)")
            out.append((self.path.parent / p).resolve())
        return out


def load_suite(path: str | Path, extra: Sequence[str] = (), *, check: bool = True) -> Suite:
    """Read a suite file, expand its grids and (check=True) load every case's profile with its overrides.

    extra: `hil suite --set` items, applied after the suite's own. Any problem: SuiteError or
    InputError (exit 2) naming the suite file, the case and the key.
    """
    path = Path(path)
    text, data = read_toml(path, SuiteError, what="suite file", example="suites/example.toml")
    path = path.resolve()
    r = _SuiteReader(path, text)
    r.table(data, "", ("suite", "cases", "grids", "montecarlo"))
    head = r.table(data.get("suite", {}), "suite", ("name", "description", "set"))
    name = r.string(head, "suite", "name", path.stem)
    description = r.string(head, "suite", "description", "")
    common = [f"{k}={value_text(v)}" for k, v in r.overrides(head, "suite").items()]
    found = _Cases(r, common, list(extra))
    found.cases_of(r.array(data, "cases"))
    found.grids_of(r.array(data, "grids"))
    mc = found.montecarlo_of(r.array(data, "montecarlo"), check)
    if not found.cases:
        raise r.err("cases", "the suite has no cases", "[[cases]], [[grids]] and/or [[montecarlo]] entries")
    if not check:
        return Suite(name=name, path=path, description=description, cases=tuple(c for c, _ in found.cases),
                     montecarlo=mc)
    return Suite(name=name, path=path, description=description, cases=_checked(found.cases, path), montecarlo=mc)


class _Cases:
    """The cases of a suite file in order, each with where it came from (for messages), names unique."""

    def __init__(self, r: _SuiteReader, common: list[str], extra: list[str]):
        self.r, self.common, self.extra = r, common, extra
        self.cases: list[tuple[Case, str]] = []
        self.names: dict[str, str] = {}  # case name -> where it came from

    def add(self, case_name: str | None, base: str, profile: Path, params: dict[str, Any], where: str,
            group: str = "") -> None:
        if case_name is None:
            case_name, n = base, 1
            while case_name in self.names:
                n += 1
                case_name = f"{base}-{n}"
        elif case_name in self.names:
            raise self.r.err(where.split(" ")[0] + ".name", f"case name {case_name!r} is taken by "
                             f"{self.names[case_name]}", "a name unique in the suite")
        self.names[case_name] = where
        overrides = (*self.common, *(f"{k}={value_text(v)}" for k, v in params.items()), *self.extra)
        self.cases.append((Case(name=case_name, profile=profile, params={k: _param(v) for k, v in params.items()},
                                overrides=overrides, group=group), where))

    def name_of(self, obj: dict, key: str) -> str | None:
        v = obj.get("name")
        if v is not None and (not isinstance(v, str) or not _NAME.match(v)):
            raise self.r.err(f"{key}.name", f"got {v!r}", "a file name: letters, digits and . _ + = - (no spaces)")
        return v

    def cases_of(self, raw_cases: list[Any]) -> None:
        """[[cases]]: one case each."""
        r = self.r
        for i, c in enumerate(raw_cases):
            key = f"cases[{i}]"
            r.table(c, key, ("profile", "name", "set"))
            if isinstance(c.get("profile"), list):
                raise r.err(f"{key}.profile", "a case runs one profile", "a path (for several profiles use [[grids]])")
            (profile,) = r.profiles(c, key)
            case_name = self.name_of(c, key)
            sets = r.overrides(c, key)
            self.add(case_name, _label(_profile_stem(profile), sets, _short_keys(sets)), profile, sets, key)

    def grids_of(self, raw_grids: list[Any]) -> None:
        """[[grids]]: the product of each grid's axes, for each of its profiles."""
        r = self.r
        for j, g in enumerate(raw_grids):
            key = f"grids[{j}]"
            r.table(g, key, ("profile", "name", "set", "axes"))
            profiles = r.profiles(g, key)
            prefix = self.name_of(g, key)
            sets = r.overrides(g, key)
            axes = self._axes(g, key, sets)
            short = _short_keys({**sets, **axes})
            for profile in profiles:
                # a named grid: <name>[-<profile>]-<axes>; unnamed: <profile>-<its set values>-<axes>
                if prefix is None:
                    head = _label(_profile_stem(profile), sets, short)
                else:
                    head = f"{prefix}-{_profile_stem(profile)}" if len(profiles) > 1 else prefix
                for combo in itertools.product(*axes.values()):
                    point = dict(zip(axes, combo))
                    where = f"{key} ({', '.join(f'{k}={value_text(v)}' for k, v in point.items())})"
                    self.add(None, _label(head, point, short), profile, {**sets, **point}, where)

    def _axes(self, g: dict, key: str, sets: dict[str, Any]) -> dict[str, Any]:
        r = self.r
        raw_axes = g.get("axes", {})
        axes = r.table(raw_axes, f"{key}.axes", tuple(raw_axes) if isinstance(raw_axes, dict) else ())
        for k, values in axes.items():
            if not isinstance(values, list) or not values:
                raise r.err(f"{key}.axes.{k}", f"got {values!r}", "a non-empty list of values, e.g. [300, 400]")
            for v in values:
                r.value(v, f"{key}.axes.{k}")
            if k in sets:
                raise r.err(f"{key}.axes.{k}", "the key is also in the grid's set", "each key in set or in axes")
        return axes

    def montecarlo_of(self, raw_entries: list[Any], check: bool) -> tuple[MonteCarlo, ...]:
        """[[montecarlo]]: `samples` cases each, drawn here (hil.bench.montecarlo), named <name>-<i>."""
        r, entries = self.r, []
        for j, m in enumerate(raw_entries):
            key = f"montecarlo[{j}]"
            r.table(m, key, ("profile", "name", "samples", "seed", "set", "vary"))
            if isinstance(m.get("profile"), list):
                raise r.err(f"{key}.profile", "a Monte Carlo entry runs one profile", "a path")
            (profile,) = r.profiles(m, key)
            name = self.name_of(m, key)
            if name is None:
                raise r.err(f"{key}.name", "missing", "a file name: the cases are <name>-<i>")
            samples, seed = r.integer(m, key, "samples", 1), r.integer(m, key, "seed", 0)
            sets = r.overrides(m, key)
            vary = read_vary(m.get("vary"), f"{key}.vary", lambda k, j=j: (
                lambda at, message, expected: r.err(at, message, expected, line=vary_line(r.text, j, k))))
            for k, dist in vary.items():
                line = vary_line(r.text, j, k)
                if k in sets:
                    raise r.err(f"{key}.vary.{k}", "the key is also in the entry's set", "each key in set or in vary",
                                line)
                if check:  # the key and the unit its numbers are written in, against the profile
                    try:
                        load_profile(profile, [*self.common, *(f"{a}={value_text(v)}" for a, v in sets.items()),
                                               f"{k}={value_text(dist.probe)}"])
                    except ProfileError as exc:
                        raise r.err(f"{key}.vary.{k}", str(exc), line=line) from None
            entry = MonteCarlo(name=name, index=j, samples=samples, seed=seed, vary=vary)
            try:
                draws = entry.draws()
            except ValueError as exc:
                raise r.err(f"{key}.vary", str(exc), "bounds that keep more of the distribution") from None
            for case_name, point in zip(entry.case_names(), draws):
                self.add(case_name, case_name, profile, {**sets, **point}, f"{key} ({case_name})", group=name)
            entries.append(entry)
        return tuple(entries)


def _label(prefix: str, values: dict[str, Any], short: dict[str, str]) -> str:
    return "-".join([prefix, *(f"{short[k]}={_slug(v)}" for k, v in values.items())])


def _checked(cases: list[tuple[Case, str]], path: Path) -> tuple[Case, ...]:
    """Each case with its profile loaded with its overrides; SuiteError naming the first that does not load."""
    checked, problems = [], []
    for case, where in cases:
        try:
            p = load_profile(case.profile, case.overrides)
        except ProfileError as exc:
            problems.append(f"case '{case.name}' ({where}): {exc}")
            continue
        checked.append(Case(name=case.name, profile=case.profile, params=case.params, overrides=case.overrides,
                            profile_name=p.name, actuator=p.actuator, duration=p.duration, group=case.group))
    if problems:
        more = f" (and {len(problems) - 1} more cases that do not load)" if len(problems) > 1 else ""
        raise SuiteError(problems[0] + more, file=str(path))
    return tuple(checked)


def _profile_stem(profile: Path) -> str:
    return re.sub(r"[^A-Za-z0-9._+=-]", "_", profile.stem)


def _short_keys(params: dict[str, Any]) -> dict[str, str]:
    """Each key -> its last dotted part for case names, the whole key where two would clash."""
    last = {k: k.rsplit(".", 1)[-1] for k in params}
    clash = {v for v in last.values() if list(last.values()).count(v) > 1}
    return {k: (k if last[k] in clash else last[k]) for k in params}


# ---------------------------------------------------------------- results

@dataclass
class CaseResult:
    case: Case
    outcome: str = NOT_RUN
    exit_code: int | None = None
    error: str | None = None
    log: Path | None = None
    wall_s: float | None = None
    metrics: dict[str, float | None] = field(default_factory=dict)
    units: dict[str, str] = field(default_factory=dict)
    verdicts: list[dict[str, Any]] = field(default_factory=list)

    def as_dict(self, base: Path) -> dict[str, Any]:
        c = self.case
        log = None
        if self.log is not None and self.log.exists():
            log = os.path.relpath(self.log, base)
        return {"name": c.name, "profile": str(c.profile), "profile_name": c.profile_name, "actuator": c.actuator,
                "params": dict(c.params), "overrides": list(c.overrides), "group": c.group or None,
                "outcome": self.outcome,
                "exit_code": self.exit_code, "error": self.error, "log": log,
                "wall_s": None if self.wall_s is None else round(self.wall_s, 3),
                "metrics": {k: _finite(v) for k, v in self.metrics.items()}, "units": dict(self.units),
                "verdicts": [_json_safe(v) for v in self.verdicts]}


def _finite(v: Any) -> float | None:
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) else None


def _json_safe(obj: Any) -> Any:
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {k: _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_json_safe(v) for v in obj]
    return obj


def read_verdict(log: Path) -> tuple[dict[str, Any] | None, str | None]:
    """The last /bench/verdict record of a run log, or (None, why not)."""
    if not log.exists():
        return None, "no log was written"
    try:
        with RunLogReader(log) as reader:
            records = [rec for _, rec in reader.iter_json("/bench/verdict", indexed=True)]
    except (LogError, OSError) as exc:
        return None, f"the log is unreadable: {exc}"
    if not records:
        return None, "the log has no /bench/verdict record"
    return records[-1], None


def failed_verdicts_text(verdicts: list[dict[str, Any]]) -> str:
    parts = [verdict_line(v, description=False) for v in verdicts if v.get("passed") is False]
    return "failed verdicts: " + "; ".join(parts) if parts else "failed"


def _stderr_tail(path: Path, n: int = 800) -> str:
    try:
        text = path.read_text(encoding="utf-8", errors="replace").strip()
    except OSError:
        return ""
    lines = [ln for ln in text.splitlines() if ln.strip()]
    errors = [ln for ln in lines if ln.startswith("hil ") and (": error:" in ln or "internal error:" in ln)]
    if errors:
        return errors[-1][-n:]
    return "\n".join(lines[-12:])[-n:]


# ---------------------------------------------------------------- running

@dataclass
class SuiteOptions:
    out_dir: Path
    jobs: int = 1
    lockstep: bool = True
    bus_argv: tuple[str, ...] = ()  # bus flags handed to every case (a given bus: jobs must be 1)
    own_buses: bool = False  # host one embedded bus per case (vcan0 is the default here and jobs > 1)
    live: bool = True
    console: Console | None = None
    case_timeout: float | None = None  # None: 60 s + 5 x the profile's duration
    executor: str = "local"  # where the cases run: a name in hil.bench.case_launch.LAUNCHERS
    scheduler: str | None = None  # a cluster executor's scheduler address (tcp://HOST:PORT)
    engine: str | None = None  # every case's `hil run --engine` (None: its default)
    rt: str = "auto"  # every real-time case's `hil run --rt` (hil.rt)
    launcher: Launcher | None = None  # made already (the CLI starts the fork server early); None: by executor
    grace: float = 20.0  # after Ctrl-C, how long running cases get to finish their logs before SIGTERM
    kill_wait: float = 5.0  # between SIGINT, SIGTERM and SIGKILL to a case's process group


@dataclass
class SuiteResult:
    suite: Suite
    results: list[CaseResult]
    started: str
    wall_s: float
    interrupted: bool
    out_dir: Path
    summary_path: Path
    csv_path: Path
    mode: str = "lockstep"

    @property
    def exit_code(self) -> int:
        return suite_exit_code([r.outcome for r in self.results], self.interrupted)

    def summary(self) -> dict[str, Any]:
        return summary_dict(self.suite, self.results, started=self.started, wall_s=self.wall_s,
                            interrupted=self.interrupted, mode=self.mode, base=self.out_dir, complete=True)


def suite_exit_code(outcomes: list[str], interrupted: bool) -> int:
    if interrupted:
        return EXIT_INTERRUPTED
    if any(o in (ERROR, ABORTED, NOT_RUN) for o in outcomes):
        return EXIT_BENCH
    if any(o == FAIL for o in outcomes):
        return EXIT_FAIL
    return EXIT_PASS


def summary_dict(suite: Suite, results: list[CaseResult], *, started: str, wall_s: float, interrupted: bool,
                 mode: str, base: Path, complete: bool) -> dict[str, Any]:
    counts = {o: sum(r.outcome == o for r in results) for o in (PASS, FAIL, ERROR, ABORTED, NOT_RUN)}
    out = {"suite": suite.name, "suite_path": str(suite.path), "description": suite.description, "mode": mode,
           "started": started, "wall_s": round(wall_s, 3), "interrupted": interrupted, "complete": complete,
           "counts": counts, "exit_code": suite_exit_code([r.outcome for r in results], interrupted)
           if complete else None,
           "cases": [r.as_dict(base) for r in results]}
    if suite.montecarlo:  # per entry: yield, its interval, percentiles (hil.bench.montecarlo)
        out["montecarlo"] = summary_block(suite.montecarlo, out["cases"])
    return out


def write_summary(out_dir: Path, summary: dict[str, Any]) -> tuple[Path, Path]:
    """OUT/summary.json and OUT/summary.csv, each replaced whole (never half written)."""
    json_path, csv_path = out_dir / "summary.json", out_dir / "summary.csv"
    _replace(json_path, json.dumps(summary, indent=2, allow_nan=False) + "\n")
    _replace(csv_path, summary_csv(summary))
    return json_path, csv_path


def summary_csv(summary: dict[str, Any]) -> str:
    """One row per case: name, profile_name, outcome, exit_code, each param, each metric, error, wall_s, log."""
    cases = summary["cases"]
    params = list(dict.fromkeys(k for c in cases for k in c["params"]))
    metrics = list(dict.fromkeys(k for c in cases for k in c["metrics"]))
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["name", "profile_name", "outcome", "exit_code", *params, *metrics, "error", "wall_s", "log"])
    for c in cases:
        w.writerow([c["name"], c["profile_name"], c["outcome"], "" if c["exit_code"] is None else c["exit_code"],
                    *(c["params"].get(k, "") for k in params),
                    *("" if c["metrics"].get(k) is None else repr(c["metrics"][k]) for k in metrics),
                    c["error"] or "", "" if c["wall_s"] is None else c["wall_s"], c["log"] or ""])
    return buf.getvalue()


def _replace(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


class SuiteRun:
    def __init__(self, suite: Suite, opts: SuiteOptions):
        self.suite, self.o = suite, opts
        self.console = opts.console or Console(stderr=True)
        self.cases_dir = opts.out_dir / "cases"
        self.results = {c.name: CaseResult(case=c) for c in suite.cases}
        self._interrupts = 0
        self._stopping = False
        self._started_iso = datetime.now(timezone.utc).astimezone().isoformat(timespec="seconds")
        self._t0 = time.monotonic()
        self.launcher: Launcher | None = None  # made by run(): a launcher may start processes or connect

    @property
    def mode(self) -> str:
        return "lockstep" if self.o.lockstep else "realtime"

    def timeout_for(self, case: Case) -> float:
        return self.o.case_timeout if self.o.case_timeout is not None else 60.0 + 5.0 * case.duration

    def run_args(self, case: Case, bus_argv: Sequence[str], slot: int = 0) -> list[str]:
        """The case's `hil run` arguments: the profile first, the bus flags last (the launcher adds the log's place)."""
        args = [str(case.profile), "--no-live"]
        if self.o.lockstep:
            args.append("--lockstep")
        if self.o.engine is not None:
            args += ["--engine", self.o.engine]
        if not self.o.lockstep and self.o.rt != "auto":
            args += ["--rt", self.o.rt]
        placement = plan(slot=slot)  # jobs side by side: their chains on different CPUs (hil.affinity)
        if placement is not None:
            args += ["--chain-cpu", str(min(placement.chain))]
        for item in case.overrides:
            args += ["--set", item]
        return args + list(bus_argv)  # last: --bus-kwargs takes several values

    # ------------------------------------------------------------ one case
    def _start(self, case: Case, slot: int = 0) -> RunningCase:
        files = CaseFiles(log=self.cases_dir / f"{case.name}.mcap", stdout=self.cases_dir / f"{case.name}.stdout.txt",
                          stderr=self.cases_dir / f"{case.name}.stderr.txt")
        bus, bus_argv = None, list(self.o.bus_argv)
        if self.o.own_buses:  # scheduled as `hil run` schedules the embedded bus it starts itself (hil.rt)
            bus = start_embedded_bus_process(rt_priority=rt.priority(rt.plan(self.o.rt, self.o.lockstep), "bus"))
            bus_argv = bus.spec.to_argv()
        try:
            running = self.launcher.start(case, self.run_args(case, bus_argv, slot), files, self.timeout_for(case),
                                          slot)
        except BaseException:
            if bus is not None:
                bus.close()
            raise
        running.bus = bus
        return running

    def _finish(self, r: RunningCase) -> CaseResult:
        rc = r.reap()
        res = self.results[r.case.name]
        if getattr(r, "not_run", None):  # a cluster's case cancelled before it started (hil.bench.dask_cases)
            res.error = r.not_run
            return res
        res.wall_s = time.monotonic() - r.started
        res.exit_code = rc
        res.log = r.log if r.log.exists() else None
        verdict, why = read_verdict(r.log)
        tail = _stderr_tail(r.stderr_path)
        if verdict is not None:
            res.verdicts = list(verdict.get("verdicts") or [])
            for m in verdict.get("metrics") or []:
                if isinstance(m, dict) and "name" in m:
                    res.metrics[m["name"]] = _finite(m.get("value"))
                    res.units[m["name"]] = str(m.get("unit", ""))
            res.outcome = str(verdict.get("outcome") or ERROR)
            res.error = verdict.get("error")
            if res.outcome not in (PASS, FAIL, ERROR, ABORTED):
                res.outcome, res.error = ERROR, f"the log's verdict has outcome {res.outcome!r}"
            elif verdict.get("exit_code") != rc:  # the run wrote its verdict, then something went wrong
                res.outcome = ERROR if not (r.interrupted and rc in (EXIT_INTERRUPTED, -signal.SIGINT)) else ABORTED
                res.error = (f"hil run exited with {rc} after writing its verdict {verdict.get('outcome')}"
                             + (f": {tail}" if tail else ""))
            elif res.outcome == FAIL and not res.error:
                res.error = failed_verdicts_text(res.verdicts)
        else:
            interrupted = r.interrupted and rc in (EXIT_INTERRUPTED, -signal.SIGINT, -signal.SIGTERM,
                                                   -signal.SIGKILL)
            res.outcome = ABORTED if interrupted or rc == EXIT_INTERRUPTED else ERROR
            res.error = tail or f"hil run exited with {rc}"
            if why:
                res.error += f" ({why})"
        if rc is None:
            res.outcome = ABORTED if r.interrupted else ERROR
            res.error = "did not end after SIGKILL to its process group; left behind" + (
                f" ({res.error})" if res.error else "")
        elif r.timed_out:
            detail = res.error if res.error and res.outcome != ABORTED else None  # (not the stop we caused)
            res.outcome = ABORTED if r.interrupted else ERROR
            res.error = (f"timed out: still running {r.timeout:.0f} s after it started (the profile lasts "
                         f"{r.case.duration:g} s); its process group was stopped" + (f"; {detail}" if detail else ""))
        elif r.interrupted and res.outcome == ABORTED and not res.error:
            res.error = "interrupted (Ctrl-C)"
        if res.error and hasattr(r, "local_paths"):  # a case run on another machine: its files named as here
            res.error = r.local_paths(res.error)
        return res

    def _escalate(self, r: RunningCase, now: float) -> None:
        """Past its deadline: SIGINT (the bench finishes its log), then SIGTERM, then SIGKILL, to the group."""
        if now < r.deadline:
            return
        if not r.interrupted:
            r.timed_out = True
        r.stage += 1
        sig = {1: signal.SIGINT, 2: signal.SIGTERM}.get(r.stage, signal.SIGKILL)
        r.signal_group(sig)
        r.deadline = now + self.o.kill_wait

    # ------------------------------------------------------------ Ctrl-C
    def _on_sigint(self, signum: int, frame: Any) -> None:
        self._interrupts += 1

    def _interrupt(self, running: list[RunningCase], now: float) -> None:
        if not self._stopping:
            self._stopping = True
            self.console.print("[yellow]interrupted:[/] stopping the running cases (they finish their logs); "
                               "no more cases start. Ctrl-C again to stop them at once.")
            for r in running:
                r.interrupted = True
                if r.stage == 0:  # (a case already past its timeout goes on being stopped as it was)
                    r.stage = 1
                    r.signal_group(signal.SIGINT)
                    r.deadline = now + self.o.grace
        elif self._interrupts >= 2:
            for r in running:
                if r.stage < 2:
                    r.stage = 2
                    r.signal_group(signal.SIGTERM)
                    r.deadline = now + self.o.kill_wait

    # ------------------------------------------------------------ the loop
    def run(self) -> SuiteResult:
        o = self.o
        self.launcher = o.launcher or LAUNCHERS[o.executor](o)  # first: an executor that cannot be (no scheduler) writes nothing
        self.cases_dir.mkdir(parents=True, exist_ok=True)
        pending = deque(self.suite.cases)
        running: list[RunningCase] = []
        total = len(pending)
        done = 0
        previous: dict[int, Any] = {}
        if threading.current_thread() is threading.main_thread():
            previous = {sig: signal.signal(sig, self._on_sigint) for sig in (signal.SIGINT, signal.SIGTERM)}
        live = o.live and self.console.is_terminal
        progress = suite_progress(self.console, disable=not live)
        self._write(complete=False)
        try:
            with progress:
                task = progress.add_task(self.suite.name, total=total, running="", counts="")
                while pending or running:
                    now = time.monotonic()
                    if self._interrupts:
                        self._interrupt(running, now)
                        for c in pending:
                            self.results[c.name].error = "not run: the suite was interrupted"
                        pending.clear()
                    while pending and len(running) < o.jobs:
                        case = pending.popleft()
                        slot = min(set(range(o.jobs)) - {r.slot for r in running})
                        try:
                            running.append(self._start(case, slot))
                        except Exception as exc:  # noqa: BLE001  (one case that cannot start does not stop the rest)
                            res = self.results[case.name]
                            res.outcome, res.error = ERROR, f"could not start: {type(exc).__name__}: {exc}"
                            done += 1
                            self._report(progress, res, done, total)
                    for r in list(running):
                        if r.exited() or r.abandoned:
                            running.remove(r)
                            res = self._finish(r)
                            done += 1
                            self._report(progress, res, done, total)
                            self._write(complete=False)
                        else:
                            self._escalate(r, now)
                    names = ", ".join(r.case.name for r in running)
                    progress.update(task, completed=done, counts=self._counts_text(),
                                    running=names[:60] + ("..." if len(names) > 60 else ""))
                    idle = getattr(self.launcher, "idle", None)  # until a case may have ended (or 50 ms)
                    idle(POLL) if idle is not None else time.sleep(POLL)
        finally:
            for r in running:  # only after an unexpected error of the suite itself: nothing is left behind
                r.signal_group(signal.SIGKILL)
                with contextlib.suppress(Exception):
                    r.reap()
            for sig, handler in previous.items():
                signal.signal(sig, handler)
            self.launcher.close()
        wall = time.monotonic() - self._t0
        json_path, csv_path = self._write(complete=True, wall=wall)
        return SuiteResult(suite=self.suite, results=list(self.results.values()), started=self._started_iso,
                           wall_s=wall, interrupted=self._interrupts > 0, out_dir=o.out_dir,
                           summary_path=json_path, csv_path=csv_path, mode=self.mode)

    def _write(self, *, complete: bool, wall: float | None = None) -> tuple[Path, Path]:
        wall = time.monotonic() - self._t0 if wall is None else wall
        summary = summary_dict(self.suite, list(self.results.values()), started=self._started_iso, wall_s=wall,
                               interrupted=self._interrupts > 0, mode=self.mode, base=self.o.out_dir,
                               complete=complete)
        return write_summary(self.o.out_dir, summary)

    def _counts_text(self) -> str:
        """The live bar's tally: passed, failed, errors (ERROR and ABORTED)."""
        outcomes = [r.outcome for r in self.results.values()]
        bad = sum(o in (ERROR, ABORTED) for o in outcomes)
        return (f"[green]{outcomes.count(PASS)} pass[/] [red]{outcomes.count(FAIL)} fail[/]"
                + (f" [red]{bad} error[/]" if bad else ""))

    def _report(self, progress: Progress, res: CaseResult, done: int, total: int) -> None:
        style = {PASS: "green", FAIL: "red", ERROR: "red", ABORTED: "yellow"}.get(res.outcome, "dim")
        wall = "" if res.wall_s is None else f" ({res.wall_s:.1f} s)"
        why = f": {res.error}" if res.error and res.outcome != PASS else ""
        progress.console.print(f"[{done:>{len(str(total))}}/{total}] [{style}]{res.outcome:<7}[/] "
                               f"{res.case.name}{wall}{why}", highlight=False, markup=True, soft_wrap=True)


def suite_progress(console: Console, disable: bool) -> Progress:
    """The live bar of a suite: done/total, the tally, elapsed and the time left (from the cases done so far)."""
    return Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                    TextColumn("{task.fields[counts]}"), TimeElapsedColumn(), TextColumn("eta"),
                    TimeRemainingColumn(), TextColumn("{task.fields[running]}"), console=console, disable=disable,
                    transient=False)


__all__ = ["Case", "CaseResult", "Suite", "SuiteError", "SuiteOptions", "SuiteResult", "SuiteRun", "load_suite",
           "read_verdict", "summary_dict", "write_summary", "suite_exit_code", "value_text"]
