"""`hil diag dtcs|clear`: an ECU's diagnostic trouble codes over UDS (ISO 14229 on ISO-TP), on any bus.

dtcs reads them by status mask 0xFF (0x19 0x02) and prints a table; clear clears all
(0x14 0xFFFFFF). Exit 0; 2 on bad input; 3 when the ECU does not answer in --timeout s
or refuses. IDs above 0x7FF are 29-bit.
"""

from __future__ import annotations

import argparse

from hil.errors import InputError


def _can_id(text: str) -> int:
    try:
        value = int(text, 0)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a CAN ID: {text!r} (e.g. 0x18DA10F1 or 0x7E0)") from None
    if not 0 <= value <= 0x1FFFFFFF:
        raise argparse.ArgumentTypeError(f"CAN ID {text} is not in 0..0x1FFFFFFF")
    return value


def _byte(text: str) -> int:
    try:
        value = int(text, 0)
    except ValueError:
        value = -1
    if not 0 <= value <= 0xFF:
        raise argparse.ArgumentTypeError(f"not a byte 0..0xFF: {text!r}")
    return value


def _seconds(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not value > 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"not a number of seconds > 0: {text!r}")
    return value


def register(subparsers: argparse._SubParsersAction) -> None:
    from hil.can.bus import add_bus_arguments
    from hil.diag import DEFAULT_TIMEOUT

    p = subparsers.add_parser("diag", help="an ECU's DTCs over UDS: read (dtcs) or clear them",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("action", choices=("dtcs", "clear"), help="dtcs: read and print; clear: clear all")
    p.add_argument("--request-id", type=_can_id, required=True, metavar="ID",
                   help="CAN ID the tester sends on, e.g. 0x18DA10F1 (the virtual ECU's) or 0x7E0")
    p.add_argument("--response-id", type=_can_id, required=True, metavar="ID",
                   help="CAN ID the ECU answers on, e.g. 0x18DAF110 (the virtual ECU's) or 0x7E8")
    p.add_argument("--padding", type=_byte, default=None, metavar="N",
                   help="pad every ISO-TP frame to its full length with byte N, e.g. 0xCC (default: no padding)")
    p.add_argument("--timeout", type=_seconds, default=DEFAULT_TIMEOUT, metavar="S",
                   help="seconds to wait for each answer (default: %(default)s)")
    add_bus_arguments(p)  # python-can's --fd also makes the ISO-TP frames CAN FD
    p.set_defaults(func=run)


def _no_bus_error() -> InputError:
    return InputError("no bus given and there is no vcan0 here", key="--bus",
                      expected="the ECU's bus, e.g. --bus remote:ws://127.0.0.1:54701/ (the URL `hil bus serve` "
                           "prints), --bus socketcan:can0 or -i INTERFACE -c CHANNEL")


def run(args: argparse.Namespace) -> int:
    # imported here, as in the other subcommands: `hil` builds every parser, and udsoncan,
    # can-isotp and python-can cost ~0.2 s to import that no other subcommand should pay
    from rich.console import Console

    from hil.can.bus import bus_spec_from_args, default_bus_spec, open_bus
    from hil.diag.client import DiagClient
    from hil.diag.transport import BusLink

    spec = bus_spec_from_args(args) or default_bus_spec()
    if spec is None:
        raise _no_bus_error()
    console = Console()
    with open_bus(spec) as bus:
        link = BusLink(bus, args.request_id, args.response_id, padding=args.padding,
                       fd=bool(spec.kwargs.get("fd")))
        with DiagClient(link, args.timeout) as client:
            if args.action == "clear":
                client.clear_dtcs()
                console.print(f"DTCs cleared (0x14 0xFFFFFF) on {_where(args, spec)}", highlight=False)
                return 0
            records = client.read_dtcs()
    console.print(_table(records, _where(args, spec)))
    return 0


def _where(args: argparse.Namespace, spec) -> str:
    return f"{spec.describe()}, request ID {args.request_id:#x}, response ID {args.response_id:#x}"


def _table(records, where: str):
    from rich.table import Table

    from hil.diag.dtc import STATUS_BITS, decode_status

    table = Table(title=f"DTCs (status mask 0xFF) on {where}: {len(records)}", title_justify="left",
                  caption="failed: testFailed or confirmedDTC set (the dtcs metric)", caption_justify="left")
    for column in ("DTC", "code", "status", "failed"):
        table.add_column(column, no_wrap=True)
    table.add_column("status bits set", overflow="fold")
    for r in records:
        bits = decode_status(r.status)
        table.add_row(r.code_str, f"0x{r.code:06X}", f"0x{r.status:02X}", "yes" if r.failed_or_confirmed else "no",
                      "\n".join(name for name in STATUS_BITS if bits[name]))
    return table


__all__ = ["register", "run"]
