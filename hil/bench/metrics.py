"""Metrics of a run, declared up front with their units (as OpenHTF measurements are).

`hil.measures.METRICS` names every metric a profile's verdicts may refer to;
`compute_metrics` fills in the values from a `RunRecord`. The angle metrics judge the last apply
phase (from its request to the next release/off request or the end of the run):
final_angle_error is measured minus target at the end of that phase, so a
positive error means beyond the target (more force than asked), as in the paper.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Collection

import numpy as np

from hil.bench.record import RunRecord
from hil.bench.states import EcuStates
from hil.can.codec import FrameCodec
from hil.measures import METRICS, MetricDef  # noqa: F401  (re-exported: the declarations)

CONTACT_FORCE = 50.0  # N
#: the states inferred from the commands of an ECU without a status frame: only the power cut (HOLD)
INFERRED_STATES = EcuStates({0: "HOLD"})
#: how long the duty stays 0 after a command at duty 0 for it to count as the power cut (no status frame)
CUT_QUIET = 0.05  # s


@functools.cache
def bench_states() -> EcuStates:
    """The states as the bench's own DBC numbers them: for a record made without a run's codec."""
    return EcuStates.of(FrameCodec.from_file())


def _pct(x: np.ndarray, q: float) -> float:
    return float(np.percentile(x, q)) if x.size else math.nan


def _at(t: np.ndarray, v: np.ndarray, when: float) -> float:
    """Last value at or before `when` (nan if none)."""
    if t.size == 0:
        return math.nan
    i = int(np.searchsorted(t, when, side="right")) - 1
    return float(v[i]) if i >= 0 else math.nan


def compute_metrics(rec: RunRecord, requests: list[tuple], *, start: float, end: float,
                    bitrate: float, frame_period: float, demand: list[tuple[float, float]] | None = None,
                    torque_per_newton: float | None = None,
                    faults: list[tuple[float, float | None]] | None = None,
                    timing_gaps: list[tuple[float, float]] | None = None,
                    plant_cuts: list[tuple[float, float]] | None = None,
                    states: EcuStates | None = None, absent: Collection[str] = ()) -> dict[str, float]:
    """requests: (t, mode, target, target_type) as the bench sent them, mode in off/apply/hold/release.

    demand: (t, target) of every request frame sent; torque_per_newton: 2·mu·R_eff of a wedge
    brake, for the brake-torque figures (computed from the measured clamp force).
    faults: (start, stop or None) of each fault injected (a process fault: when it was signalled);
    timing_gaps: windows the faults cut into the plant's frames, left out of its period figures;
    plant_cuts: (t, seconds since the last accepted command) of the plant's duty cuts.
    states: the ECU's state numbers by their DBC labels (default: the bench's own DBC's).
    absent: roles the ECU lacks (`present = false`): metrics needing one (hil.measures) are not measured;
    no force sensor: the force is PLANT_Truth's; no status: the power cut is the first duty 0 after driving.

    All times are the record's (seconds after its t0); [start, end] is the timed run, the
    part the timing and load figures are taken over.
    """
    out: dict[str, float] = {}
    duration = end
    states = bench_states() if states is None else states

    def window(role: str, *names: str) -> tuple[np.ndarray, ...]:
        arrays = rec.series[role].arrays(*names)
        keep = (arrays[0] >= start) & (arrays[0] <= end)
        return tuple(a[keep] for a in arrays)

    # the timed run only: what the endpoints do before the start or after the stop is not judged
    ts, ang, cur = window("sensors", "angle", "current")
    tf, force = window("truth" if "force" in absent else "force", "force")
    tst, state, rejected = window("status", "state", "rejected")
    ttr, tspeed = window("truth", "speed")
    status = (tst, state, states) if "status" not in absent else (*_inferred_hold(window("command", "duty")),
                                                                   INFERRED_STATES)
    end_phase = _apply_metrics(out, requests, duration, (ts, ang), (tf, force), status[:2], status[2])
    applies = [t for t, mode, *_ in requests if mode == "apply"]
    if applies:
        out.update(duty_phases(*window("command", "duty"), applies[-1], end_phase))
    _release_metrics(out, requests, ang, force, (tst, state), states)
    if torque_per_newton is not None and tf.size:
        out.update(_torque_metrics(requests, demand, tf, force * torque_per_newton, end_phase))
    out["peak_current"] = float(np.abs(cur).max()) if cur.size else math.nan
    out["peak_speed"] = float(np.abs(tspeed).max()) if tspeed.size else math.nan
    out["ecu_faults"] = float(np.count_nonzero(states.mask(state, "FAULT")))
    out["e2e_rejected_bench"] = float(rec.e2e_rejected)
    out["e2e_rejected_ecu"] = float(rejected[-1]) if rejected.size else 0.0
    out["frames_total"] = float(sum(rec.frame_counts.values()) + rec.unknown_frames + rec.diag_frames)
    out["frames_unknown"] = float(rec.unknown_frames)
    out["sensor_frames"] = float(len(ts))
    tc, = window("command")
    out["command_frames"] = float(len(tc))
    out["bus_load"] = rec.bits_between(start, end) / (end - start) / bitrate if end > start else math.nan
    if faults:
        out.update(fault_metrics(rec, faults, plant_cuts or [], start, end, window, states))
    elif plant_cuts is not None:
        out["plant_duty_cuts"] = float(sum(1 for t, _ in plant_cuts if start <= t <= end))
    out.update(_timing_metrics(ts, tc, frame_period, timing_gaps))
    return _measured(out, absent)


def _release_metrics(out: dict[str, float], requests: list[tuple], ang: np.ndarray, force: np.ndarray,
                     status: tuple[np.ndarray, np.ndarray], states: EcuStates) -> None:
    """After the last release: the final angle and force, and the time to IDLE."""
    releases = [t for t, mode, *_ in requests if mode == "release"]
    if releases:
        (tst, state), t_rel = status, releases[-1]
        out["release_final_angle"] = float(ang[-1]) if ang.size else math.nan
        out["release_final_force"] = float(force[-1]) if force.size else math.nan
        isel = (tst > t_rel) & states.mask(state, "IDLE")
        out["release_time"] = float(tst[isel][0] - t_rel) if isel.any() else math.nan


def _measured(out: dict[str, float], absent: Collection[str]) -> dict[str, float]:
    """The metrics without those that need a role the ECU does not have: "not measured"."""
    if not absent:
        return out
    return {k: v for k, v in out.items() if k not in METRICS or METRICS[k].missing(lambda r: r not in absent) is None}


def _inferred_hold(command: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """With no status frame, the ECU's HOLD as its commands show it: each command at duty 0 after one that
    drove the motor, the duty staying 0 for CUT_QUIET after it (a controller's zero crossings and chatter
    are not a power cut), as status samples (time, INFERRED_STATES' HOLD) for the apply metrics."""
    tc, duty = command
    driving = np.abs(duty) > 1e-6
    cuts = np.nonzero(~driving[1:] & driving[:-1])[0] + 1
    t_drive = tc[driving]
    nxt = np.searchsorted(t_drive, tc[cuts], side="right")  # the next driving command after each cut
    quiet = (nxt >= t_drive.size) | (t_drive[np.minimum(nxt, t_drive.size - 1)] > tc[cuts] + CUT_QUIET)
    return tc[cuts[quiet]], np.zeros(int(quiet.sum()))


def _apply_metrics(out: dict[str, float], requests: list[tuple], duration: float,
                   sensors: tuple[np.ndarray, np.ndarray], forces: tuple[np.ndarray, np.ndarray],
                   status: tuple[np.ndarray, np.ndarray], states: EcuStates) -> float:
    """The last apply phase's figures into out; returns the phase's end (the next release/off, or the end)."""
    (ts, ang), (tf, force), (tst, state) = sensors, forces, status
    applies = [(t, tgt) for t, mode, tgt, *_ in requests if mode == "apply"]
    angle_target = not requests or all(r[3] in ("motor_angle", "shaft_angle") for r in requests
                                       if len(r) > 3 and r[1] == "apply")
    if not applies:
        return duration
    t_apply, target = applies[-1]
    later = [t for t, mode, *_ in requests if t > t_apply and mode in ("release", "off")]
    end_phase = later[0] if later else duration
    sel = (ts >= t_apply) & (ts <= end_phase)
    if sel.any() and angle_target:
        a = ang[sel]
        tt = ts[sel]
        out["final_angle_error"] = float(a[-1] - target)
        out["overshoot"] = max(0.0, float(a.max() - target))
        out["rise_time"] = rise_time(tt, a, float(a[0]), target)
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
    hsel = (tst >= t_apply) & (tst <= end_phase) & states.mask(state, "HOLD")
    if hsel.any():
        t_cut = float(tst[hsel][0])
        out["power_cut_time"] = t_cut - t_apply
        t_ref = t_cut + 0.05
        if t_ref < end_phase:
            out["force_hold_drift"] = _at(tf, force, end_phase) - _at(tf, force, t_ref)
            out["angle_hold_drift"] = _at(ts, ang, end_phase) - _at(ts, ang, t_ref)
    return end_phase


def rise_time(t: np.ndarray, y: np.ndarray, start: float, target: float) -> float:
    """10-90 % rise time of y from `start` to `target` (the first samples at 10 % and at 90 % of the way);
    NaN where it never gets to 90 %, or there is no way to go."""
    step = target - start
    if step == 0.0:
        return math.nan
    frac = (y - start) / step
    at10, at90 = np.flatnonzero(frac >= 0.1), np.flatnonzero(frac >= 0.9)
    return float(t[at90[0]] - t[at10[0]]) if at90.size else math.nan


def duty_phases(tc: np.ndarray, duty: np.ndarray, t_apply: float, end_phase: float) -> dict[str, float]:
    """The SMC paper's timing landmarks of an apply: when full duty ends, how long the first braking
    (duty 0) run after it lasts. Full duty is |duty| within 0.1 % of the largest commanded in the phase."""
    sel = (tc >= t_apply) & (tc <= end_phase)
    t, d = tc[sel], np.abs(duty[sel])
    if d.size == 0 or d.max() <= 1e-6:
        return {}
    full = d >= 0.999 * d.max()
    first = int(np.argmax(full))
    below = np.nonzero(~full[first:])[0]
    if below.size == 0:
        return {}
    i_end = first + int(below[0])
    out = {"full_duty_time": float(t[i_end] - t_apply)}
    zero = np.nonzero(d[i_end:] <= 1e-6)[0]
    if zero.size:
        i0 = i_end + int(zero[0])
        moving = np.nonzero(d[i0:] > 1e-6)[0]
        out["first_brake_span"] = float((t[i0 + int(moving[0])] if moving.size else end_phase) - t[i0])
    return out


def _torque_metrics(requests: list[tuple], demand: list[tuple[float, float]] | None, tf: np.ndarray,
                    torque: np.ndarray, end_phase: float) -> dict[str, float]:
    """The brake torque (clamp force x torque per newton) at the phase's end, and its tracking of the demand."""
    out = {"final_torque": float(torque[tf <= end_phase][-1]) if (tf <= end_phase).any() else math.nan}
    torque_targets = [r for r in requests if len(r) > 3 and r[3] == "brake_torque" and r[1] == "apply"]
    if torque_targets and demand:
        t_first = torque_targets[0][0]
        dt_, dv = (np.asarray(x, dtype=float) for x in zip(*demand))
        keep = (dt_ >= t_first) & (dt_ <= end_phase)
        # before its first request the demand was none: a step at the start is a rising edge
        dt_, dv = np.concatenate(([t_first - 1e-6], dt_[keep])), np.concatenate(([0.0], dv[keep]))
        out.update(tracking_metrics(tf, torque, dt_, dv, "torque"))
    return out


def _timing_metrics(ts: np.ndarray, tc: np.ndarray, frame_period: float,
                    timing_gaps: list[tuple[float, float]] | None) -> dict[str, float]:
    """The plant's frame period and jitter (the faults' gaps left out), the ECU's jitter, sensor->command latency."""
    out: dict[str, float] = {}
    if ts.size > 2:
        d = np.diff(ts)
        if timing_gaps:  # periods a fault broke (a stalled plant, dropped frames) are the fault's, not jitter
            keep = np.ones(d.size, dtype=bool)
            for a, b in timing_gaps:
                keep &= ~((ts[1:] >= a) & (ts[:-1] <= b))
            d = d[keep] if keep.any() else d[:0]
        j = np.abs(d - frame_period)
        out["plant_period_p50"] = _pct(d, 50)
        out["plant_jitter_p50"] = _pct(j, 50)
        out["plant_jitter_p99"] = _pct(j, 99)
        out["plant_jitter_max"] = float(j.max()) if j.size else math.nan
    if tc.size > 2:
        out["ecu_jitter_p99"] = _pct(np.abs(np.diff(tc) - frame_period), 99)
    if ts.size and tc.size:
        idx = np.searchsorted(tc, ts, side="right")
        ok = idx < tc.size
        lat = tc[idx[ok]] - ts[ok]
        out["latency_p50"] = _pct(lat, 50)
        out["latency_p99"] = _pct(lat, 99)
    return out


def fault_metrics(rec: RunRecord, faults: list[tuple[float, float | None]], plant_cuts: list[tuple[float, float]],
                  start: float, end: float, window, states: EcuStates) -> dict[str, float]:
    """The reactions to injected faults, timed from the first fault's start (see hil.measures)."""
    out: dict[str, float] = {}
    t_f = min(s for s, _ in faults)
    out["faults_injected"] = float(len(faults))
    tst, state, code = window("status", "state", "fault_code")
    fault = states.mask(state, "FAULT")
    out["ecu_fault_code"] = float(code[fault][0]) if fault.any() else math.nan
    sel = fault & (tst >= t_f - 1e-9)
    reaction = float(tst[sel][0] - t_f) if sel.any() else math.nan
    out["fault_reaction_time"] = reaction
    tc, duty, enable = window("command", "duty", "enable")
    if enable.size != tc.size:  # a foreign command without an enable signal
        enable = np.ones(tc.size)
    after = np.nonzero(tc >= t_f - 1e-9)[0]
    off = math.nan
    if after.size:
        unsafe = np.nonzero((np.abs(duty[after]) > 1e-6) & (enable[after] > 0.5))[0]
        if unsafe.size == 0:
            off = float(tc[after[0]] - t_f)
        elif after[unsafe[-1]] + 1 < tc.size:
            off = float(tc[after[unsafe[-1]] + 1] - t_f)
    out["motor_off_time"] = off
    out["safe_state_time"] = max(reaction, off) if math.isfinite(reaction) and math.isfinite(off) else math.nan
    cuts = [(t, a) for t, a in plant_cuts if start <= t <= end]
    out["plant_duty_cuts"] = float(len(cuts))
    later = [a for t, a in cuts if t >= t_f - 1e-9]
    out["plant_cut_time"] = float(later[0]) if later else math.nan
    return out


def tracking_metrics(t: np.ndarray, y: np.ndarray, demand_t: np.ndarray, demand_v: np.ndarray,
                     prefix: str) -> dict[str, float]:
    """Tracking figures of a response y(t) to a sampled demand (held between samples).

    Errors (RMS, max) over the whole demand; step figures for each rising edge of the
    demand (a change by more than 5 % of its range between two samples): overshoot (fraction)
    of the step size, rise time 10-90 %, time to 100 %, settling time into +-2 % of the
    step size, steady-state error over the last 10 % before the next edge. The step
    figures are the worst overshoot and the mean of the times over the rising edges.
    """
    out: dict[str, float] = {}
    if demand_t.size < 2 or t.size < 2:
        return out
    sel = (t >= demand_t[0]) & (t <= demand_t[-1] + 0.01)
    tt, yy = t[sel], y[sel]
    if tt.size < 2:
        return out
    idx = np.searchsorted(demand_t, tt, side="right") - 1
    ref = demand_v[np.clip(idx, 0, demand_v.size - 1)]
    err = ref - yy
    out[f"{prefix}_rms_error"] = float(np.sqrt(np.mean(err ** 2)))
    out[f"{prefix}_max_error"] = float(np.max(np.abs(err)))
    span = float(demand_v.max() - demand_v.min())
    if span <= 0:
        return out
    steps = np.diff(demand_v)
    edges = np.nonzero(np.abs(steps) > 0.05 * span)[0] + 1  # every jump, rising or falling
    jumps = [j for j in edges if steps[j - 1] > 0]
    overshoots, rises, reach, settles, sse = [], [], [], [], []
    for j in jumps:
        later = edges[edges > j]
        t_edge = demand_t[j]
        t_next = demand_t[later[0]] if later.size else demand_t[-1] + 0.01  # until the demand moves on
        w = (tt >= t_edge) & (tt < t_next)
        if w.sum() < 3:
            continue
        ov, rise, to_target, settle, err_ss = _step_figures(tt[w], yy[w], t_edge, float(demand_v[j - 1]),
                                                            float(demand_v[j]))
        overshoots.append(ov)
        if rise is not None:
            rises.append(rise)
        if to_target is not None:
            reach.append(to_target)
        settles.append(settle)
        sse.append(err_ss)
    if overshoots:
        out[f"{prefix}_overshoot"] = max(overshoots)
        out[f"{prefix}_rise_time"] = float(np.mean(rises)) if rises else math.nan
        out[f"{prefix}_time_to_target"] = float(np.mean(reach)) if reach else math.nan
        out[f"{prefix}_settling_time"] = float(np.mean(settles)) if settles else math.nan
        out[f"{prefix}_steady_state_error"] = sse[-1]
        out[f"{prefix}_steps"] = float(len(overshoots))
    return out


def _step_figures(tw: np.ndarray, yw: np.ndarray, t_edge: float, a: float,
                  b: float) -> tuple[float, float | None, float | None, float, float]:
    """One rising edge a -> b at t_edge, its response yw(tw): overshoot (fraction of the step), rise time
    10-90 % (None if not reached), time to 100 % (None if not reached), settling time into +-2 % (nan if
    never), steady-state error over the last 10 % of the window."""
    step = b - a
    frac = (yw - a) / step
    overshoot = max(0.0, float(frac.max() - 1.0))  # a fraction, like every '%' metric
    i10, i90, i100 = (np.nonzero(frac >= q)[0] for q in (0.1, 0.9, 1.0))
    rise = float(tw[i90[0]] - tw[i10[0]]) if i10.size and i90.size else None
    to_target = float(tw[i100[0]] - t_edge) if i100.size else None
    outside = np.nonzero(np.abs(yw - b) > 0.02 * abs(step))[0]
    if outside.size == 0:
        settle = 0.0
    elif outside[-1] + 1 < yw.size:
        settle = float(tw[outside[-1] + 1] - t_edge)
    else:
        settle = math.nan
    tail = tw >= tw[-1] - 0.1 * (tw[-1] - tw[0])
    return overshoot, rise, to_target, settle, float(b - yw[tail].mean())
