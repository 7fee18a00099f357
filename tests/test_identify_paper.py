"""The FIXEWB paper's own identification workflow, end to end, holding the figures in
docs/bring-your-own-plant.md ("The paper's workflow"): G(s) identified from a lockstep run of the paper's
multistep input (Fig. 8's kind of data: 5 N of force-sensor noise, 0.002 rad on the shaft angle),
validated on its step and sine runs (Fig. 10-12), against eq. 10.

The bench's plant runs eq. 10, so getting eq. 10 back is a self-consistency check of the chain
(plant, sensors, frames, log, identification), not an agreement with the paper's rig; the docs say so.
Lockstep runs are deterministic (same frames, same noise), so the documented digits are held here.
The three runs simulate 151.5 s in the bench's own process (no bus, no parties as processes).
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from hil.cli.main import main

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "bring-your-own-plant.md"
NOISE = ["--set", "sensors.clamp_force.noise=5N", "--set", "sensors.shaft_angle.noise=0.002rad"]
#: what the docs' table says: tf_gain [N/(deg s^2)], tf_a1, tf_a0, the fit % on each run
DOCUMENTED = {"tf_gain": 1.50810, "tf_a1": 0.570956, "tf_a0": 0.749269,
              "fit_multistep": 96.94, "fit_step": 94.92, "fit_sine": 97.03}
EQ10 = {"tf_gain": 1.508, "tf_a1": 0.571, "tf_a0": 0.7492}


@pytest.fixture(scope="module")
def identified(tmp_path_factory):
    runs = tmp_path_factory.mktemp("paper")
    for shape in ("multistep", "step", "sine"):
        rc = main(["run", str(ROOT / "bench_profiles" / f"fixewb_validation_{shape}.toml"), "--lockstep", "--no-live",
                   "--log", str(runs / f"{shape}.mcap"), *NOISE])
        assert rc == 0, shape  # the profiles' verdicts (final force, torque) pass with eq. 10
    return runs


def test_the_documented_identification(identified, capsys):
    capsys.readouterr()
    rc = main(["identify", str(identified / "multistep.mcap"), "--input", "PLANT_Sensors.ShaftAngle",
               "--output", "PLANT_ClampForce.ClampForce", "--poles", "2", "--zeros", "0", "--dead-zone", "5.8623",
               "--initial", "zero", "--offset", "zero", "--validate", str(identified / "step.mcap"),
               "--validate", str(identified / "sine.mcap"), "--actuator", "fixewb", "--json"])
    out, err = capsys.readouterr()
    assert rc == 0, err
    got = json.loads(out)
    for k in ("tf_gain", "tf_a1", "tf_a0"):
        assert got["fixewb"][k] == pytest.approx(DOCUMENTED[k], rel=2e-5), k
        assert got["fixewb"][k] == pytest.approx(EQ10[k], rel=1e-3), k  # the plant's eq. 10, to 0.1 %
    fits = [got["fit_percent"]] + [v["fit_percent"] for v in got["validation"]]
    assert fits == pytest.approx([DOCUMENTED[f"fit_{s}"] for s in ("multistep", "step", "sine")], abs=0.006)


def test_the_docs_show_these_figures():
    text = DOC.read_text()
    section = text[text.index("### The paper's workflow"):]
    for k, v in DOCUMENTED.items():
        shown = f"{v:.2f}" if k.startswith("fit") else f"{v:.6g}"
        assert re.search(rf"\b{re.escape(shown)}\b", section), (k, shown)
