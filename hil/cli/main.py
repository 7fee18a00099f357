"""`hil`: one module per subcommand, listed explicitly (as cantools' subparsers/)."""

from __future__ import annotations

import argparse
import sys
import traceback
from collections.abc import Sequence

from hil import __version__
from hil.errors import EXIT_BENCH, EXIT_INTERRUPTED, EXIT_USAGE, HilError

# Each module has register(subparsers) which adds its parser and sets func(args) -> int.
_SUBCOMMANDS = ("run", "suite", "tune", "info", "report", "export", "import_log", "bus", "replay", "monitor",
                "log", "diag", "check")


def build_parser() -> argparse.ArgumentParser:
    import importlib

    parser = argparse.ArgumentParser(
        prog="hil",
        description="Brake HIL bench over CAN: run profiles, inspect MCAP logs, serve the embedded bus.",
    )
    parser.add_argument("--version", action="version", version=f"hil {__version__}")
    parser.add_argument("--debug", action="store_true", help="show tracebacks of errors")
    subparsers = parser.add_subparsers(title="subcommands", dest="command", metavar="COMMAND")
    subparsers.required = True
    for name in _SUBCOMMANDS:
        importlib.import_module(f"hil.cli.{name}").register(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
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


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

__all__ = ["main", "build_parser", "EXIT_USAGE"]
