"""Frames sent in a block written at once, where the bus can (the embedded bus's client): a tick's frames
in one write, one wake-up of the server. Any other bus sends them one by one, as it always does."""

from __future__ import annotations

import contextlib
import can


_AS_THEY_GO = contextlib.nullcontext()  # (reusable: a bus without batching sends each frame at once)


def batch(bus: can.BusABC) -> contextlib.AbstractContextManager[None]:
    """Hold the frames sent in the block and write them at once where the bus can (the embedded bus)."""
    hold = getattr(bus, "batch", None)
    return _AS_THEY_GO if hold is None else hold()


__all__ = ["batch"]
