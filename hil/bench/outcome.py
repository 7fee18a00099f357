"""A run's outcome: its metrics, whether the bench kept real time, the exit code, the verdict record.

Bus-free: everything here is computed from what the run recorded, so each decision is tested on
made-up figures (tests/test_bench_outcome.py). PASS/FAIL judge the device; ERROR (exit 3) is the
bench's failure, including a run that lost real time; ABORTED is Ctrl-C.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

from hil.bench.verdicts import ABORTED, ERROR, PASS, VerdictResult, outcome
from hil.diag.dtc import format_dtc
from hil.errors import EXIT_BENCH, EXIT_FAIL, EXIT_INTERRUPTED, EXIT_PASS
from hil.lockstep import REQUEST_PERIOD
from hil.measures import unit_of

#: the exit code of a run ended by Ctrl-C (128 + SIGINT)
#: the figures of the children's loops (their HIL-REPORT) that a real-time run keeps as metrics
LOOP_FIGURES = ("late_p50_s", "late_p99_s", "late_max_s", "missed_cycles", "worst_wake_s", "dropped_periods",
                "cpu_s")


@dataclass
class RunResult:
    outcome: str
    exit_code: int
    log_path: Path
    metrics: dict[str, float] = field(default_factory=dict)
    verdicts: list[VerdictResult] = field(default_factory=list)
    error: str | None = None
    reports: dict[str, dict] = field(default_factory=dict)
    mode: str = "realtime"
    sim_s: float | None = None  # lockstep: simulated seconds run, and the wall time they took
    wall_s: float | None = None
    #: a real-time run: process -> the scheduling it got (hil.rt, the log's `rt` record)
    rt: dict[str, str] = field(default_factory=dict)

    @property
    def speedup(self) -> float | None:
        return self.sim_s / self.wall_s if self.sim_s and self.wall_s else None

    def decide(self, error: str | None, aborted: bool, interrupted_code: int = EXIT_INTERRUPTED) -> None:
        """Outcome and exit code: ABORTED (128 + the signal: 130 on Ctrl-C, 143 SIGTERM, 129 SIGHUP), ERROR (3) on
        the bench's error, else the verdicts'."""
        if aborted:
            self.outcome, self.exit_code, self.error = ABORTED, interrupted_code, error
        elif error is not None:
            self.outcome, self.exit_code, self.error = ERROR, EXIT_BENCH, error
        else:
            self.outcome = outcome(self.verdicts)
            self.exit_code = EXIT_PASS if self.outcome == PASS else EXIT_FAIL


def timing_free(metrics: dict[str, float]) -> dict[str, float]:
    """A lockstep run's metrics: no timing figures (every frame of a tick has the tick's time)."""
    return {k: v for k, v in metrics.items() if not k.startswith(("plant_jitter_", "latency_"))}


def loop_metrics(reports: Mapping[str, dict]) -> dict[str, float]:
    """The children's loop figures as metrics, `<role>_loop_<figure>` (real time only: wall-clock figures
    would make two identical lockstep runs differ)."""
    return {f"{role}_loop_{k}": float(rep[k]) for role, rep in reports.items() for k in LOOP_FIGURES if k in rep}


def ecu_reported(state_changes: Iterable[tuple[float, int, int]], t0: float | None, duration: float,
                 fault_labels: Mapping[int, str], code: str) -> bool:
    """The ECU's status reported this FaultCode (a DBC label) during the run (t0 .. t0 + duration)."""
    return t0 is not None and any(fault_labels.get(fc) == code and 0.0 <= t - t0 <= duration
                                  for t, _st, fc in state_changes)


@dataclass(frozen=True)
class RealTimeFacts:
    """What a real-time run with both endpoints internal knows of its own timing at its end."""

    request_gap_max: float  # the longest the bench went without sending its request [s]
    request_timeout: float  # the ECU's [s]
    sensor_timeout: float  # the ECU's [s]
    frame_period: float  # the plant's [s]
    duration: float
    #: the ECU reported REQUEST_TIMEOUT during the run
    ecu_request_timeout: bool = False
    first_fault: float = math.inf  # run time the first fault started
    plant_cuts: tuple[tuple[float, float], ...] = ()  # (t, seconds without a command) of the plant's duty cuts


def lost_real_time(f: RealTimeFacts, metrics: Mapping[str, float]) -> str | None:
    """With both endpoints internal, a gap past the ECU's timeouts is the bench's failure: the reason, or None.

    The ECU then faults as it must, but the run says nothing about the ECU: it is an
    ERROR (exit 3) with the reason, not a FAIL. Where the plant or the ECU is real
    hardware, the gap is the device's and the verdicts judge it (the caller asks only for both internal).
    """
    # the ECU measures the gap between the requests it accepted: the bench's own gap plus the
    # delivery jitter of two frames, so a gap within two request periods of its timeout counts
    # when the ECU did time out
    timeout = f.request_timeout
    if f.request_gap_max >= timeout or (f.request_gap_max >= timeout - 2 * REQUEST_PERIOD and f.ecu_request_timeout):
        return (f"the bench lost real time: it sent no request for {f.request_gap_max * 1e3:.0f} ms, past the "
                f"ECU's request timeout of {timeout * 1e3:.0f} ms (the machine stalled the "
                "bench); this run does not judge the ECU")
    early = [(t, a) for t, a in f.plant_cuts if 0.0 <= t < min(f.first_fault, f.duration)]
    if early:  # the ECU answers every sensor frame: commands missing this long before any fault are a stall
        t, a = early[0]
        return (f"the bench lost real time: the plant got no command for {a * 1e3:.0f} ms at {t:.3f} s, before "
                "any fault (the machine stalled the ECU or the bus); this run does not judge the ECU")
    gap = metrics.get("plant_jitter_max", 0.0) + f.frame_period
    if math.isfinite(gap) and gap >= f.sensor_timeout:
        return (f"the bench lost real time: no sensor frame on the bus for {gap * 1e3:.0f} ms, past the ECU's "
                f"sensor timeout of {f.sensor_timeout * 1e3:.0f} ms (the machine stalled the plant or the "
                "bus); this run does not judge the ECU")
    return None


def metric_entries(result: RunResult) -> list[dict]:
    """The metrics as the verdict record lists them: name, value in its unit (None if not finite), passed."""
    judged: dict[str, bool] = {}
    for vr in result.verdicts:
        judged[vr.metric] = judged.get(vr.metric, True) and vr.passed
    out = []
    for name, value in sorted(result.metrics.items()):
        unit = unit_of(name)
        if isinstance(value, list):  # dtcs: the codes, and in the SAE form
            entry = {"name": name, "value": list(value), "unit": unit, "codes": [format_dtc(c) for c in value]}
        else:
            v = value * 100.0 if unit == "%" else value
            entry = {"name": name, "value": v if math.isfinite(v) else None, "unit": unit}
        if name in judged:
            entry["passed"] = judged[name]
        out.append(entry)
    return out


def verdict_record(result: RunResult, profile: str, e2e_bench: dict, state_changes: list[dict]) -> dict:
    """The log's /bench/verdict message."""
    return {"outcome": result.outcome, "exit_code": result.exit_code, "error": result.error,
            "profile": profile, "verdicts": [v.as_dict() for v in result.verdicts],
            "metrics": metric_entries(result), "e2e_bench": e2e_bench,
            "run": {"mode": result.mode, "sim_s": result.sim_s, "wall_s": result.wall_s,
                    "speedup": result.speedup},
            "ecu_state_changes": state_changes}


__all__ = ["LOOP_FIGURES", "RealTimeFacts", "RunResult", "ecu_reported", "loop_metrics",
           "lost_real_time", "metric_entries", "timing_free", "verdict_record"]
