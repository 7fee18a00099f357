"""A UDS client (udsoncan over a fed ISO-TP link): read DTCs by status mask, clear them, read a DID.

The link's receive side is fed by whoever reads the bus (see hil.diag.transport), so the
bench can ask its ECU while its logger keeps reading every frame. udsoncan's errors come
back as the bench's: no answer is `DiagTimeout` (a HilTimeout, exit 3), a negative or
malformed answer `DiagRefused` (exit 3: the ECU, not the user's input, said no).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, TypeVar

import udsoncan
from udsoncan.client import Client
from udsoncan.common.DidCodec import DidCodec
from udsoncan.connections import PythonIsoTpConnection
from udsoncan.exceptions import (
    InvalidResponseException,
    NegativeResponseException,
    TimeoutException,
    UnexpectedResponseException,
)

from hil.diag import DEFAULT_TIMEOUT
from hil.diag.dtc import DtcRecord, confirmed_or_failed
from hil.diag.transport import FedLink
from hil.errors import HilError, HilTimeout, InputError

ALL_STATUS = 0xFF
ALL_GROUPS = 0xFFFFFF
_T = TypeVar("_T")
#: the names udsoncan logs under for this client: a failure is the bench's error, said once, not a log line too
LOGGER = "hil.diag"
for _name in (f"UdsClient[{LOGGER}]", f"Connection[{LOGGER}]"):
    logging.getLogger(_name).addHandler(logging.NullHandler())
    logging.getLogger(_name).propagate = False


class DiagTimeout(HilTimeout):
    """The ECU did not answer a UDS request in time."""


class DiagRefused(HilError):
    """The ECU answered a UDS request with a negative or malformed response."""


class _RawDid(DidCodec):
    """A DID's data as bytes, however long (the only DID of its request)."""

    def decode(self, did_payload: bytes) -> bytes:
        return bytes(did_payload)

    def __len__(self) -> int:
        raise DidCodec.ReadAllRemainingData


def check_timeout(timeout: Any) -> float:
    if isinstance(timeout, bool) or not isinstance(timeout, (int, float)) or not math.isfinite(timeout) \
            or timeout <= 0:
        raise InputError(f"bad UDS timeout {timeout!r}", key="timeout", expected="a number of seconds > 0")
    return float(timeout)


class DiagClient:
    """udsoncan's Client on a FedLink; use as a context manager (it starts can-isotp's threads)."""

    def __init__(self, link: FedLink, timeout: float = DEFAULT_TIMEOUT):
        self.link = link
        self.timeout = check_timeout(timeout)
        config = dict(udsoncan.configs.default_client_config)
        # one deadline for every answer: the server's own P2 timing does not shorten it
        config.update(request_timeout=self.timeout, p2_timeout=self.timeout, p2_star_timeout=self.timeout,
                      use_server_timing=False, logger_name=LOGGER)
        self._client = Client(PythonIsoTpConnection(link.layer, name=LOGGER), config=config)

    def __enter__(self) -> DiagClient:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def open(self) -> None:
        self.link.open()
        self._client.open()

    def close(self) -> None:
        try:
            self._client.close()
        finally:
            self.link.close()

    def read_dtcs(self, status_mask: int = ALL_STATUS) -> list[DtcRecord]:
        """0x19 0x02 reportDTCByStatusMask."""
        response = self._call("read DTCs (0x19 0x02)", self._client.get_dtc_by_status_mask, status_mask)
        return [DtcRecord(d.id, d.status.get_byte_as_int()) for d in response.service_data.dtcs]

    def clear_dtcs(self, group: int = ALL_GROUPS) -> None:
        """0x14 ClearDiagnosticInformation (all groups by default)."""
        self._call("clear DTCs (0x14)", self._client.clear_dtc, group)

    def read_data(self, did: int) -> bytes:
        """0x22 ReadDataByIdentifier of one DID, its data as bytes."""
        self._client.set_config("data_identifiers", {did: _RawDid()})
        response = self._call(f"read DID {did:#06x} (0x22)", self._client.read_data_by_identifier, did)
        return response.service_data.values[did]

    def _call(self, what: str, fn: Callable[..., _T], *args: Any) -> _T:
        ids = f"request ID {self.link.tx_id:#x}, response ID {self.link.rx_id:#x}"
        try:
            return fn(*args)
        except TimeoutException as exc:
            raise DiagTimeout(f"no UDS response in {self.timeout:g} s to {what} ({ids})") from exc
        except NegativeResponseException as exc:
            r = exc.response
            raise DiagRefused(f"the ECU refused to {what}: negative response {r.code:#04x} {r.code_name} "
                              f"({ids})") from exc
        except (InvalidResponseException, UnexpectedResponseException) as exc:
            raise DiagRefused(f"the ECU's answer to {what} is not valid UDS: {exc} ({ids})") from exc


@dataclass(frozen=True)
class DtcReadout:
    """What a run logs on /diag/dtcs: the records, or why there are none."""

    records: tuple[DtcRecord, ...] = ()
    error: str | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def codes(self) -> list[int]:
        """The `dtcs` metric: codes with testFailed or confirmedDTC set."""
        return confirmed_or_failed(self.records)

    def as_log(self) -> dict[str, Any]:
        return {"dtcs": [r.as_dict() for r in self.records], "confirmed_or_failed": self.codes,
                "error": self.error, **self.extra}


def read_dtc_readout(link: FedLink, timeout: float = DEFAULT_TIMEOUT) -> DtcReadout:
    """Read the DTCs (mask 0xFF) once; a UDS failure is kept in the readout, not raised."""
    extra = {"request_id": link.tx_id, "response_id": link.rx_id, "timeout_s": timeout}
    try:
        with DiagClient(link, timeout) as client:
            return DtcReadout(tuple(client.read_dtcs()), extra=extra)
    except (DiagTimeout, DiagRefused) as exc:
        return DtcReadout(error=str(exc), extra=extra)


__all__ = ["DiagClient", "DiagTimeout", "DiagRefused", "DtcReadout", "read_dtc_readout", "check_timeout",
           "ALL_STATUS", "ALL_GROUPS", "DEFAULT_TIMEOUT"]
