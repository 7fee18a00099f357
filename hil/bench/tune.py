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
plant and sensors; one relay request; no verdicts but no faults) is written next to the
log, run through the normal runner, and logged like any run.
"""

from __future__ import annotations

import copy
import math
import tomllib
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path

from hil.bench.prepare import torque_per_newton
from hil.bench.runner import BenchRun, RunOptions, RunResult
from hil.bench.tuning import relay_oscillation, zn_gains_from_relay
from hil.errors import EXIT_PASS, HilError, InputError
from hil.profile import Profile, load_profile
from hil.toml_out import dumps

#: CascadeParams names of the torque PID's gains (the ECU's; the bench writes them, never imports them)
TORQUE_GAIN_KEYS = ("torque_kp", "torque_ki", "torque_kd")
#: the experiment's relay, written into the derived profile's [ecu.relay]: amplitude d in the
#: torque PID's output unit (rad of drive-shaft angle reference), hysteresis in N m
RELAY_DEFAULTS = {"amplitude": 2.0, "hysteresis": 0.2}


@dataclass
class TuneResult:
    run: RunResult
    amplitude: float  # N m, of the brake-torque oscillation
    period: float  # s
    relay: float  # d, in the torque PID's output unit (rad of shaft-angle reference)
    ku: float
    gains: tuple[float, float, float]
    rule: str
    written: Path | None = None


class TuneError(HilError):
    """The relay run did not oscillate in a way the gains can be read from."""


def relay_profile_data(p: Profile, *, level: float, relay: float, hysteresis: float, duration: float) -> dict:
    """The user's profile turned into the relay experiment."""
    data = tomllib.loads(p.text)
    data = copy.deepcopy(data)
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
    return data


def tuned_profile_data(p: Profile, gains: tuple[float, float, float]) -> dict:
    data = copy.deepcopy(tomllib.loads(p.text))
    if "station" in data and "dbc" in data["station"]:
        data["station"]["dbc"] = str(p.station.dbc)
    cascade = data.setdefault("ecu", {}).setdefault("cascade", {})
    for k, v in zip(TORQUE_GAIN_KEYS, gains):
        cascade[k] = float(f"{v:.6g}")
    return data


def run_tuning(profile_path: Path, opts: RunOptions, *, level: float, relay: float, hysteresis: float,
               duration: float, rule: str, write: Path | None) -> TuneResult:
    p = load_profile(profile_path)
    tpn = torque_per_newton(p)
    if tpn is None:
        raise InputError(f"actuator '{p.actuator}' has no brake torque to tune on", file=str(p.path),
                         key="profile.actuator", expected="a wedge brake (fixewb)")
    opts.out_dir.mkdir(parents=True, exist_ok=True)
    derived = opts.out_dir / f"{p.name}_relay.toml"
    derived.write_text(dumps(relay_profile_data(p, level=level, relay=relay, hysteresis=hysteresis,
                                                duration=duration),
                             comment=f"Derived by `hil tune` from {p.path} on {datetime.now():%Y-%m-%d %H:%M}."))
    # the derived profile lives in the output folder and names the original's DBC by its absolute path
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
        a, tu = relay_oscillation(t[keep], force[keep] * tpn)
    except ValueError as exc:
        raise TuneError(f"{exc} in the relay run: make it longer (--duration) or the relay larger (--relay); "
                        f"log: {result.log_path}") from None
    if not (math.isfinite(a) and math.isfinite(tu) and a > 0 and tu > 0):
        raise TuneError(f"no sustained oscillation in the relay run (amplitude {a}, period {tu}): raise the relay "
                        f"amplitude or the run duration; log: {result.log_path}")
    gains = zn_gains_from_relay(relay, a, tu, rule)
    ku = 4.0 * relay / (math.pi * a)
    written = None
    if write is not None:
        write.write_text(dumps(tuned_profile_data(p, gains), comment=(
            f"{p.name} with torque-PID gains from `hil tune` ({datetime.now():%Y-%m-%d %H:%M}):\n"
            f"relay d = {relay:g}, oscillation a = {a:.4g} N m, Tu = {tu:.4g} s, Ku = {ku:.4g}, rule {rule}.")))
        written = write
    return TuneResult(run=result, amplitude=a, period=tu, relay=relay, ku=ku, gains=tuple(map(float, gains)),
                      rule=rule, written=written)


__all__ = ["run_tuning", "TuneResult", "TuneError", "relay_profile_data", "tuned_profile_data", "RELAY_DEFAULTS"]
