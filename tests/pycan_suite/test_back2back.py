"""python-can's back-to-back suite (vendored: back2back_test.py) on every bus the bench offers.

python-can runs ``Back2BackTestCase`` against one of its interfaces by subclassing it with that
interface's INTERFACE/CHANNEL; so here, with ``interface="remote"`` and the channel of a server
started for the test:

- ``EmbeddedBusProcess``: ``python -m hil.can.embedded``, the bus ``hil run`` starts, with the
  client the bench opens (``open_bus``: hil.can.remote's BufferedRemoteBus; while these tests run,
  ``can.Bus(interface="remote")`` resolves to it); ``...ThreadSafe``: python-can's
  ``TestThreadSafeBus`` (the suite plus 100 concurrent writers and readers) on it;
- ``EmbeddedBusInProcess``: ``EmbeddedBusServer``, the bus ``hil bus serve`` hosts, same client;
- ``StockClientOnEmbeddedBus``: python-can-remote's own ``RemoteBus`` on our server;
- ``StockInterface`` (and ``...ThreadSafe``): python-can-remote's server and client, unchanged,
  for the comparison.

What the stock interface fails is an xfail(strict=True) on it, with the reason; our buses pass
every test (the two python-can skips itself are skipped; test_timestamp is skipped where CI is
set, as python-can does).
"""

from __future__ import annotations

import functools
import itertools
import threading
import time
import unittest.mock

import can
import can.interfaces
import pytest
from can_remote.client import RemoteBus
from can_remote.server import RemoteServer

from hil.can.bus import BusSpec, open_bus
from hil.can.embedded import EmbeddedBusServer, start_embedded_bus_process
from hil.can.remote import BufferedRemoteBus

from . import back2back_test as upstream

_stock_channels = itertools.count(1)

# what python-can-remote 0.3.0 fails of the suite (our server and client do not)
_PERIODIC = ("python-can-remote's server keeps a periodic task per arbitration id after it ended and only "
             "modifies its data on the next send_periodic() of that id: nothing more is sent")
_CHANNEL = "python-can-remote's client leaves a received frame's channel None (python-can's interfaces name it)"


def _stock_fails(test, reason: str):
    """The suite's test, expected to fail (strictly) on the stock interface."""

    @pytest.mark.xfail(strict=True, reason=reason)
    @functools.wraps(test)
    def expected_failure(self) -> None:
        test(self)

    return expected_failure


def bench_remote_bus(channel: str, *, receive_own_messages: bool = False, bitrate: int | None = None,
                     fd: bool = False, **kwargs: object) -> can.BusABC:
    """``can.Bus(interface="remote", ...)`` as the bench opens it (``open_bus``)."""
    spec = BusSpec("remote", channel, bitrate=bitrate, fd=fd, kwargs=kwargs)
    return open_bus(spec, receive_own_messages=receive_own_messages)


class _RemoteCase(upstream.Back2BackTestCase):
    """The suite on a python-can-remote server started by ``start_server`` (returns its URL)."""

    __test__ = False
    INTERFACE_1 = INTERFACE_2 = "remote"
    # how long a frame may take to arrive (python-can's 0.1 s): through a server process on a shared
    # 2-core machine it took longer at a load of 16 (the stock server's virtual-bus path first)
    TIMEOUT = 0.5
    #: open the suite's buses with the bench's client (else python-can-remote's RemoteBus)
    bench_client = True

    def setUp(self) -> None:
        if self.bench_client:
            backend = unittest.mock.patch.dict(can.interfaces.BACKENDS, {"remote": (__name__, "bench_remote_bus")})
            backend.start()
            self.addCleanup(backend.stop)
        self.CHANNEL_1 = self.CHANNEL_2 = self.start_server()
        super().setUp()
        client = BufferedRemoteBus if self.bench_client else RemoteBus
        for bus in (self.bus1, self.bus2):  # (a ThreadSafeBus passes isinstance as the bus it wraps)
            assert isinstance(bus, client) and (self.bench_client or not isinstance(bus, BufferedRemoteBus)), bus

    def tearDown(self) -> None:
        try:
            super().tearDown()  # the buses first, then the server they are connected to
        finally:
            self.stop_server()

    def start_server(self) -> str:
        raise NotImplementedError

    def stop_server(self) -> None:
        pass


class _InProcessServer(_RemoteCase):
    __test__ = False

    def start_server(self) -> str:
        self.server = EmbeddedBusServer().start()
        return self.server.url

    def stop_server(self) -> None:
        self.server.stop()  # closes every connection and joins its threads: no server-side bus left open


class _ServerProcess(_RemoteCase):
    """One ``python -m hil.can.embedded`` for the class; each test's clients are new."""

    __test__ = False

    @classmethod
    def setUpClass(cls) -> None:
        super().setUpClass()
        cls.process = start_embedded_bus_process()

    @classmethod
    def tearDownClass(cls) -> None:
        cls.process.close()
        super().tearDownClass()

    def start_server(self) -> str:
        return self.process.url


class EmbeddedBusProcess(_ServerProcess):
    __test__ = True


class EmbeddedBusProcessThreadSafe(_ServerProcess, upstream.TestThreadSafeBus):
    """python-can's ``TestThreadSafeBus`` (the suite plus concurrent writers and readers) on it."""

    __test__ = True


class EmbeddedBusInProcess(_InProcessServer):
    __test__ = True


class StockClientOnEmbeddedBus(_InProcessServer):
    __test__ = True
    bench_client = False


class _StockServer(_RemoteCase):
    """python-can-remote as it ships: its server (in a thread, 127.0.0.1) hosting a virtual bus."""

    __test__ = False
    bench_client = False

    def start_server(self) -> str:
        channel = f"hil-b2b-stock-{next(_stock_channels)}"
        self.stock = RemoteServer("127.0.0.1", 0, interface="virtual", channel=channel)
        self.stock_thread = threading.Thread(target=self.stock.serve_forever, kwargs={"poll_interval": 0.05},
                                             name="stock-remote-server", daemon=True)
        self.stock_thread.start()
        return f"ws://127.0.0.1:{self.stock.server_port}/"

    def stop_server(self) -> None:
        # its handler threads shut their virtual buses down on their own after the clients left:
        # wait for that (the tests' fixture fails a test that leaves a bus open), then stop it
        deadline = time.monotonic() + 5.0
        while self.stock.clients and time.monotonic() < deadline:
            time.sleep(0.01)
        self.stock.shutdown()
        self.stock.server_close()
        self.stock_thread.join(5.0)
        assert not self.stock.clients, "python-can-remote's server kept a connection open"


class StockInterface(_StockServer):
    __test__ = True
    test_send_periodic_duration = _stock_fails(upstream.Back2BackTestCase.test_send_periodic_duration, _PERIODIC)


class StockInterfaceThreadSafe(_StockServer, upstream.TestThreadSafeBus):
    __test__ = True
    test_send_periodic_duration = _stock_fails(upstream.Back2BackTestCase.test_send_periodic_duration, _PERIODIC)
    test_concurrent_writes = _stock_fails(upstream.TestThreadSafeBus.test_concurrent_writes, _CHANNEL)
    test_filtered_bus = _stock_fails(upstream.TestThreadSafeBus.test_filtered_bus, _CHANNEL)


__all__ = ["bench_remote_bus"]
