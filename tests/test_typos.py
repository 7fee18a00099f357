"""A misspelt key is named as the typo it is (hil/typos.py): a required key written wrong is reported on the
line the user wrote, with the key it was meant to be, not as "missing"."""

from __future__ import annotations

import textwrap
from pathlib import Path

import pytest

from hil.cli.main import main
from hil.errors import ProfileError
from hil.profile import load_profile
from hil.typos import closest, did_you_mean, stray_for

GOOD = """
[profile]
name = "t"
duration = "1 s"

[ecu]
controller = "smc"

[[requests]]
at = "0.1 s"
mode = "apply"
target = "492 rad"

[[verdicts]]
metric = "final_angle_error"
max = "0.5 rad"
"""


def write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "p.toml"
    p.write_text(textwrap.dedent(text))
    return p


@pytest.mark.parametrize(("old", "new", "typo", "meant", "line"), [
    ('duration = "1 s"', 'durration = "1 s"', "profile.durration", "profile.duration", 4),
    ('at = "0.1 s"', 'att = "0.1 s"', "requests[0].att", "requests[0].at", 10),
    ('mode = "apply"', 'mdoe = "apply"', "requests[0].mdoe", "requests[0].mode", 11),
    ('metric = "final_angle_error"', 'Metric = "final_angle_error"', "verdicts[0].Metric", "verdicts[0].metric",
     15),
])
def test_a_misspelt_required_key_is_named_with_the_key_it_meant(tmp_path, old, new, typo, meant, line):
    with pytest.raises(ProfileError) as ei:
        load_profile(write(tmp_path, GOOD.replace(old, new)))
    msg = str(ei.value)
    assert ei.value.key == typo and ei.value.line == line, msg
    assert f"key '{typo}': unknown key; did you mean '{meant.rsplit('.', 1)[1]}'?" in msg
    assert f"required '{meant}' is missing" in msg
    assert "\n" not in msg


def test_a_missing_key_with_no_typo_near_it_is_still_missing(tmp_path):
    with pytest.raises(ProfileError) as ei:
        load_profile(write(tmp_path, GOOD.replace('duration = "1 s"\n', 'seed = 3\n')))
    assert str(ei.value).endswith("key 'profile.duration': missing (expected a time with its unit)")


def test_the_cli_prints_the_typo_on_one_line(tmp_path, capsys):
    rc = main(["check", str(write(tmp_path, GOOD.replace('duration = "1 s"', 'durration = "1 s"')))])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1
    assert "p.toml:4: key 'profile.durration': unknown key; did you mean 'duration'?" in err


def test_a_misspelt_optional_key_gets_a_suggestion_beside_the_list(tmp_path):
    with pytest.raises(ProfileError) as ei:
        load_profile(write(tmp_path, GOOD.replace('name = "t"', 'name = "t"\nsed = 3')))
    msg = str(ei.value)
    assert "key 'profile.sed': unknown key; did you mean 'seed'? (expected one of" in msg


def test_closest_folds_case_and_ignores_what_is_not_alike():
    assert closest("duration", ["durration", "seed"]) == "durration"
    assert closest("DURATION", ["duration"]) == "duration"
    assert closest("stop", ["start", "kind"]) is None
    # a key that is valid here is never taken for the typo of a missing one
    assert stray_for("target", ["target_type", "targte"], valid=["target_type"]) == "targte"
    assert stray_for("mode", ["model"], valid=["model"]) is None
    assert did_you_mean("metirc", ["metric", "max"]) == "; did you mean 'metric'?"
    assert did_you_mean("zzz", ["metric"]) == ""
