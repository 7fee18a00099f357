"""The generated-profile writer reads back with tomllib to the same data."""

from __future__ import annotations

import tomllib

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hil.toml_out import dumps

scalars = st.one_of(st.booleans(), st.integers(-10**9, 10**9), st.floats(allow_nan=False, allow_infinity=False),
                    st.text(max_size=20))
keys = st.from_regex(r"[a-z][a-z0-9_]{0,10}", fullmatch=True)
leaf = st.dictionaries(keys, st.one_of(scalars, st.lists(scalars, max_size=3)), max_size=4)
tables = st.dictionaries(keys, st.one_of(leaf, st.lists(leaf.filter(bool), min_size=1, max_size=3)), max_size=4)


@settings(max_examples=60, deadline=None)
@given(st.dictionaries(keys, st.one_of(scalars, leaf), max_size=3), tables)
def test_round_trip(top, nested):
    data = {**top, **{k: v for k, v in nested.items() if k not in top}}
    assert tomllib.loads(dumps(data, comment="generated\nby a test")) == data


def test_profile_shape():
    data = {"profile": {"name": "x", "duration": "10 s"}, "ecu": {"controller": "cascade", "cascade": {"kp": 0.5}},
            "requests": [{"at": "0.5 s", "mode": "apply", "signal": {"shape": "step", "amplitude": "400 Nm"}}]}
    text = dumps(data)
    assert "[ecu.cascade]" in text and "[[requests]]" in text and "[requests.signal]" in text
    assert tomllib.loads(text) == data


def test_refuses_what_it_cannot_write():
    with pytest.raises(TypeError):
        dumps({"a": float("nan")})
    with pytest.raises(TypeError):
        dumps({"a": object()})
