"""What a run settles before it starts: its log's name, the bus-load warning, CPU placement, the log's metadata."""

from __future__ import annotations

import importlib.metadata
import json
import platform
from datetime import datetime, timezone
from pathlib import Path

from rich.console import Console

from hil import __version__
from hil.affinity import Placement, plan
from hil.bench.endpoints import INTERNAL
from hil.can.bus import BusSpec
from hil.can.busload import nominal_load
from hil.outputs import claim
from hil.params import build_params
from hil.plant.registry import PLANTS
from hil.profile import Profile

#: the share of the bus the DBC's periodic frames may need before the bench warns
BUS_LOAD_BUDGET = 0.5


def log_path_for(log_path: Path | None, out_dir: Path, name: str, overwrite: bool = False) -> Path:
    """The given path (its folder made; an existing file only with overwrite: InputError otherwise), else
    OUT_DIR/<name>_<date>-<time>[_n].mcap, never an existing file."""
    if log_path is not None:
        claim(log_path, overwrite=overwrite, key="--log")
        log_path.parent.mkdir(parents=True, exist_ok=True)
        return log_path
    out_dir.mkdir(parents=True, exist_ok=True)
    stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
    path = out_dir / f"{name}_{stamp}.mcap"
    n = 1
    while path.exists():
        n += 1
        path = out_dir / f"{name}_{stamp}_{n}.mcap"
    return path


def warn_bus_load(console: Console, db, bitrate: float) -> None:
    """A warning where the DBC's periodic frames alone need more than the budget of the bus."""
    load = nominal_load(db, bitrate)
    if load > BUS_LOAD_BUDGET:
        console.print(f"[yellow]warning:[/] the DBC's periodic frames need {load:.0%} of "
                      f"{bitrate / 1e6:g} Mbit/s (worst case), above the 50 % budget")


def placement_for(ecu: str, plant: str, chain_cpu: int | None, cpu_slot: int) -> Placement | None:
    """Placed where the bench runs the whole relay (its own plant and ECU: always in lockstep), or on the
    CPU the user named; never with --chain-cpu off (-1)."""
    relay = ecu == INTERNAL and plant == INTERNAL
    placed = (chain_cpu is None and relay) or (chain_cpu is not None and chain_cpu >= 0)
    return plan(chain_cpu, cpu_slot) if placed else None


def versions() -> dict[str, str]:
    out = {"hil": __version__, "python": platform.python_version()}
    for dist in ("python-can", "cantools", "mcap", "numpy", "python-can-remote", "rich"):
        try:
            out[dist] = importlib.metadata.version(dist)
        except importlib.metadata.PackageNotFoundError:
            out[dist] = "?"
    return out


def torque_per_newton(p: Profile) -> float | None:
    """2·mu·R_eff of a wedge-brake plant (its parameters as the profile sets them), else None."""
    params_type = PLANTS.lookup(p.actuator, key="actuator").params_type  # type: ignore[attr-defined]
    params = build_params(params_type, p.plant.params, what=f"{p.actuator} plant")
    return params.brake_torque_per_newton  # type: ignore[attr-defined]


def run_metadata(p: Profile, spec: BusSpec, *, embedded: bool, lockstep: bool, ecu: str, plant: str,
                 placement: Placement | None, tpn: float | None) -> dict[str, str]:
    """The log's provenance: where, how and with what the run ran."""
    metadata = {"hil_version": __version__, "bus": str(spec), "embedded_bus": str(embedded).lower(),
                "mode": "lockstep" if lockstep else "realtime", "seed": str(p.seed),
                "overrides": json.dumps(list(p.overrides)), "profile": p.name, "profile_path": str(p.path),
                "actuator": p.actuator, "ecu": ecu, "plant": plant, "bitrate": f"{p.station.bitrate:g}",
                "frame_period_s": f"{p.plant.frame_period:g}", "started": datetime.now(timezone.utc).isoformat(),
                "host": platform.node()}
    if placement is not None:
        metadata["cpu_placement"] = placement.describe()
    if tpn is not None:  # brake torque = clamp force x this (2 mu R_eff), for tools that read the log alone
        metadata["torque_per_newton_m"] = f"{tpn:.9g}"
    metadata.update({f"version.{k}": v for k, v in versions().items()})
    return metadata


__all__ = ["BUS_LOAD_BUDGET", "log_path_for", "placement_for", "run_metadata", "torque_per_newton",
           "versions", "warn_bus_load"]
