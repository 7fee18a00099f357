"""hil.suite_columns: what the two suite tables share (issue 21, item 9): case names broken only at
their separators, parameter columns only where they vary and never a verdict's limit, drawn values
rounded."""

from __future__ import annotations

from hypothesis import given
from hypothesis import strategies as st

from hil.suite_columns import name_lines, param_text, varying_params

NAMES = st.lists(st.text("abcxyz0123456789=.", min_size=1, max_size=12), min_size=1, max_size=6).flatmap(
    lambda words: st.lists(st.sampled_from("-_"), min_size=len(words) - 1, max_size=len(words) - 1).map(
        lambda seps: "".join(w + s for w, s in zip(words, [*seps, ""]))))


@given(NAMES, st.integers(min_value=4, max_value=30))
def test_a_case_name_is_broken_only_after_a_separator(name, width):
    lines = name_lines(name, width)
    assert lines.replace("\n", "") == name
    for line in lines.split("\n")[:-1]:
        assert line[-1] in "-_", lines  # never inside a word
    for line in lines.split("\n"):  # a line too long is one word: nowhere to break it
        assert len(line) <= width or not any(sep in line[:-1] for sep in "-_"), lines


def test_case_names_break_at_dashes_first():
    assert name_lines("smc-target=300-screw_friction=0.25", 22) == "smc-target=300-\nscrew_friction=0.25"
    assert name_lines("iepb_bangbang_492", 22) == "iepb_bangbang_492"
    assert name_lines("fig14-17-fixewb_square_1200_long_name", 16) == "fig14-17-\nfixewb_square_\n1200_long_name"


def test_params_that_vary_and_are_no_verdict_limits():
    params = [{"verdicts[4].metric": "settling_time", "verdicts[4].max": "0.75 s", "plant.screw_friction": 0.2500369,
               "plant.supply_voltage": 13.5888}, {"verdicts[4].metric": "settling_time", "verdicts[4].max": "0.75 s",
                                                  "plant.screw_friction": 0.2417, "plant.supply_voltage": 10.9}]
    assert varying_params(params) == ["plant.screw_friction", "plant.supply_voltage"]
    assert varying_params([{"verdicts[1].min": "5 kN", "request.target": 300}, {"verdicts[1].min": "5 kN"}]) == [
        "request.target"]
    assert param_text(0.2500369046007245) == "0.25" and param_text(13.588855203878301) == "13.59"
    assert param_text(300) == "300" and param_text("450 rad") == "450 rad"
