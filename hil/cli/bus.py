"""`hil bus serve`: run the embedded bus on its own, for external tools (can.logger, can.viewer, an ECU)."""

from __future__ import annotations

import argparse
import sys

from can_remote import DEFAULT_PORT

from hil.can.embedded import (
    DEFAULT_HOST,
    EmbeddedBusServer,
    is_loopback,
    serve_until_stopped,
)


def _port(text: str) -> int:
    try:
        port = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a port number: {text!r}") from None
    if not 0 <= port <= 65535:
        raise argparse.ArgumentTypeError(f"port {port} is not in 0..65535")
    return port


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("bus", help="the embedded CAN bus (python-can-remote hosting a virtual bus)",
                                   description="The embedded CAN bus: a python-can-remote server hosting a "
                                               "virtual bus, the default where there is no vcan0.")
    actions = parser.add_subparsers(title="actions", dest="bus_action", metavar="ACTION")
    actions.required = True
    serve = actions.add_parser("serve", help="serve the embedded bus until Ctrl-C",
                               description="Serve the embedded bus until Ctrl-C (or SIGTERM). Other tools join it "
                                           "with --bus remote:ws://HOST:PORT/ (python-can: -i remote -c URL). It "
                                           "carries classic and CAN FD frames (up to 64 bytes, BRS and ESI "
                                           "flags kept) alike.")
    serve.add_argument("--host", default=DEFAULT_HOST,
                       help="address to listen on (default %(default)s: this machine only; python-can-remote "
                            "has no authentication)")
    serve.add_argument("--port", type=_port, default=DEFAULT_PORT,
                       help="TCP port (default %(default)s, python-can-remote's; 0 = a free port)")
    serve.set_defaults(func=serve_command)


def serve_command(args: argparse.Namespace) -> int:
    if not is_loopback(args.host):
        print(f"warning: listening on {args.host}: anyone who can reach this port can read and send frames",
              file=sys.stderr)
    with EmbeddedBusServer(args.host, args.port) as server:
        def banner() -> None:
            print(f"embedded CAN bus listening on {server.url} (virtual channel {server.channel})")
            print(f"join it with: --bus {server.spec}   (python-can: -i remote -c {server.url})")
            print("press Ctrl-C to stop", flush=True)

        serve_until_stopped(on_ready=banner)
    print("embedded CAN bus stopped", flush=True)
    return 0


__all__ = ["register", "serve_command"]
