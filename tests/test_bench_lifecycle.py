"""What a run starts is stopped on every path (one ExitStack): an error, Ctrl-C, and the log is finished.

No child process here: the endpoints are external fakes that count their stops, on a python-can
virtual bus (the autouse fixture fails a test that leaves that bus open).
"""

from __future__ import annotations

from pathlib import Path

import pytest

from hil.bench import runner
from hil.bench.endpoints import ExternalEndpoint
from hil.errors import EXIT_INTERRUPTED
from hil.can.bus import BusSpec
from hil.errors import EXIT_BENCH, HilTimeout
from hil.log.reader import RunLogReader
from hil.profile import load_profile

PROFILE = Path(__file__).resolve().parents[1] / "bench_profiles" / "iepb_smc_492.toml"


class CountingEndpoint(ExternalEndpoint):
    def __init__(self, role: str, alive_role: str):
        super().__init__(role, alive_role)
        self.stops = 0

    def stop(self) -> dict:
        self.stops += 1
        return {"stopped": self.stops}


def bench(tmp_path: Path, monkeypatch) -> runner.BenchRun:
    monkeypatch.setattr(runner, "make_endpoint", lambda role, kind, extra=None: CountingEndpoint(
        role, "status" if role == "ecu" else "sensors"))
    opts = runner.RunOptions(out_dir=tmp_path, bus=BusSpec("virtual", f"hil-lifecycle-{tmp_path.name}"),
                             ecu="external", plant="external", first_frames_timeout=0.2, live=False,
                             log_path=tmp_path / "run.mcap")
    return runner.BenchRun(load_profile(PROFILE), opts)


def verdict_of(path: Path) -> dict:
    with RunLogReader(path) as r:  # readable: the writer was finished
        return [v for _t, v in r.iter_json("/bench/verdict")][-1]


def test_an_error_stops_everything_and_the_log_says_why(tmp_path, monkeypatch):
    b = bench(tmp_path, monkeypatch)
    with pytest.raises(HilTimeout, match="no sensors, status frames within 0.2 s"):
        b.run()
    assert (b.ecu.stops, b.plant.stops) == (1, 1)
    assert not b._logger.is_alive() and b._bus._is_shutdown
    v = verdict_of(tmp_path / "run.mcap")
    assert (v["outcome"], v["exit_code"]) == ("ERROR", EXIT_BENCH) and "no sensors, status frames" in v["error"]


def test_ctrl_c_ends_the_run_cleanly_as_aborted(tmp_path, monkeypatch):
    b = bench(tmp_path, monkeypatch)

    def interrupted(logger):
        raise KeyboardInterrupt

    monkeypatch.setattr(b, "_await_first_frames", interrupted)
    res = b.run()
    assert (res.outcome, res.exit_code, res.error) == ("ABORTED", EXIT_INTERRUPTED, "interrupted (Ctrl-C)")
    assert res.reports == {"ecu": {"stopped": 1}, "plant": {"stopped": 1}}
    assert not b._logger.is_alive() and b._bus._is_shutdown
    assert verdict_of(res.log_path)["outcome"] == "ABORTED"


def test_a_ctrl_c_the_moment_the_log_is_open_still_finishes_it_as_aborted(tmp_path, monkeypatch):
    """SIGINT to this process right after the MCAP file is written, before the bench has its finisher:
    it waits until the log has one (RunInterrupts.deferred), then ends the run as ABORTED."""
    import os
    import signal

    b = bench(tmp_path, monkeypatch)
    real = runner.RunLogWriter

    class InterruptedAtOpen(real):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            os.kill(os.getpid(), signal.SIGINT)  # (a real signal: delivered once the bench lets it in)

    monkeypatch.setattr(runner, "RunLogWriter", InterruptedAtOpen)
    res = b.run()
    assert (res.outcome, res.exit_code) == ("ABORTED", EXIT_INTERRUPTED)
    assert verdict_of(tmp_path / "run.mcap")["outcome"] == "ABORTED"
    assert b._bus._is_shutdown


def test_a_ctrl_c_that_c_code_swallowed_is_raised_at_the_runs_next_check(tmp_path, monkeypatch):
    """CPython loses a KeyboardInterrupt raised inside some C calls (abc.__subclasscheck__ under a Cython
    module's init): here one is raised and swallowed as they do; the run still stops, ABORTED."""
    import os
    import signal

    b = bench(tmp_path, monkeypatch)
    real_start = b._start_logger

    def start_and_swallow(running):
        try:
            os.kill(os.getpid(), signal.SIGINT)
            for _ in range(1000):  # the handler runs at one of these bytecodes
                pass
        except KeyboardInterrupt:
            pass  # as C code that clears the error
        return real_start(running)

    monkeypatch.setattr(b, "_start_logger", start_and_swallow)
    res = b.run()
    assert (res.outcome, res.exit_code, res.error) == ("ABORTED", EXIT_INTERRUPTED, "interrupted (Ctrl-C)")
    assert res.reports == {"ecu": {"stopped": 1}, "plant": {"stopped": 1}}
    assert verdict_of(tmp_path / "run.mcap")["outcome"] == "ABORTED"
