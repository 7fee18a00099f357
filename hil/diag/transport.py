"""ISO-TP (can-isotp) links for UDS that do not own the bus's receive side.

A program that already reads the bus (the bench's logger, the virtual ECU's loop) hands
each frame to `feed(msg)`; the link keeps only the frames of its receive ID and sends
through the `send` callable it was given. Two kinds:

- `FedLink`: can-isotp's threaded `TransportLayer`, for a client that blocks on an answer
  (udsoncan's `Client` runs over it); `BusLink` is the same fed by a python-can Notifier
  on a bus it is given, for a program that has nothing else reading (`hil diag`).
- `ServerPort`: can-isotp's thread-free `TransportLayerLogic`, run by the caller's loop:
  a request that completes is answered at once by a handler (bytes in, bytes out).

IDs above 0x7FF are 29-bit (ISO 15765-2 normal addressing on both widths).
"""

from __future__ import annotations

import queue
from collections import deque
from collections.abc import Callable
from typing import Any

import can
import isotp

from hil.errors import InputError

MAX_11BIT = 0x7FF
MAX_29BIT = 0x1FFFFFFF


def check_can_id(can_id: Any, key: str) -> int:
    """A CAN ID as an int (11-bit up to 0x7FF, 29-bit above), or InputError naming the key."""
    if isinstance(can_id, bool) or not isinstance(can_id, int) or not 0 <= can_id <= MAX_29BIT:
        raise InputError(f"bad CAN ID {can_id!r}", key=key, expected="an integer 0..0x1FFFFFFF (above 0x7FF: 29-bit)")
    return can_id


def check_padding(padding: Any) -> int | None:
    if padding is not None and (isinstance(padding, bool) or not isinstance(padding, int) or not 0 <= padding <= 0xFF):
        raise InputError(f"bad padding byte {padding!r}", key="padding", expected="a byte 0..0xFF, or none")
    return padding


def isotp_address(tx_id: int, rx_id: int) -> isotp.address.AbstractAddress:
    """Normal addressing; the width of each ID follows its value (mixed widths are allowed)."""
    def mode(can_id: int) -> isotp.AddressingMode:
        return isotp.AddressingMode.Normal_29bits if can_id > MAX_11BIT else isotp.AddressingMode.Normal_11bits

    if mode(tx_id) == mode(rx_id):
        return isotp.Address(mode(tx_id), txid=tx_id, rxid=rx_id)
    return isotp.address.AsymmetricAddress(tx_addr=isotp.Address(mode(tx_id), txid=tx_id, tx_only=True),
                                           rx_addr=isotp.Address(mode(rx_id), rxid=rx_id, rx_only=True))


#: s, the longest a FedLink's relay thread waits for a frame before it looks whether it should stop
READ_SLICE = 0.002


def isotp_params(padding: int | None, fd: bool) -> dict[str, Any]:
    return {"tx_padding": check_padding(padding), "can_fd": bool(fd), "tx_data_length": 64 if fd else 8,
            "blocking_send": False, "stmin": 0, "blocksize": 0, "logger_name": "hil.diag.isotp"}


def to_isotp(msg: can.Message) -> isotp.CanMessage:
    return isotp.CanMessage(arbitration_id=msg.arbitration_id, dlc=msg.dlc, data=bytes(msg.data),
                            extended_id=msg.is_extended_id, is_fd=msg.is_fd, bitrate_switch=msg.bitrate_switch)


def to_python_can(msg: isotp.CanMessage) -> can.Message:
    return can.Message(arbitration_id=msg.arbitration_id, data=msg.data, is_extended_id=msg.is_extended_id,
                       is_fd=msg.is_fd, bitrate_switch=msg.bitrate_switch)


class _Ids:
    """The link's two IDs and the cheap test of a received frame (called for every frame on the bus)."""

    def __init__(self, tx_id: int, rx_id: int, tx_key: str, rx_key: str):
        self.tx_id = check_can_id(tx_id, tx_key)
        self.rx_id = check_can_id(rx_id, rx_key)
        self._rx_key = (self.rx_id, self.rx_id > MAX_11BIT)

    def mine(self, msg: can.Message) -> bool:
        return ((msg.arbitration_id, msg.is_extended_id) == self._rx_key and not msg.is_error_frame
                and not msg.is_remote_frame)


class FedLink(_Ids):
    """A client's ISO-TP link: requests on `request_id`, answers fed in from `response_id`."""

    def __init__(self, request_id: int, response_id: int, send: Callable[[can.Message], Any], *,
                 padding: int | None = None, fd: bool = False):
        super().__init__(request_id, response_id, "request_id", "response_id")
        self.padding, self.fd = padding, fd
        self._send = send
        self._frames: queue.SimpleQueue[isotp.CanMessage] = queue.SimpleQueue()
        self._open = False
        # the relay thread waits for a frame at most READ_SLICE at a time: closing the link joins it that soon
        # (can-isotp's 50 ms default is a 50 ms wait at every close: the end of every run's DTC read)
        self.layer = isotp.TransportLayer(rxfn=self._next, txfn=lambda m: self._send(to_python_can(m)),
                                          address=isotp_address(request_id, response_id),
                                          params=isotp_params(padding, fd), read_timeout=READ_SLICE)

    def feed(self, msg: can.Message) -> bool:
        """Take a received frame if it is this link's; True if it was (frames are dropped while closed)."""
        if not self.mine(msg):
            return False
        if self._open:
            self._frames.put(to_isotp(msg))
        return True

    def _next(self, timeout: float) -> isotp.CanMessage | None:
        try:
            return self._frames.get(timeout=timeout)
        except queue.Empty:
            return None

    def open(self) -> None:
        while not self._frames.empty():  # what came while it was closed (or before) is no answer to us
            self._frames.get_nowait()
        self._open = True

    def close(self) -> None:
        self._open = False


class BusLink(FedLink):
    """A FedLink on a bus nothing else reads: a python-can Notifier feeds it while it is open."""

    def __init__(self, bus: can.BusABC, request_id: int, response_id: int, **kwargs: Any):
        super().__init__(request_id, response_id, bus.send, **kwargs)
        self.bus = bus
        self._notifier: can.Notifier | None = None

    def open(self) -> None:
        super().open()
        self._notifier = can.Notifier(self.bus, [self.feed], timeout=0.1)

    def close(self) -> None:
        if self._notifier is not None:
            self._notifier.stop()
            self._notifier = None
        super().close()


class ServerPort(_Ids):
    """A server's ISO-TP link run by the caller's loop: `feed` frames, answers go out through `send`.

    No thread: everything happens inside `feed` (and `poll`, for consecutive frames a client
    asked to be paced by STmin). A loop that never feeds a request frame sends nothing.
    """

    def __init__(self, handler: Callable[[bytes], bytes | None], request_id: int, response_id: int,
                 send: Callable[[can.Message], Any], *, padding: int | None = None, fd: bool = False):
        super().__init__(response_id, request_id, "response_id", "request_id")
        self._handler = handler
        self._send = send
        self._frames: deque[isotp.CanMessage] = deque()
        self.layer = isotp.TransportLayerLogic(rxfn=self._next, txfn=lambda m: self._send(to_python_can(m)),
                                               address=isotp_address(response_id, request_id),
                                               params=isotp_params(padding, fd))

    def _next(self, timeout: float) -> isotp.CanMessage | None:
        return self._frames.popleft() if self._frames else None

    def feed(self, msg: can.Message) -> bool:
        """Take a received frame if it is a request frame (True), answering what completes."""
        if not self.mine(msg):
            return False
        self._frames.append(to_isotp(msg))
        self.poll()
        return True

    @property
    def busy(self) -> bool:
        """A transfer is under way (poll it until it is done)."""
        return self.layer.transmitting() or self.layer.is_rx_active()

    def poll(self) -> None:
        self.layer.process()
        while (request := self.layer.recv()) is not None:
            response = self._handler(bytes(request))
            if response:
                self.layer.send(response)
                self.layer.process()


__all__ = ["FedLink", "BusLink", "ServerPort", "isotp_address", "isotp_params", "check_can_id", "check_padding"]
