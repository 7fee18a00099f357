"""`hil`: one module per subcommand, listed explicitly (as cantools' subparsers/)."""

from __future__ import annotations

import argparse
import signal
import sys
import traceback
from collections.abc import Sequence

from hil import __version__
from hil.errors import EXIT_BENCH, EXIT_INTERRUPTED, EXIT_USAGE, HilError

# Each module has register(subparsers) which adds its parser and sets func(args) -> int.
_SUBCOMMANDS = ("run", "suite", "tune", "info", "report", "export", "import_log", "bus", "replay", "monitor",
                "log", "diag", "check", "identify")


def build_parser(argv: Sequence[str] | None = None) -> argparse.ArgumentParser:
    """The whole CLI; given the command line, only its subcommand's module is imported (a command's start-up is
    its own imports, not every other command's: `hil run` does not load the report's plotting)."""
    import importlib

    parser = argparse.ArgumentParser(
        prog="hil",
        description="Brake HIL bench over CAN: run profiles, inspect MCAP logs, serve the embedded bus.",
    )
    parser.add_argument("--version", action="version", version=f"hil {__version__}")
    parser.add_argument("--debug", action="store_true", help="show tracebacks of errors")
    subparsers = parser.add_subparsers(title="subcommands", dest="command", metavar="COMMAND")
    subparsers.required = True
    wanted = _subcommand_of(argv)
    for name in _SUBCOMMANDS:
        if wanted is None or name == wanted:
            importlib.import_module(f"hil.cli.{name}").register(subparsers)
    return parser


def _subcommand_of(argv: Sequence[str] | None) -> str | None:
    """The subcommand the command line names (its module file name), or None: every one is registered (help, a
    mistyped command: the full list)."""
    args = list(sys.argv[1:] if argv is None else argv)
    while args and args[0] in ("--debug",):
        args.pop(0)
    if not args:
        return None
    name = args[0].replace("-", "_")
    return name if name in _SUBCOMMANDS and name != "import_log" else None


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser(argv)
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except HilError as exc:
        if args.debug:
            traceback.print_exc()
        print(f"hil {args.command}: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print(f"hil {args.command}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except Exception as exc:  # the bench itself failed: say so in one line, keep the traceback on --debug
        if args.debug:
            traceback.print_exc()
        print(f"hil {args.command}: internal error: {type(exc).__name__}: {exc} (run with --debug for the traceback)",
              file=sys.stderr)
        return EXIT_BENCH


def cli() -> None:
    """The `hil` command (and `python -m hil.cli.main`): main(), then out. Once main() has returned, its work
    is done and logged: a Ctrl-C then (a second one from a suite or a cluster stopping the case, while the
    interpreter winds down) must not turn that exit code into a death by SIGINT (-2)."""
    try:
        code = main()
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    except KeyboardInterrupt:  # one that came in as main() returned: its work is done all the same
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        code = EXIT_INTERRUPTED
    sys.exit(code)


if __name__ == "__main__":  # pragma: no cover
    cli()

__all__ = ["main", "cli", "build_parser", "EXIT_USAGE"]
