"""Endpoint kinds have one name, internal/external, as `hil run --ecu/--plant` says."""

from __future__ import annotations

import pytest

from hil.bench.endpoints import EXTERNAL, INTERNAL, KINDS, make_endpoint
from hil.cli.main import build_parser


def test_kinds_are_the_clis_choices():
    parser = build_parser()
    run = next(a for a in parser._subparsers._group_actions[0].choices["run"]._actions if a.dest == "ecu")
    assert tuple(run.choices) == KINDS == (INTERNAL, EXTERNAL)


@pytest.mark.parametrize("role", ["ecu", "plant"])
def test_make_endpoint_gives_each_kind_its_name(role):
    internal, external = make_endpoint(role, INTERNAL), make_endpoint(role, EXTERNAL)
    assert (internal.kind, external.kind) == ("internal", "external")
    assert (str(internal), str(external)) == (f"virtual {role}", f"external {role}")  # as the messages say
    with pytest.raises(NotImplementedError, match=f"cannot kill an external {role}"):
        external.kill()


def test_an_unknown_kind_or_role_is_refused():
    with pytest.raises(ValueError, match="internal, external"):
        make_endpoint("ecu", "virtual")
    with pytest.raises(ValueError, match="role"):
        make_endpoint("gateway", INTERNAL)
