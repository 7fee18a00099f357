"""hil.interrupts.RunInterrupts: a real SIGINT (SIGTERM, SIGHUP) to this process, remembered, deferred, and left alone where the
handler is not Python's default."""

from __future__ import annotations

import os
import signal
import subprocess
import sys

import pytest

from hil.interrupts import RunInterrupts
from hil.proc import StopFlag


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


def _signal(sig: int) -> None:
    os.kill(os.getpid(), sig)
    for _ in range(10_000):
        pass


@pytest.fixture
def terminal_signals():
    """SIGTERM and SIGHUP at their defaults, as in a terminal, whatever pytest runs under (`nohup pytest`
    ignores SIGHUP, and RunInterrupts rightly leaves an ignored signal alone)."""
    previous = {sig: signal.signal(sig, signal.SIG_DFL) for sig in (signal.SIGTERM, signal.SIGHUP)}
    yield
    for sig, handler in previous.items():
        signal.signal(sig, handler)


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP], ids=["SIGTERM", "SIGHUP"])
def test_sigterm_and_sighup_are_taken_as_ctrl_c_with_their_own_exit_code(sig, terminal_signals):
    with RunInterrupts() as ints:
        with pytest.raises(KeyboardInterrupt):
            _signal(sig)
        assert ints.signum == sig and ints.exit_code == 128 + sig
        assert ints.reason == f"interrupted ({signal.Signals(sig).name})"
    assert signal.getsignal(sig) is signal.SIG_DFL  # given back as it was


def test_an_ignored_sighup_stays_ignored(terminal_signals):
    """`nohup hil run`: SIGHUP is ignored, and the run must not take a hangup as a stop."""
    signal.signal(signal.SIGHUP, signal.SIG_IGN)
    with RunInterrupts() as ints:
        _signal(signal.SIGHUP)
        assert ints.signum is None and not ints.pending
    assert signal.getsignal(signal.SIGHUP) is signal.SIG_IGN


def test_ctrl_c_keeps_its_name_and_130():
    with RunInterrupts() as ints:
        with pytest.raises(KeyboardInterrupt):
            _sigint()
        assert (ints.reason, ints.exit_code) == ("interrupted (Ctrl-C)", 130)


def test_a_second_sigterm_while_stopping_kills_as_before():
    """A supervisor that escalates (a suite: SIGINT, then SIGTERM) still ends a run that does not stop: the
    second signal takes its default action. In a child process, which it kills."""
    code = ("import os, signal, time\n"
            "from hil.interrupts import RunInterrupts\n"
            "with RunInterrupts() as ints:\n"
            "    try:\n"
            "        os.kill(os.getpid(), signal.SIGINT); time.sleep(1)\n"
            "    except KeyboardInterrupt:\n"
            "        print('stopping', flush=True)\n"
            "    os.kill(os.getpid(), signal.SIGTERM); time.sleep(5)\n"
            "    print('not killed', flush=True)\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=30)
    assert proc.returncode == -signal.SIGTERM, (proc.returncode, proc.stdout, proc.stderr)
    assert proc.stdout.splitlines() == ["stopping"]


def test_a_childs_stop_flag_keeps_an_ignored_sighup_ignored(terminal_signals):
    """The plant's and the ECU's loops stop on SIGHUP (a closed terminal), except under nohup: there the
    bench runs on, and a child that stopped would end the run as ERROR."""
    signal.signal(signal.SIGHUP, signal.SIG_IGN)
    flag = StopFlag()
    _signal(signal.SIGHUP)
    assert not flag.set and signal.getsignal(signal.SIGHUP) is signal.SIG_IGN
    signal.signal(signal.SIGHUP, signal.SIG_DFL)
    flag = StopFlag()
    _signal(signal.SIGHUP)
    assert flag.set and flag.signal == signal.SIGHUP
