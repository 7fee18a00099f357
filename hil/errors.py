"""One exception family for the bench; each class carries the `hil` exit code it maps to.

Exit codes (DESIGN.md): 0 passed, 1 a verdict failed, 2 bad input or usage,
3 the bench itself failed (bus gone, a process died), 128 + the signal when interrupted
(130 Ctrl-C, 143 SIGTERM, 129 SIGHUP, as the shell reports a process the signal ended).
"""

from __future__ import annotations

EXIT_PASS = 0
EXIT_FAIL = 1
EXIT_USAGE = 2
EXIT_BENCH = 3
EXIT_INTERRUPTED = 130


class HilError(Exception):
    """Base of every error the bench raises on purpose."""

    exit_code = EXIT_BENCH


class InputError(HilError, ValueError):
    """Bad input: a profile, DBC, log or flag that is not what was expected (exit 2)."""

    exit_code = EXIT_USAGE

    def __init__(self, message: str, *, file: str | None = None, key: str | None = None,
                 expected: str | None = None, line: int | None = None):
        self.file, self.key, self.expected, self.line = file, key, expected, line
        parts = []
        if file:
            parts.append(f"{file}:{line}" if line else str(file))
        if key:
            parts.append(f"key '{key}'")
        head = ": ".join(parts)
        text = f"{head}: {message}" if head else message
        if expected:
            text += f" (expected {expected})"
        super().__init__(text)


class ProfileError(InputError):
    """A bench profile that does not validate."""


class DbcError(InputError):
    """A DBC that does not parse, or lacks a message/signal a role needs."""


class BusError(HilError, OSError):
    """A bus that cannot be opened or went away (exit 3; exit 2 when the user named a missing one)."""


class BusNotFoundError(BusError):
    """The bus the user asked for does not exist here (exit 2, with how to create it)."""

    exit_code = EXIT_USAGE


class HilTimeout(HilError, TimeoutError):
    """A wait that ran out (a process did not start, a stream did not arrive)."""


class ProcessDied(HilError, ChildProcessError):
    """A child process of the bench ended before it was asked to."""


class LogError(InputError):
    """An MCAP log that is truncated, corrupt or not MCAP."""
