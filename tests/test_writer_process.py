"""The run log's writer in a forked process writes what RunLogWriter writes, and loses nothing sent."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest

from hil.can.codec import load_dbc
from hil.errors import LogError
from hil.log.reader import RunLogReader
from hil.log.writer import RunLogWriter
from hil.log.writer_process import WriterProcess

ROOT = Path(__file__).resolve().parent.parent
DBC = ROOT / "dbc" / "brake_hil.dbc"

pytestmark = pytest.mark.skipif(not hasattr(os, "fork"), reason="forks")


def _frames(db) -> list[can.Message]:
    out = []
    for i, m in enumerate(db.messages):
        for k in range(3):
            out.append(can.Message(timestamp=10.0 + i + k * 1e-3, arbitration_id=m.frame_id,
                                   is_extended_id=m.is_extended_frame, data=bytes([k] * m.length)))
    out.append(can.Message(timestamp=20.0, arbitration_id=0x7FF, data=b"\x01\x02"))  # undecodable: logged raw
    return out


def _write(writer, frames) -> None:
    for i, f in enumerate(frames):
        writer.write_frame(f, "plant" if i % 2 else None)
        if i % 7 == 0:
            writer.write_json("/bench/events", int(f.timestamp * 1e9), {"kind": "x", "i": i, "nan": float("nan")})
    writer.close()


def _read_plain(path: Path) -> list[tuple[str, int, bytes]]:
    from mcap.reader import make_reader

    with path.open("rb") as f:
        return [(ch.topic, m.log_time, m.data) for _s, ch, m in make_reader(f).iter_messages(log_time_order=False)]


def _bench_that_dies(code: str) -> int:
    """Run `code` (a bench that prints its log process's pid, then os._exit(9)s), wait up to 30 s for that process
    to end; its pid."""
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60,
                         env=dict(os.environ, PYTHONPATH=str(ROOT)))
    assert res.returncode == 9, res.stderr
    child = int(res.stdout.split()[0])
    deadline = time.monotonic() + 30
    while Path(f"/proc/{child}").exists() and time.monotonic() < deadline:  # it finishes once the pipe closes
        time.sleep(0.05)
    return child


def test_the_forked_writer_writes_the_same_messages_as_the_writer(tmp_path):
    db = load_dbc(DBC)
    frames = _frames(db)
    _write(RunLogWriter(tmp_path / "a.mcap", db, metadata={"k": "v"}), frames)
    w = WriterProcess(tmp_path / "b.mcap", db, metadata={"k": "v"}, batch=5)
    child = w.pid
    _write(w, frames)
    a, b = _read_plain(tmp_path / "a.mcap"), _read_plain(tmp_path / "b.mcap")
    assert len(a) > len(frames) and a == b
    with pytest.raises(ChildProcessError):
        os.waitpid(child, os.WNOHANG)  # reaped by close()
    with RunLogReader(tmp_path / "a.mcap") as ra, RunLogReader(tmp_path / "b.mcap") as rb:
        assert rb.metadata == ra.metadata and rb.metadata["hil"]["k"] == "v"


def test_an_error_at_open_is_raised_in_the_bench(tmp_path):
    with pytest.raises(OSError):
        WriterProcess(tmp_path / "no" / "such" / "dir" / "x.mcap", load_dbc(DBC))


def test_writing_after_close_is_an_error(tmp_path):
    w = WriterProcess(tmp_path / "x.mcap", load_dbc(DBC))
    w.close()
    w.close()  # idempotent
    with pytest.raises(LogError):
        w.write_json("/bench/events", 1, {"a": 1})


def test_a_bench_that_dies_keeps_every_frame_it_sent(tmp_path):
    """The bench process ends without closing (as if killed): the child finishes the file with all it got."""
    log = tmp_path / "x.mcap"
    code = f"""
import os, can
from hil.can.codec import load_dbc
from hil.log.writer_process import WriterProcess
w = WriterProcess({str(log)!r}, load_dbc({str(DBC)!r}), batch=10)
for i in range(95):
    w.write_frame(can.Message(timestamp=1.0 + i * 1e-3, arbitration_id=0x7FF, data=b"\\x00"))
w.flush()
print(w.pid, flush=True)
os._exit(9)
"""
    _bench_that_dies(code)
    assert [t for t, _lt, _d in _read_plain(log)].count("/can/frames") == 95


def test_the_log_process_never_returns_into_the_bench_code_it_was_forked_from(tmp_path):
    """The bench dies first: the child finishes the file, finds nobody to tell, and exits; it must not unwind
    into its copy of the bench's stack (that would run the bench's own code a second time)."""
    log, marker = tmp_path / "x.mcap", tmp_path / "returned"
    code = f"""
import os, can
from hil.can.codec import load_dbc
from hil.log.writer_process import WriterProcess
try:
    w = WriterProcess({str(log)!r}, load_dbc({str(DBC)!r}), batch=10)
except BaseException as exc:  # only the forked log process could get here
    open({str(marker)!r}, "w").write(f"{{os.getpid()}} {{exc!r}}")
    raise
w.write_frame(can.Message(timestamp=1.0, arbitration_id=0x7FF, data=b"\\x00"))
w.flush()
print(w.pid, flush=True)
os._exit(9)
"""
    child = _bench_that_dies(code)
    assert not Path(f"/proc/{child}").exists()
    assert not marker.exists(), marker.read_text()
    assert [t for t, _lt, _d in _read_plain(log)].count("/can/frames") == 1
