"""Rebuild docs/paper_results.md: the papers' claims next to the bench's figures.

    python tools/paper_results.py              # run both paper suites (lockstep), plot, write the doc
    python tools/paper_results.py --no-run     # write the doc from runs/paper/*/summary.json
    python tools/paper_results.py --write-suites   # the suites' cases and verdicts from the claims below

The suites are suites/iepb_paper.toml and suites/fixewb_paper.toml; their summaries and logs
go to runs/paper/<suite>/, the figures (if matplotlib is installed: `pip install
'brake-hil[plot]'`) to docs/figures/. Every claim below is one line of the doc: the paper's
number with its tolerance, the bench's, agrees / disagrees / trend only, which parameters were
fitted to it, and why not where it disagrees. The suites carry the same limits as verdicts, so
the table's verdict and the suite's agree; the README's counts are written from the same tally.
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

    def by_name(self, name: str) -> dict | None:
        return next((c for c in self.cases if c["name"] == name), None)

    def by_profile(self, profile_name: str) -> dict | None:
        return next((c for c in self.cases if c.get("profile_name") == profile_name), None)


def metric(case: dict | None, name: str) -> float:
    if case is None or case.get("metrics", {}).get(name) is None:
        return math.nan
    return float(case["metrics"][name])


# ---------------------------------------------------------------- judging

def _f(x: float, unit: str = "", digits: int = 2) -> str:
    return "n/a" if not math.isfinite(x) else f"{x:+.{digits}f}{(' ' + unit) if unit else ''}"


def _u(x: float, unit: str = "", digits: int = 2) -> str:
    return "n/a" if not math.isfinite(x) else f"{x:.{digits}f}{(' ' + unit) if unit else ''}"


def _g(x: object, none: str = "-") -> str:
    return none if x is None else f"{x:.4g}" if isinstance(x, (int, float)) else str(x)



AGREES, DISAGREES, TREND, NOT_COMPARABLE, NOT_RUN = ("agrees", "disagrees", "trend only", "not comparable",
                                                      "not run")
PREDICTED = "predicted"


def tol(paper: float, digit: float) -> float:
    """The stated tolerance: 10 % of the paper's value, at least one unit of its last stated digit."""
    return max(0.1 * abs(paper), digit)


def near(paper: float, digit: float) -> tuple[float, float]:
    t = tol(paper, digit)
    return paper - t, paper + t


@dataclass(frozen=True)
class Num:
    """A claim with a number, judged on one suite case's metric within [lo, hi] (the metric's unit, % for
    ratios). For the simulation's figures the suite's verdict on that case has the same limits, so a case
    FAILS exactly where the table says 'disagrees'; the rig's figures are judged in the table only."""
    figure: str
    text: str
    case: str
    metric: str
    paper: str
    lo: float | None
    hi: float | None
    fitted: str = PREDICTED
    source: str = "sim"
    why: str = ""


@dataclass
class Claim:
    figure: str
    text: str
    source: str
    paper: str
    within: str
    bench: str
    agree: str
    fitted: str = PREDICTED
    case: str = ""
    why: str = ""


def _limits(lo: float | None, hi: float | None, unit: str) -> str:
    if lo is not None and hi is not None:
        return f"{lo:.4g} .. {hi:.4g} {unit}".strip()
    return f">= {lo:.4g} {unit}" if lo is not None else f"<= {hi:.4g} {unit}"


def within(lo: float | None, hi: float | None, bench: float) -> str:
    if not math.isfinite(bench):
        return NOT_RUN
    ok = (lo is None or bench >= lo) and (hi is None or bench <= hi)
    return AGREES if ok else DISAGREES


def judge(n: Num, s: Summary) -> Claim:
    c = s.by_name(n.case)
    unit = METRIC_UNITS.get(n.metric, "")
    value = metric(c, n.metric)  # the summary's, in the metric's unit (% for ratios)
    agree = within(n.lo, n.hi, value)
    if agree == NOT_RUN and c is not None and c["outcome"] in ("PASS", "FAIL"):
        agree = DISAGREES  # the case ran and the metric never happened (the torque never reached the demand)
        bench = "never"
    else:
        bench = "n/a" if not math.isfinite(value) else f"{value:.4g} {unit}"
    return Claim(n.figure, n.text, n.source, n.paper, _limits(n.lo, n.hi, unit), bench, agree, n.fitted, n.case,
                 "" if agree == AGREES else note(n.why) if n.why else "")


METRIC_UNITS = {"final_angle_error": "rad", "peak_speed": "rad/s", "time_to_contact": "s", "final_force": "N",
                "full_duty_time": "s", "power_cut_time": "s", "first_brake_span": "s", "final_torque": "Nm",
                "torque_overshoot": "%", "torque_settling_time": "s", "torque_time_to_target": "s"}


NOTES: dict[str, str] = {}  # reason text -> note label, in order of first use (filled while building)


def note(text: str) -> str:
    """A long reason once, as a numbered note under the table; the table cell names the note."""
    if text not in NOTES:
        NOTES[text] = f"note {len(NOTES) + 1}"
    return NOTES[text]


# ---------------------------------------------------------------- the IEPB paper's claims

CONTROLLERS = {"bangbang": "Bang-bang", "np": "NP", "smc": "SMC"}
FIT_J = "fitted: motor_inertia"
FIT_NP = "fitted: np kp, alpha, u_min, stall_speed, stall_time"
FIT_DONE = "fitted: smc done_error"
FIT_VISC = "fitted: motor_viscous, nut_viscous"
FIT_K = "fitted: brake_stiffness"
FIT_G = "fitted: smc g"
IEPB_TARGETS = (300, 350, 400, 450, 500)


def iepb_cases() -> list[tuple[str, dict]]:
    """The suite's cases: (name, overrides), in the order the suite runs them."""
    out = [(f"fig6-11-{c}-{t}", {"request.target": f"{t} rad", "controller": c})
           for t in (492, 300) for c in CONTROLLERS]
    out += [(f"fig12-{c}-{t}", {"request.target": f"{t} rad", "controller": c})
            for t in IEPB_TARGETS for c in CONTROLLERS]
    out += [(f"fig13-{c}-mu{mu}", {"request.target": "492 rad", "plant.screw_friction": mu, "controller": c})
            for mu in (0.25, 0.4) for c in CONTROLLERS]
    return out


WHY_GAP = ("the bench's shaft passes 47 rad 0.070 s after the request frame and the force exceeds 50 N at "
           "0.071 s (PLANT_Sensors and PLANT_ClampForce of `hil run bench_profiles/iepb_paper.toml --lockstep "
           "--set target=492rad`): 10 ms (17 %) later than the paper's 0.06 s. The gap time was not fitted; the "
           "motor's inertia was fitted to the bang-bang overshoots and its viscous terms to the speed plateau, "
           "which leaves the acceleration through the gap slower than the paper's")
WHY_BRAKE_SPAN = ("the bench's SMC stays on its first sliding surface once it reaches it: s1 stays within "
                  "+-0.4 rad from 0.29 s on (/ecu/internals of `hil run bench_profiles/iepb_paper.toml --lockstep "
                  "--set target=300rad`), its current loop (H2 gains, fitted at 492 rad) reversing the duty "
                  "within a few frames, so the first zero-duty run lasts 8 ms and the duty then chatters "
                  "0 <-> 100 %; the paper's trajectory overshoots the surface (s1 < 0) for 30 ms")
WHY_NP400 = ("NP's error crosses zero near 437 rad on the bench (between +1.52 rad at 400 and -0.52 at 450, the "
             "Fig. 12 table below), not at 400: kp and alpha were fitted to 492 and 300 rad and to friction 0.4; "
             "the calibration's standalone simulation put the crossing near 450 rad as well "
             "(shared/notes/paper-calibration.md: 'its zero crossing came near 450 rad rather than the paper's "
             "400')")
WHY_NP04 = ("NP stops 10.6 rad short: a negative error is its stall cut (duty down to u_min 0.1, 20 ms below "
            "2 rad/s), which comes when the low duty no longer beats the screw load at friction 0.4 - earlier "
            "than the paper's; kp was fitted to 492 and 300 rad first and gave -10.5 rad here bus-free "
            "(docs/parameters.md), so the calibration traded this figure for those")
WHY_BB04 = ("at friction 0.4 the bench's bang-bang cuts at 0.85 s with the motor near 190 rad/s (PLANT_Truth "
            "10 ms before the cut, against ~540 rad/s at friction 0.25: runs/paper/iepb/cases/fig13-bangbang-*.mcap) "
            "and coasts 0.64 rad; the paper's 0.5 rad needs a slower motor at the cut or a larger screw load "
            "while it coasts; neither the motor nor the screw model was fitted to this figure")


def iepb_nums() -> list[Num]:
    errs = {(492, "bangbang"): (5.0, "+5 rad", 1.0, FIT_J), (492, "np"): (-2.0, "-2 rad", 1.0, FIT_NP),
            (492, "smc"): (0.0, "0 rad (reaches 492 rad precisely)", 0.1, FIT_DONE),
            (300, "bangbang"): (13.6, "+13.6 rad", 0.1, FIT_J), (300, "np"): (6.2, "+6.2 rad", 0.1, FIT_NP),
            (300, "smc"): (0.0, "0 rad (reaches the target exactly)", 0.1, FIT_DONE)}
    figs = {492: "Fig. 6b", 300: "Fig. 9b"}
    out = [Num(figs[t], f"{CONTROLLERS[c]} final angle error at {t} rad", f"fig6-11-{c}-{t}", "final_angle_error",
               text, *near(p, d), fit) for (t, c), (p, text, d, fit) in errs.items()]
    smc492, smc300 = "fig6-11-smc-492", "fig6-11-smc-300"
    out += [
        Num("Fig. 7", "SMC at 492 rad: motor speed plateau at 12 V", smc492, "peak_speed", "~1100-1200 rad/s",
            1100.0, 1200.0, FIT_VISC),
        Num("Fig. 6a, 8c", "gap (47 rad) cleared: clamp force zero until", smc492, "time_to_contact", "0.06 s",
            *near(0.06, 0.01), why=WHY_GAP),
        Num("Fig. 8c", "SMC clamp force at 492 rad", smc492, "final_force", "~1.4e4 N", *near(14000.0, 1000.0), FIT_K),
        Num("Fig. 8a", "SMC at 492 rad: duty 100 % until", smc492, "full_duty_time", "0.6 s", *near(0.6, 0.1), FIT_G),
        Num("Fig. 8b", "SMC at 492 rad: duty switching 0 <-> 100 % until the motion settles at", smc492,
            "power_cut_time", "0.77 s", *near(0.77, 0.01), FIT_G),
        Num("Fig. 11a", "SMC at 300 rad: duty 100 % until", smc300, "full_duty_time", "0.31 s", *near(0.31, 0.01)),
        Num("Fig. 11b", "SMC at 300 rad: zero duty from 0.31 to 0.34 s (first braking run)", smc300,
            "first_brake_span", "0.03 s", *near(0.03, 0.01), why=WHY_BRAKE_SPAN),
        Num("Fig. 11c", "SMC clamp force at 300 rad", smc300, "final_force", "< 1e4 N", 0.0, 1e4, FIT_K),
    ]
    for t in IEPB_TARGETS:
        out.append(Num("Fig. 12", f"SMC: no error at {t} rad", f"fig12-smc-{t}", "final_angle_error", "0 rad",
                       -0.1, 0.1, FIT_DONE))
    for t in IEPB_TARGETS:
        out.append(Num("Fig. 12", f"Bang-bang: positive error at {t} rad", f"fig12-bangbang-{t}",
                       "final_angle_error", "> 0", 0.0, None, FIT_J if t == 300 else PREDICTED))
    out.append(Num("Fig. 12", "NP: best at 400 rad (error ~0)", "fig12-np-400", "final_angle_error", "~0 rad",
                   -1.0, 1.0, FIT_NP, why=WHY_NP400))
    out += [Num("Fig. 13", "NP at friction 0.4: nearly 9 rad short", "fig13-np-mu0.4", "final_angle_error",
                "-9 rad", *near(-9.0, 1.0), FIT_NP, why=WHY_NP04),
            Num("Fig. 13", "Bang-bang at friction 0.4: 0.5 rad error", "fig13-bangbang-mu0.4", "final_angle_error",
                "+0.5 rad", *near(0.5, 0.1), why=WHY_BB04),
            Num("Fig. 13", "SMC robust to friction 0.4", "fig13-smc-mu0.4", "final_angle_error", "0 rad",
                -0.1, 0.1)]
    return out


def _trend(holds: bool) -> str:
    return TREND if holds else DISAGREES


def iepb_trends(s: Summary) -> tuple[list[Claim], list[str]]:
    """The claims that are trends over cases (the table only: no one case can fail them), and the tables."""
    e12 = {c: [metric(s.by_name(f"fig12-{c}-{t}"), "final_angle_error") for t in IEPB_TARGETS] for c in CONTROLLERS}
    table = ["| target [rad] | " + " | ".join(CONTROLLERS.values()) + " |", "| --- | --- | --- | --- |"]
    for i, t in enumerate(IEPB_TARGETS):
        table.append(f"| {t} | " + " | ".join(_f(e12[c][i]) for c in CONTROLLERS) + " |")
    lines = ["### Fig. 12: final motor-angle error [rad] against the set-point", "", *table, ""]
    bb, npe = e12["bangbang"], e12["np"]
    dec = lambda xs: all(math.isfinite(a) and math.isfinite(b) and b < a for a, b in zip(xs, xs[1:]))  # noqa: E731
    claims = [Claim("Fig. 12", "Bang-bang: error shrinks as the set-point grows", "sim", "decreasing", "trend",
                    " > ".join(_u(e, "", 1) for e in bb), _trend(dec(bb))),
              Claim("Fig. 12", "NP: overshoots low set-points, falls short of high ones", "sim",
                    "error falls with the set-point, changing sign", "trend", " > ".join(_u(e, "", 1) for e in npe),
                    _trend(dec(npe) and npe[0] > 0 > npe[-1]), FIT_NP)]
    e13 = {(mu, c): metric(s.by_name(f"fig13-{c}-mu{mu}"), "final_angle_error") for mu in (0.25, 0.4)
           for c in CONTROLLERS}
    lines += ["### Fig. 13: final motor-angle error [rad] at 492 rad, screw friction 0.25 and 0.4", "",
              "| screw friction | " + " | ".join(CONTROLLERS.values()) + " |", "| --- | --- | --- | --- |"]
    lines += [f"| {mu} | " + " | ".join(_f(e13[(mu, c)]) for c in CONTROLLERS) + " |" for mu in (0.25, 0.4)]
    lines.append("")
    np_a, np_b = abs(e13[(0.4, "np")]), abs(e13[(0.25, "np")])
    bb_a, bb_b = abs(e13[(0.4, "bangbang")]), abs(e13[(0.25, "bangbang")])
    claims += [Claim("Fig. 13", "NP's error larger under the higher friction", "sim", "|e(0.4)| > |e(0.25)|", "trend",
                     f"{_u(np_a, 'rad')} vs {_u(np_b, 'rad')}", _trend(np_a > np_b), FIT_NP),
               Claim("Fig. 13", "Bang-bang's error smaller under the higher friction (lower speed at the cut)",
                     "sim", "|e(0.4)| < |e(0.25)|", "trend", f"{_u(bb_a, 'rad')} vs {_u(bb_b, 'rad')}",
                     _trend(bb_a < bb_b))]
    return claims, lines


def iepb_claims(s: Summary) -> tuple[list[Claim], list[str]]:
    claims = [judge(n, s) for n in iepb_nums()]
    trends, lines = iepb_trends(s)
    return claims + trends, lines


# ---------------------------------------------------------------- the FIXEWB paper's claims

LEVELS = (400, 800, 1200)
WHY_GAINS = ("the bench runs its own relay-tuned gains, tuned for low overshoot and robustness, not to this "
             "figure (docs/fixewb.md, 'Tuning on the bench's plant'): with the setpoint weight b = 1 instead of "
             "0.68 the same gains overshoot a 400 Nm step by {b1} (`hil run bench_profiles/fixewb_step_400.toml "
             "--lockstep --set ecu.cascade.torque_b=1`), and Table 1's own gains cannot give the paper's figures "
             "on the paper's G(s) (the Table 1 row)")
WHY_RIG = ("the bench models the paper's G(s), not its rig; where it lands near the rig's figure it does so by "
           "its tuning, not by design")
WHY_SQUARE = ("the paper's square swings -A <-> +A (docs/fixewb.md, 'The square demand'); a negative brake torque "
              "is the disc turning the other way, which neither G(s) nor the bench's plant models (the pads "
              "cannot pull), so on the bench the ECU holds the gap through the negative half and each positive "
              "half is the 0 -> A step again: its overshoot, rise and settling are the step's (`hil run "
              "bench_profiles/fixewb_square_400.toml --lockstep`: overshoot 1.54 %, settling 2.74 s)")
WHY_FAST = ("reaching the demand in 0.36 s is out of reach on the paper's G(s) with a 12 V motor: G(s)'s poles at "
            "0.87 rad/s need 8,000-24,000 rad/s of drive shaft to get there (docs/fixewb.md, 'Why the paper's "
            "fastest figures are out of reach'); the bench's shaft peaks at 195 rad/s in the 400 Nm square run")
WHY_TABLE1 = ("Table 1's gains on the paper's own G(s) leave its resonance nearly undamped (closed-loop poles "
              "-0.016 +- 0.891j with ideal inner loops, docs/fixewb.md 'What Table 1's gains do'); the run "
              "shows the ~50 % overshoot that analysis predicts")
WHY_STEP_SETTLE = ("the bench's gains settle sooner than the paper's: less overshoot to ring out (the same note's "
                   "gains with b = 1 settle in 4.3-4.6 s bus-free, docs/fixewb.md)")
FIXEWB_CASES = [("fig10-validation_step", "fixewb_validation_step"),
                ("fig11-validation_multistep", "fixewb_validation_multistep"),
                ("fig12-validation_sine", "fixewb_validation_sine"),
                *[(f"fig14-17-{shape}_{a}", f"fixewb_{shape}_{a}") for shape in ("step", "sine", "sawtooth", "square")
                  for a in LEVELS],
                ("table1-paper_gains", "fixewb_step_400_paper_gains")]


def fixewb_nums(b1: str = "see note") -> list[Num]:
    why_gains = WHY_GAINS.format(b1=b1)
    out = [Num("Fig. 10", "200 deg drive-shaft step past contact: clamp force", "fig10-validation_step",
               "final_force", "~400 N", *near(400.0, 10.0)),
           Num("Fig. 10", "200 deg drive-shaft step past contact: brake torque", "fig10-validation_step",
               "final_torque", "~30 Nm", *near(30.0, 1.0))]
    rig_ov = {400: 1.38, 800: 7.5, 1200: 6.3}
    for a in LEVELS:
        case = f"fig14-17-step_{a}"
        out.append(Num("Fig. 14", f"step to {a} Nm: overshoot", case, "torque_overshoot", "5 %", *near(5.0, 1.0),
                       why=why_gains))
        out.append(Num("Fig. 14", f"step to {a} Nm: overshoot", case, "torque_overshoot", f"{rig_ov[a]:g} %",
                       *near(rig_ov[a], 0.01 if a == 400 else 0.1), source="rig", why=WHY_RIG))
    for a, rig in ((800, 5.3), (1200, 6.06)):
        case = f"fig14-17-step_{a}"
        out.append(Num("Fig. 14", f"step to {a} Nm: settling 2 %", case, "torque_settling_time", "4.8 s",
                       *near(4.8, 0.1), why=WHY_STEP_SETTLE))
        out.append(Num("Fig. 14", f"step to {a} Nm: settling 2 %", case, "torque_settling_time", f"{rig:g} s",
                       *near(rig, 0.01), source="rig", why=WHY_RIG))
    sim_ov = {400: 12.37, 800: 22.5, 1200: 23.34}
    rig_sq = {400: 12.33, 800: 23.1, 1200: 23.37}
    for a in LEVELS:
        case = f"fig14-17-square_{a}"
        out += [Num("Fig. 17", f"square -{a} <-> +{a} Nm: overshoot", case, "torque_overshoot", f"{sim_ov[a]:g} %",
                    *near(sim_ov[a], 0.01), why=WHY_SQUARE),
                Num("Fig. 17", f"square -{a} <-> +{a} Nm: overshoot", case, "torque_overshoot", f"{rig_sq[a]:g} %",
                    *near(rig_sq[a], 0.01), source="rig", why=WHY_SQUARE),
                Num("Fig. 17", f"square -{a} <-> +{a} Nm: settling (the paper's average)", case,
                    "torque_settling_time", "4.58 s", *near(4.58, 0.01), why=WHY_SQUARE),
                Num("Fig. 17", f"square -{a} <-> +{a} Nm: settling (the paper's average)", case,
                    "torque_settling_time", "4.63 s", *near(4.63, 0.01), source="rig", why=WHY_SQUARE),
                Num("Fig. 17", f"square -{a} <-> +{a} Nm: time to 100 % (the paper's average)", case,
                    "torque_time_to_target", "0.36 s", *near(0.36, 0.01), why=WHY_FAST),
                Num("Fig. 17", f"square -{a} <-> +{a} Nm: time to 100 % (the paper's average)", case,
                    "torque_time_to_target", "0.57 s", *near(0.57, 0.01), source="rig", why=WHY_FAST)]
    out.append(Num("Table 1", "the paper's PID gains on a 400 Nm step: overshoot", "table1-paper_gains",
                   "torque_overshoot", "~5 %", *near(5.0, 1.0), "paper's gains", why=WHY_TABLE1))
    return out


def wedge_claims() -> list[Claim]:
    """The paper's wedge statics (eq. 9), computed by the bench's hil.plant.wedge: no run."""
    from hil.plant.wedge import critical_angle, self_reinforcement_friction

    crit = math.degrees(critical_angle(0.25))
    mu = self_reinforcement_friction(math.radians(15.0))
    out = []
    for fig, text, paper, d, bench, unit in (
            ("Fig. 2", "critical wedge angle at mu 0.25", 14.03, 0.01, crit, "deg"),
            ("Fig. 3", "self-reinforcement (no motor force) at 15 deg from mu", 0.267, 0.001, mu, "")):
        lo, hi = paper - d, paper + d
        agree = within(lo, hi, bench)
        out.append(Claim(fig, text, "statics", f"{paper:g} {unit}".strip(), _limits(lo, hi, unit), f"{bench:.4f} {unit}".strip(),
                         agree, PREDICTED, "(eq. 9, no run)",
                         "" if agree == AGREES else note("the bench's statics are eq. 9 as printed")))
    return out


def fixewb_claims(s: Summary) -> tuple[list[Claim], list[str]]:
    b1 = metric(s.by_name("extra-step_400_b1"), "torque_overshoot")
    claims = [judge(n, s) for n in fixewb_nums(f"{b1:.1f} %" if math.isfinite(b1) else "more")]
    claims += wedge_claims()
    for name, fig in (("fig11-validation_multistep", "Fig. 11"), ("fig12-validation_sine", "Fig. 12")):
        c = s.by_name(name)
        claims.append(Claim(fig, f"{name.split('_', 1)[1]} input: force follows the input (within 5 % of the rig)",
                            "rig", "no values given", "", f"final force {_u(metric(c, 'final_force'), 'N', 1)}",
                            NOT_COMPARABLE if c is not None and c["outcome"] != "NOT_RUN" else NOT_RUN, PREDICTED,
                            name, "the paper plots the rig against its model without numbers; the bench "
                            "reproduces the model, not the rig"))
    for shape, fig, text in (("sine", "Fig. 15", "the sine demand is followed closely"),
                             ("sawtooth", "Fig. 16", "the sawtooth is followed except at its peaks")):
        rms = [metric(s.by_name(f"fig14-17-{shape}_{a}"), "torque_rms_error") / a * 100 for a in LEVELS]
        claims.append(Claim(fig, text, "sim", "no values given", "", "RMS error " + ", ".join(_u(r, "", 0) for r in rms)
                            + " % of A at 400/800/1200 Nm", NOT_COMPARABLE, PREDICTED, f"fig14-17-{shape}_*",
                            "the bench's error is the loop's lag behind a 10 s period (no feedforward); the paper's "
                            "demands also go negative, the bench's model clamps at zero force"))
    return claims, _tracking_table(s)


def _tracking_table(s: Summary) -> list[str]:
    rows = ["| case | overshoot [%] | rise 10-90 % [s] | to 100 % [s] | settling 2 % [s] | RMS error [Nm] | "
            "outcome |", "| --- | --- | --- | --- | --- | --- | --- |"]
    for name, _profile in FIXEWB_CASES[3:]:
        c = s.by_name(name)
        rows.append(f"| `{name}` | {_u(metric(c, 'torque_overshoot'))} | {_u(metric(c, 'torque_rise_time'))} | "
                    f"{_u(metric(c, 'torque_time_to_target'))} | {_u(metric(c, 'torque_settling_time'))} | "
                    f"{_u(metric(c, 'torque_rms_error'), '', 1)} | {c['outcome'] if c else 'not run'} |")
    return ["### Fig. 14-17: brake-torque tracking", "", *rows, ""]


# ---------------------------------------------------------------- the suites: the same limits as verdicts

def _verdict_sets(nums: list[Num], base: list[dict], spare: tuple[int, ...]) -> dict[str, dict[str, dict]]:
    """case -> {"verdicts[i].key": value}: each simulation claim narrows the base profile's verdict on its
    metric to the claim's limits, or takes a spare verdict (one no claim of the case uses) for its metric."""
    out: dict[str, dict] = {}
    by_case: dict[str, list[Num]] = {}
    for n in nums:
        if n.source == "sim":
            by_case.setdefault(n.case, []).append(n)
    for case, ns in by_case.items():
        used = {n.metric for n in ns}
        free = [i for i in spare if i < len(base) and base[i]["metric"] not in used]
        sets: dict[str, object] = {}
        for n in ns:
            slots = [i for i, v in enumerate(base) if v["metric"] == n.metric]
            i = slots[0] if slots else free.pop(0)
            unit = METRIC_UNITS[n.metric]
            if not slots:
                sets[f"verdicts[{i}].metric"] = n.metric
            lo = n.lo if n.lo is not None else (0.0 if not slots or "min" in base[i] else None)
            hi = n.hi if n.hi is not None else (1e6 if not slots or "max" in base[i] else None)
            for key, v in (("min", lo), ("max", hi)):
                if v is not None:
                    sets[f"verdicts[{i}].{key}"] = f"{v:.6g} {unit}"
            sets[f"verdicts[{i}].description"] = f"paper {n.figure}: {n.text}: {n.paper}"
        out[case] = sets
    return out


def _base_verdicts(profile: str) -> list[dict]:
    import tomllib

    return tomllib.loads((ROOT / "bench_profiles" / f"{profile}.toml").read_text())["verdicts"]


SUITE_HEAD = {
    "iepb": ("The IEPB paper's simulation section rebuilt on the bench (Wang et al., sliding mode control of an "
             "integrated\nelectronic parking brake): every case in lockstep. Each case's verdicts are the "
             "paper's figures with their\ntolerance, so a case FAILS where the bench disagrees with the paper "
             "(docs/paper_results.md lists which).\nWritten by `python tools/paper_results.py --write-suites`; do "
             "not edit by hand.",
             {"name": "iepb_paper", "description": "Bang-bang, NP and SMC at 492 and 300 rad (Fig. 6-11), over "
              "300-500 rad (Fig. 12), at screw friction 0.4 (Fig. 13), judged against the paper's figures"}),
    "fixewb": ("The FIXEWB paper's results rebuilt on the bench (fixed-calliper electronic wedge brake, cascaded "
               "PID):\nmodel validation (Fig. 10-12) and torque tracking (Fig. 14-17), every case in lockstep. "
               "Each case's verdicts\nare the paper's simulation figures with their tolerance, so a case FAILS "
               "where the bench disagrees\n(docs/paper_results.md lists which). Written by `python "
               "tools/paper_results.py --write-suites`; do not edit.",
               {"name": "fixewb_paper", "description": "Model validation inputs (Fig. 10-12); step, sine, sawtooth "
                "and square at 400/800/1200 Nm (Fig. 14-17); Table 1's gains; judged against the paper's figures"}),
}


def suite_text(key: str) -> str:
    """The suite file of one paper: its cases, each with the claims' limits as verdict overrides."""
    from hil.toml_out import dumps

    comment, head = SUITE_HEAD[key]
    cases = []
    if key == "iepb":
        base = _base_verdicts("iepb_paper")
        sets = _verdict_sets(iepb_nums(), base, spare=(4, 5, 6, 7, 8))
        for name, over in iepb_cases():
            cases.append({"name": name, "profile": "../bench_profiles/iepb_paper.toml",
                          "set": {**over, **sets.get(name, {})}})
    else:
        nums = fixewb_nums()
        for name, profile in FIXEWB_CASES:
            base = _base_verdicts(profile)
            sets = _verdict_sets([n for n in nums if n.case == name], base, spare=(3,))
            case = {"name": name, "profile": f"../bench_profiles/{profile}.toml"}
            if sets.get(name):
                case["set"] = sets[name]
            cases.append(case)
        # not a claim: the step with a plain PID (b = 1), for the note on the bench's gains
        cases.append({"name": "extra-step_400_b1", "profile": "../bench_profiles/fixewb_step_400.toml",
                      "set": {"ecu.cascade.torque_b": 1.0, "verdicts[2].max": "20 %"}})
    return dumps({"suite": head, "cases": cases}, comment=comment)


def write_suites() -> None:
    for key, path in SUITES.items():
        path.write_text(suite_text(key))
        print(f"wrote {path.relative_to(ROOT)}")


# ---------------------------------------------------------------- the document

MARK = {AGREES: "agrees", DISAGREES: "**disagrees**", TREND: "trend only", NOT_COMPARABLE: "not comparable",
        NOT_RUN: "not run"}


def claims_table(claims: list[Claim]) -> list[str]:
    out = ["| figure | claim | source | paper | agrees within | bench | verdict | fitted / predicted | case | why not |",
           "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for c in claims:
        cells = (c.figure, c.text, c.source, c.paper, c.within, c.bench, MARK[c.agree], c.fitted,
                 f"`{c.case}`" if c.case and not c.case.startswith("(") else c.case, c.why)
        out.append("| " + " | ".join(x.replace("|", "\\|") for x in cells) + " |")
    return out


def counts(claims: list[Claim]) -> str:
    def n(source: str | None, label: str) -> int:
        return sum(c.agree == label and (source is None or (c.source == "rig") == (source == "rig")) for c in claims)

    sim = sum(c.source != "rig" for c in claims)
    rig = len(claims) - sim
    text = (f"against the paper's simulation and statics: {n('sim', AGREES)} of {sim} claims agree, "
            f"{n('sim', TREND)} hold as trends only, {n('sim', DISAGREES)} disagree, "
            f"{n('sim', NOT_COMPARABLE)} not comparable")
    if rig:
        text += (f"; against its rig: {n('rig', AGREES)} of {rig} agree, {n('rig', DISAGREES)} disagree, "
                 f"{n('rig', NOT_COMPARABLE)} not comparable")
    if n(None, NOT_RUN):
        text += f"; {n(None, NOT_RUN)} not run"
    return text


def fitted_count(claims: list[Claim]) -> str:
    fitted = [c for c in claims if c.fitted.startswith("fitted")]
    agree = sum(c.agree == AGREES for c in fitted)
    pred = [c for c in claims if c.fitted == PREDICTED and c.agree in (AGREES, DISAGREES, TREND)]
    head = f"{len(fitted)} claims are calibration fits ({agree} of them agree)" if fitted else "no claim is a fit"
    return (f"{head}; of the {len(pred)} predictions "
            f"judged, {sum(c.agree == AGREES for c in pred)} agree, {sum(c.agree == TREND for c in pred)} hold as "
            f"trends, {sum(c.agree == DISAGREES for c in pred)} disagree")


def _suite_line(s: Summary) -> str:
    d = s.data
    n = len(d["cases"])
    outcomes: dict[str, int] = {}
    for c in d["cases"]:
        outcomes[c["outcome"]] = outcomes.get(c["outcome"], 0) + 1
    return (f"`{d['suite']}`: {n} cases, mode {d['mode']}, {d['wall_s']:.0f} s wall, started {d['started']}; "
            + ", ".join(f"{k} {v}" for k, v in sorted(outcomes.items())))


def _failing_cases(s: Summary) -> list[str]:
    """The suite's failing cases and the verdicts they fail: the table's disagreements, case by case."""
    out = []
    for c in s.cases:
        if c["outcome"] == "PASS":
            continue
        failed = [v for v in c.get("verdicts", []) if not v.get("passed", True)]
        why = "; ".join(f"{v.get('metric')} = {_g(v.get('value'), 'never')} {v.get('unit', '')} (limits {_g(v.get('min'))} .. "
                        f"{_g(v.get('max'))})" for v in failed) or (c.get("error") or "")
        out.append(f"- `{c['name']}` {c['outcome']}: {why}")
    return out


INTRO = ("Each claim is the paper's figure with a stated tolerance: 10 % of the paper's value, at least one unit "
         "of its last stated digit (±1 rad for '5 rad', ±0.1 rad for '13.6 rad' or for 'no error'), a range "
         "where the paper gives one, the last digit alone for the statics the paper computes. **agrees**: the "
         "bench is within it; **disagrees**: outside it, whatever the sign; **trend only**: a claim that is a "
         "trend and holds as one; **not comparable**: the paper gives no number. *fitted* names the parameters "
         "tuned to that figure (docs/parameters.md, docs/fixewb.md): agreement there shows the calibration "
         "held, not that the model predicts; *predicted* claims test the model. *source*: the paper's "
         "simulation (sim), its rig, or its statics. The suites judge every simulation claim of a case with the "
         "same limits as verdicts (`python tools/paper_results.py --write-suites` writes them), so a case FAILS "
         "exactly where a row says 'disagrees'; the rig's figures and the trends are judged here only.")


def write_doc(summaries: dict[str, Summary], figures: dict[str, list[Path]]) -> tuple[str, dict[str, str]]:
    now = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    out = ["# The papers' results on the bench", "",
           "Generated by `python tools/paper_results.py` (runs `hil suite` on suites/iepb_paper.toml and "
           "suites/fixewb_paper.toml in lockstep, then `hil report`); do not edit by hand.", "",
           f"Written {now} on {platform.node()} ({platform.machine()}, Python {platform.python_version()}).", ""]
    for s in summaries.values():
        out.append(f"- {_suite_line(s)}")
    out += ["", INTRO, ""]
    builders: dict[str, Callable[[Summary], tuple[list[Claim], list[str]]]] = {
        "iepb": iepb_claims, "fixewb": fixewb_claims}
    titles = {"iepb": "## IEPB: sliding-mode control of the parking brake (Fig. 6-13)",
              "fixewb": "## FIXEWB: the wedge brake with cascaded PID (Fig. 10-17, Table 1)"}
    tally: dict[str, str] = {}
    for key, s in summaries.items():
        claims, lines = builders[key](s)
        tally[key] = counts(claims)
        out += [titles[key], "", *claims_table(claims), ""]
        out += [f"{label}: {text}." for text, label in NOTES.items()]
        NOTES.clear()
        out += ["", f"{tally[key][0].upper()}{tally[key][1:]}. {fitted_count(claims)}.", ""]
        failing = _failing_cases(s)
        out += ["The suite's failing cases (expected: each is a disagreement above):", "", *failing, ""] if failing \
            else ["Every case of the suite passes.", ""]
        out += lines
        for fig in figures.get(key, []):
            out.append(f"![{fig.stem}]({fig.relative_to(DOC.parent).as_posix()})")
        if figures.get(key):
            out.append("")
    return "\n".join(out).rstrip() + "\n", tally


README = ROOT / "README.md"
README_MARK = ("<!-- paper_results counts -->", "<!-- /paper_results counts -->")


def update_readme(tally: dict[str, str]) -> None:
    """The README's counts are the doc's: written between its markers."""
    text = README.read_text()
    a, b = README_MARK
    if a not in text or b not in text:
        return
    body = "\n".join(f"- {k.upper()}: {v}." for k, v in tally.items())
    head, rest = text.split(a, 1)
    README.write_text(head + a + "\n" + body + "\n" + b + rest.split(b, 1)[1])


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
    ap.add_argument("--write-suites", action="store_true", help="write the suite files from the claims and stop")
    args = ap.parse_args(argv)
    if args.write_suites:
        write_suites()
        return 0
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
    text, tally = write_doc(summaries, figures)
    DOC.write_text(text)
    if set(tally) == set(SUITES):
        update_readme(tally)
    print(f"wrote {DOC.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
