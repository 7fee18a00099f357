"""The plants against an independent solution of their equations (scipy solve_ivp, events at every
stick, slip and contact; benchmarks/plant_speed.py): within the sensors' resolution at 1 ms frames."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("scipy")

from benchmarks.plant_speed import (  # noqa: E402
    ANGLE_RESOLUTION,
    FORCE_RESOLUTION,
    FRAME,
    FixewbReference,
    IepbReference,
    _inputs,
    solve_reference,
    step_plant,
)
from hil.plant.fixewb import FixewbParams  # noqa: E402
from hil.plant.iepb import IepbParams  # noqa: E402


def _errors(name, model, schedule, t_end):
    frames = round(t_end / FRAME)
    _wall, angle, force = step_plant(name, _inputs(schedule, frames))
    sol = solve_reference(model, schedule, frames * FRAME)
    y = sol(FRAME * np.arange(1, frames + 1))
    return (float(np.max(np.abs(angle - model.angle(y)))), float(np.max(np.abs(force - model.force(y)))),
            [kind for _, kind in sol.events], model, y)


def test_iepb_full_duty_apply_through_the_gap_into_the_clamp_matches_the_reference():
    angle_err, force_err, events, model, y = _errors("iepb", IepbReference(IepbParams()), ((0.0, 1.0, True),), 0.15)
    assert events == ["slip +", "contact"]          # breakaway, then the pads touch at 47 rad
    assert model.force(y)[-1] > 1000.0              # well into the clamp
    assert angle_err < 0.1 * ANGLE_RESOLUTION
    assert force_err < 0.1 * FORCE_RESOLUTION


def test_fixewb_apply_short_and_reverse_matches_the_reference():
    schedule = ((0.0, 1.0, True), (0.3, 0.0, True), (0.4, -0.6, True))
    angle_err, force_err, events, model, y = _errors("fixewb", FixewbReference(FixewbParams()), schedule, 0.55)
    assert events == ["slip +", "contact", "stick", "slip -"]  # the short stops it; reversed, it slips back
    assert model.angle(y)[-1] > FixewbParams().gap_angle     # still past contact: G(s) sees the whole run
    assert angle_err < ANGLE_RESOLUTION
    assert force_err < FORCE_RESOLUTION


def test_the_reference_agrees_with_itself_across_methods():
    """Radau and DOP853 at rtol 1e-10 on the same hybrid model: the reference is converged far below the plant's error."""
    model = FixewbReference(FixewbParams())
    schedule = ((0.0, 1.0, True), (0.3, 0.0, True), (0.4, -0.6, True))
    times = FRAME * np.arange(1, 551)
    a = solve_reference(model, schedule, 0.55)(times)
    b = solve_reference(model, schedule, 0.55, method="DOP853")(times)
    assert np.max(np.abs(model.angle(a) - model.angle(b))) < 1e-6
    assert np.max(np.abs(model.force(a) - model.force(b))) < 1e-5
