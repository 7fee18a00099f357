"""Metrics of a run, declared up front with their units (as OpenHTF measurements are).

`hil.measures.METRICS` names every metric a profile's verdicts may refer to;
`compute_metrics` fills in the values from a `RunRecord`. The angle metrics judge the last apply
phase (from its request to the next release/off request or the end of the run):
final_angle_error is measured minus target at the end of that phase, so a
positive error means beyond the target (more force than asked), as in the paper.
"""

from __future__ import annotations

import math
import numpy as np

from hil.bench.record import RunRecord
from hil.measures import METRICS, MetricDef  # noqa: F401  (re-exported: the declarations)


STATE_HOLD, STATE_IDLE, STATE_FAULT = 2, 0, 4  # ECU_Status.State values (the DBC's value table)
CONTACT_FORCE = 50.0  # N


def _pct(x: np.ndarray, q: float) -> float:
    return float(np.percentile(x, q)) if x.size else math.nan


def _at(t: np.ndarray, v: np.ndarray, when: float) -> float:
    """Last value at or before `when` (nan if none)."""
    if t.size == 0:
        return math.nan
    i = int(np.searchsorted(t, when, side="right")) - 1
    return float(v[i]) if i >= 0 else math.nan


def compute_metrics(rec: RunRecord, requests: list[tuple[float, str, float]], *, start: float, end: float,
                    bitrate: float, frame_period: float) -> dict[str, float]:
    """requests: (t, mode, target) as the bench sent them, mode in off/apply/hold/release.

    All times are the record's (seconds after its t0); [start, end] is the timed run, the
    part the timing and load figures are taken over.
    """
    out: dict[str, float] = {}
    duration = end
    def window(role: str, *names: str) -> tuple[np.ndarray, ...]:
        arrays = rec.series[role].arrays(*names)
        keep = (arrays[0] >= start) & (arrays[0] <= end)
        return tuple(a[keep] for a in arrays)

    # the timed run only: what the endpoints do before the start or after the stop is not judged
    ts, ang, cur = window("sensors", "angle", "current")
    tf, force = window("force", "force")
    tst, state, rejected = window("status", "state", "rejected")
    ttr, tspeed = window("truth", "speed")

    applies = [(t, tgt) for t, mode, tgt in requests if mode == "apply"]
    end_phase = duration
    if applies:
        t_apply, target = applies[-1]
        later = [t for t, mode, _ in requests if t > t_apply and mode in ("release", "off")]
        end_phase = later[0] if later else duration
        sel = (ts >= t_apply) & (ts <= end_phase)
        if sel.any():
            a = ang[sel]
            tt = ts[sel]
            out["final_angle_error"] = float(a[-1] - target)
            out["overshoot"] = max(0.0, float(a.max() - target))
            band = 0.02 * abs(target)
            outside = np.nonzero(np.abs(a - target) > band)[0]
            if outside.size == 0:
                out["settling_time"] = 0.0
            elif outside[-1] + 1 < a.size:
                out["settling_time"] = float(tt[outside[-1] + 1] - t_apply)
            else:
                out["settling_time"] = math.nan
        fsel = (tf >= t_apply) & (tf <= end_phase)
        if fsel.any():
            f = force[fsel]
            out["final_force"] = float(f[-1])
            contact = np.nonzero(f > CONTACT_FORCE)[0]
            out["time_to_contact"] = float(tf[fsel][contact[0]] - t_apply) if contact.size else math.nan
        hsel = (tst >= t_apply) & (tst <= end_phase) & (state == STATE_HOLD)
        if hsel.any():
            t_cut = float(tst[hsel][0])
            out["power_cut_time"] = t_cut - t_apply
            t_ref = t_cut + 0.05
            if t_ref < end_phase:
                out["force_hold_drift"] = _at(tf, force, end_phase) - _at(tf, force, t_ref)
                out["angle_hold_drift"] = _at(ts, ang, end_phase) - _at(ts, ang, t_ref)
    releases = [t for t, mode, _ in requests if mode == "release"]
    if releases:
        t_rel = releases[-1]
        out["release_final_angle"] = float(ang[-1]) if ang.size else math.nan
        out["release_final_force"] = float(force[-1]) if force.size else math.nan
        isel = (tst > t_rel) & (state == STATE_IDLE)
        out["release_time"] = float(tst[isel][0] - t_rel) if isel.any() else math.nan
    out["peak_current"] = float(np.abs(cur).max()) if cur.size else math.nan
    out["peak_speed"] = float(np.abs(tspeed).max()) if tspeed.size else math.nan
    out["ecu_faults"] = float(np.count_nonzero(state == STATE_FAULT))
    out["e2e_rejected_bench"] = float(rec.e2e_rejected)
    out["e2e_rejected_ecu"] = float(rejected[-1]) if rejected.size else 0.0
    out["frames_total"] = float(sum(rec.frame_counts.values()) + rec.unknown_frames)
    out["frames_unknown"] = float(rec.unknown_frames)
    out["sensor_frames"] = float(len(ts))
    tc, = window("command")
    out["command_frames"] = float(len(tc))
    out["bus_load"] = rec.bits_between(start, end) / (end - start) / bitrate if end > start else math.nan
    if ts.size > 2:
        d = np.diff(ts)
        j = np.abs(d - frame_period)
        out["plant_period_p50"] = _pct(d, 50)
        out["plant_jitter_p50"] = _pct(j, 50)
        out["plant_jitter_p99"] = _pct(j, 99)
        out["plant_jitter_max"] = float(j.max())
    if tc.size > 2:
        out["ecu_jitter_p99"] = _pct(np.abs(np.diff(tc) - frame_period), 99)
    if ts.size and tc.size:
        idx = np.searchsorted(tc, ts, side="right")
        ok = idx < tc.size
        lat = tc[idx[ok]] - ts[ok]
        out["latency_p50"] = _pct(lat, 50)
        out["latency_p99"] = _pct(lat, 99)
    return out
