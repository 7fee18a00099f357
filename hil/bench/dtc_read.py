"""The end-of-run DTC read: 0x19 0x02 (mask 0xFF) over a FedLink the bench's logger thread feeds.

Asked while the loop is still closed (before the plant stops): in real time right after the
last request, in lockstep after the last compared tick (the virtual ECU answers from its
lockstep loop, so the run's frames before the read stay as they were). The exchange goes on
the bus and into the log like every frame of the bench; the readout goes to `/diag/dtcs`.
Which ECU is asked: the one a `[diag]` section names, else the virtual ECU on its own IDs;
an external ECU without `[diag]` is not asked.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable, Iterator
from typing import Any

import can

from hil.bench.logger import BusLogger
from hil.diag.client import DiagClient, DiagRefused, DiagTimeout, DtcReadout, read_dtc_readout
from hil.diag.transport import FedLink
from hil.sections import DiagSection

TOPIC = "/diag/dtcs"
#: run time the DTCs of an external ECU are cleared at (its requests, rest bus and feedback running)
CLEAR_AT = 0.05


def diag_for(diag: DiagSection | None, ecu_internal: bool) -> DiagSection | None:
    """The UDS settings the run asks the ECU with, or None: not asked."""
    if diag is not None:
        return diag
    return DiagSection() if ecu_internal else None


def read_dtcs(diag: DiagSection, logger: BusLogger, send: Callable[[can.Message], Any],
              log_json: Callable[[str, int, dict], None]) -> DtcReadout:
    """Read the DTCs once through the logger's frames; log the readout. Never raises for a silent ECU."""
    with _tapped_link(diag, logger, send) as link:
        readout = read_dtc_readout(link, timeout=diag.timeout)
    log_json(TOPIC, time.time_ns() if logger.lockstep is None else _lockstep_stamp(logger), readout.as_log())
    return readout


def clear_dtcs(diag: DiagSection, logger: BusLogger, send: Callable[[can.Message], Any],
               log_event: Callable[..., None]) -> None:
    """Clear the ECU's DTCs (0x14) through the logger's frames, so that what the run's end reads is this
    run's: a persistent ECU keeps what the end of the last run left (its streams timing out). Logged as an
    event; an ECU that does not answer is an event too, not an error (the end-of-run read judges it)."""
    with _tapped_link(diag, logger, send) as link:
        try:
            with DiagClient(link, diag.timeout) as client:
                client.clear_dtcs()
            log_event("dtcs_cleared", request_id=diag.request_id, response_id=diag.response_id)
        except (DiagTimeout, DiagRefused) as exc:
            log_event("dtcs_not_cleared", error=str(exc))


@contextlib.contextmanager
def _tapped_link(diag: DiagSection, logger: BusLogger, send: Callable[[can.Message], Any]) -> Iterator[FedLink]:
    """A FedLink on the diag IDs that the logger thread feeds with every frame while it is open."""
    link = FedLink(diag.request_id, diag.response_id, send, padding=diag.padding, fd=diag.fd)
    logger.tap = link.feed
    try:
        yield link
    finally:
        logger.tap = None


def _lockstep_stamp(logger: BusLogger) -> int:
    """In lockstep the log's times are the ticks': the readout is stamped with the last one."""
    ls = logger.lockstep
    return int((ls.base + ls.tick * ls.dt) * 1e9)


__all__ = ["CLEAR_AT", "TOPIC", "clear_dtcs", "diag_for", "read_dtcs"]
