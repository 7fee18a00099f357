"""What `hil identify` reads from a log: the input and output of a transfer-function fit, or the
command and sensor frames of a physical fit, checked so that bad input is one line (exit 2).

Input and output may come from different messages: the input is read at the output's stamps
(the newest input sample at or before each for `zoh`, linear between samples for `foh`). In a
bench log both come from the same tick and share their stamps, so nothing is interpolated there.
Message and signal names of a physical fit are the bench's role map (hil.can.roles): the
command's duty and enable, the sensors' angle and current, the force where the log has it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hil.can.roles import DEFAULT_ROLES
from hil.errors import InputError
from hil.identify.physical import Commands, Run, plant_steps
from hil.identify.signals import Signal, need_motion, need_samples, read_signals
from hil.log.reader import RunLogReader

#: fewest samples a fit may have per coefficient it estimates (and at least MIN_SAMPLES)
SAMPLES_PER_COEFFICIENT = 5
MIN_SAMPLES = 20


def _name(role: str, field: str) -> str:
    r = DEFAULT_ROLES[role]
    return f"{r.message}.{r.signals[field]}"


def tf_data(path: Path, input_name: str, output_name: str, start: float | None, stop: float | None,
            intersample: str, coefficients: int, dead_zone: float | None = None) -> tuple[Signal, Signal]:
    """(input at the output's stamps, output), both in the window [start, stop] s.

    dead_zone: the input counted from this value, and 0 below it (the FIXEWB's pads press only past
    contact: its G(s) is of the angle past the gap, and nothing moves the force inside the gap)."""
    got = read_signals(path, [("--input", input_name), ("--output", output_name)])
    u, y = got[input_name], got[output_name].window(start, stop)
    if dead_zone is not None:
        u = Signal(u.name, u.t, np.maximum(u.y, dead_zone) - dead_zone, u.unit)
    need_samples(y, max(MIN_SAMPLES, SAMPLES_PER_COEFFICIENT * coefficients), path, "--output",
                 f"{coefficients} coefficients")
    if intersample == "foh":
        at = np.interp(y.t, u.t, u.y)
    else:
        idx = np.searchsorted(u.t, y.t, side="right") - 1
        if (idx < 0).any():  # output samples before the first input sample: no input known there
            keep = idx >= 0
            y = Signal(y.name, y.t[keep], y.y[keep], y.unit)
            idx = idx[keep]
            need_samples(y, MIN_SAMPLES, path, "--output", "a fit once the input has begun")
        at = u.y[idx]
    ui = Signal(u.name, y.t, at, u.unit)
    need_motion(ui, path, "--input")
    return ui, y


def run_data(path: Path, timeout: float) -> Run:
    """The plant's step grid and inputs, and the sensors to match, from a log's decoded frames."""
    with RunLogReader(path) as reader:
        topics = reader.topics()
    has_force = bool(topics.get(f"/can/{DEFAULT_ROLES['force'].message}"))
    has_enable = "enable" in DEFAULT_ROLES["command"].signals
    wanted = [("--fit", _name("command", "duty")), ("--fit", _name("sensors", "angle")),
              ("--fit", _name("sensors", "current"))]
    if has_enable:
        wanted.append(("--fit", _name("command", "enable")))
    if has_force:
        wanted.append(("--fit", _name("force", "force")))
    got = read_signals(path, wanted)
    duty = got[_name("command", "duty")]
    scale = DEFAULT_ROLES["command"].scale.get("duty", 1.0) / 100.0  # percent on the bus, a fraction to the plant
    enable = got.get(_name("command", "enable"))
    en = np.interp(duty.t, enable.t, enable.y) if enable is not None else np.ones(len(duty.t))
    cmd = Commands(t=duty.t, duty=duty.y * scale, enable=np.round(en) != 0)
    if float(np.ptp(cmd.duty)) == 0.0 and len(set(cmd.enable.tolist())) < 2:
        need_motion(duty, path, "--fit")
    sensors = {"angle": got[_name("sensors", "angle")], "current": got[_name("sensors", "current")]}
    if has_force:
        sensors["force"] = got[_name("force", "force")]
    grid = sensors["angle"].t
    need_samples(sensors["angle"], MIN_SAMPLES, path, "--fit", "re-simulating the plant")
    return Run(grid=grid, steps=plant_steps(grid, cmd, timeout), sensors=sensors)


def check_window(run: Run, start: float | None, stop: float | None, params: int, path: Path) -> None:
    """InputError if the window leaves too few sensor samples for `params` parameters."""
    sig = run.sensors["angle"].window(start, stop)
    need_samples(sig, max(MIN_SAMPLES, SAMPLES_PER_COEFFICIENT * params), path, "--from",
                 f"fitting {params} parameter(s)")


def log_profile(path: Path) -> tuple[str, Path | None] | None:
    """The profile a bench log carries (its text, and where it was read from), or None (an imported log)."""
    with RunLogReader(path) as reader:
        meta = reader.metadata.get("hil", {})
        for name, media_type, data in reader.attachments:
            if media_type == "application/toml" or name.endswith(".toml"):
                origin = meta.get("profile_path")
                return data.decode("utf-8"), Path(origin) if origin else None
    return None


def ensure_file(path: Path, flag: str) -> None:
    if not Path(path).is_file():
        raise InputError("file not found", file=str(path), key=flag, expected="an MCAP run log")


__all__ = ["tf_data", "run_data", "check_window", "log_profile", "ensure_file", "SAMPLES_PER_COEFFICIENT",
           "MIN_SAMPLES"]
