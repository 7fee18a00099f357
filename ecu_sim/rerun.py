"""The virtual ECU re-run on a run log's inputs, compared with the logged commands.

How the re-run finds which inputs each logged command answered (the mailbox search), and why
it runs bus-free, is told in `ecu_sim.replay_check`, the program that runs it (its --help).
This is the ECU's part: it gets the ECU (built from the profile's `ecu` and `run` sections by
its entry), the codec and the log's frames, never the profile or its loader.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

from ecu_sim.ecu import EcuProcess
from hil.can.codec import FrameCodec

_ECU_ROLES = ("command", "status", "internals")
_BENCH_ROLES = ("request",)
_MAX_ENDS = 8  # earlier sensor frames a command may have answered instead of the newest
_BACKTRACK = 8  # commands the search may reach back when no mailbox fits a command
_BUDGET = 2000  # trial iterations per reach back (a search that does not fit in it gives up)
_MAILBOX = 64  # frames the ECU takes in one loop iteration at most (ecu_sim.ecu.EcuProcess.run)
_REQUEST_LATE = 0.020  # s: how much later than the bench logged it a request may have reached the ECU


@dataclass(frozen=True)
class _Input:
    seq: int  # position in the log
    t: float  # log time, s
    msg: Any
    role: str


@dataclass(frozen=True)
class _Logged:
    t: float
    duty: float
    enable: int
    n_plant: int  # the plant's and the bench's inputs logged before this command
    n_bench: int


@dataclass
class _State:
    """The re-run between two commands: the ECU, what of each input stream it has answered, its clock."""

    core: Any
    plant: int = 0
    bench: int = 0
    clock: float = -math.inf
    #: when the re-run handled the latest accepted request (before any push for a late arrival)
    request_handled: float | None = None


_Out = tuple[float, int, bool]  # duty %, enable, whether the ECU would have sent a command at all
_Box = tuple[int, int, bool]  # plant inputs, bench inputs answered; the latest request reached the ECU late


class _Rerun:
    """Aligns the logged commands with ECU iterations on the logged inputs (see the module doc)."""

    def __init__(self, ecu: Any, codec: Any, plant: list[_Input], bench: list[_Input], commands: list[_Logged],
                 strict: bool, longest_first: bool = False):
        self.ecu, self.plant, self.bench, self.commands, self.strict = ecu, plant, bench, commands, strict
        #: which shorter mailboxes to try first: the one sensor frame after the last answered (a burst of
        #: late commands, a relayed backlog) or all but the newest (a command crossing the next frame)
        self.longest_first = longest_first
        self.start_core = copy.deepcopy(ecu.core)
        self.cmd = codec["command"]
        self.step = self.cmd.dbc_message.get_signal_by_name(self.cmd.spec.signals["duty"]).scale
        self.trials = 0
        self.used: list[tuple[int, int]] = []

    # -- one ECU iteration
    def _iterate(self, s: _State, j: int, box: _Box) -> tuple[_State, _Out]:
        """The ECU's loop iteration that sent command j, having received the plant's inputs up to
        box[0] and the bench's up to box[1]: a new state (s is left as it was) and its command."""
        plant_to, bench_to, late = box
        self.trials += 1
        items = sorted(self.plant[s.plant:plant_to] + self.bench[s.bench:bench_to], key=lambda x: x.seq)
        now = max(s.clock, items[-1].t if items else self.commands[j].t)
        ecu = self.ecu
        ecu.core = core = copy.deepcopy(s.core)
        rx = core.rx["request"]
        before = rx.last_ok_time
        for x in items:
            ecu.handle(x.msg, now)
        handled = now if rx.last_ok_time != before else s.request_handled
        if late and handled is not None and rx.last_ok_time is not None:
            # the bench logs its request when it sends it; the bus may relay it up to _REQUEST_LATE later
            rx.last_ok_time = min(handled + _REQUEST_LATE, max(rx.last_ok_time, now - rx.timeout))
        valid = True
        if core.control(now) is None:  # no new sensor frame: a command on the ECU's own clock, sent
            core.tick(now)  # after its timeout check; only in FAULT (the safe command every period)
            c = core.command
            valid = self.strict or core.state == "FAULT"
        else:
            c = core.command
            core.tick(now)
        rc = self.cmd
        v = rc.decode(rc.encode({"duty": c.duty * 100.0, "enable": 1 if c.enable else 0}, 0)).values
        return _State(core, plant_to, bench_to, now, handled), (float(v["duty"]), int(v["enable"]), valid)

    def _matches(self, out: _Out, j: int) -> bool:
        c = self.commands[j]
        return out[2] and abs(out[0] - c.duty) <= self.step * 1.01 and out[1] == c.enable

    def _full(self, s: _State, j: int) -> _Box:
        """Every input logged before command j (as many as the ECU takes in one iteration)."""
        c = self.commands[j]
        b = max(c.n_bench, s.bench)
        return min(max(c.n_plant, s.plant), s.plant + _MAILBOX - (b - s.bench)), b, False

    def _mailboxes(self, s: _State, j: int) -> list[_Box]:
        """What command j may have answered, the full mailbox first (see the module doc)."""
        full_p, n_b, _ = self._full(s, j)
        benches = list(dict.fromkeys([n_b, max(s.bench, n_b - 1), s.bench]))
        rows = []
        for b in benches:
            top = min(full_p, s.plant + _MAILBOX - (b - s.bench))
            ends = [i + 1 for i in range(s.plant, top - 1) if self.plant[i].role == "sensors"]
            ends = ends[::-1] if self.longest_first else ends
            rows.append([(p, b) for p in dict.fromkeys([top, *ends[:_MAX_ENDS], s.plant])])
        boxes = [(p, b, False) for k in range(max(map(len, rows))) for row in rows if k < len(row) for p, b in [row[k]]]
        timeout = s.core.rx["request"].timeout
        if s.request_handled is not None and self.commands[j].t - s.request_handled > timeout:
            boxes += [(p, b, True) for p, b, _ in boxes]  # the request stream may time out here: or later
        return boxes

    # -- the alignment
    def _fit(self, s: _State, j: int) -> tuple[_State, _Out] | None:
        for box in self._mailboxes(s, j):
            nxt, out = self._iterate(s, j, box)
            if self._matches(out, j):
                return nxt, out
        return None

    def _search(self, s: _State, j: int, last: int, budget: int) -> list[tuple[_State, _Out]] | None:
        """Mailboxes for commands j..last under which each matches (depth first), within `budget` trials."""
        for box in self._mailboxes(s, j):
            if self.trials >= budget:
                return None
            nxt, out = self._iterate(s, j, box)
            if not self._matches(out, j):
                continue
            if j == last:
                return [(nxt, out)]
            rest = self._search(nxt, j + 1, last, budget)
            if rest is not None:
                return [(nxt, out), *rest]
        return None

    def run(self) -> tuple[list[_Out], int, int]:
        """The re-run's command for each logged one; the commands placed by the search, and the inputs
        they answered later than the full mailbox would."""
        n = len(self.commands)
        states: list[_State] = [_State(copy.deepcopy(self.start_core))]  # states[j]: before command j
        outs: list[_Out] = []
        used: list[tuple[int, int]] = [(0, 0)] * n
        floor = 0  # the search never reaches back before this (a command that fitted no mailbox)
        for j in range(n):
            s = states[j]
            if self.strict:
                c = self.commands[j]
                nxt, out = self._iterate(s, j, (max(c.n_plant, s.plant), max(c.n_bench, s.bench), False))
            else:
                fit = self._fit(s, j)
                if fit is None and floor <= j - 1:  # in step until now: reach back (once diverged, not)
                    self.trials = 0
                    for back in range(1, _BACKTRACK + 1):
                        k = j - back
                        if k < floor:
                            break
                        path = self._search(states[k], k, j, _BUDGET)
                        if path is not None:
                            for i, (st, o) in enumerate(path[:-1]):
                                states[k + i + 1] = st
                                outs[k + i] = o
                            fit = path[-1]
                            break
                if fit is None:  # no mailbox reproduces it: the ECU differs here; compare the full mailbox
                    fit = self._iterate(s, j, self._full(s, j))
                    floor = j + 1
                nxt, out = fit
            states.append(nxt)
            outs.append(out)
            for i in range(max(0, j - _BACKTRACK), j + 1):  # what each command answered, as last placed
                used[i] = (states[i + 1].plant, states[i + 1].bench)
            if len(states) > _BACKTRACK + 2:  # only the states the search can reach back to are kept
                states[j - _BACKTRACK - 1] = None  # type: ignore[call-overload]
        self.used = used
        reordered = 0
        late: set[tuple[str, int]] = set()  # inputs some command logged after them had not answered
        reach_p = reach_b = 0
        caught_up = False  # the ECU's first iterations work off what queued before its loop began: not counted
        for (p, b), c in zip(used, self.commands, strict=True):
            caught_up = caught_up or (p >= c.n_plant and b >= c.n_bench)
            if not caught_up:
                reach_p, reach_b = max(reach_p, c.n_plant), max(reach_b, c.n_bench)
                continue
            if p < c.n_plant or b < c.n_bench:
                reordered += 1
            late.update(("p", i) for i in range(max(p, reach_p), c.n_plant))
            late.update(("b", i) for i in range(max(b, reach_b), c.n_bench))
            reach_p, reach_b = max(reach_p, c.n_plant), max(reach_b, c.n_bench)
        return outs, reordered, len(late)


@dataclass
class Inputs:
    """A log's frames as the re-run takes them: the ECU's inputs (the plant's frames and every other
    frame on the bus; the bench's), the logged commands, the time of the log's first frame."""

    plant: list[_Input]
    bench: list[_Input]
    commands: list[_Logged]
    t0: float | None


def read_inputs(codec: FrameCodec, frames: Iterable[tuple[Any, str | None]]) -> Inputs:
    """Sort (frame, sender) in log order into the ECU's inputs and its logged commands."""
    found = Inputs([], [], [], None)
    plant, bench = found.plant, found.bench
    for seq, (msg, sender) in enumerate(frames):
        if found.t0 is None:
            found.t0 = msg.timestamp
        rc = codec.lookup(msg)
        role = rc.role if rc is not None else "other"
        if role in _ECU_ROLES or sender == "ecu":  # the ECU does not receive its own frames
            if role != "command":
                continue
        elif role in _BENCH_ROLES or sender == "bench":
            bench.append(_Input(seq, msg.timestamp, msg, role))
            continue
        else:  # the plant's frames and any other frame on the bus: all in the ECU's mailbox
            plant.append(_Input(seq, msg.timestamp, msg, role))
            continue
        if sender in ("ecu", None):
            try:
                v = rc.decode(msg).values
            except Exception:  # noqa: BLE001, S112  # a corrupt logged command: nothing to compare
                continue
            found.commands.append(_Logged(msg.timestamp, float(v["duty"]), int(v["enable"]), len(plant),
                                          len(bench)))
    return found


def rerun(ecu: EcuProcess, codec: FrameCodec, found: Inputs, mode: str) -> tuple[list[_Out], int, int, float]:
    """The re-run's command for each logged one, the commands the search placed, the inputs answered
    later than logged, and the DBC step of the duty."""
    plant, bench, commands = found.plant, found.bench, found.commands
    first = _Rerun(ecu, codec, plant, bench, commands, strict=mode == "lockstep")
    outs, reordered, late = first.run()
    if mode != "lockstep" and any(not first._matches(o, j) for j, o in enumerate(outs)):
        # the search takes the first assignment that fits a stretch of commands; a saturated output
        # fits several, and the one taken can leave a controller's hidden state (an integrator, a
        # speed estimate) off in a way that shows only later: search once more in the other order
        # and keep the assignment that reproduces more commands
        other = _Rerun(ecu, codec, plant, bench, commands, strict=False, longest_first=True)
        other.start_core = first.start_core
        outs2, reordered2, late2 = other.run()
        if sum(map(other._matches, outs2, range(len(outs2)))) > sum(map(first._matches, outs, range(len(outs)))):
            outs, reordered, late = outs2, reordered2, late2
    return outs, reordered, late, first.step


def compare(ecu: EcuProcess, codec: FrameCodec, found: Inputs, mode: str, tolerance: float) -> dict[str, Any]:
    """Re-run and compare: the figures of the JSON line (see ecu_sim.replay_check) but profile,
    overrides and problems."""
    outs, reordered, late, step = rerun(ecu, codec, found, mode)
    diffs: list[float] = []
    first_div = first_diff = None
    enable_mismatches = 0
    for c, (duty, enable, _) in zip(found.commands, outs, strict=True):
        d = duty - c.duty
        diffs.append(d)
        at = c.t - (found.t0 or 0.0)
        if enable != c.enable:
            enable_mismatches += 1
        if first_diff is None and (abs(d) > step * 1.01 or enable != c.enable):
            first_diff = at
        if first_div is None and (abs(d) > tolerance or enable != c.enable):
            first_div = at
    max_d = max((abs(d) for d in diffs), default=0.0)
    rms = math.sqrt(sum(d * d for d in diffs) / len(diffs)) if diffs else 0.0
    return {"commands": len(diffs), "first_divergence_s": first_div, "first_difference_s": first_diff,
            "max_duty_diff_pct": max_d, "rms_duty_diff_pct": rms, "enable_mismatches": enable_mismatches,
            "tolerance_pct": tolerance, "mode": mode, "reordered_commands": reordered, "late_inputs": late,
            "diverged": first_div is not None}


__all__ = ["Inputs", "compare", "read_inputs", "rerun"]
