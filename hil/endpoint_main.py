"""The common entry of the bench's child programs (`python -m hil.plant`, `python -m ecu_sim`).

Both read the same profile here (the plant and the ECU get only their section of it and the
run's context, never the whole profile), open the bus the bench names on their command line, build
their loop, say HIL-READY, run until SIGTERM (or their parent dies) and print one
HIL-REPORT line with their statistics. Bad input exits 2 with one line naming the
file and key, before HIL-READY, so the bench can report it as the user's to fix.
A bus that goes away mid-run is one line and exit 3 (exit 0 if the process was being
stopped anyway); the bus is always shut down, and never waited for more than 2 s.
"""

from __future__ import annotations

import argparse
import gc
import os
import sys
import threading
from collections.abc import Callable
from typing import Any, Protocol

import can

try:
    from can_remote.websocket import WebsocketClosed
except ImportError:  # pragma: no cover - python-can-remote is a dependency, but not every bus needs it
    WebsocketClosed = None

from hil.can.bus import add_bus_arguments, bus_spec_from_args, default_bus_spec, open_bus
from hil.can.codec import FrameCodec, load_station_dbc
from hil.errors import EXIT_BENCH, HilError
from hil import rt
from hil.proc import StopFlag, announce, die_with_parent, report
from hil.profile import Profile, load_profile
from hil.sections import uds_ids as diag_uds_ids


class Loop(Protocol):
    def run(self, stop: Any) -> dict[str, Any]: ...


def uds_ids(profile: Profile) -> dict[str, Any]:
    """The virtual ECU's UDS IDs from the profile's [diag] (its defaults without one): make_loop's keywords."""
    return diag_uds_ids(profile.diag)


def run_endpoint(kind: str, prog: str, description: str, make_loop: Callable[..., Loop], *, section: str,
                 ready_fields: Callable[[Any], dict[str, Any]] = lambda s: {},
                 options: Callable[[Profile], dict[str, Any]] = lambda p: {},
                 argv: list[str] | None = None) -> int:
    """make_loop(the profile's `section`, its RunContext, bus, codec, lockstep=..., **options(profile)) -> an
    object whose run(stop) returns its statistics; ready_fields(the section) -> extra fields of the HIL-READY
    line; options: what else of the profile the loop takes (the ECU: `uds_ids`)."""
    parser = argparse.ArgumentParser(prog=prog, description=description)
    parser.add_argument("--profile", required=True, help="bench profile (TOML)")
    add_bus_arguments(parser)
    parser.add_argument("--e2e", choices=("on", "off"), default=None,
                        help="alive counters and CRCs (default: as the profile's [station] e2e says)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="override a profile key (as `hil run --set`), repeatable")
    parser.add_argument("--allow-outside-paths", action="store_true",
                        help="file paths in the profile may point outside its folder")
    parser.add_argument("--lockstep", action="store_true",
                        help="advance one frame period per exchange of frames, not by the wall clock")
    parser.add_argument("--rt-priority", type=int, default=0, metavar="N",
                        help="SCHED_FIFO priority of the loop where permitted, memory locked and the garbage "
                             "collector held in its slack (hil.rt; 0, the default: normal scheduling)")
    args = parser.parse_args(argv)
    e2e = None if args.e2e is None else args.e2e == "on"
    die_with_parent()
    stop = StopFlag()
    name = prog.split()[-1]
    try:
        profile = load_profile(args.profile, args.set, allow_outside_paths=args.allow_outside_paths)
        spec = bus_spec_from_args(args) or default_bus_spec()
        if spec is None:
            parser.error("no bus given and no vcan0 here: pass --bus (e.g. remote:ws://127.0.0.1:54701/)")
        roles = profile.station.role_map(e2e)
        codec = FrameCodec(load_station_dbc(profile.station.dbc, roles), roles, dbc_path=str(profile.station.dbc))
        bus = open_bus(spec)
    except HilError as exc:
        print(f"{name}: error: {exc}", file=sys.stderr)
        return exc.exit_code
    try:
        own = getattr(profile, section)
        loop = make_loop(own, profile.run, bus, codec, lockstep=args.lockstep, **options(profile))
        sched, stats = _run_loop(loop, stop, args.rt_priority,
                                 lambda got: announce(kind, bus=str(spec), rt=got, **ready_fields(own)))
    except HilError as exc:
        print(f"{name}: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except _bus_errors() as exc:  # the bus went away under the loop (its server died, the adapter was pulled)
        if stop.set:  # told to stop (or the bench is gone) and the bus went with it: nothing is wrong here
            return 0
        print(f"{name}: error: the bus {spec} failed: {type(exc).__name__}: {exc}", file=sys.stderr)
        return EXIT_BENCH
    finally:
        _ignore_stop_signals()
        close_bus(bus)
    cpus = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None
    report(kind, scheduling=sched, cpus=cpus, **stats)  # cpus: where it ran (the bench may place it)
    return 0


def _run_loop(loop: Loop, stop: StopFlag, rt_priority: int,
              ready: Callable[[str], None]) -> tuple[str, dict[str, Any]]:
    """The loop, at SCHED_FIFO `rt_priority` where permitted (hil.rt); ready(what it got) once it is set.

    Returns (what it got, in words: the closing report's `scheduling`; the loop's statistics).
    """
    granted, got = rt.enter(rt_priority)
    gc.collect()
    gc.freeze()  # start-up objects out of the collector's way: shorter pauses in the loop
    loop_gc = rt.LoopGc() if granted else None
    if loop_gc is not None:
        got.append("gc off in loop")
    ready(", ".join(got))
    with rt.gc_held(loop_gc):
        stats = loop.run(stop)
    if loop_gc is not None:
        g = loop_gc.stats
        stats = {**stats, "gc_collections": g.collections, "gc_max_pause_s": g.max_pause_s,
                 "gc_total_pause_s": g.total_pause_s}
    return ", ".join(got), stats


def _ignore_stop_signals() -> None:
    """The loop is over and the process on its way out: a further SIGTERM/SIGINT (the bench stopping a
    child that already stops, a Ctrl-C to the whole group) must not kill it mid-report or, once the
    interpreter finalizes and drops Python-level handlers, turn a clean exit into "killed by SIGTERM".
    The bench still ends a child that hangs from here: SIGKILL after its grace period."""
    import signal

    for sig in (signal.SIGTERM, signal.SIGINT, signal.SIGHUP):
        signal.signal(sig, signal.SIG_IGN)


def _bus_errors() -> tuple[type[BaseException], ...]:
    """What a bus raises when it goes away: python-can's errors, OS errors, python-can-remote's close."""
    errors: list[type[BaseException]] = [can.CanError, OSError]
    if WebsocketClosed is not None:
        errors.append(WebsocketClosed)
    return tuple(errors)


def close_bus(bus: Any, timeout: float = 2.0) -> bool:
    """Shut the bus down, waiting at most `timeout` s; False if it failed or did not finish.

    python-can-remote's client waits for its server to close the connection, without a
    deadline (a stalled server would hold this process forever); a dead connection raises.
    The process is ending either way: neither may keep it from exiting.
    """
    done = threading.Event()
    failed: list[BaseException] = []

    def shutdown() -> None:
        try:
            bus.shutdown()
        except Exception as exc:  # a bus already gone: nothing left to close
            failed.append(exc)
        finally:
            done.set()

    threading.Thread(target=shutdown, name="bus-shutdown", daemon=True).start()
    ok = done.wait(timeout) and not failed
    if not ok:  # mark it shut down all the same, or python-can tries again (and fails again) at exit
        if isinstance(bus, can.BusABC):
            can.BusABC.shutdown(bus)
    return ok
