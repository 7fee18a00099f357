"""hil.interrupts.RunInterrupts: a real SIGINT to this process, remembered, deferred, and left alone where the
handler is not Python's default."""

from __future__ import annotations

import os
import signal

import pytest

from hil.interrupts import RunInterrupts


def _sigint() -> None:
    os.kill(os.getpid(), signal.SIGINT)
    for _ in range(10_000):  # the handler runs at one of these bytecodes
        pass


def test_a_swallowed_ctrl_c_is_raised_again_until_taken():
    with RunInterrupts() as ints:
        try:
            _sigint()
        except KeyboardInterrupt:
            pass  # as C code that clears the error
        with pytest.raises(KeyboardInterrupt):
            ints.check()
        ints.taken()
        ints.check()
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_a_ctrl_c_in_a_deferred_block_comes_as_it_ends():
    reached = []
    with RunInterrupts() as ints:
        with pytest.raises(KeyboardInterrupt):
            with ints.deferred():
                _sigint()
                reached.append("end of the block")
    assert reached == ["end of the block"]


def test_another_handler_is_left_in_place(monkeypatch):
    seen = []
    previous = signal.signal(signal.SIGINT, lambda s, f: seen.append(s))
    try:
        with RunInterrupts() as ints:
            _sigint()
            ints.check()  # nothing remembered: the handler in place is not ours
        assert seen == [signal.SIGINT] and not ints.pending
    finally:
        signal.signal(signal.SIGINT, previous)
