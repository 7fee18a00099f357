"""`--set KEY=VALUE` overrides: written into a parsed profile before it is checked.

The loader (hil/profile.py) checks the result as it checks the file; what each override
set is kept (`Applied`) so that an error names the override, not a line of the file.
"""

from __future__ import annotations

import re
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hil.errors import ProfileError

#: short forms of `--set` keys
OVERRIDE_ALIASES = {"target": "request.target", "controller": "ecu.controller", "seed": "profile.seed",
                    "duration": "profile.duration"}
_KEY_PART = re.compile(r'^([A-Za-z_][A-Za-z0-9_-]*|"[^"]+")(?:\[(\d+)\])?$')
_QUOTED_OR_DOT = re.compile(r'"[^"]*"|\.')


def split_key(key: str) -> list[str]:
    """A dotted key's parts; a part in double quotes keeps its dots, as in TOML (`plant.fmu.start."screw.mu"`)."""
    parts, start = [], 0
    for m in _QUOTED_OR_DOT.finditer(key):
        if m.group() == ".":
            parts.append(key[start:m.start()])
            start = m.end()
    parts.append(key[start:])
    return parts


@dataclass(frozen=True)
class Override:
    item: str  # "KEY=VALUE" as given
    key: str  # the dotted key after aliases
    value: Any  # the VALUE as TOML, else the bare string


@dataclass
class Applied:
    """What the overrides changed in the parsed file, so that errors can name the override."""

    items: list[str] = field(default_factory=list)
    #: (key the loader will name, key of the first table/key the override created, override)
    paths: list[tuple[str, str, Override]] = field(default_factory=list)
    #: request index -> the target its demand signal is scaled to (`request.target` on a [requests.signal])
    peaks: dict[int, Override] = field(default_factory=dict)

    def owner(self, key: str, exact: bool = False) -> Override | None:
        """The (latest) override that set `key`, or created the table it is in."""
        for path, root, ov in reversed(self.paths):
            if key == path or (not exact and _within(key, path) and _within(root, key)):
                return ov
        return None


def _within(outer: str, inner: str) -> bool:
    """inner is outer or a key inside it ("plant" holds "plant.x", "requests[0]" holds "requests[0].at")."""
    return inner == outer or inner.startswith(outer + ".") or inner.startswith(outer + "[")


def _parse_value(text: str) -> Any:
    """VALUE as a TOML value if it is one (450, 0.4, "smc", true, [1, 2], {k = 1}), else the bare string."""
    try:
        doc = tomllib.loads(f"v = {text}")
    except tomllib.TOMLDecodeError:
        return text.strip()
    return doc["v"] if len(doc) == 1 else text.strip()


def parse_override(item: str, path: Path | str | None = None) -> tuple[str, Any]:
    """'KEY=VALUE' -> (dotted key after aliases, value); a malformed item is a ProfileError."""
    file = None if path is None else str(path)
    if not isinstance(item, str) or "=" not in item:
        raise ProfileError(f"--set {item!r}: no '='", file=file,
                           expected="KEY=VALUE, e.g. --set plant.screw_friction=0.4")
    key, _, text = item.partition("=")
    key = key.strip()
    key = OVERRIDE_ALIASES.get(key, key)
    if not key or not all(_KEY_PART.match(part) for part in split_key(key)):
        raise ProfileError(f"--set {item}: {key!r} is not a profile key", file=file,
                           expected="a dotted key such as plant.screw_friction, ecu.controller or requests[0].at")
    return key, _parse_value(text)


def apply_overrides(path: Path, data: dict[str, Any], items: Sequence[str]) -> Applied:
    """Write each override into the parsed file (in order: a later one wins); returns what was set."""
    applied = Applied(items=list(items))

    def fail(ov: Override, key: str, message: str, expected: str | None = None) -> ProfileError:
        err = ProfileError(f"--set {ov.item}: {message}", file=str(path), expected=expected)
        err.key = key
        return err

    for item in items:
        key, value = parse_override(item, path)
        ov = Override(item=item, key=key, value=value)
        parts = split_key(key)
        reqs = data.get("requests")
        reqs = reqs if isinstance(reqs, list) else []
        if parts[0] == "request":
            if key != "request.target":
                raise fail(ov, key, "unknown key", "request.target, or requests[N].KEY for one request")
            applies = [i for i, rq in enumerate(reqs) if isinstance(rq, dict) and rq.get("mode") == "apply"]
            if not applies:
                raise fail(ov, key, "the profile has no apply request to set the target of",
                           "a profile with a [[requests]] mode = \"apply\" (or requests[N].target)")
            for i in applies:
                if isinstance(reqs[i].get("signal"), dict):
                    applied.peaks[i] = ov
                else:
                    reqs[i]["target"] = value
                    applied.paths.append((f"requests[{i}].target", f"requests[{i}].target", ov))
            continue
        applied.paths.append(_set_key(data, parts, value, lambda m, e=None, ov=ov: fail(ov, key, m, e)) + (ov,))
        if key == "ecu.controller":  # and every request that names its own controller: the run uses this one
            for i, rq in enumerate(reqs):
                if isinstance(rq, dict) and "controller" in rq:
                    rq["controller"] = value
                    applied.paths.append((f"requests[{i}].controller", f"requests[{i}].controller", ov))
    return applied


def _set_key(data: dict[str, Any], parts: list[str], value: Any, fail: Any) -> tuple[str, str]:
    """data[a][b][i]... = value, making missing tables; returns (the loader's key, the first key created)."""
    node: Any = data
    key, root = "", None
    for n, part in enumerate(parts):
        m = _KEY_PART.match(part)
        name, index = m.group(1).strip('"'), m.group(2)
        last = n == len(parts) - 1
        here = f"{key}.{name}" if key else name
        if not isinstance(node, dict):
            raise fail(f"'{key}' is not a table in the profile", "a key inside a table")
        if index is None:
            if name not in node and root is None:
                root = here
            if last:
                node[name] = value
            else:
                node = node.setdefault(name, {})
        else:
            arr = node.get(name)
            if not isinstance(arr, list):
                raise fail(f"the profile has no array '{here}'", "an index into an array of tables, e.g. "
                           "requests[0].at")
            i = int(index)
            if i >= len(arr):
                raise fail(f"the profile has {len(arr)} entr{'y' if len(arr) == 1 else 'ies'} in '{here}'",
                           f"an index 0..{len(arr) - 1}" if arr else "an existing entry")
            here += f"[{i}]"
            if last:
                arr[i] = value
            else:
                node = arr[i]
        key = here
    return key, root or key


__all__ = ["OVERRIDE_ALIASES", "Applied", "Override", "apply_overrides", "parse_override"]
