"""Ctrl-C, SIGTERM and SIGHUP for a bench run: no C code can lose them, and a window they cannot fall into.

A run ended from outside must still finish its log with an ABORTED verdict and print its table:
Ctrl-C at the desk (SIGINT), a CI job's timeout or `kill` (SIGTERM), a closed terminal (SIGHUP). While
a run is entered, each of the three raises KeyboardInterrupt in the main thread, so the one path that
finishes an interrupted run serves them all; which signal came is kept (`signum`), for the message and
the exit code (128 + the signal's number, as a shell reports a process the signal ended). A second
SIGTERM or SIGHUP while the run already stops takes the signal's default action: kill, as before.

Python raises KeyboardInterrupt wherever the main thread is when the signal lands, and some C code
clears the error it was handed: CPython drops an exception raised inside `abc.__subclasscheck__`
while a Cython module initialises (seen here: a suite's SIGINT to a case importing numpy.random;
the case ran on to PASS). `RunInterrupts` remembers the signal, so the run's loops raise it again
at their next check (`check()`). `deferred()` keeps an interrupt pending over a few lines that must not
be cut apart (the log opened and its verdict's writer registered); a signal mask would not do it:
whichever thread the kernel hands the signal to, Python runs the handler in the main thread.
"""

from __future__ import annotations

import contextlib
import os
import signal
import threading
from collections.abc import Iterator
from typing import Any

#: the signals a run treats as Ctrl-C, with the default handler each must have for the run to take it over
STOP_SIGNALS: dict[int, Any] = {signal.SIGINT: signal.default_int_handler}
for _name in ("SIGTERM", "SIGHUP"):  # (not on Windows)
    if hasattr(signal, _name):
        STOP_SIGNALS[getattr(signal, _name)] = signal.SIG_DFL


def signal_text(signum: int | None) -> str:
    """How a stop signal is named to the user: "Ctrl-C" for SIGINT, else its name."""
    if signum is None or signum == signal.SIGINT:
        return "Ctrl-C"
    return signal.Signals(signum).name


class RunInterrupts:
    """While entered (main thread, each signal's default handler in place): SIGINT, SIGTERM and SIGHUP raise
    KeyboardInterrupt and are remembered until `taken()`; elsewhere nothing changes and `check()` never raises."""

    def __init__(self) -> None:
        self.pending = False
        #: the first stop signal of the run (None: none came)
        self.signum: int | None = None
        self._previous: dict[int, Any] = {}
        self._deferring = 0

    def __enter__(self) -> RunInterrupts:
        if threading.current_thread() is threading.main_thread():
            for sig, default in STOP_SIGNALS.items():
                if signal.getsignal(sig) is default:
                    self._previous[sig] = signal.signal(sig, self._handler)
        return self

    def __exit__(self, *exc: object) -> None:
        for sig, previous in self._previous.items():
            signal.signal(sig, previous)
        self._previous.clear()

    def _handler(self, signum: int, frame: Any) -> None:
        if self.signum is not None and signum != signal.SIGINT:
            # the run already stops: a second SIGTERM/SIGHUP means now (a supervisor escalating)
            signal.signal(signum, signal.SIG_DFL)
            os.kill(os.getpid(), signum)
            return
        if self.signum is None:
            self.signum = signum
        self.pending = True
        if not self._deferring:
            raise KeyboardInterrupt

    @property
    def exit_code(self) -> int:
        """128 + the stop signal (130 for Ctrl-C)."""
        return 128 + (self.signum or signal.SIGINT)

    @property
    def reason(self) -> str:
        """The outcome's reason: "interrupted (Ctrl-C)", "interrupted (SIGTERM)", ..."""
        return f"interrupted ({signal_text(self.signum)})"

    @contextlib.contextmanager
    def deferred(self) -> Iterator[None]:
        """An interrupt during the block is raised as it ends (if it ends without another exception)."""
        self._deferring += 1
        try:
            yield
        finally:
            self._deferring -= 1
        if not self._deferring:
            self.check()

    def check(self) -> None:
        """Raise the interrupt that came and was not taken (C code swallowed its KeyboardInterrupt)."""
        if self.pending:
            raise KeyboardInterrupt

    def taken(self) -> None:
        """The run has acted on it (it stops, its log says ABORTED)."""
        self.pending = False


__all__ = ["STOP_SIGNALS", "RunInterrupts", "signal_text"]
