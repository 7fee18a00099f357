"""`python -m benchmarks [NAME ...] [--smoke] [--out FILE]`: run the benchmarks, print a table, write results.json.

NAME is a benchmark's name (realtime, plant_speed, lockstep, logging, replay, decode, transports) or
its module; none: all of them. --smoke runs each on a tiny size (what the smoke test
does); the figures are only meaningful at the full size. results.json holds the machine,
the versions, the date and, per benchmark, its figures, its targets and whether each is met.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.metadata
import json
import math
import os
import platform
import sys
import time
import traceback
from datetime import datetime, timezone
from pathlib import Path

from rich.console import Console
from rich.table import Table

from benchmarks import BENCHMARKS, MODULES
from benchmarks.core import Result

HERE = Path(__file__).resolve().parent


def _machine() -> dict:
    cpu = platform.processor()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    load = os.getloadavg() if hasattr(os, "getloadavg") else (math.nan,) * 3
    return {"host": platform.node(), "system": platform.platform(), "cpu": cpu, "cores": os.cpu_count(),
            "python": platform.python_version(), "load_average_at_start": list(load)}


def _versions() -> dict:
    out = {}
    for dist in ("brake-hil", "python-can", "cantools", "mcap", "numpy", "scipy", "python-can-remote", "rich"):
        try:
            out[dist] = importlib.metadata.version(dist)
        except importlib.metadata.PackageNotFoundError:
            out[dist] = None
    return out


def _load(name: str):
    mod = BENCHMARKS.get(name, name if name in MODULES else None)
    if mod is None:
        raise SystemExit(f"python -m benchmarks: unknown benchmark {name!r} (expected one of {', '.join(BENCHMARKS)})")
    return importlib.import_module(f"benchmarks.{mod}")


def _fmt(v: float, unit: str) -> str:
    if v is None or not math.isfinite(v):
        return "n/a"
    if unit == "s" and abs(v) < 1e-2:
        return f"{v * 1e6:.1f} us"
    return f"{v:.4g} {unit}".rstrip()


def print_results(console: Console, results: list[Result]) -> None:
    table = Table(title="benchmarks", show_lines=False)
    for col in ("benchmark", "figure", "value", "target", "met"):
        table.add_column(col, justify="right" if col in ("value", "target") else "left")
    for r in results:
        if r.error:
            table.add_row(r.name, "[red]error[/]", "", "", "", end_section=True)
            continue
        targets = {t.figure: t for t in r.targets}
        for i, f in enumerate(r.figures):
            t = targets.get(f.name)
            tgt = f"{t.op} {_fmt(t.value, t.unit or f.unit)}" if t else ""
            met = "" if t is None else ("[green]yes[/]" if t.met else "[red]no[/]" if t.met is False else "n/a")
            table.add_row(r.name if i == 0 else "", f.name, _fmt(f.value, f.unit), tgt, met,
                          end_section=i == len(r.figures) - 1)
    console.print(table)
    for r in results:
        for n in r.notes:
            console.print(f"[dim]{r.name}:[/] {n}")
        if r.error:
            console.print(f"[red]{r.name} failed:[/] {r.error}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks", description=__doc__.splitlines()[0])
    ap.add_argument("names", nargs="*", help="benchmarks to run (default: all)")
    ap.add_argument("--smoke", action="store_true", help="tiny sizes: proves each runs, figures meaningless")
    ap.add_argument("--out", type=Path, default=None,
                    help="results file (default: benchmarks/results.json; with --smoke: none unless given)")
    args = ap.parse_args(argv)
    mods = [_load(n) for n in args.names] if args.names else [_load(m) for m in MODULES]
    size = "smoke" if args.smoke else "full"
    console = Console(stderr=True)
    results: list[Result] = []
    started = datetime.now(timezone.utc).isoformat()
    machine = _machine()  # its load average now, before the first benchmark
    t0 = time.perf_counter()
    for m in mods:
        console.print(f"[bold]{m.NAME}[/]: {m.TITLE} ({size})")
        t = time.perf_counter()
        try:
            r = m.run(size)
        except Exception as exc:  # one failing benchmark does not lose the others' figures
            r = Result(m.NAME, m.TITLE, size, error=f"{type(exc).__name__}: {exc}")
            traceback.print_exc()
        r.wall_s = time.perf_counter() - t
        r.judge()
        results.append(r)
    out = args.out if args.out is not None else (None if args.smoke else HERE / "results.json")
    machine["load_average_at_end"] = list(os.getloadavg()) if hasattr(os, "getloadavg") else None
    doc = {"date": started, "wall_s": time.perf_counter() - t0, "size": size, "machine": machine,
           "versions": _versions(), "benchmarks": {r.name: r.as_dict() for r in results}}
    print_results(Console(), results)
    if out is not None:
        if args.names and out.exists():  # a partial run updates its benchmarks, keeps the others
            old = json.loads(out.read_text())
            old["benchmarks"].update(doc["benchmarks"])
            doc = {**old, **{k: v for k, v in doc.items() if k != "benchmarks"}, "benchmarks": old["benchmarks"]}
        out.write_text(json.dumps(doc, indent=2) + "\n")
        console.print(f"wrote {out}")
    return 1 if any(r.error for r in results) else 0


if __name__ == "__main__":
    sys.exit(main())
