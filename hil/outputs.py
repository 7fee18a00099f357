"""Output files the bench never replaces behind the user's back.

Every command that writes a file it was named (or chose by default) asks `claim()` first: a file that
is already there is bad input (exit 2) unless the user said `--overwrite`. The default names make
collisions easy (`hil export RUN.mcap --format asc` then `hil import RUN.asc` writes `RUN.mcap`), and
the file replaced is most often a run log whose verdict, profile and truth exist nowhere else.
"""

from __future__ import annotations

from pathlib import Path

from hil.errors import InputError

MCAP_MAGIC = b"\x89MCAP"


def _what(path: Path) -> str:
    """What the user would lose: a run log (MCAP) is named as such."""
    try:
        with open(path, "rb") as f:
            head = f.read(len(MCAP_MAGIC))
    except OSError:
        return "a file"
    return "an MCAP log (its frames, verdict, profile and truth would be lost)" if head == MCAP_MAGIC else "a file"


def claim(path: Path, *, overwrite: bool, key: str, source: Path | None = None) -> Path:
    """`path`, safe to write: InputError if it is `source`, a folder, or a file already there without `overwrite`.

    key: the flag that named it (e.g. "-o"), for the message.
    """
    if source is not None and path.exists() and path.resolve() == Path(source).resolve():
        raise InputError("the output is the input itself", file=str(path), key=key, expected="another file name")
    if path.is_dir():
        raise InputError("is a folder", file=str(path), key=key, expected="a file name")
    if path.exists() and not overwrite:
        raise InputError(f"already exists, {_what(path)}; nothing was written", file=str(path), key=key,
                         expected="another file name, or --overwrite to replace it")
    return path


__all__ = ["claim"]
