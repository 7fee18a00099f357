"""Frames sent in a block written at once, where the bus can (the embedded bus's client): a tick's frames
in one write, one wake-up of the server. Any other bus sends them one by one, as it always does."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import can


@contextlib.contextmanager
def batch(bus: can.BusABC) -> Iterator[None]:
    """Hold the frames sent in the block and write them at once where the bus can (the embedded bus)."""
    hold = getattr(bus, "batch", None)
    if hold is None:
        yield
        return
    with hold():
        yield


__all__ = ["batch"]
