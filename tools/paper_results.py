"""Rebuild docs/paper_results.md: the papers' claims next to the bench's figures.

    python tools/paper_results.py              # run both paper suites (lockstep), plot, write the doc
    python tools/paper_results.py --no-run     # write the doc from runs/paper/*/summary.json

The suites are suites/iepb_paper.toml and suites/fixewb_paper.toml; their summaries and logs
go to runs/paper/<suite>/, the figures (if matplotlib is installed: `pip install
'brake-hil[plot]'`) to docs/figures/. Every claim below is one line of the doc: the paper's
number, the bench's, whether they agree in sign and magnitude, and why not where they do not.
A claim agrees in magnitude when the bench is within max(abs_tol, rel_tol x |paper|) of it.
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import subprocess
import sys
from collections.abc import Callable
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
RUNS = ROOT / "runs" / "paper"
DOC = ROOT / "docs" / "paper_results.md"
FIGURES = ROOT / "docs" / "figures"
SUITES = {"iepb": ROOT / "suites" / "iepb_paper.toml", "fixewb": ROOT / "suites" / "fixewb_paper.toml"}

CONTROLLERS = {"bangbang": "Bang-bang", "np": "NP", "smc": "SMC"}


# ---------------------------------------------------------------- reading the summaries

def _num(value: object) -> float:
    """A suite parameter as a number: 492, "492 rad", "0.4"."""
    if isinstance(value, (int, float)):
        return float(value)
    return float(str(value).split()[0])


class Summary:
    def __init__(self, path: Path):
        self.path = path
        self.data = json.loads(path.read_text())
        self.cases = self.data["cases"]

    def find(self, prefix: str, **params: object) -> dict | None:
        """The case of a grid (name prefix) whose params match (numbers compared as numbers)."""
        for c in self.cases:
            if not c["name"].startswith(prefix):
                continue
            p = c.get("params", {})
            ok = True
            for key, want in params.items():
                have = p.get(key, p.get(key.split(".")[-1]))
                if have is None:
                    ok = False
                elif isinstance(want, (int, float)):
                    ok = ok and math.isclose(_num(have), float(want), rel_tol=1e-9)
                else:
                    ok = ok and str(have) == str(want)
            if ok:
                return c
        return None

    def by_profile(self, profile_name: str) -> dict | None:
        return next((c for c in self.cases if c.get("profile_name") == profile_name), None)


def metric(case: dict | None, name: str) -> float:
    if case is None or case.get("metrics", {}).get(name) is None:
        return math.nan
    return float(case["metrics"][name])


# ---------------------------------------------------------------- claims

@dataclass
class Claim:
    figure: str
    text: str
    paper: str
    bench: str
    agree: str  # "yes", "sign only", "no", "not comparable", "not run"
    why: str = ""


def compare(paper: float, bench: float, abs_tol: float, rel_tol: float = 0.25) -> str:
    if not math.isfinite(bench):
        return "not run"
    if paper == 0.0:
        return "yes" if abs(bench) <= abs_tol else "no"
    if math.copysign(1.0, bench) != math.copysign(1.0, paper) and abs(bench) > abs_tol:
        return "no"
    return "yes" if abs(bench - paper) <= max(abs_tol, rel_tol * abs(paper)) else "sign only"


def overshoot_agrees(paper: float, bench: float) -> str:
    """An overshoot: 'no' where the bench has none (< 0.1 %) and the paper has some."""
    if math.isfinite(bench) and bench < 0.1 <= paper:
        return "no"
    return compare(paper, bench, 1.0, 0.3)


def _f(x: float, unit: str = "", digits: int = 2) -> str:
    return "n/a" if not math.isfinite(x) else f"{x:+.{digits}f}{(' ' + unit) if unit else ''}"


def _u(x: float, unit: str = "", digits: int = 2) -> str:
    return "n/a" if not math.isfinite(x) else f"{x:.{digits}f}{(' ' + unit) if unit else ''}"


def iepb_claims(s: Summary) -> tuple[list[Claim], list[str]]:
    claims: list[Claim] = []
    lines: list[str] = []
    err = {}
    for target in (492, 300):
        for c in CONTROLLERS:
            err[(target, c)] = metric(s.find("fig6-11", **{"request.target": target, "controller": c}),
                                      "final_angle_error")
    paper_err = {(492, "bangbang"): 5.0, (492, "np"): -2.0, (492, "smc"): 0.0,
                 (300, "bangbang"): 13.6, (300, "np"): 6.2, (300, "smc"): 0.0}
    figs = {492: "Fig. 6b", 300: "Fig. 9b"}
    for (target, c), paper in paper_err.items():
        bench = err[(target, c)]
        claims.append(Claim(figs[target], f"{CONTROLLERS[c]} final angle error at {target} rad",
                            _f(paper, "rad", 1), _f(bench, "rad"), compare(paper, bench, 0.5 if paper == 0 else 1.0)))
    smc = s.find("fig6-11", **{"request.target": 492, "controller": "smc"})
    speed = metric(smc, "peak_speed")
    claims.append(Claim("Fig. 7", "motor speed plateau at 12 V", "~1100-1200 rad/s", _u(speed, "rad/s", 0),
                        "yes" if 1050 <= speed <= 1250 else ("not run" if math.isnan(speed) else "no")))
    contact = metric(smc, "time_to_contact")
    claims.append(Claim("Fig. 6a", "gap (47 rad) cleared after the request", "~0.06 s", _u(contact, "s", 3),
                        compare(0.06, contact, 0.015, 0.25),
                        "the bench counts from the request frame to a clamp force > 50 N, the paper reads the "
                        "angle curve at 47 rad; the motor is still accelerating there" if compare(0.06, contact, 0.015)
                        != "yes" else ""))
    force = metric(smc, "final_force")
    claims.append(Claim("Fig. 8", "clamp force at 492 rad", "~1.4e4 N", _u(force / 1e3, "kN"),
                        compare(14000.0, force, 700.0, 0.1)))

    # Fig. 12: error vs set-point
    targets = (300, 350, 400, 450, 500)
    table = ["| target [rad] | " + " | ".join(CONTROLLERS.values()) + " |", "| --- | --- | --- | --- |"]
    e12 = {c: [metric(s.find("fig12", **{"request.target": t, "controller": c}), "final_angle_error")
               for t in targets] for c in CONTROLLERS}
    for i, t in enumerate(targets):
        table.append(f"| {t} | " + " | ".join(_f(e12[c][i], "", 2) for c in CONTROLLERS) + " |")
    lines += ["### Fig. 12: final motor-angle error [rad] against the set-point", "", *table, ""]
    smc_ok = all(math.isfinite(e) and abs(e) <= 0.5 for e in e12["smc"])
    claims.append(Claim("Fig. 12", "SMC: no error at any set-point 300-500 rad (within 0.5 rad)", "0 rad",
                        "max |e| " + _u(max((abs(e) for e in e12["smc"]), default=math.nan), "rad"),
                        "yes" if smc_ok else "no"))
    bb = e12["bangbang"]
    bb_pos = all(math.isfinite(e) and e > 0 for e in bb)
    bb_shrinks = all(math.isfinite(a) and math.isfinite(b) and b < a for a, b in zip(bb, bb[1:]))
    claims.append(Claim("Fig. 12", "Bang-bang: error positive at every set-point", "> 0",
                        f"{_f(min(bb), 'rad')} .. {_f(max(bb), 'rad')}", "yes" if bb_pos else "no"))
    claims.append(Claim("Fig. 12", "Bang-bang: error shrinks as the set-point grows", "decreasing",
                        " > ".join(_u(e, "", 1) for e in bb), "yes" if bb_shrinks else "no",
                        "" if bb_shrinks else "the coast after the power cut is set by the speed at the cut, "
                        "which the bench's friction model makes nearly the same at every set-point"))
    npe = e12["np"]
    best = min(range(len(targets)), key=lambda i: abs(npe[i]) if math.isfinite(npe[i]) else math.inf)
    grows = all(abs(npe[i]) <= abs(npe[i - 1]) for i in range(1, best + 1)) and all(
        abs(npe[i]) >= abs(npe[i - 1]) for i in range(best + 1, len(targets)))
    claims.append(Claim("Fig. 12", "NP: smallest error near 400 rad, growing away from it", "best at 400 rad",
                        f"best at {targets[best]} rad ({_f(npe[best], 'rad')})",
                        "yes" if targets[best] == 400 and grows else ("sign only" if grows else "no"),
                        "" if targets[best] == 400 else "the trend is the paper's (NP overshoots low targets and "
                        "undershoots high ones), but its error crosses zero between 400 and 450 rad on the bench: "
                        "NP's cut-off depends on its gain and the current limit, calibrated to Fig. 6 and 9 (492 and "
                        "300 rad), not to Fig. 12"))

    # Fig. 13: screw friction 0.25 -> 0.4
    e13 = {(mu, c): metric(s.find("fig13", **{"plant.screw_friction": mu, "controller": c}), "final_angle_error")
           for mu in (0.25, 0.4) for c in CONTROLLERS}
    lines += ["### Fig. 13: final motor-angle error [rad] at 492 rad, screw friction 0.25 and 0.4", "",
              "| screw friction | " + " | ".join(CONTROLLERS.values()) + " |", "| --- | --- | --- | --- |"]
    for mu in (0.25, 0.4):
        lines.append(f"| {mu} | " + " | ".join(_f(e13[(mu, c)], "", 2) for c in CONTROLLERS) + " |")
    lines.append("")
    claims.append(Claim("Fig. 13", "NP at friction 0.4: a larger error, nearly 9 rad short", "-9 rad",
                        _f(e13[(0.4, "np")], "rad"), compare(-9.0, e13[(0.4, "np")], 1.0, 0.3)))
    larger = abs(e13[(0.4, "np")]) > abs(e13[(0.25, "np")])
    claims.append(Claim("Fig. 13", "NP's error larger under the higher friction", "|e(0.4)| > |e(0.25)|",
                        f"{_u(abs(e13[(0.4, 'np')]), 'rad')} vs {_u(abs(e13[(0.25, 'np')]), 'rad')}",
                        "yes" if larger else "no"))
    claims.append(Claim("Fig. 13", "Bang-bang at friction 0.4: 0.5 rad error", "+0.5 rad",
                        _f(e13[(0.4, "bangbang")], "rad"), compare(0.5, e13[(0.4, "bangbang")], 1.0)))
    claims.append(Claim("Fig. 13", "SMC robust to the friction change (within 0.5 rad)", "0 rad",
                        _f(e13[(0.4, "smc")], "rad"), compare(0.0, e13[(0.4, "smc")], 0.5)))
    return claims, lines


NOTES: dict[str, str] = {}  # reason text -> note label, in order of first use (filled while building)


def note(text: str) -> str:
    """A long reason once, as a numbered note under the table; the table cell names the note."""
    if text not in NOTES:
        NOTES[text] = f"note {len(NOTES) + 1}"
    return NOTES[text]


FIXEWB_REASON_FAST = ("the paper's 0.36 s to 100 % is out of reach on its own G(s) with a 12 V motor: G(s)'s poles "
                      "at 0.87 rad/s need 8,000-24,000 rad/s of shaft speed to get there (docs/fixewb.md, 'Why the "
                      "paper's fastest figures are out of reach'); the bench's gains trade the fast rise for low "
                      "overshoot")
FIXEWB_REASON_GAINS = ("Table 1's gains cannot give the paper's figures on the paper's G(s) (49 % overshoot here, "
                       "docs/fixewb.md 'What Table 1's gains do'); the bench runs relay-tuned gains (hil tune) that "
                       "overshoot less")


def fixewb_claims(s: Summary) -> tuple[list[Claim], list[str]]:
    claims: list[Claim] = []
    lines: list[str] = []
    v = s.by_profile("fixewb_validation_step")
    force, torque = metric(v, "final_force"), metric(v, "final_torque")
    claims.append(Claim("Fig. 10", "200 deg drive-shaft step past contact: clamp force", "~400 N", _u(force, "N", 1),
                        compare(400.0, force, 20.0, 0.05)))
    claims.append(Claim("Fig. 10", "200 deg drive-shaft step past contact: brake torque", "~30 Nm",
                        _u(torque, "Nm", 2), compare(30.0, torque, 1.5, 0.05)))
    for name, fig in (("fixewb_validation_multistep", "Fig. 11"), ("fixewb_validation_sine", "Fig. 12")):
        c = s.by_profile(name)
        claims.append(Claim(fig, f"{name.split('_', 2)[2]} input: force follows the input (paper: within 5 % of "
                            "the rig)", "no values given", f"final force {_u(metric(c, 'final_force'), 'N', 1)}",
                            "not comparable" if c is not None and c["outcome"] != "NOT_RUN" else "not run",
                            "the paper plots the rig against its model without numbers; the bench reproduces the "
                            "model, not the rig"))
    rows = ["| profile | overshoot [%] | rise 10-90 % [s] | to 100 % [s] | settling 2 % [s] | RMS error [Nm] | outcome |",
            "| --- | --- | --- | --- | --- | --- | --- |"]
    for shape in ("step", "square", "sine", "sawtooth"):
        for a in (400, 800, 1200):
            c = s.by_profile(f"fixewb_{shape}_{a}")
            rows.append(f"| `fixewb_{shape}_{a}` | {_u(metric(c, 'torque_overshoot'))} | "
                        f"{_u(metric(c, 'torque_rise_time'))} | {_u(metric(c, 'torque_time_to_target'))} | "
                        f"{_u(metric(c, 'torque_settling_time'))} | {_u(metric(c, 'torque_rms_error'), '', 1)} | "
                        f"{c['outcome'] if c else 'not run'} |")
    c = s.by_profile("fixewb_step_400_paper_gains")
    rows.append(f"| `fixewb_step_400_paper_gains` (Table 1) | {_u(metric(c, 'torque_overshoot'))} | "
                f"{_u(metric(c, 'torque_rise_time'))} | {_u(metric(c, 'torque_time_to_target'))} | "
                f"{_u(metric(c, 'torque_settling_time'))} | {_u(metric(c, 'torque_rms_error'), '', 1)} | "
                f"{c['outcome'] if c else 'not run'} |")
    lines += ["### Fig. 14-17: brake-torque tracking", "", *rows, ""]

    paper_step = {400: (5.0, 1.38), 800: (5.0, 7.5), 1200: (5.0, 6.3)}
    for a, (sim, rig) in paper_step.items():
        ov = metric(s.by_profile(f"fixewb_step_{a}"), "torque_overshoot")
        agree = overshoot_agrees(sim, ov)
        claims.append(Claim("Fig. 14", f"step to {a} Nm: overshoot", f"{sim:g} % (rig {rig:g} %)", _u(ov, "%"),
                            agree, "" if agree == "yes" else note(FIXEWB_REASON_GAINS)))
    for a in (800, 1200):
        st = metric(s.by_profile(f"fixewb_step_{a}"), "torque_settling_time")
        agree = compare(4.8, st, 0.5, 0.25)
        claims.append(Claim("Fig. 14", f"step to {a} Nm: settling", "4.8 s", _u(st, "s"), agree,
                            "" if agree == "yes" else "the bench's gains settle sooner: less overshoot to ring out"))
    for a, paper in ((400, 12.37), (800, 22.5), (1200, 23.34)):
        c = s.by_profile(f"fixewb_square_{a}")
        ov, t100 = metric(c, "torque_overshoot"), metric(c, "torque_time_to_target")
        agree = overshoot_agrees(paper, ov)
        claims.append(Claim("Fig. 17", f"square 0 <-> {a} Nm: overshoot", f"{paper:g} %", _u(ov, "%"), agree,
                            "" if agree == "yes" else note(FIXEWB_REASON_FAST)))
        ran = c is not None and c["outcome"] in ("PASS", "FAIL")
        if ran and math.isnan(t100):  # the torque approaches the demand from below and never reaches it
            claims.append(Claim("Fig. 17", f"square 0 <-> {a} Nm: time to 100 %", "~0.36 s",
                                "never (approaches from below)", "no", note(FIXEWB_REASON_FAST)))
        else:
            agree = compare(0.36, t100, 0.1, 0.3)
            claims.append(Claim("Fig. 17", f"square 0 <-> {a} Nm: time to 100 %", "~0.36 s", _u(t100, "s"), agree,
                                "" if agree == "yes" else note(FIXEWB_REASON_FAST)))
    for shape, fig, text in (("sine", "Fig. 15", "the sine demand is followed closely"),
                             ("sawtooth", "Fig. 16", "the sawtooth is followed except at its peaks")):
        rms = [metric(s.by_profile(f"fixewb_{shape}_{a}"), "torque_rms_error") / a * 100 for a in (400, 800, 1200)]
        claims.append(Claim(fig, text, "no values given", "RMS error " + ", ".join(_u(r, "", 0) for r in rms)
                            + " % of A at 400/800/1200 Nm", "not comparable",
                            "the bench's error is the loop's lag behind a 10 s period (no feedforward); the paper's "
                            "demands also go negative, the bench's model clamps at zero force"))
    ov = metric(s.by_profile("fixewb_step_400_paper_gains"), "torque_overshoot")
    agree = overshoot_agrees(5.0, ov)
    claims.append(Claim("Table 1", "the paper's PID gains on a 400 Nm step: overshoot", "~5 %", _u(ov, "%"),
                        agree, "" if agree == "yes" else note(FIXEWB_REASON_GAINS)))
    return claims, lines


# ---------------------------------------------------------------- the document

MARK = {"yes": "agrees", "sign only": "sign only", "no": "**disagrees**", "not comparable": "not comparable",
        "not run": "not run"}


def claims_table(claims: list[Claim]) -> list[str]:
    out = ["| figure | claim | paper | bench | agrees | why not |", "| --- | --- | --- | --- | --- | --- |"]
    for c in claims:
        cells = (c.figure, c.text, c.paper, c.bench, MARK[c.agree], c.why)
        out.append("| " + " | ".join(x.replace("|", "\\|") for x in cells) + " |")
    return out


def _suite_line(s: Summary) -> str:
    d = s.data
    n = len(d["cases"])
    outcomes: dict[str, int] = {}
    for c in d["cases"]:
        outcomes[c["outcome"]] = outcomes.get(c["outcome"], 0) + 1
    return (f"`{d['suite']}`: {n} cases, mode {d['mode']}, {d['wall_s']:.0f} s wall, started {d['started']}; "
            + ", ".join(f"{k} {v}" for k, v in sorted(outcomes.items())))


def write_doc(summaries: dict[str, Summary], figures: dict[str, list[Path]]) -> str:
    now = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    out = ["# The papers' results on the bench", "",
           "Generated by `python tools/paper_results.py` (runs `hil suite` on suites/iepb_paper.toml and "
           "suites/fixewb_paper.toml in lockstep, then `hil report`); do not edit by hand.", "",
           f"Written {now} on {platform.node()} ({platform.machine()}, Python {platform.python_version()}).", ""]
    for s in summaries.values():
        out.append(f"- {_suite_line(s)}")
    out += ["", "A claim agrees in magnitude when the bench is within max(tolerance, 25-30 % of the paper's value) "
            "of it; 'sign only' when the sign (or the trend) matches but not the size; 'not comparable' where the "
            "paper gives no number.", ""]
    builders: dict[str, Callable[[Summary], tuple[list[Claim], list[str]]]] = {
        "iepb": iepb_claims, "fixewb": fixewb_claims}
    titles = {"iepb": "## IEPB: sliding-mode control of the parking brake (Fig. 6-13)",
              "fixewb": "## FIXEWB: the wedge brake with cascaded PID (Fig. 10-17, Table 1)"}
    for key, s in summaries.items():
        claims, lines = builders[key](s)
        out += [titles[key], "", *claims_table(claims), "", *lines]
        if NOTES:
            out += [f"{label}: {text}." for text, label in NOTES.items()]
            out.append("")
            NOTES.clear()
        agree = sum(c.agree == "yes" for c in claims)
        out += [f"{agree} of {len(claims)} claims agree in sign and magnitude; "
                f"{sum(c.agree == 'sign only' for c in claims)} in sign or trend only; "
                f"{sum(c.agree == 'no' for c in claims)} disagree; "
                f"{sum(c.agree == 'not comparable' for c in claims)} not comparable.", ""]
        for fig in figures.get(key, []):
            out.append(f"![{fig.stem}]({fig.relative_to(DOC.parent).as_posix()})")
        if figures.get(key):
            out.append("")
    return "\n".join(out).rstrip() + "\n"


#: the figures the doc shows (of all `hil report` draws for a suite), by file-name pattern
SHOWN = {"iepb": ("overlay_*_492_rad.png", "overlay_*_300_rad.png", "*final_angle_error_vs_target.png",
                  "*final_angle_error_vs_screw_friction.png", "overlay_*screw_friction_0.4.png"),
         "fixewb": ("case_*validation_step_timeseries.png", "overlay_*_step_*.png", "overlay_*_square_*.png",
                    "overlay_*_sine_*.png", "overlay_*_sawtooth_*.png", "case_table1*_timeseries.png")}


def _figures(key: str, summary: Path) -> list[Path]:
    """`hil report` on the summary into runs/paper/<key>/report, then the shown ones copied to docs/figures."""
    import shutil

    report = summary.parent / "report"
    rc = subprocess.call([sys.executable, "-m", "hil.cli.main", "report", str(summary), "--out", str(report)],
                         stdout=subprocess.DEVNULL)
    if rc != 0:
        print(f"paper_results: hil report exited {rc} (is matplotlib installed? pip install -e '.[plot]'); "
              "the doc has no figures", file=sys.stderr)
        return []
    dest = FIGURES / key
    if dest.exists():
        shutil.rmtree(dest)
    dest.mkdir(parents=True)
    out = []
    for pattern in SHOWN[key]:
        for f in sorted(report.glob(pattern)):
            out.append(Path(shutil.copy2(f, dest / f.name)))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--no-run", action="store_true", help="use the summaries already in runs/paper/")
    ap.add_argument("--only", choices=sorted(SUITES), action="append", help="one paper only (repeatable)")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--no-figures", action="store_true")
    args = ap.parse_args(argv)
    keys = args.only or list(SUITES)
    summaries: dict[str, Summary] = {}
    figures: dict[str, list[Path]] = {}
    for key in keys:
        out = RUNS / key
        if not args.no_run:
            rc = subprocess.call([sys.executable, "-m", "hil.cli.main", "suite", str(SUITES[key]), "--out", str(out),
                                  "--jobs", str(args.jobs), "--overwrite"])
            if rc not in (0, 1):
                print(f"paper_results: hil suite {SUITES[key].name} exited {rc}; the doc shows what finished",
                      file=sys.stderr)
        path = out / "summary.json"
        if not path.exists():
            print(f"paper_results: no {path}; run without --no-run first", file=sys.stderr)
            return 2
        summaries[key] = Summary(path)
        if not args.no_figures:
            figures[key] = _figures(key, path)
    DOC.write_text(write_doc(summaries, figures))
    print(f"wrote {DOC.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
