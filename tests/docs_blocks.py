"""The shell blocks of README.md and docs/*.md, with what the docs test must check of each.

A fenced block tagged `sh` is a command a reader will type. HTML comments on the lines just
before its fence (invisible on the rendered page) say how the docs test treats it:

    <!-- docs-test: skip: needs a PEAK adapter -->      not run, and why (an adapter, hours of runs)
    <!-- docs-test: exit: 1 -->                         the exit status the block ends with (default 0)
    <!-- docs-test: timeout: 300 -->                    seconds the block may take (default 120)
    <!-- docs-test: figure: REGEX => VALUE ± TOL -->    a figure the docs quote: REGEX's first group in
                                                        what the block printed (its last match) is VALUE
                                                        within TOL, and VALUE is written in the page
    <!-- docs-test: file: PATH -->                      a file the block writes (relative to where it runs)

A figure's VALUE must appear in the page's text as written, so the page and the check cannot drift
apart: change the number in the prose and the check fails until its comment says the same.
"""

from __future__ import annotations

import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PAGES = (ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md")))
DIRECTIVE = re.compile(r"^<!--\s*docs-test:\s*(?P<kind>[a-z]+)\s*:?\s*(?P<arg>.*?)\s*-->\s*$")
FIGURE = re.compile(r"^(?P<regex>.+?)\s*=>\s*(?P<value>[-+]?[\d.]+(?:e[-+]?\d+)?)\s*±\s*(?P<tol>[\d.]+(?:e[-+]?\d+)?)"
                    r"\s*(?P<unit>%?)$")
#: what a reader would take for a command at the start of an untagged block
COMMAND_START = re.compile(r"^(hil |python3? |pip |for |\./)")


@dataclass(frozen=True)
class Figure:
    regex: str
    value: float
    text: str  # the value as written
    tol: float

    def read(self, output: str) -> float | None:
        found = re.findall(self.regex, output, flags=re.M)
        if not found:
            return None
        last = found[-1]
        return float(last[0] if isinstance(last, tuple) else last)


@dataclass
class Block:
    page: Path
    line: int  # of the opening fence, 1-based
    code: str
    skip: str | None = None
    exit: int = 0
    timeout: float = 120.0
    figures: list[Figure] = field(default_factory=list)
    files: list[str] = field(default_factory=list)

    @property
    def id(self) -> str:
        return f"{self.page.relative_to(ROOT).as_posix()}:{self.line}"


def _apply(block: Block, kind: str, arg: str, where: str) -> None:
    if kind == "skip":
        block.skip = arg or "marked skip"
    elif kind == "exit":
        block.exit = int(arg)
    elif kind == "timeout":
        block.timeout = float(arg)
    elif kind == "file":
        block.files.append(arg)
    elif kind == "figure":
        m = FIGURE.match(arg)
        if m is None:
            raise ValueError(f"{where}: figure must read 'REGEX => VALUE ± TOL', got {arg!r}")
        block.figures.append(Figure(m["regex"], float(m["value"]), m["value"], float(m["tol"])))
    else:
        raise ValueError(f"{where}: unknown docs-test directive {kind!r} (skip, exit, timeout, figure, file)")


def blocks(page: Path) -> list[Block]:
    """Every `sh` block of a page, with the directives in the comment lines just above its fence."""
    lines = page.read_text(encoding="utf-8").splitlines()
    out: list[Block] = []
    i = 0
    while i < len(lines):
        if lines[i].strip() == "```sh":
            end = next(j for j in range(i + 1, len(lines)) if lines[j].strip() == "```")
            block = Block(page, i + 1, "\n".join(lines[i + 1:end]) + "\n")
            k = i - 1
            while k >= 0 and DIRECTIVE.match(lines[k].strip()):
                m = DIRECTIVE.match(lines[k].strip())
                _apply(block, m["kind"], m["arg"], f"{page.name}:{k + 1}")
                k -= 1
            out.append(block)
            i = end
        i += 1
    return out


def untagged_commands(page: Path) -> list[int]:
    """Lines of fences that hold commands but are not tagged `sh` (the docs test would not see them)."""
    lines = page.read_text(encoding="utf-8").splitlines()
    bad, i = [], 0
    while i < len(lines):
        fence = lines[i].strip()
        if fence.startswith("```"):
            end = next(j for j in range(i + 1, len(lines)) if lines[j].strip() == "```")
            first = next((ln.strip() for ln in lines[i + 1:end] if ln.strip()), "")
            if fence in ("```", "```bash", "```shell", "```console") and COMMAND_START.match(first):
                bad.append(i + 1)
            i = end
        i += 1
    return bad


def prose(page: Path) -> str:
    """The page without its comments: what a reader sees."""
    return re.sub(r"<!--.*?-->", "", page.read_text(encoding="utf-8"), flags=re.S)


def extras() -> set[str]:
    """The optional-dependency groups pyproject.toml declares."""
    data = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
    return set(data["project"].get("optional-dependencies", {}))


ALL_BLOCKS = [b for page in PAGES for b in blocks(page)]

__all__ = ["ALL_BLOCKS", "PAGES", "ROOT", "Block", "Figure", "blocks", "extras", "prose", "untagged_commands"]
