"""Naming and opening CAN buses the way python-can names them.

A bus is an interface plus a channel (plus bitrate and interface keyword
arguments), as in ``can.Bus(interface=..., channel=..., bitrate=..., **kwargs)``.
The command line takes python-can's own flags (``-i/-c/-b/--bus-kwargs`` ...,
added by :func:`can.cli.add_bus_arguments`), a python-can config file
(``--bus-config FILE``) or the short form ``--bus INTERFACE:CHANNEL``.

Resolution happens once, in the program the user started: :class:`BusSpec` is
the complete answer, :meth:`BusSpec.to_argv` hands exactly that bus on to child
processes, and :func:`open_bus` opens exactly what the spec says
(``ignore_config=True``: no ``~/.canrc`` or ``CAN_*`` variable is mixed in later).
"""

from __future__ import annotations

import argparse
import errno
import importlib
import os
import re
import socket
import sys
import threading
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import can
import can.cli
import can.util

from hil.errors import BusError, BusNotFoundError, InputError

DEFAULT_VCAN = "vcan0"

# Keys that are fields of BusSpec or chosen by the program that opens the bus.
_RESERVED_KWARGS = frozenset({"interface", "bustype", "channel", "bitrate", "receive_own_messages"})
# What python-can's --bus-kwargs parser accepts (can.cli._BusKwargsAction).
_KWARG_NAME = re.compile(r"^[_a-zA-Z][_a-zA-Z0-9]*$")
# python-can flags other than -i/-c, as create_bus_from_namespace reads them.
_PYCAN_EXTRA_DESTS = ("bitrate", "fd", "data_bitrate", "timing", "can_filters", "bus_kwargs")


def _valid_interfaces() -> str:
    return ", ".join(sorted(can.VALID_INTERFACES))


@dataclass(frozen=True)
class BusSpec:
    """A complete description of one bus: what ``can.Bus(...)`` is called with.

    ``kwargs`` are the interface's keyword arguments (``fd``, ``data_bitrate``,
    ``timing``, vendor options); treat the dict as read-only.

    ``fd=True`` opens the bus for CAN FD (``can.Bus(..., fd=True)``, as python-can's
    ``--fd`` flag does); it is the same spec as ``kwargs={"fd": True}``, and both give
    ``spec.fd`` True and ``spec.kwargs["fd"]`` True.
    """

    interface: str
    channel: str
    bitrate: int | None = None
    kwargs: dict[str, Any] = field(default_factory=dict, hash=False)
    fd: bool = False

    def __post_init__(self) -> None:
        if self.interface not in can.VALID_INTERFACES:
            raise InputError(f"unknown CAN interface '{self.interface}'", key="interface",
                             expected=f"one of {_valid_interfaces()}")
        if not isinstance(self.channel, str) or not self.channel.strip() or self.channel != self.channel.strip():
            raise InputError(f"bad CAN channel {self.channel!r}", key="channel",
                             expected="a non-empty name without surrounding spaces, e.g. vcan0")
        if self.bitrate is not None and (isinstance(self.bitrate, bool) or not isinstance(self.bitrate, int)
                                         or self.bitrate <= 0):
            raise InputError(f"bad bitrate {self.bitrate!r}", key="bitrate", expected="a positive integer in bit/s")
        if not isinstance(self.kwargs, Mapping):
            raise InputError(f"bus kwargs must be a mapping, not {type(self.kwargs).__name__}", key="kwargs")
        reserved = sorted(_RESERVED_KWARGS.intersection(self.kwargs))
        if reserved:
            raise InputError(f"bus kwargs may not set {', '.join(reserved)}", key="kwargs",
                             expected="interface/channel/bitrate as their own fields; receive_own_messages "
                                      "is chosen by the program opening the bus")
        if not isinstance(self.fd, bool):
            raise InputError(f"bad fd {self.fd!r}", key="fd", expected="true or false (CAN FD on the bus)")
        kwargs = dict(self.kwargs)  # own copy: the spec stays as it was made
        if self.fd:
            kwargs["fd"] = True
        object.__setattr__(self, "fd", kwargs.get("fd") is True)
        object.__setattr__(self, "kwargs", kwargs)

    @classmethod
    def parse(cls, text: str) -> BusSpec:
        """Parse the short form ``INTERFACE:CHANNEL`` (split on the first colon only)."""
        interface, sep, channel = text.strip().partition(":")
        if not sep or not interface or not channel.strip():
            raise InputError(f"bad bus {text!r}", key="--bus",
                             expected="INTERFACE:CHANNEL, e.g. socketcan:vcan0 or remote:ws://127.0.0.1:54701/")
        return cls(interface=interface, channel=channel.strip())

    def __str__(self) -> str:
        return f"{self.interface}:{self.channel}"

    def describe(self) -> str:
        """The short form plus bitrate and kwargs, for messages and logs."""
        extra = [f"bitrate={self.bitrate}"] if self.bitrate else []
        extra += [f"{key}={value!r}" for key, value in self.kwargs.items()]
        return f"{self}" + (f" ({', '.join(extra)})" if extra else "")

    def to_argv(self) -> list[str]:
        """Command-line arguments that give a child process exactly this bus.

        The child parses them with :func:`add_bus_arguments` and
        :func:`bus_spec_from_args`. ``--bus-kwargs``/``--timing`` take one or more
        values, so put these after any positional arguments. Raises InputError for a kwarg that python-can's
        ``--bus-kwargs`` cannot carry (spaces, a string that would read back as a number).
        """
        argv = ["--bus", str(self)]
        if self.bitrate is not None:
            argv += ["--bitrate", str(self.bitrate)]
        items = []
        if self.fd:
            argv.append("--fd")
        for key, value in self.kwargs.items():
            if key == "fd" and self.fd:
                continue
            if key == "timing" and isinstance(value, (can.BitTiming, can.BitTimingFd)):
                argv += ["--timing", *(f"{k}={v}" for k, v in value.items())]
                continue
            text = str(value)
            back = can.util.cast_from_string(text)
            if not _KWARG_NAME.match(key) or re.search(r"\s", text) or type(back) is not type(value) or back != value:
                raise InputError(f"bus kwarg {key}={value!r} cannot be passed on a command line", key=key,
                                 expected="a number, True/False or a string without spaces that is not a number")
            items.append(f"{key}={text}")
        if items:
            argv += ["--bus-kwargs", *items]
        return argv


# ---------------------------------------------------------------- command line

def add_bus_arguments(parser: argparse.ArgumentParser) -> None:
    """Add python-can's bus flags (as ``can.logger`` has them) plus ``--bus`` and ``--bus-config``."""
    can.cli.add_bus_arguments(parser)
    group = parser.add_argument_group("bus selection (instead of -i/-c)")
    group.add_argument("--bus", metavar="INTERFACE:CHANNEL", default=None,
                       help="the bus in short form, e.g. socketcan:vcan0, remote:ws://127.0.0.1:54701/, "
                            "pcan:PCAN_USBBUS1 (default: socketcan:vcan0 where it exists, else the embedded bus)")
    group.add_argument("--bus-config", metavar="FILE", default=None,
                       help="a python-can config file ([default] section: interface, channel, bitrate, ...); "
                            "-i/-c/-b given as well override its values")


def _given(args: argparse.Namespace, dest: str) -> bool:
    return dest in args and getattr(args, dest) is not None


def bus_spec_from_args(args: argparse.Namespace) -> BusSpec | None:
    """The bus the command line names, or None when it names none (use :func:`default_bus_spec`)."""
    short = getattr(args, "bus", None)
    config_file = getattr(args, "bus_config", None)
    named_by_flags = [flag for flag, dest in (("-i/--interface", "interface"), ("-c/--channel", "channel"))
                      if _given(args, dest)]
    extras: dict[str, Any] = {}
    for dest in _PYCAN_EXTRA_DESTS:
        if _given(args, dest):
            if dest == "bus_kwargs":
                extras.update(args.bus_kwargs)
            else:
                extras[dest] = getattr(args, dest)

    if short is not None and named_by_flags:
        raise InputError(f"--bus {short} conflicts with {' and '.join(named_by_flags)}", key="--bus",
                         expected="either --bus INTERFACE:CHANNEL or -i INTERFACE -c CHANNEL, not both")
    if short is not None and config_file is not None:
        raise InputError(f"--bus {short} conflicts with --bus-config {config_file}", key="--bus",
                         expected="either --bus or --bus-config, not both")

    if short is not None:
        base = BusSpec.parse(short)
        return _with_extras(base.interface, base.channel, extras, source="--bus")

    flags = {dest: getattr(args, dest) for dest in ("interface", "channel") if _given(args, dest)}
    if config_file is not None:
        return _spec_from_config_file(config_file, flags, extras)
    if not flags and not extras:
        return None
    if "interface" not in flags:
        given = " ".join(named_by_flags + [f"--{d.replace('_', '-')}" for d in extras]) or "bus flags"
        raise InputError(f"{given} given without naming the interface", key="-i/--interface",
                         expected="-i INTERFACE -c CHANNEL, --bus INTERFACE:CHANNEL or --bus-config FILE")
    if "channel" not in flags:
        raise InputError(f"-i {flags['interface']} given without a channel", key="-c/--channel",
                         expected="-c CHANNEL (e.g. -c vcan0)")
    return _with_extras(flags["interface"], str(flags["channel"]), extras, source="-i/-c")


def _with_extras(interface: str, channel: str, extras: dict[str, Any], *, source: str) -> BusSpec:
    extras = dict(extras)
    bitrate = extras.pop("bitrate", None)
    try:
        return BusSpec(interface=interface, channel=channel, bitrate=bitrate, kwargs=extras)
    except InputError as exc:
        raise InputError(f"{source}: {exc}") from exc


def _spec_from_config_file(path: str, flags: dict[str, Any], extras: dict[str, Any]) -> BusSpec:
    """Read a python-can config file ([default] section) through python-can's config loading.

    Precedence: flags given on the command line, then the file, then what
    ``can.util.load_config`` itself adds for keys still missing (``can.rc``,
    ``CAN_INTERFACE/CAN_CHANNEL/CAN_BITRATE``). The file's values are handed to
    ``load_config`` as given config so that an environment variable never overrides
    the file the user named.
    """
    if not os.path.isfile(path):
        raise InputError("python-can config file not found", file=path, key="--bus-config",
                         expected="an existing file with a [default] section")
    given = {**can.util.load_file_config(path), **extras, **flags}
    try:
        config = dict(can.util.load_config(path=path, config=given))
    except can.CanInterfaceNotImplementedError as exc:
        raise InputError(str(exc), file=path, key="interface", expected=f"one of {_valid_interfaces()}") from exc
    except (ValueError, TypeError) as exc:
        raise InputError(str(exc), file=path) from exc
    interface = config.pop("interface", None)
    channel = config.pop("channel", None)
    if not interface:
        raise InputError("no interface given", file=path, key="interface",
                         expected="interface = NAME in the [default] section (or -i)")
    if channel is None or str(channel) == "":
        raise InputError("no channel given", file=path, key="channel",
                         expected="channel = NAME in the [default] section (or -c)")
    bitrate = config.pop("bitrate", None)
    try:
        return BusSpec(interface=interface, channel=str(channel), bitrate=bitrate, kwargs=config)
    except InputError as exc:
        raise InputError(str(exc), file=path) from exc


# ---------------------------------------------------------------- default and opening

def vcan_exists(name: str = DEFAULT_VCAN) -> bool:
    """True where network interface NAME exists and SocketCAN sockets can be made (Linux)."""
    if not sys.platform.startswith("linux") or not name or "/" in name or name in (".", ".."):
        return False
    if not os.path.exists(f"/sys/class/net/{name}"):
        return False
    try:
        sock = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    except (AttributeError, OSError):
        return False
    sock.close()
    return True


def interface_is_up(name: str, sysfs: str = "/sys/class/net") -> bool | None:
    """IFF_UP of network interface NAME from sysfs (Linux); None where it cannot be read."""
    try:
        with open(f"{sysfs}/{name}/flags") as f:
            return bool(int(f.read().strip(), 16) & 0x1)
    except (OSError, ValueError):
        return None


def default_bus_spec() -> BusSpec | None:
    """``socketcan:vcan0`` where vcan0 exists, else None: the bench starts its embedded bus."""
    return BusSpec("socketcan", DEFAULT_VCAN) if vcan_exists(DEFAULT_VCAN) else None


#: what naming no bus does for a command that starts its embedded bus then (`hil run`, `hil replay`, ...)
EMBEDDED_FALLBACK = f"Or name no bus: the bench then uses its embedded bus, the default when {DEFAULT_VCAN} is absent."


def _missing_socketcan(channel: str, fallback: str = EMBEDDED_FALLBACK) -> BusNotFoundError:
    """fallback: the last sentence, what the command does with no bus named (it differs: `hil monitor` only listens)."""
    return BusNotFoundError(
        f"SocketCAN interface '{channel}' does not exist on this machine. Create it (as a virtual CAN "
        f"interface) with:\n"
        f"    sudo ip link add dev {channel} type vcan\n"
        f"    sudo ip link set up {channel}\n"
        f"(if the first command fails, load the module first: sudo modprobe vcan). " + fallback)


def _down_socketcan(channel: str) -> BusNotFoundError:
    return BusNotFoundError(
        f"SocketCAN interface '{channel}' exists but is down: frames sent on it fail with 'Network is down'. "
        f"Bring it up with:\n    sudo ip link set up {channel}")


def open_bus(spec: BusSpec, *, receive_own_messages: bool = False,
             if_missing: str = EMBEDDED_FALLBACK) -> can.BusABC:
    """Open the bus with ``can.Bus(...)``; close it with ``with`` (or ``.shutdown()``).

    ``spec.fd``: CAN FD (``fd=True`` to the interface; the embedded bus carries FD frames either way).

    Raises BusNotFoundError (exit 2) for a SocketCAN channel that does not exist
    here (its last sentence `if_missing`: what the command does with no bus named),
    BusError from the vendor's error for any other failure.
    """
    if spec.interface == "socketcan":
        if not vcan_exists(spec.channel):
            raise _missing_socketcan(spec.channel, if_missing)
        if interface_is_up(spec.channel) is False:
            raise _down_socketcan(spec.channel)
    config: dict[str, Any] = dict(spec.kwargs)
    if spec.bitrate is not None:
        config["bitrate"] = spec.bitrate
    # python-can casts channel strings from flags and files ("0" -> 0); do the same
    channel = can.util.cast_from_string(spec.channel)
    try:
        if spec.interface == "remote":  # python-can-remote's protocol, buffered (hil.can.remote)
            bus = buffered_remote_bus()(str(spec.channel), receive_own_messages=receive_own_messages, **config)
        else:
            bus = can.Bus(interface=spec.interface, channel=channel, ignore_config=True,
                          receive_own_messages=receive_own_messages, **config)
    except Exception as exc:  # vendor errors are of every kind; re-raised as BusError from the original
        if spec.interface == "socketcan" and isinstance(exc, OSError) and exc.errno == errno.ENODEV:
            raise _missing_socketcan(spec.channel, if_missing) from exc
        hint = " (is the embedded bus running? `hil bus serve` starts one)" if spec.interface == "remote" else ""
        raise BusError(f"cannot open CAN bus interface '{spec.interface}' channel '{spec.channel}': "
                       f"{type(exc).__name__}: {exc}{hint}") from exc
    if spec.interface == "remote":
        _set_nodelay(getattr(bus, "socket", None))
        _bound_remote_shutdown(bus)
    return bus


#: the embedded bus's client class, by name (module, class), loaded when a remote bus is opened
BUFFERED_REMOTE_BUS = ("hil.can.remote", "BufferedRemoteBus")


def buffered_remote_bus() -> type[can.BusABC]:
    """The embedded bus's client class, loaded on first use, as python-can loads its interfaces (by name,
    when one is opened): python-can-remote's client costs ~70 ms of imports (an SSL context among them),
    which a run on another bus (the lockstep turns engine's, vcan0, an adapter) need not pay."""
    module, name = BUFFERED_REMOTE_BUS
    return getattr(importlib.import_module(module), name)


def _bound_remote_shutdown(bus: can.BusABC, timeout: float = 2.0) -> None:
    """python-can-remote's shutdown() raises OSError on a connection whose server is gone and
    waits for the server without a deadline: bound it, and mark the bus shut down whatever the
    server did (docs/robustness.md, "A bus that goes away")."""
    original = bus.shutdown

    def shutdown() -> None:
        if bus._is_shutdown:
            return

        def close() -> None:
            try:
                original()
            except Exception:  # the server is already gone: nothing left to close
                pass

        worker = threading.Thread(target=close, name="remote-bus-shutdown", daemon=True)
        worker.start()
        worker.join(timeout)
        can.BusABC.shutdown(bus)

    bus.shutdown = shutdown  # type: ignore[method-assign]


def _set_nodelay(sock: socket.socket | None) -> None:
    """Small frames must not wait for Nagle's algorithm (python-can-remote's client does not set it).

    Measured on the embedded bus: two frames sent back to back without it took ~43 ms
    to arrive (Nagle waiting for the server's delayed ACK) instead of ~0.5 ms.
    """
    if sock is None:
        return
    try:
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    except OSError:  # not a TCP socket (e.g. a unix socket): nothing to disable
        pass


__all__ = ["BusSpec", "add_bus_arguments", "bus_spec_from_args", "vcan_exists", "default_bus_spec", "open_bus",
           "DEFAULT_VCAN"]
