"""hil.log.prefetch.Prefetched: the items in order, bounded ahead, the reader's error where it happened, and
nothing left running (the thread, the lowered switch interval) once closed."""

from __future__ import annotations

import sys
import threading
import time

import pytest

from hil.log.prefetch import Prefetched


def test_items_come_in_order_and_the_switch_interval_comes_back():
    before = sys.getswitchinterval()
    with Prefetched(range(5000), ahead=64, switch_s=1e-4) as ahead:
        assert sys.getswitchinterval() == pytest.approx(min(before, 1e-4))
        assert list(ahead) == list(range(5000))
    assert sys.getswitchinterval() == before


def test_the_reader_stays_at_most_ahead_items_in_front():
    produced = []

    def items():
        for i in range(1000):
            produced.append(i)
            yield i

    with Prefetched(items(), ahead=10) as ahead:
        it = iter(ahead)
        assert next(it) == 0
        deadline = time.monotonic() + 5
        while len(produced) < 11 and time.monotonic() < deadline:
            time.sleep(0.01)
        time.sleep(0.05)  # (time for it to run past the bound, were there none)
        assert 10 <= len(produced) <= 12  # the one taken, ten buffered, one waiting to go in


def test_the_readers_error_comes_after_the_items_before_it():
    def items():
        yield 1
        yield 2
        raise ValueError("chunk 3 is damaged")

    with Prefetched(items()) as ahead:
        it = iter(ahead)
        assert [next(it), next(it)] == [1, 2]
        with pytest.raises(ValueError, match="chunk 3"):
            next(it)


def test_closing_early_stops_the_reader():
    def endless():
        i = 0
        while True:
            yield i
            i += 1

    ahead = Prefetched(endless(), ahead=8)
    assert next(iter(ahead)) == 0
    ahead.close()
    assert not [t for t in threading.enumerate() if t.name == "hil-prefetch"]
