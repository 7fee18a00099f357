"""Fitted values into a profile (`hil identify --write`), and G(s) as the FIXEWB's own parameters.

The profile written is the run's own (the one a bench log carries, or `--profile`), its `[plant]`
table given the fitted values, so `hil run` of it repeats the experiment on the fitted model; a log
without one (an imported candump) gets a minimal profile of the actuator. The file is read back by
the profile loader before this returns: a profile the bench would refuse is never left behind.
"""

from __future__ import annotations

import copy
import math
import tomllib
from collections.abc import Mapping
from pathlib import Path

from hil.errors import InputError
from hil.identify.tf import TransferFunction
from hil.plant.registry import parameter_dimensions
from hil.profile import load_profile
from hil.toml_out import dumps
from hil.units import format_quantity

#: the FIXEWB's G(s) input is the drive-shaft angle past contact in degrees (docs/fixewb.md, eq. 10)
_PER_INPUT_UNIT_TO_PER_DEG = {"deg": 1.0, "rad": math.pi / 180.0}


def fixewb_tf_params(tf: TransferFunction, input_unit: str, output_unit: str) -> dict[str, float]:
    """A fitted 1 / (s^2 + a1 s + a0) (any gain) as the FIXEWB's tf_gain [N/(deg s^2)], tf_a1, tf_a0.

    The fit's gain is per unit of the logged input (the DBC's ShaftAngle is in rad); eq. 10's is per
    degree. The offset the fit estimated is where the pads touch, which the plant has as its gap.
    """
    if len(tf.den) != 3 or len(tf.num) != 1:
        raise InputError(f"the FIXEWB's G(s) has 2 poles and no zero, the fit has {len(tf.den) - 1} poles and "
                         f"{len(tf.num) - 1} zeros", key="--actuator", expected="--poles 2 --zeros 0")
    factor = _PER_INPUT_UNIT_TO_PER_DEG.get(input_unit)
    if factor is None or output_unit != "N":
        raise InputError(f"the FIXEWB's G(s) is from a shaft angle to a force, the fit is from [{input_unit}] to "
                         f"[{output_unit}]", key="--actuator",
                         expected="--input PLANT_Sensors.ShaftAngle --output PLANT_ClampForce.ClampForce")
    return {"tf_gain": tf.num[0] * factor, "tf_a1": tf.den[1], "tf_a0": tf.den[2]}


def _minimal(actuator: str, source: str) -> dict:
    return {"profile": {"name": f"{actuator}_identified", "actuator": actuator, "duration": "10 s",
                        "description": f"the {actuator} plant with parameters identified from {source}"}}


def profile_data(base: tuple[str, Path | None] | None, actuator: str, values: Mapping[str, float],
                 source: str) -> dict:
    """The base profile's data (or a minimal one) with `values` in its [plant] table, units as declared."""
    if base is None:
        data = _minimal(actuator, source)
    else:
        text, origin = base
        data = copy.deepcopy(tomllib.loads(text))
        have = data.get("profile", {}).get("actuator", "iepb")
        if have != actuator:
            raise InputError(f"the base profile is of actuator {have!r}, the fit is of {actuator!r}", key="--write",
                             expected=f"a {actuator} profile (--profile)")
        prof = data.setdefault("profile", {})
        prof["name"] = f"{prof.get('name', actuator)}_identified"
        station = data.get("station", {})
        if origin is not None and "dbc" in station and not Path(station["dbc"]).is_absolute():
            station["dbc"] = str((origin.parent / station["dbc"]).resolve())  # the written file lives elsewhere
    dims = parameter_dimensions(actuator)
    plant = data.setdefault("plant", {})
    for name, value in values.items():
        dim = dims.get(name)
        plant[name] = format_quantity(float(f"{value:.6g}"), dim) if dim else float(f"{value:.6g}")
    return data


def write_profile(out: Path, data: dict, comment: str) -> Path:
    """Write the profile and read it back through the loader (ProfileError if the bench would refuse it)."""
    out = Path(out)
    out.write_text(dumps(data, comment=comment))
    load_profile(out, allow_outside_paths=True)
    return out


__all__ = ["fixewb_tf_params", "profile_data", "write_profile"]
