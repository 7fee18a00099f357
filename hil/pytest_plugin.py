"""pytest plugin (entry point ``pytest11``): the ``hil_bench`` fixture runs bench profiles from a test.

::

    def test_smc_reaches_492_rad(hil_bench):
        result = hil_bench.run("bench_profiles/iepb_smc_492.toml", set=["request.target=450rad"])
        assert result.passed, result.summary()
        assert abs(result.metric("final_angle_error")) < 0.5

Each ``run()`` is one ``hil run`` in this process (:class:`hil.bench.runner.BenchRun`):
it starts the virtual ECU and plant (or waits for external ones), logs the run to an
MCAP file and returns a :class:`BenchResult`. Options:

- ``--hil-bus INTERFACE:CHANNEL`` (ini ``hil_bus``) or ``--hil-bus-config FILE`` (a
  python-can config file; ini ``hil_bus_config``): the bus the runs use. Default as
  ``hil run``: ``socketcan:vcan0`` where it exists, else an embedded bus per run.
- ``--hil-out DIR`` (ini ``hil_out``): where the logs go, one folder per test
  (default: the test's ``tmp_path``).

The plugin loads in every pytest session of whoever installs the package, so it imports
nothing of the bench at module import (``-p no:hil_bench`` switches it off). A failed
test gets a "hil bench runs" section in its report (outcome, log, failed verdicts, the
child processes) and a ``hil_run`` user property per run (in JUnit XML too).
"""

from __future__ import annotations

import argparse
import math
import re
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pytest

if TYPE_CHECKING:
    from hil.bench.runner import RunResult
    from hil.bench.verdicts import VerdictResult
    from hil.can.bus import BusSpec

ENDPOINT_KINDS = ("internal", "external")
_BUS_KEY = pytest.StashKey["BusSpec | None"]()
_RUNS_KEY = pytest.StashKey["list[_RunEntry]"]()
#: attribute set on a HilError that left `HilBench.run`: its report is shortened to the error itself
_MARK = "_hil_bench_error"


# ---------------------------------------------------------------- options

def pytest_addoption(parser: pytest.Parser) -> None:
    group = parser.getgroup("hil-bench", "brake HIL bench (the hil_bench fixture)")
    group.addoption("--hil-bus", metavar="INTERFACE:CHANNEL", default=None,
                    help="bus for hil_bench runs, e.g. socketcan:vcan0 or remote:ws://127.0.0.1:54701/ "
                         "(default: socketcan:vcan0 where it exists, else an embedded bus per run)")
    group.addoption("--hil-bus-config", metavar="FILE", default=None,
                    help="a python-can config file ([default] interface, channel, bitrate, ...) naming that bus")
    group.addoption("--hil-out", metavar="DIR", default=None,
                    help="folder for the runs' MCAP logs, one subfolder per test (default: the test's tmp_path)")
    parser.addini("hil_bus", "bus for hil_bench runs (INTERFACE:CHANNEL); --hil-bus overrides it", default=None)
    parser.addini("hil_bus_config", "python-can config file naming the bus for hil_bench runs", type="paths",
                  default=[])
    parser.addini("hil_out", "folder for hil_bench logs; --hil-out overrides it", default=None)


def _bus_setting(config: pytest.Config) -> tuple[str | None, Path | None, str]:
    """(short form, config file, where it came from); the command line wins over the ini file."""
    bus, bus_config = config.getoption("hil_bus"), config.getoption("hil_bus_config")
    if bus is not None or bus_config is not None:
        if bus is not None and bus_config is not None:
            raise pytest.UsageError(f"--hil-bus {bus} conflicts with --hil-bus-config {bus_config}: give one")
        path = Path(bus_config) if bus_config is not None else None
        if path is not None and not path.is_absolute():
            path = config.invocation_params.dir / path
        return bus, path, "--hil-bus" if bus is not None else "--hil-bus-config"
    bus, paths = config.getini("hil_bus"), config.getini("hil_bus_config")
    if bus and paths:
        raise pytest.UsageError(f"ini options hil_bus = {bus} and hil_bus_config = {paths[0]} conflict: give one")
    return (bus or None), (Path(paths[0]) if paths else None), "ini option hil_bus" + ("_config" if paths else "")


def pytest_configure(config: pytest.Config) -> None:
    bus, bus_config, source = _bus_setting(config)
    spec = None
    if bus is not None or bus_config is not None:  # only then is python-can imported
        from hil.can.bus import bus_spec_from_args
        from hil.errors import InputError

        try:
            spec = bus_spec_from_args(argparse.Namespace(bus=bus, bus_config=None if bus_config is None
                                                         else str(bus_config)))
        except InputError as exc:
            text = re.sub(r"key '--bus(-config)?': ", "", str(exc))  # the option here is ours, not hil's
            raise pytest.UsageError(f"{source}: {text}") from None
    config.stash[_BUS_KEY] = spec


# ---------------------------------------------------------------- the result

class MetricNotFound(KeyError):
    """A metric the run did not compute; the message lists those it did."""

    def __str__(self) -> str:  # KeyError would show the message as a quoted repr
        return str(self.args[0])


class BenchResult:
    """A finished run (:class:`hil.bench.runner.RunResult`) with helpers for assertions.

    ``metrics`` are in SI units, ratios (unit ``%``) as fractions; ``verdicts`` as the
    profile judged them (their value and limits in the verdict's unit).
    """

    def __init__(self, run: RunResult, profile: str, pids: dict[str, int | None]):
        self.run_result = run
        self.profile = profile
        #: the processes the run started ("ecu", "plant", "bus"), all stopped and reaped by the bench
        self.pids = pids

    outcome = property(lambda self: self.run_result.outcome, doc="PASS, FAIL, ERROR (the bench broke) or ABORTED")
    exit_code = property(lambda self: self.run_result.exit_code, doc="what `hil run` would exit with (0 1 2 3 130)")
    metrics = property(lambda self: self.run_result.metrics, doc="metric name -> value (SI)")
    verdicts = property(lambda self: self.run_result.verdicts, doc="the profile's verdicts, judged")
    log_path = property(lambda self: self.run_result.log_path, doc="the run's MCAP log")
    error = property(lambda self: self.run_result.error, doc="why the bench failed, or None")
    reports = property(lambda self: self.run_result.reports, doc="the child processes' closing reports")

    @property
    def passed(self) -> bool:
        """The run completed and every verdict of the profile held."""
        return self.outcome == "PASS"

    @property
    def failed_verdicts(self) -> list[VerdictResult]:
        return [v for v in self.verdicts if not v.passed]

    def metric(self, name: str) -> float:
        """The value of one metric (SI); a clear MetricNotFound (a KeyError) listing the others."""
        __tracebackhide__ = True
        try:
            return self.metrics[name]
        except KeyError:
            have = ", ".join(sorted(self.metrics)) or "none (the run computed no metrics)"
            raise MetricNotFound(f"the run of {self.profile} has no metric {name!r}; it has: {have}") from None

    def verdict(self, metric: str) -> VerdictResult:
        """The profile's verdict on one metric (KeyError listing the judged metrics)."""
        __tracebackhide__ = True
        for v in self.verdicts:
            if v.metric == metric:
                return v
        have = ", ".join(v.metric for v in self.verdicts) or "none"
        raise MetricNotFound(f"the profile {self.profile} has no verdict on {metric!r}; it judges: {have}")

    def summary(self) -> str:
        """Several lines: outcome, error, every verdict, the log."""
        lines = [f"{self.profile}: {self.outcome} (exit {self.exit_code})"]
        if self.error:
            lines.append(f"  bench error: {self.error}")
        for v in self.verdicts:
            lines.append(f"  {'PASS' if v.passed else 'FAIL'} {_verdict_text(v)}")
        lines.append(f"  log: {self.log_path}")
        return "\n".join(lines)

    def assert_passed(self) -> None:
        """AssertionError with the summary unless the run passed."""
        __tracebackhide__ = True
        if not self.passed:
            raise AssertionError(self.summary())

    def __repr__(self) -> str:
        failed = ", ".join(v.metric for v in self.failed_verdicts)
        return (f"<BenchResult {self.profile} {self.outcome} exit={self.exit_code}"
                + (f" failed=[{failed}]" if failed else "") + (f" error={self.error!r}" if self.error else "")
                + f" log={self.log_path}>")


def _num(x: float | None) -> str:
    return "-" if x is None else ("nan" if isinstance(x, float) and math.isnan(x) else f"{x:.6g}")


def _verdict_text(v: VerdictResult) -> str:
    lim = " and ".join(t for t in (f">= {_num(v.min)}" if v.min is not None else "",
                                   f"<= {_num(v.max)}" if v.max is not None else "") if t)
    unit = "" if v.unit in ("", "1") else f" {v.unit}"
    return f"{v.metric} = {_num(v.value)}{unit}" + (f" (expected {lim})" if lim else "")


@dataclass
class _RunEntry:
    """One run() call of a test, for its report."""

    profile: str
    overrides: tuple[str, ...]
    result: BenchResult | None = None
    error: str | None = None
    log_path: Path | None = None
    pids: dict[str, int | None] = field(default_factory=dict)

    def line(self) -> str:
        """One line: for the user property and the report."""
        over = f" --set {' '.join(self.overrides)}" if self.overrides else ""
        if self.result is None:
            first = (self.error or "").splitlines()[0] if self.error else "?"
            return f"{self.profile}{over}: did not finish: {first}" + (f"; log {self.log_path}" if self.log_path
                                                                       else "")
        r = self.result
        text = f"{r.profile}{over}: {r.outcome} (exit {r.exit_code}), log {r.log_path}"
        if r.failed_verdicts:
            text += "; failed: " + "; ".join(_verdict_text(v) for v in r.failed_verdicts)
        if r.error:
            text += f"; bench error: {r.error}"
        return text

    def details(self) -> str:
        if self.result is None:
            return self.line()
        pids = ", ".join(f"{k} {v}" for k, v in self.pids.items() if v is not None)
        return self.result.summary() + (f"\n  processes (stopped): {pids}" if pids else "")


# ---------------------------------------------------------------- the fixture

class HilBench:
    """What the ``hil_bench`` fixture gives a test: ``run()`` a profile on the bench."""

    def __init__(self, rootpath: Path, bus: BusSpec | None, out_dir: Path | None, tmp_out: Any,
                 runs: list[_RunEntry], node: pytest.Item):
        self.rootpath = rootpath
        #: the bus every run uses (None: as `hil run` chooses: vcan0, else an embedded bus per run)
        self.bus = bus
        self._out_dir = out_dir
        self._tmp_out = tmp_out  # callable giving the default folder (the test's tmp_path) on first use
        self._runs = runs
        self._node = node

    @property
    def out_dir(self) -> Path:
        """The folder this test's logs go to."""
        if self._out_dir is None:
            self._out_dir = self._tmp_out()
        return self._out_dir

    def resolve(self, profile: str | Path) -> Path:
        """A profile path as run() reads it: absolute, or relative to the rootdir of the test session."""
        path = Path(profile)
        return path if path.is_absolute() else self.rootpath / path

    def run(self, profile: str | Path, *, set: Iterable[str] = (), lockstep: bool = True,  # noqa: A002
            ecu: str = "internal", plant: str = "internal", e2e: bool | None = None) -> BenchResult:
        """Run one profile to the end, in this process, and return its result.

        set: ``KEY=VALUE`` overrides (as ``hil run --set``); lockstep: the plant advances per
        sensor->command exchange (virtual ECU only), else real time; ecu/plant: ``internal``
        starts the virtual one, ``external`` waits for one on the bus; e2e: None as the
        profile says, False none generated or checked. A run that cannot start (bad profile,
        no such bus, no frames) raises the bench's error (a :class:`hil.errors.HilError`).
        """
        __tracebackhide__ = True
        overrides = (set,) if isinstance(set, str) else tuple(set)  # one string is one override
        for name, kind in (("ecu", ecu), ("plant", plant)):
            if kind not in ENDPOINT_KINDS:
                raise ValueError(f"hil_bench.run({name}={kind!r}): expected one of {', '.join(ENDPOINT_KINDS)}")
        if e2e not in (None, True, False):
            raise ValueError(f"hil_bench.run(e2e={e2e!r}): expected None (as the profile says), True or False")

        from rich.console import Console

        from hil.bench.runner import BenchRun, RunOptions
        from hil.errors import HilError
        from hil.profile import load_profile

        path = self.resolve(profile)
        entry = _RunEntry(str(path), overrides)
        self._runs.append(entry)
        out = self.out_dir
        before = set_of_logs(out)
        bench = None
        try:
            prof = load_profile(path, overrides)
            bench = BenchRun(prof, RunOptions(out_dir=out, bus=self.bus, ecu=ecu, plant=plant, live=False,
                                              console=Console(stderr=True), e2e=e2e, lockstep=lockstep))
            res = bench.run()
        except BaseException as exc:  # recorded for the report, then raised as it is
            entry.error = f"{type(exc).__name__}: {exc}"
            new = sorted(set_of_logs(out) - before)
            entry.log_path = new[-1] if new else None
            if bench is not None:
                entry.pids = _pids(bench, {})
            if isinstance(exc, HilError):
                setattr(exc, _MARK, True)
            self._node.user_properties.append(("hil_run", entry.line()))
            raise
        entry.pids = _pids(bench, res.reports)
        entry.result = BenchResult(res, prof.name, entry.pids)
        self._node.user_properties.append(("hil_run", entry.line()))
        if res.outcome == "ABORTED":  # the bench ended the run cleanly on Ctrl-C; pytest must stop too
            raise KeyboardInterrupt
        return entry.result


def set_of_logs(folder: Path) -> set[Path]:
    return set(folder.glob("*.mcap")) if folder.is_dir() else set()


def _pids(bench: Any, reports: dict[str, dict]) -> dict[str, int | None]:
    pids: dict[str, int | None] = {}
    for role in ("ecu", "plant"):
        ep = getattr(bench, role, None)
        pid = reports.get(role, {}).get("pid") or (getattr(ep, "pid", None) if ep is not None else None)
        if pid is not None:
            pids[role] = pid
    embedded = getattr(bench, "embedded", None)
    if embedded is not None:
        pids["bus"] = embedded.pid
    return pids


def _safe_name(nodeid: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", nodeid).strip("_")[:120] or "test"


@pytest.fixture
def hil_bench(request: pytest.FixtureRequest) -> HilBench:
    """Run bench profiles from a test: ``hil_bench.run("bench_profiles/x.toml") -> BenchResult``."""
    config = request.config
    out = config.getoption("hil_out") or config.getini("hil_out")
    out_dir = None
    if out:
        base = Path(out)
        if not base.is_absolute():
            base = (config.invocation_params.dir if config.getoption("hil_out") else config.rootpath) / base
        out_dir = base / _safe_name(request.node.nodeid)
    runs = request.node.stash.setdefault(_RUNS_KEY, [])
    return HilBench(config.rootpath, config.stash.get(_BUS_KEY, None), out_dir,
                    lambda: request.getfixturevalue("tmp_path") / "hil", runs, request.node)


# ---------------------------------------------------------------- the report

@pytest.hookimpl(wrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo[None]) -> Any:
    rep = yield
    runs = item.stash.get(_RUNS_KEY, None)
    if not rep.failed or not runs:
        return rep
    exc = call.excinfo.value if call.excinfo is not None else None
    if exc is not None and getattr(exc, _MARK, False):
        # the bench's own error says what is wrong; the bench's frames would only hide it
        text = f"hil bench error ({type(exc).__name__}, hil exit {getattr(exc, 'exit_code', '?')}): {exc}"
        for entry in reversed(call.excinfo.traceback):
            if Path(str(entry.path)) == item.path:
                text += f"\n  at {entry.path}:{entry.lineno + 1}: {str(entry.statement).strip()}"
                break
        rep.longrepr = text
    rep.sections.append((f"hil bench runs ({rep.when})", "\n".join(e.details() for e in runs)))
    return rep


__all__ = ["BenchResult", "HilBench", "MetricNotFound", "hil_bench"]
