"""Monte Carlo entries of a suite: distributions, their samples, and the yield and percentiles they give.

A `[[montecarlo]]` entry of a suite file (docs/suites.md) draws `samples` cases of one
profile, each key of `[montecarlo.vary]` from its distribution, with numpy's
`Generator(PCG64(seed))`, in the suite loader: the same file gives the same cases on any
machine and executor. The order of the draws is fixed: sample by sample, and within a
sample the keys in file order; a value outside the key's `min`/`max` is drawn again (from
the same stream) until it is inside, at most MAX_DRAWS times, never clipped.

Numbers of a distribution are read as `--set` reads a value: a bare number is in the key's
SI unit, a quantity ("10 V", "250 ms") is converted to it. Each drawn number is a Python
float, handed to `hil run --set KEY=repr(value)` (which reads back equal).

This module is bus-free and profile-free: the suite reader (hil/bench/suite.py) checks the
keys against the profile and hands the cases on; the summary block and the yield line are
computed here from the cases' summary dicts.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hil.units import QUANTITY, SI_UNIT, UNITS

Z95 = 1.959963984540054  # the standard normal's 97.5 % quantile: a two-sided 95 % interval
MAX_DRAWS = 100_000  # draws of one value before its bounds are declared too tight to sample
MIN_MASS = 1e-12  # bounds keeping less of the distribution than this exclude it
DISTRIBUTIONS = {  # dist -> (required fields, optional fields)
    "normal": (("mean", "sd"), ("min", "max")),
    "uniform": (("low", "high"), ("min", "max")),
    "lognormal": (("sigma",), ("mu", "median", "min", "max")),
    "choice": (("values",), ("weights", "min", "max")),
}
_SCALARS = (str, int, float, bool)

#: fail(key, message, expected) -> the exception to raise (the suite reader's, naming file and line)
Fail = Callable[[str, str, str], Exception]


@dataclass(frozen=True)
class Dist:
    """One key's distribution, its numbers in the key's SI unit."""

    kind: str
    a: float = 0.0  # normal: mean, uniform: low, lognormal: mu (of ln X)
    b: float = 0.0  # normal: sd, uniform: high, lognormal: sigma (of ln X)
    values: tuple[Any, ...] = ()  # choice: the values as written
    numbers: tuple[float, ...] | None = None  # choice: the values in SI (None: not all numbers)
    weights: tuple[float, ...] | None = None  # choice: normalised to sum 1
    lo: float = -math.inf
    hi: float = math.inf
    written: Mapping[str, Any] = field(default_factory=dict)  # as in the suite file
    unit: str = ""  # the SI unit of its numbers ("" for plain numbers)
    probe: Any = None  # a value as written to check the key with (`--set KEY=probe`)

    def raw(self, rng: np.random.Generator) -> Any:
        if self.kind == "normal":
            return float(rng.normal(self.a, self.b))
        if self.kind == "uniform":
            return float(rng.uniform(self.a, self.b))
        if self.kind == "lognormal":
            return float(rng.lognormal(self.a, self.b))
        return int(rng.choice(len(self.values), p=None if self.weights is None else list(self.weights)))

    def draw(self, rng: np.random.Generator) -> Any:
        """One value: a float (a choice: the value as written), redrawn while outside [min, max]."""
        bounded = self.lo > -math.inf or self.hi < math.inf
        for _ in range(MAX_DRAWS):
            x = self.raw(rng)
            if self.kind == "choice":
                if not bounded or self.lo <= self.numbers[x] <= self.hi:
                    return self.values[x]
            elif not bounded or self.lo <= x <= self.hi:
                return x
        raise ValueError(f"no value within [{self.lo:g}, {self.hi:g}] in {MAX_DRAWS} draws (the bounds keep "
                         f"{self.mass():.3g} of the distribution)")

    def mass(self) -> float:
        """The probability of [min, max] under the distribution (before truncation)."""
        if self.kind == "normal":
            return _normal_mass(self.a, self.b, self.lo, self.hi)
        if self.kind == "lognormal":
            lo = math.log(self.lo) if self.lo > 0 else -math.inf
            return 0.0 if self.hi <= 0 else _normal_mass(self.a, self.b, lo, math.log(self.hi))
        if self.kind == "uniform":
            if self.a == self.b:
                return 1.0 if self.lo <= self.a <= self.hi else 0.0
            return max(0.0, min(self.b, self.hi) - max(self.a, self.lo)) / (self.b - self.a)
        w = self.weights or (1.0 / len(self.values),) * len(self.values)
        if self.numbers is None:
            return 1.0
        return sum(p for p, x in zip(w, self.numbers) if self.lo <= x <= self.hi)


def _normal_mass(mean: float, sd: float, lo: float, hi: float) -> float:
    """P(lo <= X <= hi) for X ~ N(mean, sd), accurate in either tail (erfc of the side it is on)."""
    zl, zh = (lo - mean) / sd, (hi - mean) / sd
    if zl >= 0:  # upper tail: survival functions
        return 0.5 * math.erfc(zl / math.sqrt(2)) - 0.5 * math.erfc(zh / math.sqrt(2))
    if zh <= 0:  # lower tail: distribution functions
        return 0.5 * math.erfc(-zh / math.sqrt(2)) - 0.5 * math.erfc(-zl / math.sqrt(2))
    return 1.0 - 0.5 * math.erfc(-zl / math.sqrt(2)) - 0.5 * math.erfc(zh / math.sqrt(2))


@dataclass(frozen=True)
class MonteCarlo:
    """One [[montecarlo]] entry as read: where its cases come from and how they are drawn."""

    name: str
    index: int  # its position among the suite's [[montecarlo]] entries
    samples: int
    seed: int
    vary: Mapping[str, Dist]

    def draws(self) -> list[dict[str, Any]]:
        """The samples' values, {key: value} per sample, in the documented order."""
        rng = np.random.Generator(np.random.PCG64(self.seed))
        return [{k: d.draw(rng) for k, d in self.vary.items()} for _ in range(self.samples)]

    def case_names(self) -> list[str]:
        width = len(str(self.samples - 1))
        return [f"{self.name}-{i:0{width}d}" for i in range(self.samples)]

    def block_head(self) -> dict[str, Any]:
        return {"samples": self.samples, "seed": self.seed, "vary": {k: dict(d.written) for k, d in self.vary.items()},
                "units": {k: d.unit for k, d in self.vary.items()}}


# ---------------------------------------------------------------- reading a distribution

def si_number(v: Any, key: str, fail: Fail) -> tuple[float, str | None]:
    """A number of a distribution: (SI value, its dimension or None for a bare number)."""
    if isinstance(v, bool) or not isinstance(v, (int, float, str)):
        raise fail(key, f"got {_kind(v)}", "a number or a quantity such as \"10 V\"")
    if isinstance(v, str):
        m = QUANTITY.match(v)
        if m is not None and m.group(2) in UNITS:
            dim, factor = UNITS[m.group(2)]
            return float(m.group(1)) * factor, dim
        try:
            x, dim = float(v), None
        except ValueError:
            raise fail(key, f"cannot read {v!r} as a number", "a number or a quantity such as \"10 V\"") from None
    else:
        x, dim = float(v), None
    if not math.isfinite(x):
        raise fail(key, f"{v!r} is not finite", "a finite number")
    return x, dim


def _kind(v: Any) -> str:
    return f"{type(v).__name__} {v!r}"


def flatten_vary(raw: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Keys of [montecarlo.vary] in file order; an unquoted dotted key (plant.x = {...}) is TOML's nested
    table, read back as the dotted key it was written as."""
    out: dict[str, Any] = {}
    for k, v in raw.items():
        key = f"{prefix}.{k}" if prefix else k
        if isinstance(v, dict) and "dist" not in v and v and all(isinstance(x, dict) for x in v.values()):
            out.update(flatten_vary(v, key))
        else:
            out[key] = v
    return out


def parse_dist(obj: Any, key: str, fail: Fail) -> Dist:
    """A distribution table ({dist = "normal", mean = 0.25, sd = 0.03, min = 0.15}) -> Dist, or fail(...)."""
    if not isinstance(obj, dict):
        raise fail(key, f"got {_kind(obj)}", 'a distribution table, e.g. { dist = "normal", mean = 0.25, sd = 0.03 }')
    kind = obj.get("dist")
    if kind not in DISTRIBUTIONS:
        raise fail(f"{key}.dist", "missing" if kind is None else f"unknown distribution {kind!r}",
                   "one of " + ", ".join(DISTRIBUTIONS))
    required, optional = DISTRIBUTIONS[kind]
    for k in obj:
        if k != "dist" and k not in required + optional:
            raise fail(f"{key}.{k}", f"unknown key for dist = {kind!r}", "one of " + ", ".join(required + optional))
    for k in required:
        if k not in obj:
            raise fail(f"{key}.{k}", "missing", f"{', '.join(required)} for dist = {kind!r}")
    dims: dict[str, str] = {}

    def num(k: str) -> float:
        x, dim = si_number(obj[k], f"{key}.{k}", fail)
        if dim is not None:
            dims[k] = dim
        return x

    lo = num("min") if "min" in obj else -math.inf
    hi = num("max") if "max" in obj else math.inf
    if lo > hi:
        raise fail(f"{key}.min", f"min {lo:g} is above max {hi:g}", "min <= max")
    reader = {"normal": _normal, "uniform": _uniform, "lognormal": _lognormal, "choice": _choice}[kind]
    d = reader(obj, key, fail, num, dims, lo, hi)
    if d.mass() < MIN_MASS:
        raise fail(f"{key}.min" if "min" in obj else f"{key}.max", f"the bounds [{lo:g}, {hi:g}] exclude the "
                   f"distribution (they keep {d.mass():.3g} of it)", "bounds that overlap the distribution")
    return d


def _unit(dims: Mapping[str, str], key: str, fail: Fail, plain: Sequence[str] = ()) -> str:
    """The one dimension the fields' quantities share, as its SI unit ("" for plain numbers)."""
    for k in plain:
        if k in dims:
            raise fail(f"{key}.{k}", f"got a {dims[k]}", "a plain number (it is of ln X)")
    found = sorted(set(dims.values()))
    if len(found) > 1:
        raise fail(key, f"its fields mix units of {' and '.join(found)}", "every quantity in the key's one unit")
    return SI_UNIT[found[0]] if found else ""


def _probe(obj: Mapping[str, Any], dims: Mapping[str, str], first: str) -> Any:
    """What the key is checked with: a field written with a unit if there is one (so the unit is checked)."""
    return next((obj[k] for k in ("mean", "low", "median", "min", "max", "high", "sd") if k in dims), obj[first])


def _normal(obj, key, fail, num, dims, lo, hi) -> Dist:
    mean, sd = num("mean"), num("sd")
    if sd <= 0:
        raise fail(f"{key}.sd", f"sd {sd:g} is not positive", "sd > 0")
    return Dist("normal", mean, sd, lo=lo, hi=hi, written=obj, unit=_unit(dims, key, fail),
                probe=_probe(obj, dims, "mean"))


def _uniform(obj, key, fail, num, dims, lo, hi) -> Dist:
    low, high = num("low"), num("high")
    if low > high:
        raise fail(f"{key}.low", f"low {low:g} is above high {high:g}", "low <= high")
    return Dist("uniform", low, high, lo=lo, hi=hi, written=obj, unit=_unit(dims, key, fail),
                probe=_probe(obj, dims, "low"))


def _lognormal(obj, key, fail, num, dims, lo, hi) -> Dist:
    sigma = num("sigma")
    if sigma <= 0:
        raise fail(f"{key}.sigma", f"sigma {sigma:g} is not positive", "sigma > 0 (of ln X)")
    if ("mu" in obj) == ("median" in obj):
        raise fail(f"{key}.mu", "both mu and median" if "mu" in obj else "missing",
                   "mu (of ln X) or median (= exp(mu)), one of them")
    if "median" in obj:
        median = num("median")
        if median <= 0:
            raise fail(f"{key}.median", f"median {median:g} is not positive", "median > 0")
        mu, probe = math.log(median), obj["median"]
    else:
        mu = num("mu")
        probe = math.exp(mu)
    unit = _unit(dims, key, fail, plain=("mu", "sigma"))
    return Dist("lognormal", mu, sigma, lo=lo, hi=hi, written=obj, unit=unit,
                probe=_probe(obj, dims, "median") if dims else probe)


def _choice(obj, key, fail, num, dims, lo, hi) -> Dist:
    values = obj["values"]
    if not isinstance(values, list) or not values or not all(isinstance(v, _SCALARS) for v in values):
        raise fail(f"{key}.values", f"got {_kind(values)}", "a non-empty list of numbers, strings or true/false")
    weights = None
    if "weights" in obj:
        w = obj["weights"]
        if (not isinstance(w, list) or len(w) != len(values)
                or not all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) and x >= 0
                           for x in w) or sum(w) <= 0):
            raise fail(f"{key}.weights", f"got {_kind(w)}",
                       f"a list of {len(values)} non-negative numbers (one per value), not all 0")
        weights = tuple(float(x) / float(sum(w)) for x in w)
    numbers = None
    if all(not isinstance(v, bool) and isinstance(v, (int, float, str)) for v in values):
        try:
            got = [si_number(v, f"{key}.values", lambda *a: ValueError()) for v in values]
        except ValueError:
            got = None
        if got is not None:
            numbers = tuple(x for x, _ in got)
            dims.update({f"values[{i}]": d for i, (_, d) in enumerate(got) if d is not None})
    bounded = lo > -math.inf or hi < math.inf
    if bounded and numbers is None:
        raise fail(f"{key}.min" if "min" in obj else f"{key}.max", "bounds on values that are not all numbers",
                   "min/max only with numeric values")
    return Dist("choice", values=tuple(values), numbers=numbers, weights=weights, lo=lo, hi=hi, written=obj,
                unit=_unit(dims, key, fail) if numbers is not None else "", probe=values[0])


def read_vary(raw: Any, key: str, fail_at: Callable[[str], Fail]) -> dict[str, Dist]:
    """[montecarlo.vary]: key -> Dist in file order; fail_at(vary key) gives the fail that names its line."""
    if not isinstance(raw, dict) or not raw:
        raise fail_at("")(key, "missing" if raw is None else f"got {_kind(raw)}",
                          'a table of KEY = { dist = "normal", mean = ..., sd = ... } (at least one key)')
    return {k: parse_dist(v, f"{key}.{k}", fail_at(k)) for k, v in flatten_vary(raw).items()}


def vary_line(text: str, index: int, key: str) -> int | None:
    """The line of KEY in the index-th [[montecarlo]]'s [montecarlo.vary] (quoted or bare), else the line of
    that entry's header (tomllib gives no lines)."""
    seen, section, header = -1, "", None
    leaf = re.compile(rf"""^(?:"{re.escape(key)}"|'{re.escape(key)}'|{re.escape(key)})\s*=""")
    for no, line in enumerate(text.splitlines(), 1):
        s = line.strip()
        h = re.match(r"^\[\[?\s*([^\]]+?)\s*\]\]?", s)
        if h:
            section = h.group(1)
            if s.startswith("[[") and section == "montecarlo":
                seen += 1
                header = no if seen == index else header
            continue
        if key and seen == index and section == "montecarlo.vary" and leaf.match(s):
            return no
    return header


# ---------------------------------------------------------------- statistics

def wilson(k: int, n: int, z: float = Z95) -> tuple[float, float]:
    """The Wilson score interval of a proportion k/n (95 % by default); n > 0."""
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z / (1 + z * z / n) * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return max(0.0, centre - half), min(1.0, centre + half)


def percentiles(values: Sequence[float]) -> dict[str, float]:
    """p5, p50, p95 (numpy's linear interpolation), min, max and n of a non-empty sample."""
    a = np.asarray(values, dtype=float)
    p5, p50, p95 = np.percentile(a, [5, 50, 95])
    return {"n": int(a.size), "p5": float(p5), "p50": float(p50), "p95": float(p95), "min": float(a.min()),
            "max": float(a.max())}


def summary_block(entries: Sequence[MonteCarlo], cases: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """summary.json's "montecarlo": per entry its counts, yield (over its judged cases: PASS or FAIL) with
    its Wilson 95 % interval, each metric's percentiles over its cases that have it, and what was varied."""
    out: dict[str, Any] = {}
    for mc in entries:
        mine = [c for c in cases if c.get("group") == mc.name]
        counts = {o: sum(c["outcome"] == o for c in mine) for o in ("PASS", "FAIL", "ERROR", "ABORTED", "NOT_RUN")}
        judged = counts["PASS"] + counts["FAIL"]
        metrics: dict[str, list[float]] = {}
        for c in mine:
            for name, v in c["metrics"].items():
                if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v):
                    metrics.setdefault(name, []).append(float(v))
        head = mc.block_head()
        out[mc.name] = {"samples": head["samples"], "passed": counts["PASS"], "failed": counts["FAIL"],
                        "errors": counts["ERROR"] + counts["ABORTED"], "not_run": counts["NOT_RUN"],
                        "judged": judged, "yield": counts["PASS"] / judged if judged else None,
                        "yield_ci95": list(wilson(counts["PASS"], judged)) if judged else None,
                        "metrics": {k: percentiles(v) for k, v in metrics.items()}, **head}
    return out


def yield_text(name: str, block: Mapping[str, Any]) -> str:
    """One line per entry for the terminal: yield with its interval and what was not judged."""
    if block.get("yield") is None:
        return f"montecarlo {name}: no case judged yet ({block.get('samples')} samples)"
    lo, hi = block["yield_ci95"]
    rest = [f"{n} {what}" for n, what in ((block.get("errors", 0), "error(s)"), (block.get("not_run", 0), "not run"))
            if n]
    return (f"montecarlo {name}: yield {100 * block['yield']:.1f} % ({block['passed']} of {block['judged']} "
            f"judged passed), 95 % interval {100 * lo:.1f}-{100 * hi:.1f} % (Wilson)"
            + (f"; {', '.join(rest)} not in the yield" if rest else ""))


__all__ = ["DISTRIBUTIONS", "Dist", "MonteCarlo", "flatten_vary", "parse_dist", "percentiles", "read_vary",
           "si_number", "summary_block", "vary_line", "wilson", "yield_text"]
