"""A minimal TOML writer for the profiles the bench generates (tuned gains, tuning runs).

Profiles are small: tables of strings, numbers, booleans and lists of them, and arrays
of tables (`[[requests]]`, `[[verdicts]]`) with sub-tables. That is all this writes;
anything else is a TypeError, not a silently wrong file. The output reads back with
tomllib to the same data (tested).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from typing import Any


def _key(k: str) -> str:
    return k if k.replace("_", "").replace("-", "").isalnum() else '"' + k.replace('"', '\\"') + '"'


def _value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            raise TypeError(f"TOML profile value {v!r} is not finite")
        return repr(v)
    if isinstance(v, str):
        # JSON's string escapes are TOML basic-string escapes (\uXXXX for control characters);
        # TOML also wants DEL escaped, which JSON leaves alone
        return json.dumps(v, ensure_ascii=False).replace("\x7f", "\\u007f")
    if isinstance(v, (list, tuple)) and not any(isinstance(x, Mapping) for x in v):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} {v!r} as a TOML profile value")


def _table(out: list[str], path: str, table: Mapping[str, Any], header: str | None) -> None:
    scalars = {k: v for k, v in table.items() if not isinstance(v, Mapping) and not _is_table_array(v)}
    if header is not None and (scalars or not table):
        out.append(header)
    for k, v in scalars.items():
        out.append(f"{_key(k)} = {_value(v)}")
    if scalars:
        out.append("")
    for k, v in table.items():
        sub = f"{path}.{_key(k)}" if path else _key(k)
        if isinstance(v, Mapping):
            _table(out, sub, v, f"[{sub}]")
        elif _is_table_array(v):
            for item in v:
                _table(out, sub, item, f"[[{sub}]]")


def _is_table_array(v: Any) -> bool:
    return isinstance(v, (list, tuple)) and bool(v) and all(isinstance(x, Mapping) for x in v)


def dumps(data: Mapping[str, Any], comment: str = "") -> str:
    out: list[str] = [f"# {line}" if line else "#" for line in comment.splitlines()]
    if out:
        out.append("")
    _table(out, "", data, None)
    return "\n".join(out).rstrip() + "\n"
