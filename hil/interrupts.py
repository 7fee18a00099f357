"""Ctrl-C for a bench run that no C code can lose, and a window it cannot fall into.

Python raises KeyboardInterrupt wherever the main thread is when SIGINT lands, and some C code
clears the error it was handed: CPython drops an exception raised inside `abc.__subclasscheck__`
while a Cython module initialises (seen here: a suite's SIGINT to a case importing numpy.random;
the case ran on to PASS). `RunInterrupts` remembers the signal, so the run's loops raise it again
at their next check (`check()`). `deferred()` keeps a Ctrl-C pending over a few lines that must not
be cut apart (the log opened and its verdict's writer registered); a signal mask would not do it:
whichever thread the kernel hands SIGINT to, Python runs the handler in the main thread.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator
from typing import Any


class RunInterrupts:
    """While entered (main thread, Python's default SIGINT handler in place): SIGINT raises KeyboardInterrupt as
    before and is remembered until `taken()`; elsewhere it changes nothing and `check()` never raises."""

    def __init__(self) -> None:
        self.pending = False
        self._previous: Any = None
        self._installed = False
        self._deferring = 0

    def __enter__(self) -> RunInterrupts:
        if threading.current_thread() is threading.main_thread() and \
                signal.getsignal(signal.SIGINT) is signal.default_int_handler:
            self._previous = signal.signal(signal.SIGINT, self._handler)
            self._installed = True
        return self

    def __exit__(self, *exc: object) -> None:
        if self._installed:
            signal.signal(signal.SIGINT, self._previous)
            self._installed = False

    def _handler(self, signum: int, frame: Any) -> None:
        self.pending = True
        if not self._deferring:
            raise KeyboardInterrupt

    @contextlib.contextmanager
    def deferred(self) -> Iterator[None]:
        """A Ctrl-C during the block is raised as it ends (if it ends without another exception)."""
        self._deferring += 1
        try:
            yield
        finally:
            self._deferring -= 1
        if not self._deferring:
            self.check()

    def check(self) -> None:
        """Raise the Ctrl-C that came and was not taken (C code swallowed its KeyboardInterrupt)."""
        if self.pending:
            raise KeyboardInterrupt

    def taken(self) -> None:
        """The run has acted on it (it stops, its log says ABORTED)."""
        self.pending = False


__all__ = ["RunInterrupts"]
