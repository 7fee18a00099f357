"""`hil monitor`: a live view of the bus, like `cantools monitor`, but knowing the bench's roles.

One row per arbitration ID seen (29-bit IDs in 8 hex digits, "FD" after a CAN FD one): name, role,
sender, count, rate over a sliding window,
DLC / CRC / alive-counter errors (checked as the ECU and the plant check them), the last
decoded signals (physical values, enums by label); a header with the bus load (exact
bits on the wire) and the ECU's state. `--no-live` (or a stdout that is not a terminal)
prints one table at the end instead. Ctrl-C ends it (exit 0, with the table so far).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from hil.errors import BusError, InputError

REFRESH = 0.25  # s between redraws of the live view


def _positive(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number of seconds: {text!r}") from None
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be > 0 s, not {text}")
    return value


def register(subparsers: argparse._SubParsersAction) -> None:
    from hil.can.bus import add_bus_arguments

    p = subparsers.add_parser("monitor", help="live view of the bus: rates, signals, E2E errors, load, ECU state",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--dbc", type=Path, default=None,
                   help="DBC to decode with (default: the bench's dbc/brake_hil.dbc); the bench's roles are "
                        "found in it by message and signal name")
    p.add_argument("--profile", type=Path, default=None,
                   help="take the DBC, role map, E2E setting and bitrate from a bench profile's [station]")
    p.add_argument("--duration", type=_positive, default=None, metavar="S",
                   help="stop after S seconds (default: run until Ctrl-C)")
    p.add_argument("--window", type=_positive, default=1.0, metavar="S",
                   help="sliding window for rates and bus load (default: %(default)s s)")
    p.add_argument("--no-live", action="store_true",
                   help="print one table at the end instead of the live view (also when stdout is not a terminal)")
    add_bus_arguments(p)
    p.set_defaults(func=run)


def _setup(args: argparse.Namespace):
    """(FrameCodec, bitrate, DBC path, the bench's UDS frames) from --profile / --dbc / the defaults.

    The UDS frames: the profile's [diag] IDs, else the virtual ECU's (where `hil run` reads its DTCs)."""
    from hil.can.codec import DEFAULT_DBC, FrameCodec, load_dbc
    from hil.monitor import DEFAULT_BITRATE, role_codec_for
    from hil.sections import DiagSection

    if args.profile is not None and args.dbc is not None:
        raise InputError(f"--dbc {args.dbc} conflicts with --profile {args.profile}", key="--dbc",
                         expected="either --dbc (with the bench's role names) or --profile (its station's DBC "
                                  "and role map), not both")
    if args.profile is not None:
        from hil.profile import load_profile

        profile = load_profile(args.profile)
        st = profile.station
        codec = FrameCodec(load_dbc(st.dbc), st.role_map(), dbc_path=str(st.dbc))
        return codec, st.bitrate, st.dbc, (profile.diag or DiagSection()).frames()
    path = args.dbc or DEFAULT_DBC
    return role_codec_for(load_dbc(path), dbc_path=str(path)), DEFAULT_BITRATE, path, DiagSection().frames()


#: where `hil bus serve` listens by default: the bus `hil monitor` watches when none is named and there is no vcan0
SERVE_HOST = "127.0.0.1"
SERVE_PORT = 54701  # python-can-remote's DEFAULT_PORT, `hil bus serve`'s default (tests point it elsewhere)


def _serve_url() -> str:
    return f"ws://{SERVE_HOST}:{SERVE_PORT}/"


def _serving() -> bool:
    """Something accepts connections where `hil bus serve` listens by default (127.0.0.1 only)."""
    import socket

    try:
        with socket.create_connection((SERVE_HOST, SERVE_PORT), timeout=0.5):
            return True
    except OSError:
        return False


def _default_spec():
    """No bus named: vcan0 where it exists, else a `hil bus serve` on its default port, else None."""
    from hil.can.bus import BusSpec, default_bus_spec

    spec = default_bus_spec()
    if spec is None and _serving():
        spec = BusSpec("remote", _serve_url())
    return spec


def _if_missing() -> str:
    """The missing-SocketCAN error's last sentence for the monitor: what naming no bus does here."""
    return (f"Or name no bus: `hil monitor` then watches vcan0 where it exists, else the bus of a `hil bus serve` "
            f"on {SERVE_HOST}:{SERVE_PORT} (start it, and run the bench with --bus remote:{_serve_url()}).")


def _no_bus_error() -> InputError:
    url = _serve_url()
    return InputError(
        f"no bus to watch: none was given, there is no vcan0 here and no `hil bus serve` on {SERVE_HOST}:"
        f"{SERVE_PORT} (the embedded bus a `hil run` starts for itself is its own, gone with the run). Start "
        f"`hil bus serve`, run the bench on it (`hil run PROFILE --bus remote:{url}`) and `hil monitor` with no "
        f"bus watches it; or name the bus: --bus remote:ws://HOST:PORT/, -i INTERFACE -c CHANNEL", key="--bus")


def run(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.live import Live

    from hil.can.bus import bus_spec_from_args, open_bus
    from hil.monitor import BusMonitor

    codec, bitrate, dbc_path, uds = _setup(args)
    spec = bus_spec_from_args(args) or _default_spec()
    if spec is None:
        raise _no_bus_error()
    if spec.bitrate:
        bitrate = spec.bitrate
    data_bitrate = spec.kwargs.get("data_bitrate")  # python-can's --data-bitrate (CAN FD)
    mon = BusMonitor(codec, bitrate=bitrate, window=args.window, raw_frames=uds,
                     data_bitrate=data_bitrate if isinstance(data_bitrate, (int, float)) and data_bitrate > 0 else None)
    console = Console()
    live = not args.no_live and console.is_terminal
    if not live:  # one line per row, however long, for a file or a pipe (no colour there either)
        console = Console(width=1000) if not console.is_terminal else console
    view = _View(mon, spec.describe(), Path(dbc_path).name)
    err = Console(stderr=True)
    with open_bus(spec, if_missing=_if_missing()) as bus:
        if not live:
            until = f"for {args.duration:g} s" if args.duration else "until Ctrl-C"
            err.print(f"hil monitor: watching {spec.describe()} {until}", highlight=False)
        failure = None
        screen = (Live(view.render(), console=console, auto_refresh=False, transient=False) if live
                  else _Nothing())
        with screen:
            try:
                failure = _watch(bus, view, screen if live else None, args.duration)
            except KeyboardInterrupt:
                pass
            if live:
                screen.update(view.render(), refresh=True)
    if not live:
        if console.is_terminal:
            console.print(view.render())
        else:
            with console.capture() as cap:
                console.print(view.render(one_line_rows=True))
            print("\n".join(line.rstrip() for line in cap.get().splitlines()), flush=True)
    if failure is not None:
        raise BusError(f"the bus failed while monitoring: {type(failure).__name__}: {failure}") from failure
    return 0


class _Nothing:
    def __enter__(self) -> _Nothing:
        return self

    def __exit__(self, *exc: object) -> None:
        return None


def _watch(bus, view: _View, screen, duration: float | None) -> BaseException | None:
    """Receive until the duration is over; returns the bus's error if it failed (the table is kept)."""
    started = time.monotonic()
    view.started = started
    deadline = None if duration is None else started + duration
    next_draw = started + REFRESH
    while deadline is None or time.monotonic() < deadline:
        try:
            msg = bus.recv(0.05)
            while msg is not None:
                view.add(msg)
                if time.monotonic() >= next_draw:
                    break
                msg = bus.recv(0)
        except KeyboardInterrupt:
            raise
        except Exception as exc:  # python-can's CanError, python-can-remote's WebsocketClosed, an OSError
            return exc
        if screen is not None and time.monotonic() >= next_draw:
            screen.update(view.render(), refresh=True)
            next_draw = time.monotonic() + REFRESH
    return None


class _View:
    """The monitor's state on screen: header lines and the table."""

    def __init__(self, mon, bus_text: str, dbc_name: str):
        self.mon = mon
        self.bus_text = bus_text
        self.dbc_name = dbc_name
        self.started = time.monotonic()
        self._wall_at_latest = time.time()

    def add(self, msg) -> None:
        if not msg.timestamp:  # an interface that stamps nothing: the time it arrived
            msg.timestamp = time.time()
        self.mon.add(msg)
        self._wall_at_latest = time.time()

    def now(self) -> float | None:
        """Bus time now: the latest frame's timestamp moved on by the wall time since (the bus may be quiet)."""
        latest = self.mon.latest_time
        return None if latest is None else latest + (time.time() - self._wall_at_latest)

    def render(self, one_line_rows: bool = False):
        from rich import box
        from rich.console import Group
        from rich.table import Table
        from rich.text import Text

        mon = self.mon
        now = self.now()
        load = mon.bus_load(now) if now is not None else 0.0
        head = Text()
        data_rate = f", data {mon.data_bitrate / 1e6:g} Mbit/s" if mon.data_bitrate else ""
        head.append(f"bus {self.bus_text}  ·  {time.monotonic() - self.started:.1f} s  ·  {mon.total} frames  ·  "
                    f"load {load * 100:.1f} % of {mon.bitrate / 1e6:g} Mbit/s{data_rate} (last {mon.window:g} s)\n")
        st = mon.ecu_state()
        if st is None:
            head.append("ECU: no status frame seen\n", style="dim")
        else:
            fault = st.get("fault_code", "?")
            style = "bold red" if st.get("state") == "FAULT" or fault not in ("NONE", "0", "?") else "bold green"
            head.append("ECU: ")
            head.append(f"{st.get('state', '?')}", style=style)
            head.append(f"  ·  fault {fault}  ·  controller {st.get('active_controller', '?')}\n")
        restarted = sum(1 for st in mon.messages.values() if st.restarts)
        again = f"  ·  {restarted} streams started again (a new run: E2E counted afresh)" if restarted else ""
        head.append(f"unknown IDs: {mon.unknown_ids} ({mon.unknown_frames} frames)  ·  error frames "
                    f"{mon.error_frames}  ·  DBC {self.dbc_name} (roles: {', '.join(mon.codec.by_role) or 'none'})"
                    + again)

        table = Table(box=box.SIMPLE_HEAD, pad_edge=False)
        for name, justify in (("ID", "left"), ("message", "left"), ("role", "left"), ("from", "left"),
                              ("count", "right"), ("Hz", "right"), ("DLC err", "right"), ("CRC err", "right"),
                              ("ctr err", "right"), ("lost", "right")):
            table.add_column(name, justify=justify, no_wrap=True)
        table.add_column("last signals", overflow="ignore" if one_line_rows else "fold", no_wrap=one_line_rows)

        def err(n: int | None) -> Text:
            if n is None:
                return Text("-", style="dim")
            return Text(str(n), style="bold red" if n else "")

        for r in mon.rows(now):
            table.add_row(r.id_text, r.name or Text("?", style="yellow"), r.role or "-", r.sender or "-",
                          str(r.count), f"{r.rate:.1f}", err(r.dlc_errors if r.name else None), err(r.crc_errors),
                          err(r.counter_errors), err(r.lost), r.signals)
        return Group(head, table)


__all__ = ["register", "run"]
