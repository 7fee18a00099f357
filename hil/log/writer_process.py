"""The run log's writer in a process of its own: the bench's thread hands it frames, another CPU writes them.

Writing a frame to MCAP (its JSON, two records, the indexes) costs several times what a lockstep
tick's parties spend on it, and a thread would hold the same interpreter lock. `WriterProcess` forks
a child that owns a `RunLogWriter`; the parent sends it batches of frames and JSON records through a
pipe, in call order, so the file is the one the writer would have written in the parent, byte for
byte. The child ignores Ctrl-C, SIGTERM and SIGHUP (the bench decides when the log ends) and finishes the file
when told to close or when the pipe closes (the bench died): what was sent is never lost.

Same calls as RunLogWriter for what the bench uses: write_frame, write_json, close. A batch goes
out every `batch` calls and at `flush()`; `close()` waits for the child to finish the file and
raises the child's error if it failed.

A `sink` moves more of the bench's per-frame work to the child: `sink(writer)` is called there
once and makes an object whose methods `call(name, *args)` runs (in order with the writes) and
`ask(name, *args)` runs and returns the (pickled) result of: the bench's logger records the
frames there and hands its record back at the end (hil.bench.forked_logger).
"""

from __future__ import annotations

import contextlib
import os
import pickle
import signal
import struct
import threading
from collections.abc import Callable
from typing import Any

import can

from hil.errors import LogError
from hil.log.writer import RunLogWriter

_LEN = struct.Struct("<I")
_FRAME, _JSON, _CALL, _ASK, _CLOSE = range(5)


def frame_fields(msg: can.Message) -> tuple:
    """What of a frame travels to the child (its `_Frame` there)."""
    return (msg.timestamp, msg.arbitration_id, msg.is_extended_id, msg.is_remote_frame, msg.is_error_frame,
            msg.is_fd, msg.dlc, bytes(msg.data), msg.bitrate_switch, msg.error_state_indicator)


class Frame:
    """What RunLogWriter.write_frame reads of a can.Message, rebuilt in the child."""

    __slots__ = ("timestamp", "arbitration_id", "is_extended_id", "is_remote_frame", "is_error_frame", "is_fd",
                 "dlc", "data", "bitrate_switch", "error_state_indicator")

    def __init__(self, fields: tuple) -> None:
        (self.timestamp, self.arbitration_id, self.is_extended_id, self.is_remote_frame, self.is_error_frame,
         self.is_fd, self.dlc, self.data, self.bitrate_switch, self.error_state_indicator) = fields


class WriterProcess:
    """A RunLogWriter (same arguments) run by a forked child process."""

    def __init__(self, path: Any, db: Any, *, batch: int = 512, sink: Callable[[RunLogWriter], Any] | None = None,
                 **kwargs: Any) -> None:
        self.path, self._batch_size = path, batch
        self._ops: list[tuple] = []
        self._lock = threading.Lock()  # the bench's threads (its UDS read) write too
        self._closed = False
        ops_r, ops_w = os.pipe()
        status_r, status_w = os.pipe()
        # a Ctrl-C to the process group while forking must not reach the child before it ignores it (it would
        # die without a word, the log unwritten): held back over the fork, the bench gets it right after
        held = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM, signal.SIGHUP})
        try:
            pid = os.fork()
        except BaseException:
            signal.pthread_sigmask(signal.SIG_SETMASK, held)
            raise
        if pid == 0:  # the child: never returns, whatever it meets (nothing of the bench's stack runs twice)
            code = 3
            try:
                os.close(ops_w)
                os.close(status_r)
                code = _child(ops_r, status_w, path, db, kwargs, sink, held)
            finally:
                os._exit(code)
        signal.pthread_sigmask(signal.SIG_SETMASK, held)
        os.close(ops_r)
        os.close(status_w)
        _widen(ops_w)
        self.pid = pid
        self._out = ops_w
        self._status = os.fdopen(status_r, "rb")
        failure = _read_message(self._status)  # None: the writer is open
        if failure is not None:
            self._reap()
            raise failure

    def write_frame(self, msg: can.Message, sender: str | None = None) -> None:
        self._add((_FRAME, frame_fields(msg), sender))

    def write_json(self, topic: str, log_time_ns: int, obj: Any) -> None:
        self._add((_JSON, topic, log_time_ns, obj))

    def call(self, name: str, *args: Any) -> None:
        """sink.name(*args) in the child, in order with the writes."""
        self._add((_CALL, name, args))

    def ask(self, name: str, *args: Any) -> Any:
        """sink.name(*args) in the child once everything before it is done; its result (the child's error raised)."""
        with self._lock:
            self._ops.append((_ASK, name, args))
            self._send_locked()
            head = self._status.read(_LEN.size)
            if len(head) < _LEN.size:
                raise LogError(f"{self.path}: the log writer process (pid {self.pid}) ended without an answer")
            ok, value = pickle.loads(self._status.read(_LEN.unpack(head)[0]))
        if not ok:
            raise value
        return value

    def _add(self, op: tuple) -> None:
        with self._lock:
            if self._closed:
                raise LogError(f"{self.path}: the log is closed")
            self._ops.append(op)
            if len(self._ops) >= self._batch_size:
                self._send_locked()

    def flush(self) -> None:
        with self._lock:
            self._send_locked()

    def _send_locked(self) -> None:
        if not self._ops:
            return
        data = pickle.dumps(self._ops, protocol=pickle.HIGHEST_PROTOCOL)
        self._ops = []
        view = memoryview(_LEN.pack(len(data)) + data)
        try:
            while view:  # straight to the pipe: what was handed over is the child's even if the bench dies now
                view = view[os.write(self._out, view):]
        except BrokenPipeError:
            raise LogError(f"{self.path}: the log writer process (pid {self.pid}) is gone") from None

    def close(self) -> None:
        """Send what is left, let the child finish the file, reap it; its error, if it had one, is raised here."""
        with self._lock:
            if self._closed:
                return
            self._ops.append((_CLOSE,))
            try:
                self._send_locked()
                os.close(self._out)
            except (LogError, OSError):
                pass
            self._closed = True
        failure = _read_message(self._status)
        rc = self._reap()
        if failure is not None:
            raise failure
        if rc != 0:
            raise LogError(f"{self.path}: the log writer process (pid {self.pid}) exited with {rc}")

    finish = close

    def _reap(self) -> int:
        with contextlib.suppress(OSError):
            self._status.close()
        _, status = os.waitpid(self.pid, 0)
        return os.waitstatus_to_exitcode(status)


def _widen(fd: int, size: int = 1 << 20) -> None:
    """A pipe that holds ~1 MB (Linux F_SETPIPE_SZ), so that the bench does not wait on the child's every batch;
    where the system refuses, the default pipe works as well, only with more waits."""
    with contextlib.suppress(ImportError, OSError, AttributeError):
        import fcntl  # (POSIX only)

        fcntl.fcntl(fd, fcntl.F_SETPIPE_SZ, size)


def _read_message(f: Any) -> BaseException | None:
    """The child's status: None for "ok", else the exception it had."""
    head = f.read(_LEN.size)
    if len(head) < _LEN.size:
        return LogError("the log writer process ended without a word")
    obj = pickle.loads(f.read(_LEN.unpack(head)[0]))
    return obj


def _send_status(fd: int, obj: BaseException | None) -> None:
    try:
        data = pickle.dumps(obj)
    except Exception:  # an exception that does not pickle: its text
        data = pickle.dumps(LogError(f"{type(obj).__name__}: {obj}"))
    with contextlib.suppress(BrokenPipeError):  # the bench is gone: the file is finished all the same
        os.write(fd, _LEN.pack(len(data)) + data)


def _child(ops_fd: int, status_fd: int, path: Any, db: Any, kwargs: dict, sink: Callable | None,
           mask: set) -> int:
    """The child's whole life: open the writer, apply batches until told to close (or the pipe closes)."""
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):  # (a closed terminal HUPs the whole group)
        signal.signal(sig, signal.SIG_IGN)
    signal.pthread_sigmask(signal.SIG_SETMASK, mask)  # (what was held back over the fork is ignored now)
    try:
        writer = RunLogWriter(path, db, **kwargs)
        target = sink(writer) if sink is not None else None
    except BaseException as exc:  # handed to the parent, which raises it
        _send_status(status_fd, exc)
        return 0
    _send_status(status_fd, None)
    failure: BaseException | None = None
    with os.fdopen(ops_fd, "rb") as f:
        try:
            _apply_all(f, writer, target, status_fd)
        except BaseException as exc:  # the parent raises it at close
            failure = exc
        finally:
            try:
                writer.close()
            except BaseException as exc:
                failure = failure or exc
    _send_status(status_fd, failure)
    return 0


def _apply_all(f: Any, writer: RunLogWriter, sink: Any, status_fd: int) -> None:
    while True:
        head = f.read(_LEN.size)
        if len(head) < _LEN.size:
            return  # the bench is gone: finish what was sent
        for op in pickle.loads(f.read(_LEN.unpack(head)[0])):
            kind = op[0]
            if kind == _FRAME:
                writer.write_frame(Frame(op[1]), op[2])
            elif kind == _JSON:
                writer.write_json(op[1], op[2], op[3])
            elif kind == _CALL:
                getattr(sink, op[1])(*op[2])
            elif kind == _ASK:
                _answer(status_fd, sink, op[1], op[2])
            else:
                return


def _answer(status_fd: int, sink: Any, name: str, args: tuple) -> None:
    try:
        reply = (True, getattr(sink, name)(*args))
    except Exception as exc:  # raised in the bench
        reply = (False, exc)
    data = pickle.dumps(reply, protocol=pickle.HIGHEST_PROTOCOL)
    os.write(status_fd, _LEN.pack(len(data)) + data)


__all__ = ["Frame", "WriterProcess", "frame_fields"]
