"""The client side of the embedded bus: python-can-remote's ``RemoteBus``, with buffered I/O.

The wire protocol is python-can-remote's (``can.binary+json.v1`` over a websocket), so
any python-can-remote server or client still talks to ours. What changes is the cost
per frame, which in lockstep is most of a tick (docs/design-notes.md, "Lockstep speed"):

- receiving: one ``recv()`` takes everything the socket holds and every frame in it is
  parsed from that buffer; python-can-remote makes a ``select()`` and three ``recv()``
  calls per frame;
- sending: the mask (RFC 6455: a client masks what it sends) is applied as one integer
  XOR instead of byte by byte;
- :meth:`BufferedRemoteBus.batch` holds frames and writes them in one ``sendall()``, so
  the plant's truth, force and sensor frames of one period reach the server, and every
  peer, in one wake-up instead of three (:func:`batch` does nothing on other buses).

``fileno()`` is not offered: frames may wait in the buffer while the socket is empty,
so a caller that select()s on the socket could miss them (python-can's Notifier then
uses its thread, which calls ``recv()``).
"""

from __future__ import annotations

import collections
import contextlib
import json
import os
import select
import struct
import threading
import time
from collections.abc import Iterator

import can
from can_remote.client import RemoteBus
from can_remote.protocol import BINARY_MESSAGE_TYPE, BINARY_MSG_STRUCT, RemoteError
from can_remote.websocket import BINARY, CLOSE, PING, PONG, TEXT, WebsocketClosed

BINARY_HEADER = 1 + BINARY_MSG_STRUCT.size  # type byte, then >dIBB (timestamp, id, dlc, flags), then data
_FLAG_EXTENDED, _FLAG_REMOTE, _FLAG_ERROR, _FLAG_FD, _FLAG_BRS, _FLAG_ESI = 0x1, 0x2, 0x4, 0x8, 0x10, 0x20
#: the embedded bus's addition to python-can-remote's flags (whose readers ignore bits they do not know):
#: set only on the copy of a frame the server returns to its sender (``receive_own_messages=True``),
#: read as python-can's ``is_rx=False``
FLAG_OWN = 0x80
#: offset of the flags byte in a binary CAN frame (type byte, then >dIBB)
FLAGS_OFFSET = BINARY_HEADER - 1


class BufferedRemoteBus(RemoteBus):
    """``can.Bus(interface="remote")`` with one read per burst and batched writes."""

    def __init__(self, channel: str, **config: object) -> None:
        super().__init__(channel, **config)  # the handshake, read with python-can-remote's own reader
        self.set_filters(config.get("can_filters"))  # RemoteBus only hands them to the server's virtual bus
        self._reader = FrameReader()
        self._frames: collections.deque[tuple[int, bytearray]] = collections.deque()  # parsed, not yet taken
        self._held: list[bytes] | None = None  # frames of the running batch() ...
        self._holder: int | None = None  # ... of this thread
        self._send_lock = self.remote_protocol._ws._send_lock

    def fileno(self) -> int:
        raise NotImplementedError("frames can wait in this bus's buffer: use recv(), not select() on its socket")

    # ---------------------------------------------------------------- sending

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        wire = _masked_frame(BINARY, binary_payload(msg))
        if self._held is not None and self._holder == threading.get_ident():
            self._held.append(wire)
            return
        self._write(wire)  # (another thread's frames do not wait for this one's batch)

    @contextlib.contextmanager
    def batch(self) -> Iterator[None]:
        """Frames this thread sends inside the block go out together, in order, when it ends."""
        me = threading.get_ident()
        if self._held is not None:
            if self._holder == me:  # nested: the outer block writes them
                yield
                return
            raise RuntimeError("BufferedRemoteBus.batch() is already held by another thread")
        self._held, self._holder = [], me
        try:
            yield
        finally:
            held, self._held, self._holder = self._held, None, None
            if held:
                self._write(b"".join(held))

    def _write(self, data: bytes) -> None:
        ws = self.remote_protocol._ws
        with self._send_lock:
            if ws.closed:
                raise can.CanOperationError("the embedded bus connection is closed")
            try:
                ws.socket.sendall(data)
            except OSError as exc:
                raise can.CanOperationError(f"cannot send on the embedded bus: {exc}") from exc

    # ---------------------------------------------------------------- receiving

    def recv(self, timeout: float | None = None) -> can.Message | None:
        return can.BusABC.recv(self, timeout)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            msg = self._next_message()
            if msg is not None:
                return msg, False
            if deadline is not None:  # (timeout 0 still looks once)
                left = max(0.0, deadline - time.monotonic())
                if not select.select([self.socket], [], [], left)[0]:
                    return None, False
            try:
                chunk = self.socket.recv(65536)
            except OSError as exc:
                raise can.CanOperationError(f"the embedded bus connection failed: {exc}") from exc
            if not chunk:
                raise WebsocketClosed(1006, "Socket closed unexpectedly")
            self._reader.feed(chunk)

    def _next_message(self) -> can.Message | None:
        """The next CAN frame in the buffer (handling what else the server sends); None: need more bytes."""
        frames = self._frames
        while True:
            if not frames:
                frames.extend(self._reader.frames())
                if not frames:
                    return None
            opcode, payload = frames.popleft()
            if opcode == BINARY:
                if len(payload) >= BINARY_HEADER and payload[0] == BINARY_MESSAGE_TYPE:
                    return message_from_binary(payload, self.channel)
            elif opcode == TEXT:
                msg = self._event(payload.decode("utf-8", "replace"))
                if msg is not None:
                    return msg
            elif opcode == PING:
                self._write(_masked_frame(PONG, bytes(payload)))
            elif opcode == CLOSE:
                status = struct.unpack_from(">H", payload)[0] if len(payload) >= 2 else 1000
                reason = payload[2:].decode("utf-8", "replace")
                self.remote_protocol._ws.close(status, reason)
                raise WebsocketClosed(status, reason)

    def _event(self, text: str) -> can.Message | None:
        event = json.loads(text)
        if not isinstance(event, dict):
            return None
        if event.get("type") == "error":
            raise RemoteError(event.get("payload"))
        if event.get("type") == "message":
            return can.Message(**{**event["payload"], "channel": self.channel})
        return None

    # ---------------------------------------------------------------- closing

    def shutdown(self) -> None:
        """Close the websocket and read until the server has closed it too (as RemoteBus does)."""
        if self._is_shutdown:
            return
        ws = self.remote_protocol._ws
        try:
            ws.close()
            deadline = time.monotonic() + 2.0
            while time.monotonic() < deadline:
                try:
                    self._recv_internal(deadline - time.monotonic())
                except (WebsocketClosed, RemoteError, can.CanOperationError, OSError):
                    break
        finally:
            try:
                ws.socket.close()
            except OSError:
                pass
            can.BusABC.shutdown(self)


class FrameReader:
    """Incremental parser of websocket frames, masked (client to server) or not, fragments joined:
    `feed()` what the socket gave, then `frames()` yields every whole (opcode, payload) in it."""

    def __init__(self) -> None:
        self._buf = bytearray()
        self._fragments: bytearray | None = None
        self._fragment_opcode = 0

    def feed(self, data: bytes) -> None:
        self._buf += data

    def frames(self) -> Iterator[tuple[int, bytearray]]:
        buf = self._buf
        pos = 0
        n = len(buf)
        while n - pos >= 2:
            b0, b1 = buf[pos], buf[pos + 1]
            length = b1 & 0x7F
            head = 2
            if length == 126:
                if n - pos < 4:
                    break
                length = int.from_bytes(buf[pos + 2:pos + 4], "big")
                head = 4
            elif length == 127:
                if n - pos < 10:
                    break
                length = int.from_bytes(buf[pos + 2:pos + 10], "big")
                head = 10
            masked = b1 & 0x80
            start = pos + head + (4 if masked else 0)
            end = start + length
            if end > n:
                break
            payload = buf[start:end]
            if masked and length:
                mask = buf[start - 4:start]
                key = (bytes(mask) * (length // 4 + 1))[:length]
                payload = bytearray((int.from_bytes(payload, "little") ^ int.from_bytes(key, "little"))
                                    .to_bytes(length, "little"))
            pos = end
            opcode, fin = b0 & 0x0F, b0 & 0x80
            if opcode >= 0x8:  # control frames are never fragmented and may come between fragments
                yield opcode, payload
                continue
            if opcode != 0:  # a new message
                if fin:
                    yield opcode, payload
                    continue
                self._fragments, self._fragment_opcode = payload, opcode
            elif self._fragments is not None:
                self._fragments += payload
                if fin:
                    done, self._fragments = self._fragments, None
                    yield self._fragment_opcode, done
        del buf[:pos]


def _masked_frame(opcode: int, payload: bytes) -> bytes:
    """One final websocket frame from a client: masked with a fresh random key."""
    n = len(payload)
    if n <= 125:
        head = bytes((0x80 | opcode, 0x80 | n))
    elif n <= 0xFFFF:
        head = bytes((0x80 | opcode, 0x80 | 126)) + struct.pack(">H", n)
    else:
        head = bytes((0x80 | opcode, 0x80 | 127)) + struct.pack(">Q", n)
    key = os.urandom(4)
    stream = (key * (n // 4 + 1))[:n]
    masked = (int.from_bytes(payload, "little") ^ int.from_bytes(stream, "little")).to_bytes(n, "little")
    return head + key + masked


def binary_payload(msg: can.Message, own: bool = False) -> bytes:
    """A can.Message as a CAN frame of python-can-remote's binary protocol; ``own``: FLAG_OWN set."""
    flags = ((_FLAG_EXTENDED if msg.is_extended_id else 0) | (_FLAG_REMOTE if msg.is_remote_frame else 0)
             | (_FLAG_ERROR if msg.is_error_frame else 0) | (_FLAG_FD if msg.is_fd else 0)
             | (_FLAG_BRS if msg.bitrate_switch else 0) | (_FLAG_ESI if msg.error_state_indicator else 0)
             | (FLAG_OWN if own else 0))
    return (bytes((BINARY_MESSAGE_TYPE,)) + BINARY_MSG_STRUCT.pack(msg.timestamp, msg.arbitration_id, msg.dlc, flags)
            + bytes(msg.data))


def message_from_binary(payload: bytearray, channel: str | None = None) -> can.Message:
    """A CAN frame of python-can-remote's binary protocol (type byte, >dIBB, data) as a can.Message
    received on ``channel`` (python-can's interfaces name the channel a frame came in on)."""
    timestamp, arbitration_id, dlc, flags = BINARY_MSG_STRUCT.unpack_from(payload, 1)
    return can.Message(timestamp=timestamp, arbitration_id=arbitration_id, dlc=dlc, channel=channel,
                       is_extended_id=bool(flags & _FLAG_EXTENDED), is_remote_frame=bool(flags & _FLAG_REMOTE),
                       is_error_frame=bool(flags & _FLAG_ERROR), is_fd=bool(flags & _FLAG_FD),
                       bitrate_switch=bool(flags & _FLAG_BRS), error_state_indicator=bool(flags & _FLAG_ESI),
                       is_rx=not flags & FLAG_OWN, data=payload[BINARY_HEADER:], check=False)


__all__ = ["BINARY_HEADER", "FLAG_OWN", "FLAGS_OFFSET", "BufferedRemoteBus", "FrameReader", "binary_payload",
           "message_from_binary"]
