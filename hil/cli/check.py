"""`hil check PROFILE`: what a run of the profile would put on the bus and expect of it, without running.

The profile loader's checks (exit 2, one line naming the file, the key and what was expected) and the
role map's against the DBC (the bench's start-up checks), then a table: what the bench sends (its
requests, the rest bus), what its plant sends, what it expects to receive from the ECU, the faults
and what each verdict needs. IDs above 0x7FF are 29-bit; FD frames show their length and BRS.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from hil.bench.verdicts import evaluate
from hil.can.codec import DEFAULT_DBC, FrameCodec, RoleCodec, load_dbc, load_station_dbc
from hil.lockstep import REQUEST_PERIOD
from hil.measures import METRICS
from hil.plant.fmu_model import variable_rows
from hil.plant.registry import PLANTS
from hil.profile import Profile, load_profile
from hil.sections import TARGET_TYPES
from hil.units import SI_UNIT, split_quantity

#: who sends each role's frames in a run
BENCH_ROLES = ("request",)
PLANT_ROLES = ("sensors", "force", "truth")
ECU_ROLES = ("command", "status", "internals")
ROLE_NAMES = (*BENCH_ROLES, *PLANT_ROLES, *ECU_ROLES)
#: metric name part -> the roles its figures are taken from (the first part found counts)
_NEEDS = (("dtcs", ("diag",)), ("e2e_rejected_ecu", ("status",)), ("e2e_rejected_bench", ("the bench's E2E check",)),
          ("ecu_", ("status",)), ("power_cut", ("status",)), ("release_time", ("status",)),
          ("peak_speed", ("truth",)), ("torque", ("force",)), ("force", ("force",)), ("motor_off", ("command",)),
          ("plant_", ("sensors",)), ("latency", ("sensors", "command")), ("frames", ("the bus",)),
          ("bus_load", ("the bus",)), ("fault_reaction", ("status",)), ("fault", ("command",)),
          ("safe_state", ("status",)),
          ("angle", ("sensors",)), ("overshoot", ("sensors",)), ("settling", ("sensors",)),
          ("contact", ("force",)), ("current", ("sensors",)))


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "check", help="show what a profile's run sends, expects and judges, without running it",
        description="Load a profile with every check a run makes before it starts (exit 2 on the first "
                    "problem) and print what the bench will send (roles, rest bus, cycle times, IDs), what "
                    "it expects to receive, the faults and what each verdict needs.")
    p.add_argument("profile", type=Path, help="bench profile (TOML)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="overrides",
                   help="override a profile key, as for hil run")
    p.add_argument("--allow-outside-paths", action="store_true", help="as for hil run")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    profile = load_profile(args.profile, args.overrides, allow_outside_paths=args.allow_outside_paths)
    print("\n".join(check_lines(profile)))
    return 0


def check_lines(p: Profile) -> list[str]:
    """The report of `hil check` (raises what the loader and the bench's start-up checks raise)."""
    db = load_station_dbc(p.station.dbc, p.station.role_map())  # with the bench's own frames it lacks
    codec = FrameCodec(db, p.station.role_map(), dbc_path=str(p.station.dbc))
    rest = {name: RoleCodec(name, e.role(p.station.e2e), db.get_message_by_name(name))
            for name, e in p.station.restbus.items()}
    st = p.station
    lines = [f"profile {p.name} ({p.path.name}, DBC {st.dbc.name}): {p.description or '-'}",
             f"bus: {'CAN FD (every bus opened with fd)' if st.fd else 'classic CAN'}, "
             f"{st.bitrate / 1e3:g} kbit/s nominal, E2E {'on' if st.e2e else 'off'}, {p.duration:g} s", ""]
    lines += _frames("the bench sends", codec, BENCH_ROLES, {"request": f"{REQUEST_PERIOD * 1e3:g} ms + on change"})
    for name, rc in rest.items():
        lines += [_row(f"restbus {name}", rc, _cycle(p.station.restbus[name].cycle, rc)),
                  "    " + _values(p.station.restbus[name], rc)]
    plant_cycles = {"sensors": _ms(p.plant.frame_period), "force": _ms(p.plant.frame_period),
                    "truth": _ms(p.plant.truth_period)}
    lines += _fmu(p)
    lines += ["", *_frames("its plant sends (the plant emulator; --plant external: the rig)", codec, PLANT_ROLES,
                           plant_cycles)]
    own = _own_messages(p)
    expected = [r for r in ECU_ROLES if own is None or _message(codec, r) in own or _message(codec, r) is None]
    lines += ["", *_frames("it expects to receive (the ECU)", codec, expected, {})]
    for role in (r for r in ECU_ROLES if r not in expected):  # a bench frame merged into a foreign DBC
        lines.append(f"  ({role}: none expected; {st.dbc.name} has no {_message(codec, role)}, which only the "
                     "bench's virtual ECU sends)")
    lines += _diag(getattr(p, "diag", None))
    lines += ["", "requests:", *(_request(p, i, rq) for i, rq in enumerate(p.requests))]
    lines += [note for i, rq in enumerate(p.requests) if (note := _target_note(p, i, rq))]
    lines += ["", "faults:", *(_fault(f, codec, rest) for f in p.faults)] if p.faults else []
    lines += ["", "verdicts:", *(_verdict(v, codec) for v in p.verdicts)]
    return lines


def _fmu(p: Profile) -> list[str]:
    """An FMU plant: which FMU, its step, and its variables (name, causality, type, unit, start) with what maps each."""
    fmu = getattr(p.plant, "fmu", None)
    if fmu is None or fmu.info is None:
        return []
    i = fmu.info
    n = round(p.plant.frame_period / fmu.step_s)
    head = [f"plant: FMU {i.model_name} ({i.path.name}), FMI {i.fmi_version} co-simulation, by {i.generator}, "
            f"GUID {i.guid}", f"  step {fmu.step_s * 1e3:g} ms ({n} per {p.plant.frame_period * 1e3:g} ms frame); "
            f"binaries for {', '.join(i.platforms)}",
            f"  {'variable':<{max([len(x) for x in i.variables] + [8])}} {'causality':<20} {'type':<8} "
            f"{'unit':<8} {'start':<12} mapped as"]
    return ["", *head, *variable_rows(i, fmu.mapped())]


def _own_messages(p: Profile) -> set[str] | None:
    """The messages of the station's own DBC file (None: the bench's DBC, nothing merged into it)."""
    if p.station.dbc.resolve() == DEFAULT_DBC.resolve():
        return None
    return {m.name for m in load_dbc(p.station.dbc).messages}


def _message(codec: FrameCodec, role: str) -> str | None:
    spec = codec.roles.roles.get(role)
    return None if spec is None or getattr(spec, "present", True) is False else spec.message


def _frames(title: str, codec: FrameCodec, roles: Iterable[str], cycles: dict[str, str]) -> list[str]:
    out = [f"{title}:"]
    for role in roles:
        spec = codec.roles.roles.get(role)
        if spec is None or getattr(spec, "present", True) is False:
            continue  # an absent role: nothing sent, nothing waited for
        rc = codec.get(role)
        if rc is None:
            out.append(f"  {role:<22} {spec.message} (not in the DBC: not sent)")
            continue
        out.append(_row(role, rc, cycles.get(role) or _cycle(None, rc)))
    return out


def _diag(diag: Any) -> list[str]:
    """The UDS addresses of a [diag] section, where the profile has one."""
    req, resp = getattr(diag, "request_id", None), getattr(diag, "response_id", None)
    if req is None or resp is None:
        return []
    return [f"  {'diag (UDS, ISO-TP)':<22} requests on {_ident(req, req > 0x7FF)}, responses on "
            f"{_ident(resp, resp > 0x7FF)}: DTCs read at the end"]


def _ident(frame_id: int, extended: bool) -> str:
    return f"0x{frame_id:08X} 29-bit" if extended else f"0x{frame_id:03X} 11-bit"


def _row(what: str, rc: RoleCodec, cycle: str) -> str:
    fmt = ("FD" + (" BRS" if rc.bitrate_switch else "")) if rc.is_fd else "classic"
    ident = _ident(rc.frame_id, rc.is_extended)
    e2e = f"E2E data ID 0x{rc.data_id:04X}" if rc.e2e else "no E2E"
    return f"  {what:<22} {rc.name:<20} {ident:<18} {fmt:<8} {rc.length:>2} B  {cycle:<18} {e2e}"


def _cycle(cycle: float | None, rc: RoleCodec) -> str:
    if cycle is not None and abs(cycle - rc.cycle_time_s) > 1e-12:
        return f"{_ms(cycle)} (profile)"
    return f"{_ms(rc.cycle_time_s)} (DBC)" if rc.cycle_time_s else "- (no cycle time)"


def _ms(t: float) -> str:
    return f"{t * 1e3:g} ms"


def _values(entry: Any, rc: RoleCodec) -> str:
    parts = []
    for sig, v in entry.values.items():
        unit = rc.dbc_message.get_signal_by_name(sig).unit
        label = entry.labels.get(sig)
        parts.append(f"{sig} = {label} ({v:g})" if label else f"{sig} = {v:g}{' ' + unit if unit else ''}")
    if entry.counter and rc.e2e:
        parts.append(f"{entry.counter} alive counter, {entry.crc} CRC")
    return ", ".join(parts) + "; other signals at their start value" if parts else "every signal at its start value"


def _request(p: Profile, i: int, rq: Any) -> str:
    """One request: when, what, the target in the bench's unit (and as written, where that differs)."""
    unit = SI_UNIT[TARGET_TYPES[rq.target_type]]
    ctrl = rq.controller or f"{p.ecu.controller} (the [ecu] default)"
    head = f"  [{i}] at {rq.at:g} s  {rq.mode:<8}"
    if rq.mode not in ("apply", "hold"):
        return f"{head} controller {ctrl}" if rq.controller else head.rstrip()
    def q(v: float) -> str:  # the FIXEWB's shaft angles are the paper's deg: both
        return f"{v:.6g} {unit}" + (f" ({math.degrees(v):.6g} deg)" if rq.target_type == "shaft_angle" else "")

    sig = rq.signal
    if sig is None:
        written = split_quantity(rq.target_text or "")
        what = f"target {q(rq.target)}" + (f' (written "{rq.target_text}")' if written and written[1] != unit else "")
    elif sig.shape == "step":
        what = f"step to {q(sig.peak())}"
    elif sig.shape == "multistep":
        what = f"multistep {', '.join(q(v) for v in sig.levels)}, {sig.step_time:g} s each"
    else:
        what = f"{sig.shape} between {q(sig.trough())} and {q(sig.peak())}, period {sig.period:g} s"
    return f"{head} {rq.target_type} {what}, controller {ctrl}"


def _target_note(p: Profile, i: int, rq: Any) -> str | None:
    """A motor-angle target written in another angle unit than rad: the paper and every shipped IEPB profile
    give the motor angle in rad (492 rad), so "492 deg" is most likely a slip that the run then fails on."""
    q = split_quantity(rq.target_text or "")
    if rq.target_type != "motor_angle" or q is None or q[1] == "rad":
        return None
    number, unit = q
    gap = _iepb_gap(p)
    scale = (f"the IEPB's gap alone is ~{gap:.3g} rad" if gap is not None
             else "the bench's motor angles are given in rad")
    return (f'note: requests[{i}].target "{rq.target_text}" = {rq.target:.3g} rad of motor angle; {scale} '
            f'(did you mean "{number:g} rad"?)')


def _iepb_gap(p: Profile) -> float | None:
    """The IEPB's gap (motor rad) as this profile's plant has it; None for another actuator."""
    if p.actuator != "iepb":
        return None
    gap = p.plant.params.get("gap_angle")
    return float(gap) if gap is not None else float(PLANTS.lookup("iepb").params_type().gap_angle)


def _fault(f: Any, codec: FrameCodec, rest: dict[str, RoleCodec]) -> str:
    rc = rest.get(f.target) or codec.get(f.target)
    target = f"{f.target} ({rc.name})" if rc is not None and rc.name != f.target else f.target
    end = "the end" if f.stop is None else f"{f.stop:g} s"
    params = "".join(f", {k} {v:g} {f.units.get(k, '1')}".removesuffix(" 1") for k, v in f.params.items())
    return f"  [{f.index}] {f.kind} of {target} from {f.start:g} s to {end}{params}, applied by the {f.applied_by}"


def _verdict(v: Any, codec: FrameCodec) -> str:
    """The verdict's limits as `hil run` writes them (hil.format: "<= 25 ms", "includes C1100-87")."""
    m = METRICS[v.metric]
    (unjudged,) = evaluate((v,), {})
    limits = unjudged.limits_text()
    return f"  {v.metric:<22} {limits or '-':<28} needs {_needs(m, v.metric, codec)}: {m.description}"


def _needs(m, metric: str, codec: FrameCodec) -> str:
    """The roles a metric is measured from (declared, else by its name), or how it is measured without them."""
    needs = tuple(m.needs) or next((r for part, r in _NEEDS if part in metric), ("the bus",))
    named, absent = [], False
    for need in needs:
        alternatives = need.split("|")
        there = [r for r in alternatives if codec.get(r) is not None]
        role = there[0] if there else alternatives[0]
        absent = absent or (not there and role in ROLE_NAMES)
        named.append(f"{role} ({codec.get(role).name})" if there else role)
    if absent and m.without:
        return f"command, inferred ({m.without})"
    return ", ".join(named)


__all__ = ["check_lines", "register", "run"]
