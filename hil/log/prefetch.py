"""An iterator read ahead by a thread of its own: the reading's cost off a timed loop's schedule.

`hil replay` reads its frames from the MCAP log as it sends them. The log's chunks are closed
every 0.1 s (the writer's flush), and the reader parses a whole chunk when it reaches one: ~4 ms
here for 100 ms of a 1 kHz run's records, in one block — every 100 ms, one instant went out ~4 ms
late, 1.6 % of the intervals, which is the whole p99. Read by a thread into a bounded buffer, the
parsing runs while the player sleeps; the player only takes what is ready. Python runs one thread
at a time: while it iterates, the interpreter's switch interval is lowered (SWITCH_S), so a player
that wakes gets the interpreter within that, not within Python's default 5 ms.
"""

from __future__ import annotations

import collections
import sys
import threading
from collections.abc import Iterable, Iterator
from typing import Generic, TypeVar

T = TypeVar("T")

#: items read ahead at most (a 1 kHz run's ~3.4 frames a ms: ~3 s of it)
AHEAD = 10_000
#: the interpreter's switch interval while prefetching, s (Python's default is 0.005)
SWITCH_S = 50e-6


class Prefetched(Generic[T]):
    """Iterate `items` in a daemon thread, up to `ahead` items before the consumer; iterate this for them in
    order. The reader's exception is raised in the consumer where it happened in the sequence. `close()` (or
    leaving a `with`) stops the thread at its next item and restores the switch interval."""

    def __init__(self, items: Iterable[T], ahead: int = AHEAD, switch_s: float = SWITCH_S):
        self._items, self._ahead = items, max(1, ahead)
        self._buf: collections.deque[T] = collections.deque()
        self._cond = threading.Condition()
        self._done = False
        self._closed = False
        self._error: BaseException | None = None
        self._switch = sys.getswitchinterval()
        sys.setswitchinterval(min(self._switch, switch_s))
        self._thread = threading.Thread(target=self._read, name="hil-prefetch", daemon=True)
        self._thread.start()

    def _read(self) -> None:
        try:
            for item in self._items:
                with self._cond:
                    while len(self._buf) >= self._ahead and not self._closed:
                        self._cond.wait()
                    if self._closed:
                        return
                    self._buf.append(item)
                    self._cond.notify_all()
        except BaseException as exc:  # handed to the consumer, after the items read before it
            self._error = exc
        finally:
            with self._cond:
                self._done = True
                self._cond.notify_all()

    def __iter__(self) -> Iterator[T]:
        while True:
            with self._cond:
                while not self._buf and not self._done:
                    self._cond.wait()
                if self._buf:
                    item = self._buf.popleft()
                    self._cond.notify_all()
                elif self._error is not None:
                    raise self._error
                else:
                    return
            yield item

    def close(self) -> None:
        with self._cond:
            self._closed = True
            self._cond.notify_all()
        self._thread.join(1.0)
        sys.setswitchinterval(self._switch)

    def __enter__(self) -> Prefetched[T]:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


__all__ = ["AHEAD", "Prefetched", "SWITCH_S"]
