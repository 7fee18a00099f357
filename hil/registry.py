"""Name -> class registries (plants, controllers) that fail clearly.

A class registers under its `name` and must carry a `params_type` dataclass (its
calibrated defaults); a second class under a taken name is a ValueError; an unknown
name is a ProfileError that lists the valid ones. A Registry is a dict, so it reads
like one.
"""

from __future__ import annotations

import dataclasses
from typing import TypeVar

from hil.errors import ProfileError

T = TypeVar("T", bound=type)


class Registry(dict):
    def __init__(self, kind: str) -> None:
        super().__init__()
        self.kind = kind

    def register(self, cls: T) -> T:
        """Add `cls` under its `name` (usable as a decorator)."""
        name = getattr(cls, "name", "")
        if not name:
            raise ValueError(f"{cls.__name__} has no registry name")
        if not dataclasses.is_dataclass(getattr(cls, "params_type", None)):
            raise ValueError(f"{cls.__name__} has no params_type dataclass")
        if name in self:
            raise ValueError(f"{self.kind} {name!r} is already registered ({self[name].__name__})")
        self[name] = cls
        return cls

    def lookup(self, name: str, *, key: str | None = None) -> type:
        cls = self.get(name)
        if cls is None:
            raise ProfileError(f"unknown {self.kind} {name!r}", key=key or self.kind,
                               expected="one of " + ", ".join(sorted(self)))
        return cls
