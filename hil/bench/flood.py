"""The bus-load attack of a [[faults]] flood, from a thread of the bench."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

import can

from hil.faults import Flood


class FloodThread(threading.Thread):
    """A flood's frames on their schedule (hil.faults.Flood), by the wall clock from run time 0 (t0)."""

    def __init__(self, flood: Flood, t0: float, send: Callable[[can.Message], None]):
        super().__init__(name="hil-flood", daemon=True)
        self.flood, self.t0, self.send = flood, t0, send
        self.running = True
        self.error: BaseException | None = None

    def run(self) -> None:
        try:
            while self.running:
                t = time.time() - self.t0
                for m in self.flood.due(t):
                    self.send(m)
                if self.flood.finished(t):
                    return
                wait = self.flood.spec.start - t if t < self.flood.spec.start else 1.0 / self.flood.rate
                time.sleep(min(0.05, max(0.0005, wait)))
        except Exception as exc:  # the bus went away: the logger reports that
            self.error = exc

    def stop(self, timeout: float = 2.0) -> None:
        self.running = False
        self.join(timeout)


__all__ = ["FloodThread"]
