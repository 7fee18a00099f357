"""hil.params: declared parameters, the one checker and its messages."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import pytest

from hil.bench.prepare import torque_per_newton as _torque_per_newton
from hil.errors import ProfileError
from hil.params import Params, build_params, limits_text, param, parameter_table
from hil.plant.base import PlantInput
from hil.plant.fixewb import FixewbParams, FixewbPlant
from hil.plant.iepb import IepbParams
from hil.profile import load_profile


@dataclass(frozen=True)
class Gains(Params):
    """A parameter set with one of each kind of limit, and a rule between two fields."""

    k: float = param(2.0, "1/s", "calibrated", "strictly positive")
    tau: float = param(0.0, "s", "assumed", "zero allowed", strict=False)
    duty: float = param(1.0, "1", "paper", "a fraction", maximum=1.0)
    ratio: float = param(0.5, "1", "assumed", "open interval", strict=True, maximum=1.0, strict_max=True)
    offset: float = param(0.0, "rad", "assumed", "any sign", minimum=-math.inf)
    below: float = param(-1.0, "N", "assumed", "at most zero", minimum=-math.inf, maximum=0.0)

    def _check(self) -> None:
        if not self.tau < self.k:
            raise ValueError(f"tau must be below k, got {self.tau!r} >= {self.k!r}")


@pytest.mark.parametrize("key, limits", [("k", "> 0"), ("tau", ">= 0"), ("duty", "in (0, 1]"), ("ratio", "in (0, 1)"),
                                         ("offset", "finite"), ("below", "<= 0")])
def test_limits_read_as_words(key, limits):
    meta = next(r for r in Gains.__dataclass_fields__.values() if r.name == key).metadata
    assert limits_text(meta) == limits


@pytest.mark.parametrize("changes, message", [
    ({"k": 0.0}, "k must be > 0 1/s, got 0.0"),
    ({"tau": -1e-3}, "tau must be >= 0 s, got -0.001"),
    ({"duty": 1.01}, "duty must be in (0, 1], got 1.01"),
    ({"ratio": 1.0}, "ratio must be in (0, 1), got 1.0"),
    ({"below": 0.5}, "below must be <= 0 N, got 0.5"),
    ({"offset": math.nan}, "offset must be finite, got nan"),
    ({"k": True}, "k must be a number, got bool True"),
    ({"k": "2"}, "k must be a number, got str '2'"),
    ({"tau": 3.0}, "tau must be below k, got 3.0 >= 2.0"),
])
def test_the_checker_names_the_parameter_its_limits_and_unit(changes, message):
    with pytest.raises(ValueError) as info:
        Gains(**changes)
    assert str(info.value) == message


def test_values_are_coerced_to_float_and_the_boundaries_are_inclusive_where_declared():
    g = Gains(k=3, tau=0, duty=1, offset=-7, below=0)
    assert all(type(getattr(g, f)) is float for f in ("k", "tau", "duty", "offset", "below"))


def test_build_params_names_the_bad_key_and_lists_the_valid_ones():
    assert build_params(Gains, {"k": 4.0}, what="test").k == 4.0  # type: ignore[attr-defined]
    with pytest.raises(ProfileError) as info:
        build_params(Gains, {"gain": 1.0}, what="test")
    assert info.value.key == "gain" and "k, tau, duty" in str(info.value)
    with pytest.raises(ProfileError) as info:
        build_params(Gains, {"tau": 1.0, "ratio": 2.0}, what="test")
    assert info.value.key == "ratio" and "invalid test parameter: ratio must be in (0, 1)" in str(info.value)


def test_an_unknown_source_is_refused_and_the_table_lists_every_field():
    with pytest.raises(ValueError, match="source"):
        param(1.0, "V", "guessed", "no such source")
    rows = parameter_table(Gains)
    assert [r["name"] for r in rows] == ["k", "tau", "duty", "ratio", "offset", "below"]
    assert rows[0] == {"name": "k", "default": 2.0, "unit": "1/s", "source": "calibrated", "note": "strictly positive"}


# -- plant constants read from the parameters, not from a built model -------------------------------------
def test_brake_torque_per_newton_is_a_property_of_the_plant_parameters():
    p = FixewbParams(pad_friction=0.3)
    assert p.brake_torque_per_newton == 2 * 0.3 * 0.15
    plant = FixewbPlant(p)
    for _ in range(200):
        plant.step(PlantInput(1.0, True), 1e-3)
    assert plant.clamp_force > 1.0 and plant.brake_torque() == plant.clamp_force * p.brake_torque_per_newton
    assert IepbParams().brake_torque_per_newton is None
    profiles = Path(__file__).resolve().parents[1] / "bench_profiles"
    assert _torque_per_newton(load_profile(profiles / "fixewb_step_400.toml")) == 2 * 0.25 * 0.15
    assert _torque_per_newton(load_profile(profiles / "fixewb_step_400.toml", ["plant.pad_friction=0.3"])) == 0.09
    assert _torque_per_newton(load_profile(profiles / "iepb_smc_492.toml")) is None
