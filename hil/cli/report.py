"""`hil report`: being built this session (scaffold so the CLI lists it)."""

from __future__ import annotations

import argparse

from hil.errors import InputError


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("report", help="(not built yet)", description=__doc__)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    raise InputError("hil report is not built yet")
