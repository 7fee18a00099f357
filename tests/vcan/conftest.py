"""The vcan stage's tests: they need a real SocketCAN vcan0 and run inside the qemu guest
that `tests/vcan/run-in-qemu.sh` boots.

On a machine without SocketCAN (these machines: no AF_CAN in the kernel) every test here
is skipped with the reason, so the normal suite stays green and never boots qemu. Inside
the guest (HIL_VCAN_GUEST=1, set by the guest init) a missing vcan0 is an error, not a
skip: the stage must not pass by running nothing.
"""

from __future__ import annotations

import os
import socket
from pathlib import Path

import pytest
from vcan_helpers import Figures

IN_GUEST = os.environ.get("HIL_VCAN_GUEST") == "1"


def _socketcan_problem() -> str | None:
    """Why SocketCAN's vcan0 cannot be used here, or None when it can."""
    if not hasattr(socket, "AF_CAN"):
        return "this Python has no socket.AF_CAN"
    try:
        socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW).close()
    except OSError as exc:
        return f"no SocketCAN in this kernel ({exc.strerror or exc})"
    if not os.path.exists("/sys/class/net/vcan0"):
        return "no vcan0 interface"
    return None


def pytest_collection_modifyitems(config, items):
    if IN_GUEST or _socketcan_problem() is None:
        return
    skip = pytest.mark.skip(reason=f"vcan stage: {_socketcan_problem()}; run tests/vcan/run-in-qemu.sh")
    here = Path(__file__).parent
    for item in items:
        if here in Path(str(item.fspath)).parents:
            item.add_marker(skip)


@pytest.fixture(scope="session", autouse=True)
def _socketcan_here():
    """Inside the guest the tests must run: a vcan0 that is not there fails them (not a skip)."""
    problem = _socketcan_problem()
    if problem is not None:
        pytest.fail(f"inside the vcan guest, but SocketCAN is not usable: {problem}", pytrace=False)


@pytest.fixture(scope="session")
def figures() -> Figures:
    results = os.environ.get("HIL_VCAN_RESULTS")
    return Figures(Path(results) / "figures.jsonl" if results else None)
