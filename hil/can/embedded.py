"""The embedded bus: a python-can-remote server hosting a ``virtual`` bus.

Where there is no SocketCAN (no vcan0), the bench's processes meet on this bus:
each connects with ``can.Bus(interface="remote", channel="ws://127.0.0.1:PORT/")``
(``--bus remote:ws://127.0.0.1:PORT/``) and sees every frame the others send.

Differences from ``python -m can_remote``, on purpose:

- binds 127.0.0.1 only unless a host is given (python-can-remote binds 0.0.0.0);
- each server hosts its own virtual channel, so two servers in one process
  never share frames;
- port 0 asks the OS for a free port; accepted connections get TCP_NODELAY;
- a client that vanishes mid-stream does not leave its server-side virtual bus
  (and a queue that grows forever) behind; ``stop()`` closes every connection
  and joins every handler thread.

Timestamps: every client gets a frame with one timestamp, the server's ``time.time()`` as
it forwards the frame (not the sender's); a client opened with ``receive_own_messages=True``
(off by default, as in python-can) gets its own frames back the same way, in the order every
other client sees them, with ``is_rx=False`` on our client (hil.can.remote, FLAG_OWN).

Two forms: :class:`EmbeddedBusServer` in this process, and the process form
``python -m hil.can.embedded [--host H] [--port N]`` (prints ``READY <url>``,
serves until SIGTERM/SIGINT or until its parent dies), started and stopped by
:func:`start_embedded_bus_process`.
"""

from __future__ import annotations

import argparse
import errno
import ipaddress
import itertools
import json
import logging
import os
import select
import signal
import socket
import socketserver
import struct
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from types import TracebackType

import can
from can_remote.protocol import BINARY_MESSAGE_TYPE
from can_remote.server import ClientRequestHandler, RemoteServer, RemoteServerProtocol
from can_remote.websocket import (
    BINARY,
    CLOSE,
    PING,
    PONG,
    TEXT,
    WebSocket,
    WebsocketClosed,
    get_accept_key,
)

import hil
from hil import rt
from hil.can.bus import BusSpec
from hil.can.embedded_process import DEFAULT_HOST, EmbeddedBusProcess, check_port, start_embedded_bus_process
from hil.can.remote import BINARY_HEADER, FLAG_OWN, FLAGS_OFFSET, FrameReader, binary_payload, message_from_binary
from hil.errors import EXIT_USAGE, BusError, HilError, HilTimeout, InputError
from hil.proc import PARENT_PID_ENV, expected_parent

logger = logging.getLogger(__name__)

_TIMESTAMP = struct.Struct(">d")  # the frame's timestamp, at offset 1 of python-can-remote's binary frame
_channel_numbers = itertools.count(1)


def is_loopback(host: str) -> bool:
    """True for a host name or address that only this machine can reach."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _url_host(host: str) -> str:
    if host in ("", "0.0.0.0"):
        return "127.0.0.1"
    if host == "::":
        return "[::1]"
    return f"[{host}]" if ":" in host else host


class PortInUseError(BusError):
    """The port asked for is taken (exit 2: the user's to change, e.g. `--port 0`)."""

    exit_code = EXIT_USAGE


# ---------------------------------------------------------------- the server (python-can-remote, hardened)

class _Protocol(RemoteServerProtocol):
    """One client's session; always releases its virtual bus, even when the client vanished.

    Frames a client sends in the binary protocol take a direct path: the receiving thread
    stamps the server's time into the frame and writes the same bytes to every other
    client's socket. python-can-remote would put each frame on the virtual bus, deep-copy it
    into every other client's queue and wake each client's sending thread; on a 2-core
    machine carrying 3,400 frames/s that path took ~75 % of a core and added milliseconds of
    latency to the 1 ms loop. JSON-protocol clients and periodic tasks keep the virtual-bus
    path; both paths reach every client.
    """

    #: how often the sending thread looks whether the session ended (bounds stop() time)
    poll_interval = 0.05
    #: the client asked for its own frames (``receive_own_messages=True``; python-can's default is off)
    own_frames = False

    def __init__(self, config: dict, websocket: WebSocket, peers: list[_Protocol] | None = None) -> None:
        self.peers = peers if peers is not None else _Peers()
        self._order = getattr(self.peers, "order", None) or threading.Lock()
        # frames the socket would not take at once wait here for this client's writer thread,
        # so a client that stops reading never stalls the others
        self._backlog = bytearray()
        self._backlog_cv = threading.Condition(websocket._send_lock)
        self._writer: threading.Thread | None = None
        self.running = False
        # a peer from before the handshake ends: it gets every frame sent once it knows it is on
        self.peers.append(self)
        try:
            super().__init__(config, websocket)
        except BaseException:
            self.peers.remove(self)
            raise
        # binary frames bypass the virtual bus, which would otherwise return them (JSON frames
        # and periodic tasks still go through it, and it returns those itself)
        self.own_frames = bool(self.config.get("receive_own_messages"))

    def send_bus_response(self, channel_info: str) -> None:
        self.running = True  # before the client hears it is connected, so it misses nothing
        super().send_bus_response(channel_info)

    def deliver(self, frame: bytes) -> None:
        """Send websocket bytes (whole messages) to this client without ever blocking the caller."""
        with self._backlog_cv:
            if self._ws.closed:
                return
            if not self._backlog:
                try:
                    sent = self._ws.socket.send(frame, socket.MSG_DONTWAIT)
                except BlockingIOError:
                    sent = 0
                if sent == len(frame):
                    return
                frame = frame[sent:]
            self._backlog += frame
            if self._writer is None:
                self._writer = threading.Thread(target=self._drain, name="embedded-bus-writer", daemon=True)
                self._writer.start()
            self._backlog_cv.notify()

    def _drain(self) -> None:
        sock = self._ws.socket
        while self.running:
            with self._backlog_cv:
                while not self._backlog and self.running:
                    self._backlog_cv.wait(self.poll_interval)
                data, self._backlog = bytes(self._backlog), bytearray()
            if data:
                try:
                    sock.sendall(data)  # blocking, but only this client's writer waits
                except OSError as exc:
                    logger.info("embedded bus: client gone while sending: %s", exc)
                    self.running = False

    def _receive_from_client(self) -> None:
        """Read the client's websocket messages in as large pieces as the socket has.

        python-can-remote's reader makes three recv() calls per message (header, mask,
        payload) and unmasks byte by byte. Here one recv() takes whatever the client has
        sent, and the CAN frames in it go on to every peer in one write per peer: a node
        that sends its frames of a cycle at once (the plant's truth, force and sensors)
        costs one wake-up of each peer, not three.
        """
        reader = FrameReader()
        sock = self._ws.socket
        try:
            while self.running:
                batch: list[bytearray] = []
                for opcode, payload in reader.frames():
                    if opcode == BINARY and len(payload) >= BINARY_HEADER and payload[0] == BINARY_MESSAGE_TYPE:
                        batch.append(payload)
                        continue
                    if batch:  # what came before this message goes first
                        self._forward(batch)
                        batch = []
                    self._handle_message(opcode, payload)
                if batch:
                    self._forward(batch)
                chunk = sock.recv(65536)
                if not chunk:
                    raise WebsocketClosed(1006, "Socket closed unexpectedly")
                reader.feed(chunk)
        except (WebsocketClosed, OSError) as exc:
            logger.info("embedded bus: websocket closed: %s", exc)

    def _handle_message(self, opcode: int, payload: bytearray) -> None:
        """A websocket message other than a CAN frame in the binary protocol."""
        if opcode == PING:
            self._ws.send_frame(PONG, payload)
            return
        if opcode == CLOSE:
            status = struct.unpack_from(">H", payload)[0] if len(payload) >= 2 else 1000
            reason = payload[2:].decode("utf-8", "replace")
            self._ws.close(status, reason)
            raise WebsocketClosed(status, reason)
        if opcode != TEXT:
            return
        event = self._decode_event(payload.decode("utf-8", "replace"))
        if event is None:
            return
        if isinstance(event, can.Message):
            self.bus.send(event)
        elif event.get("type") == "periodic_start":
            msg = can.Message(**event["payload"]["msg"])
            task = self._send_tasks.get(msg.arbitration_id)
            # (python-can-remote modifies the data of a task that has ended, too: nothing is sent)
            if task is not None and not getattr(task, "stopped", False):
                task.modify_data(msg)
            else:
                self._send_tasks[msg.arbitration_id] = self.bus.send_periodic(
                    msg, event["payload"]["period"], event["payload"].get("duration"))
        elif event.get("type") == "periodic_stop":
            task = self._send_tasks.pop(event["payload"], None)
            if task is not None:
                task.stop()

    def _forward(self, frames: list[bytearray]) -> None:
        """Frames onto every other client, one frame after another, as a CAN bus does.

        Under the server's order lock all nodes see the same order (a frame sent in reply
        to another reaches everyone after it) and timestamps that rise. A sender that asked
        for its own frames gets them back in that same order, with the same timestamp as
        every other client (the server's clock as it forwards the frame) and FLAG_OWN set.
        """
        with self._order:
            wire = bytearray()
            for frame in frames:
                _TIMESTAMP.pack_into(frame, 1, time.time())
                frame[FLAGS_OFFSET] &= ~FLAG_OWN & 0xFF  # only the server says a frame is the receiver's own
                wire += _server_frame_head(len(frame))
                wire += frame
            wire = bytes(wire)
            for peer in tuple(self.peers):
                if peer is self:
                    if self.own_frames and self.running:
                        self.deliver(_own_copy(wire, frames))
                    continue
                if not peer.running:
                    continue
                try:
                    if peer._use_binary:
                        peer.deliver(wire)
                    else:  # a JSON-protocol client gets each frame as python-can-remote would send it
                        for frame in frames:
                            peer.send_msg(message_from_binary(frame))
                except (OSError, WebsocketClosed) as exc:
                    logger.info("embedded bus: client gone while sending: %s", exc)
                    peer.running = False

    def send_msg(self, msg: can.Message) -> None:
        """As python-can-remote sends a frame of this client's virtual bus (JSON clients' frames, periodic
        tasks), and in the binary protocol one that is the client's own says so (FLAG_OWN)."""
        if not self._use_binary or msg.is_rx:
            super().send_msg(msg)
            return
        self._ws.send(bytearray(binary_payload(msg, own=True)))  # (a bytearray goes as a binary frame)

    def _decode_event(self, data: str | bytearray) -> can.Message | dict | None:
        """A text (JSON) event as RemoteProtocolBase.recv() reads it; None for what it ignores."""
        if not isinstance(data, str):
            return None
        try:
            event = json.loads(data)
            if not isinstance(event, dict) or "type" not in event:
                raise TypeError("an event must be an object with a 'type'")
            if event["type"] == "message":
                return can.Message(**event["payload"])
        except (TypeError, ValueError, KeyError) as exc:
            logger.warning("embedded bus: bad event from client: %s", exc)
            self.send_error(exc)
            return None
        return event

    def _send_to_client(self) -> None:
        # as RemoteServerProtocol._send_to_client, but a failed send ends the session and the
        # virtual bus is always shut down (else its queue keeps filling after the client is gone)
        try:
            while self.running:
                msg = self.bus.recv(self.poll_interval)
                if msg is not None:
                    self.send_msg(msg)
        except (OSError, WebsocketClosed) as exc:  # the client went away while we were sending to it
            logger.info("embedded bus: client gone while sending: %s", exc)
        except can.CanError as exc:
            logger.warning("embedded bus: virtual bus failed: %s", exc)
        finally:
            self.running = False
            self.bus.shutdown()  # idempotent


def _own_copy(wire: bytes, frames: list[bytearray]) -> bytes:
    """The forwarded frames as their sender gets them back: each with FLAG_OWN (``is_rx=False``)."""
    own = bytearray(wire)
    at = 0
    for frame in frames:
        at += len(_server_frame_head(len(frame)))
        own[at + FLAGS_OFFSET] |= FLAG_OWN
        at += len(frame)
    return bytes(own)


def _server_frame_head(n: int) -> bytes:
    """The head of one final, unmasked binary websocket frame of n payload bytes (RFC 6455). A CAN frame
    of python-can-remote's binary protocol is 15 bytes and its data: 23 classic, 79 for 64 bytes of CAN FD,
    both in the one-byte form; the longer forms are for what else a client may send."""
    if n <= 125:
        return bytes((0x80 | BINARY, n))
    if n <= 0xFFFF:
        return bytes((0x80 | BINARY, 126)) + struct.pack(">H", n)
    return bytes((0x80 | BINARY, 127)) + struct.pack(">Q", n)


class _Handler(ClientRequestHandler):
    """python-can-remote's handler, with _Protocol (start_websocket as in can_remote.server 0.3.0)."""

    def start_websocket(self) -> None:
        logger.info("embedded bus: connection from %s", self.address_string())
        self.send_response(101)
        self.send_header("Upgrade", "WebSocket")
        self.send_header("Connection", "Upgrade")
        self.send_header("Sec-WebSocket-Accept", get_accept_key(self.headers["Sec-WebSocket-Key"]))
        protocols = [p.strip() for p in self.headers.get("Sec-WebSocket-Protocol", "can.json.v1").split(",")]
        name = "can.binary+json.v1" if "can.binary+json.v1" in protocols else "can.json.v1"
        self.send_header("Sec-WebSocket-Protocol", name)
        self.end_headers()
        protocol = _Protocol(self.server.config, WebSocket(None, name, sock=self.request), self.server.clients)
        try:
            protocol.run()
        finally:
            self.server.clients.remove(protocol)
            logger.info("embedded bus: closed connection to %s", self.address_string())


class _Peers(list):
    """The clients of one server, and the lock that puts their frames in one order."""

    def __init__(self) -> None:
        super().__init__()
        self.order = threading.Lock()


class _Server(RemoteServer):
    # Handler threads are joined by server_close() (after stop() closed their sockets), for at
    # most `join_timeout` in all; daemon threads (kept in our own list: socketserver tracks only
    # non-daemon ones), so one that never ends cannot hold the process at exit either.
    daemon_threads = True
    join_timeout = 5.0

    def __init__(self, host: str, port: int, **config: object) -> None:
        self.address_family = socket.AF_INET6 if ":" in host else socket.AF_INET
        self._connections: set[socket.socket] = set()
        self._handlers: list[threading.Thread] = []
        self._connections_lock = threading.Lock()
        self.stopping = False
        super().__init__(host, port, **config)
        self.clients = _Peers()
        self.RequestHandlerClass = _Handler

    def server_bind(self) -> None:
        # HTTPServer.server_bind resolves the host's FQDN (a DNS query); we need none.
        socketserver.TCPServer.server_bind(self)
        self.server_name, self.server_port = self.server_address[:2]

    def get_request(self) -> tuple[socket.socket, object]:
        sock, address = super().get_request()
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        with self._connections_lock:
            self._connections.add(sock)
        return sock, address

    def shutdown_request(self, request: socket.socket) -> None:  # type: ignore[override]
        with self._connections_lock:
            self._connections.discard(request)
        super().shutdown_request(request)

    def process_request(self, request: socket.socket, client_address: object) -> None:
        thread = threading.Thread(target=self.process_request_thread, args=(request, client_address),
                                  name=f"embedded-bus-client:{client_address}", daemon=True)
        with self._connections_lock:
            self._handlers = [t for t in self._handlers if t.is_alive()]
            self._handlers.append(thread)
        thread.start()

    def server_close(self) -> None:
        socketserver.TCPServer.server_close(self)  # the listening socket: the port is free from here
        with self._connections_lock:
            threads = list(self._handlers)
        deadline = time.monotonic() + self.join_timeout
        for thread in list(threads):
            thread.join(max(0.0, deadline - time.monotonic()))
        stuck = [t.name for t in threads if t.is_alive()]
        if stuck:
            logger.warning("embedded bus: %d connection thread(s) still running after %.0f s: %s", len(stuck),
                           self.join_timeout, ", ".join(stuck))

    def close_connections(self) -> None:
        with self._connections_lock:
            connections = list(self._connections)
        for sock in connections:
            try:
                sock.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass

    def handle_error(self, request: object, client_address: object) -> None:
        exc = sys.exc_info()[1]
        if self.stopping or isinstance(exc, (OSError, WebsocketClosed)):  # a client gone mid-stream
            logger.info("embedded bus: connection %s ended: %s", client_address, exc)
            return
        super().handle_error(request, client_address)


class EmbeddedBusServer:
    """The embedded bus in this process: ``with EmbeddedBusServer() as server: ... server.spec``."""

    def __init__(self, host: str = DEFAULT_HOST, port: int = 0) -> None:
        self.host = host
        self.requested_port = check_port(port)
        #: the virtual channel this server hosts (unique per server)
        self.channel = f"hil-embedded-{os.getpid()}-{next(_channel_numbers)}"
        self._server: _Server | None = None
        self._thread: threading.Thread | None = None

    def start(self) -> EmbeddedBusServer:
        if self._server is not None:
            raise BusError(f"embedded bus server {self.url} is already running")
        where = f"{self.host}:{self.requested_port}"
        try:
            server = _Server(self.host, self.requested_port,
                             interface="virtual", channel=self.channel, ignore_config=True)
        except OSError as exc:
            if exc.errno == errno.EADDRINUSE:
                raise PortInUseError(f"cannot start the embedded bus on {where}: port {self.requested_port} is in use "
                               f"(another `hil bus serve`? choose another --port, or 0 for a free one)") from exc
            raise BusError(f"cannot start the embedded bus on {where}: {exc}") from exc
        self._server = server
        self._thread = threading.Thread(target=server.serve_forever, kwargs={"poll_interval": 0.05},
                                        name=f"embedded-bus:{self.port}", daemon=True)
        self._thread.start()
        logger.info("embedded bus %s listening (virtual channel %s)", self.url, self.channel)
        return self

    def stop(self) -> None:
        """Stop accepting, close every connection, join every thread. Safe to call twice."""
        server, thread = self._server, self._thread
        if server is None:
            return
        server.stopping = True
        server.shutdown()
        server.close_connections()
        server.server_close()
        if thread is not None:
            thread.join(server.join_timeout)
        self._server = self._thread = None

    @property
    def running(self) -> bool:
        return self._server is not None

    def _require(self) -> _Server:
        if self._server is None:
            raise BusError("embedded bus server is not started")
        return self._server

    @property
    def address(self) -> tuple[str, int]:
        """The listening socket's bound (host, port)."""
        return self._require().socket.getsockname()[:2]

    @property
    def port(self) -> int:
        return self.address[1]

    @property
    def url(self) -> str:
        return f"ws://{_url_host(self.host)}:{self.port}/"

    @property
    def spec(self) -> BusSpec:
        return BusSpec("remote", self.url)

    def __enter__(self) -> EmbeddedBusServer:
        if self._server is None:
            self.start()
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.stop()


def serve_until_stopped(*, watch_parent: bool = False, on_ready: Callable[[], None] | None = None,
                        poll: float = 0.2) -> str:
    """Block until SIGTERM/SIGINT (or, with watch_parent, until the parent process is gone).

    ``on_ready`` runs once the signal handlers are in place (so a SIGTERM right after
    "READY" is a clean stop, not a kill). Returns what ended the wait: "SIGTERM", "SIGINT" or "parent gone". Call from the main thread.
    The parent is watched by polling os.getppid() (not PR_SET_PDEATHSIG, which fires when the
    *thread* that started us ends, e.g. a worker thread of the bench), against the PID the
    starter named in HIL_PARENT_PID (start_embedded_bus_process sets it), so a parent that
    died before this function ran is noticed too.
    """
    stop = threading.Event()
    reason: list[str] = []

    def _on_signal(signum: int, _frame: object) -> None:
        reason.append(signal.Signals(signum).name)
        stop.set()

    parent = expected_parent() if watch_parent else os.getppid()
    previous = {sig: signal.signal(sig, _on_signal) for sig in (signal.SIGTERM, signal.SIGINT)}
    try:
        if on_ready is not None:
            on_ready()
        while not stop.wait(poll):
            if watch_parent and os.getppid() != parent:
                reason.append("parent gone")
                break
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return reason[0] if reason else "stopped"


# ---------------------------------------------------------------- the process form

def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m hil.can.embedded",
                                     description="Serve the embedded CAN bus (a virtual bus over python-can-remote). "
                                                 "Prints 'READY <url>' when listening.")
    parser.add_argument("--host", default=DEFAULT_HOST, help="address to listen on (default 127.0.0.1 only)")
    parser.add_argument("--port", type=int, default=0, help="TCP port (default 0: a free port)")
    parser.add_argument("--rt-priority", type=int, default=0, metavar="N",
                        help="SCHED_FIFO priority of the server's threads where permitted, memory locked (hil.rt; "
                             "0, the default: normal scheduling)")
    args = parser.parse_args(argv)
    if args.rt_priority > 0:  # before the server starts its threads: they inherit it
        granted, got = rt.enter(args.rt_priority)
        if not granted:
            print(f"embedded bus: {', '.join(got)}: normal scheduling", file=sys.stderr, flush=True)
    if not is_loopback(args.host):
        print(f"warning: the embedded bus on {args.host} is reachable from the network and has no authentication",
              file=sys.stderr)
    try:
        server = EmbeddedBusServer(args.host, args.port).start()
    except HilError as exc:
        print(f"error: {exc}", file=sys.stderr, flush=True)
        return exc.exit_code
    with server:
        why = serve_until_stopped(watch_parent=True, on_ready=lambda: print(f"READY {server.url}", flush=True))
        logger.info("embedded bus %s stopping: %s", server.url, why)
    return 0


__all__ = ["EmbeddedBusServer", "EmbeddedBusProcess", "PortInUseError", "start_embedded_bus_process", "serve_until_stopped",
           "is_loopback", "DEFAULT_HOST", "main"]

if __name__ == "__main__":
    logging.basicConfig(level=logging.WARNING, format="embedded bus: %(levelname)s %(message)s")
    sys.exit(main())
