"""`hil tune`: a relay auto-tuning experiment on the plant, over the bus, and the gains it gives.

Why a relay experiment (Åström-Hägglund) and not Ziegler-Nichols' ultimate-gain search:
the relay finds the same ultimate point (Ku, Tu) in one run with a bounded, known
oscillation amplitude, where the gain search drives the loop to the edge of
instability step by step, on a real rig as on the bench. The ECU's `relay` controller
closes the torque loop through a relay of amplitude d (the inner speed and position
loops stay active); the bench logs the clamp force, turns it into brake torque, reads
the oscillation's amplitude a and period Tu from its last cycles, and
Ku = 4 d / (pi a); Ziegler-Nichols' rules give the PID gains.

The experiment is an ordinary run: a profile derived from the user's (same station,
plant and sensors; one relay request; no faults; one verdict, no ECU fault) is written to a
temporary folder (gone on every path), run through the normal runner and logged like any run.

Ziegler-Nichols gains are a starting point, not a guarantee: on the FIXEWB's plant the
no-overshoot rule settles a 400 N m step in 6.7 s where the profile asks 6 s. So the tuned
profile is run before it is written (lockstep where the profile allows, else in real time,
with the virtual ECU and plant) and judged by the profile's own verdicts; only a profile that
passes them is written. `rule="auto"` tries the rules from the gentlest (no-overshoot,
some-overshoot, classic) and writes the first that passes; a named rule is written only if it
passes. The written profile has its own name (the output file's stem, or `<name>_tuned`).
"""

from __future__ import annotations

import copy
import math
import shutil
import tempfile
import tomllib
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path

from hil.bench.prepare import torque_per_newton
from hil.bench.runner import BenchRun, RunOptions, RunResult
from hil.bench.tuning import relay_oscillation, zn_gains_from_relay
from hil.errors import EXIT_PASS, HilError, InputError
from hil.faults import realtime_only
from hil.outputs import claim
from hil.profile import Profile, load_profile
from hil.toml_out import dumps

#: CascadeParams names of the torque PID's gains (the ECU's; the bench writes them, never imports them)
TORQUE_GAIN_KEYS = ("torque_kp", "torque_ki", "torque_kd")
#: the experiment's relay, written into the derived profile's [ecu.relay]: amplitude d in the
#: torque PID's output unit (rad of drive-shaft angle reference), hysteresis in N m
RELAY_DEFAULTS = {"amplitude": 2.0, "hysteresis": 0.2}
#: the rules `auto` tries, gentlest first (hil.bench.tuning.ZN_RULES)
AUTO_RULES = ("no-overshoot", "some-overshoot", "classic")


@dataclass
class RuleCheck:
    """One rule's gains, run in the user's profile and judged by its verdicts."""

    rule: str
    gains: tuple[float, float, float]
    result: RunResult

    @property
    def passed(self) -> bool:
        return self.result.exit_code == EXIT_PASS

    def failures(self) -> str:
        """What failed, one line: the verdicts (`torque_settling_time 6.695 s <= 6 FAIL`) or the run's error."""
        if self.result.error:
            return f"{self.result.outcome}: {self.result.error}"
        return "; ".join(f"{v.metric} {v.value:.4g} {v.unit} {v.limits_text()} FAIL"
                         for v in self.result.verdicts if not v.passed) or self.result.outcome


@dataclass
class TuneResult:
    run: RunResult
    amplitude: float  # N m, of the brake-torque oscillation
    period: float  # s
    relay: float  # d, in the torque PID's output unit (rad of shaft-angle reference)
    ku: float
    gains: tuple[float, float, float]
    rule: str  # the rule of `gains`: the one that passed, else the last tried
    written: Path | None = None
    #: each rule tried, in order, with its verification run (the log of a passing one is kept in the out folder)
    checks: list[RuleCheck] = field(default_factory=list)
    name: str = ""  # the tuned profile's name

    @property
    def passed(self) -> bool:
        return any(c.passed for c in self.checks)


class TuneError(HilError):
    """The relay run did not oscillate in a way the gains can be read from."""


def relay_profile_data(p: Profile, *, level: float, relay: float, hysteresis: float, duration: float) -> dict:
    """The user's profile turned into the relay experiment (its faults left out: they would spoil the cycles)."""
    data = copy.deepcopy(tomllib.loads(p.text))
    prof = data.setdefault("profile", {})
    prof["name"] = f"{p.name}_relay"
    prof["description"] = f"relay auto-tuning experiment derived from {p.path.name}"
    prof["duration"] = f"{duration:g} s"
    station = data.setdefault("station", {})
    station["dbc"] = str(p.station.dbc)  # absolute: the derived profile lives elsewhere
    ecu = data.setdefault("ecu", {})
    ecu["controller"] = "relay"
    ecu["relay"] = {**ecu.get("relay", {}), "amplitude": float(relay), "hysteresis": float(hysteresis)}
    data["requests"] = [{"at": "0.5 s", "mode": "apply", "target_type": "brake_torque", "controller": "relay",
                         "target": f"{level:g} Nm"}]
    data["verdicts"] = [{"metric": "ecu_faults", "max": 0}]
    data.pop("faults", None)
    return data


def tuned_name(p: Profile, write: Path | None) -> str:
    """The tuned profile's own name: the output file's stem, unless that is the original's name."""
    return write.stem if write is not None and write.stem != p.name else f"{p.name}_tuned"


def tuned_profile_data(p: Profile, gains: tuple[float, float, float], *, name: str | None = None,
                       rule: str | None = None) -> dict:
    """The user's profile with the torque-PID gains, under its own name (default `<name>_tuned`)."""
    data = copy.deepcopy(tomllib.loads(p.text))
    if "station" in data and "dbc" in data["station"]:
        data["station"]["dbc"] = str(p.station.dbc)
    prof = data.setdefault("profile", {})
    prof["name"] = name or f"{p.name}_tuned"
    tuned = f"torque PID tuned by `hil tune` from {p.name}" + (f" (Ziegler-Nichols {rule})" if rule else "")
    prof["description"] = f"{p.description}; {tuned}" if p.description else tuned
    cascade = data.setdefault("ecu", {}).setdefault("cascade", {})
    for k, v in zip(TORQUE_GAIN_KEYS, gains):
        cascade[k] = float(f"{v:.6g}")
    return data


def run_tuning(profile_path: Path, opts: RunOptions, *, level: float, relay: float, hysteresis: float,
               duration: float, rule: str, write: Path | None, overwrite: bool = False) -> TuneResult:
    """Relay run, gains, each rule's profile verified in a run (`rule` "auto": the first that passes is
    taken); the profile is written to `write` only if it passed (an existing file only with overwrite: refused
    before the relay run). Temporary profiles are gone on every path."""
    if write is not None:
        claim(write, overwrite=overwrite, key="--write", source=profile_path)
    p = load_profile(profile_path)
    if torque_per_newton(p) is None:
        raise InputError(f"actuator '{p.actuator}' has no brake torque to tune on", file=str(p.path),
                         key="profile.actuator", expected="a wedge brake (fixewb)")
    opts.out_dir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="hil-tune-") as tmp:
        result, a, tu = _relay_run(p, opts, Path(tmp), level=level, relay=relay, hysteresis=hysteresis,
                                   duration=duration)
        return tune_from(p, opts, Path(tmp), run=result, relay=relay, amplitude=a, period=tu, rule=rule, write=write)


def tune_from(p: Profile, opts: RunOptions, tmp: Path, *, run: RunResult, relay: float, amplitude: float,
              period: float, rule: str, write: Path | None) -> TuneResult:
    """The gains of a relay oscillation (d, a, Tu), each rule's profile run in `tmp` and judged by its verdicts;
    the first that passes is written to `write` (`rule` "auto": AUTO_RULES in turn, else that rule alone)."""
    a, tu = amplitude, period
    ku = 4.0 * relay / (math.pi * a)
    res = TuneResult(run=run, amplitude=a, period=tu, relay=relay, ku=ku, gains=(0.0, 0.0, 0.0), rule=rule,
                     name=tuned_name(p, write))
    lockstep = not realtime_only(p.faults)
    comment = f"relay d = {relay:g}, oscillation a = {a:.4g} N m, Tu = {tu:.4g} s, Ku = {ku:.4g}"
    for r in AUTO_RULES if rule == "auto" else (rule,):
        gains = tuple(map(float, zn_gains_from_relay(relay, a, tu, r)))
        text = dumps(tuned_profile_data(p, gains, name=res.name, rule=r), comment=(
            f"{p.name} with torque-PID gains from `hil tune` ({datetime.now():%Y-%m-%d %H:%M}):\n"
            f"{comment}, Ziegler-Nichols rule {r}.\nWritten after a {'lockstep' if lockstep else 'real-time'} "
            f"run of this profile passed its {len(p.verdicts)} verdicts."))
        check = _verify(text, r, gains, opts, tmp, res.name, lockstep)
        res.checks.append(check)
        res.gains, res.rule = gains, r
        if check.passed:
            if write is not None:
                write.write_text(text)
                res.written = write
            break
    return res


def _relay_run(p: Profile, opts: RunOptions, tmp: Path, *, level: float, relay: float, hysteresis: float,
               duration: float) -> tuple[RunResult, float, float]:
    """The relay experiment (its profile in `tmp`, its log in the out folder): the run, a [N m] and Tu [s]."""
    derived = tmp / f"{p.name}_relay.toml"
    derived.write_text(dumps(relay_profile_data(p, level=level, relay=relay, hysteresis=hysteresis,
                                                duration=duration),
                             comment=f"Derived by `hil tune` from {p.path} on {datetime.now():%Y-%m-%d %H:%M}."))
    # the derived profile lives in a temporary folder and names the original's DBC by its absolute path
    opts.allow_outside_paths = True
    bench = BenchRun(load_profile(derived, allow_outside_paths=True), opts)
    result = bench.run()
    if result.exit_code != EXIT_PASS:
        raise TuneError(f"the relay run did not complete cleanly ({result.outcome}: {result.error or 'a verdict failed'});"
                        f" log: {result.log_path}")
    t, force = bench.record.series["force"].arrays("force")
    off = bench.run_offset
    keep = (t >= off + 0.5) & (t <= off + duration)  # the relay phase; its second half is analysed
    if keep.sum() < 100:
        raise TuneError(f"too few force samples in the relay phase ({int(keep.sum())}); log: {result.log_path}")
    try:
        a, tu = relay_oscillation(t[keep], force[keep] * torque_per_newton(p))
    except ValueError as exc:
        raise TuneError(f"{exc} in the relay run: make it longer (--duration) or the relay larger (--relay); "
                        f"log: {result.log_path}") from None
    if not (math.isfinite(a) and math.isfinite(tu) and a > 0 and tu > 0):
        raise TuneError(f"no sustained oscillation in the relay run (amplitude {a}, period {tu}): raise the relay "
                        f"amplitude or the run duration; log: {result.log_path}")
    return result, a, tu


def _verify(text: str, rule: str, gains: tuple[float, float, float], opts: RunOptions, tmp: Path,
            name: str, lockstep: bool) -> RuleCheck:
    """The tuned profile run with the virtual ECU and plant, judged by its verdicts (in lockstep unless a fault
    needs real time). The log of a passing run is moved to the out folder; the others go with `tmp`."""
    path = tmp / f"{name}-{rule}.toml"
    path.write_text(text)
    prof = load_profile(path, allow_outside_paths=True)
    if opts.console is not None:
        opts.console.print(f"checking rule {rule}: {'a lockstep' if lockstep else 'a real-time'} run of the tuned "
                           f"profile against its {len(prof.verdicts)} verdicts", highlight=False, soft_wrap=True)
    vopts = RunOptions(out_dir=tmp, bus=None if lockstep else opts.bus, live=False, console=opts.console,
                       lockstep=lockstep, allow_outside_paths=True)
    result = BenchRun(prof, vopts).run()
    check = RuleCheck(rule, gains, result)
    if check.passed and result.log_path.exists():
        result.log_path = Path(shutil.move(result.log_path, opts.out_dir / result.log_path.name))
    return check


__all__ = ["run_tuning", "tune_from", "TuneResult", "TuneError", "RuleCheck", "relay_profile_data", "tuned_profile_data",
           "tuned_name", "RELAY_DEFAULTS", "AUTO_RULES"]
