"""Reading TOML input files (profiles, suites): one reader, errors that name the file and the line.

tomllib gives no line numbers for keys, so :func:`key_line` finds a dotted key in the
text for the errors that name one (`requests[1].at` -> the line of `at` in the second
[[requests]] table).
"""

from __future__ import annotations

import re
import tomllib
from pathlib import Path
from typing import Any

from hil.errors import InputError


def read_toml(path: Path, error: type[InputError], *, what: str, example: str) -> tuple[str, dict[str, Any]]:
    """(the text, the parsed tables) of a TOML file; any problem is `error` naming the file (and line).

    what: the file's kind in messages ("profile", "suite file"); example: an example path of one.
    """
    text = read_text(path, error, what=what, example=example)
    return text, parse_toml(text, path, error)


def read_text(path: Path, error: type[InputError], *, what: str, example: str) -> str:
    """The text of an input file; a missing or unreadable one is `error` naming it."""
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise error(f"{what} not found", file=str(path), expected=f"a TOML {what}, e.g. {example}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise error(f"cannot read the {what}: {exc}", file=str(path)) from None
    return text


def parse_toml(text: str, path: Path, error: type[InputError]) -> dict[str, Any]:
    """The parsed tables of TOML text; invalid TOML is `error` with the line tomllib names."""
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        m = re.search(r"line (\d+)", str(exc))
        raise error(f"not valid TOML: {exc}", file=str(path), line=int(m.group(1)) if m else None) from None


def key_line(text: str, dotted: str) -> int | None:
    """Best-effort line number of a dotted key in TOML text (tomllib gives none)."""
    parts = dotted.split(".")
    leaf = re.sub(r"\[\d+\]$", "", parts[-1])
    section = ".".join(re.sub(r"\[\d+\]$", "", p) for p in parts[:-1])
    index = None
    m = re.search(r"\[(\d+)\]", dotted)
    if m:
        index = int(m.group(1))
    current, seen = "", -1
    for no, line in enumerate(text.splitlines(), 1):
        s = line.strip()
        h = re.match(r"^\[\[?\s*([^\]]+?)\s*\]\]?", s)
        if h:
            current = h.group(1)
            if s.startswith("[[") and section.startswith(current):
                seen += 1
            continue
        if re.match(rf"^{re.escape(leaf)}\s*=", s) or re.match(rf'^"{re.escape(leaf)}"\s*=', s):
            if current == section and (index is None or seen == index):
                return no
            if not section and not current:
                return no
    return None


__all__ = ["key_line", "parse_toml", "read_text", "read_toml"]
