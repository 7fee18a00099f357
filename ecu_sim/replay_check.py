"""`python -m ecu_sim.replay_check LOG.mcap [--profile P.toml] [--set KEY=VALUE ...] [--tolerance PCT]`:
re-run the virtual ECU on a run log's inputs and print one JSON line: where its commands
diverge from the logged ones.

Why this route (and not a child ECU on a bus): bus-free and deterministic. A replay onto
a bus into `python -m ecu_sim` would make the re-run depend on the scheduling of this
machine (which sensor frames the ECU's loop finds together in its mailbox), so the same
ECU on the same log would diverge from run to run. Here the logged input frames
(PLANT_Sensors, PLANT_ClampForce, the bench's requests) go through `EcuProcess.handle`
(the very decoding, E2E checks and `EcuCore` the process runs), and one loop iteration of
the ECU runs wherever the log holds an ECU_MotorCommand, as the process does it: its
mailbox handled at one time, one control step on the newest sensor frame, the timeout
check. The re-run's command (encoded and decoded through the DBC, so both go through the
same quantisation) is compared with the logged one.

Which inputs each logged command answered (the mailbox):

- A lockstep log (metadata `mode` = lockstep) is exact: every command answers the inputs
  logged before it, at the tick's time. Nothing is searched; any difference is the ECU's.
- A real-time log shows the order in which the bus relayed the frames, not what the ECU
  had received when it computed each command. What the log does fix: the ECU can only have
  answered inputs logged before its command (the bus stamps and relays an input before the
  ECU can see it); it reads the plant's frames and the bench's frames each in the order
  they were logged, at most 64 frames per loop iteration; outside FAULT it sends a command
  only on a new sensor frame. Within that, on a loaded machine: the ECU's commands may
  reach the bus late, one crossing the next sensor frame or several in a burst (each
  answered one sensor frame, all are logged after them); the bus itself may stall and then
  relay a backlog of sensor frames ahead of the ECU frames it queued meanwhile (stamped
  after the backlog, computed before it); the bench stamps its requests when it sends
  them, so a request logged before a command may have reached the ECU after it, and up to
  20 ms later than logged (which moves the ECU's request timeout by as much). So each
  command is first given every input logged before it (the ECU's mailbox, as the process
  takes it), and where that does not reproduce the logged command the re-run searches the
  other mailboxes the log allows: fewer of the plant's frames (up to an earlier sensor
  frame, nearest first, or none: a command on the ECU's own clock, valid only in FAULT),
  the bench's latest request not yet seen, the latest request arrived late; and where no
  choice for this command fits, other choices for the up to 8 commands before it (a mailbox
  that fitted one command can make a later one impossible: a stall the ECU detected shows
  only in its next command). The first assignment under which every command of that
  stretch matches is taken. A saturated output fits several assignments, and the one taken
  can leave a controller's hidden state (an integrator, a speed estimate) off in a way that
  shows only seconds later (seen with the cascade PID on fixewb_step_400): where the
  re-run then does not reproduce every command, it is made once more trying the shorter
  mailboxes the other way round (all but the newest sensor frame first, rather than the one
  after the last answered), and the assignment that reproduces more commands is kept (on 4
  real-time FIXEWB logs: 2 diverged with one order, 1 still does with both: a known limit,
  beyond the search's reach back). Such commands are counted (`reordered_commands`, and
  `late_inputs`: inputs answered by a later command than the log order says; the ECU's
  first iterations, working off what queued before its loop began, are not counted). Where
  nothing fits, the command is compared with its full mailbox and counts as a difference;
  the search never reaches back past such a command.
- The ECU's clock for an iteration: the log time of the newest input it answered (it
  handles its mailbox as soon as it wakes on it), or, for a command that answered no new
  input, the command's log time; never earlier than the iteration before. Stream timeouts
  are judged on that clock, as the ECU judges them on its own.

A changed controller does not hide behind the search: the search only moves inputs to later
commands within what the log allows, never drops or invents them, every command outside
FAULT must answer a sensor frame, and a lockstep log is not searched at all: a changed
gain there shows as it is. What the search does give up on a real-time log: a change that
shows in only a handful of commands, each of which the log's open timing can explain (seen:
`ecu.cascade.position_kp` 60 -> 70 on a FIXEWB run whose ECU faulted 0.35 s into braking),
is not reported; judge such a change on a lockstep log. (Measured on 8 real-time logs of
iepb_smc_492 from a loaded 2-core machine: the same ECU gives no difference on any;
`--set ecu.smc.h1_clamp=5` diverges on the 7 runs that reached the target, as it does on a
lockstep log.)

`hil` may not import `ecu_sim` (DESIGN); the bench runs this as a program by module
name (`hil.log.replay.replay_against_ecu`), as it starts the ECU.

The JSON line: commands (compared), first_divergence_s (first command whose duty differs
by more than the tolerance, or whose enable differs, seconds from the log's first frame;
null if none), first_difference_s (first one differing at all beyond a DBC step),
max_duty_diff_pct, rms_duty_diff_pct, enable_mismatches, tolerance_pct, mode (lockstep or
realtime), reordered_commands, late_inputs, diverged, profile, overrides (applied),
problems (what of the log could not be read). Exit 0 within the tolerance, 1 beyond it,
2 bad input.

Without --profile, the ECU is built from the log's own profile attachment with the run's
`--set` overrides (the `overrides` key of the log's `hil` metadata) applied, as the run
had it; `--set` adds overrides after those (e.g. `--set ecu.smc.h1_clamp=5` to see how a
changed gain would have commanded on the same inputs).
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

_ECU_ROLES = ("command", "status", "internals")
_BENCH_ROLES = ("request",)
_MAX_ENDS = 8  # earlier sensor frames a command may have answered instead of the newest
_BACKTRACK = 8  # commands the search may reach back when no mailbox fits a command
_BUDGET = 2000  # trial iterations per reach back (a search that does not fit in it gives up)
_MAILBOX = 64  # frames the ECU takes in one loop iteration at most (ecu_sim.ecu.EcuProcess.run)
_REQUEST_LATE = 0.020  # s: how much later than the bench logged it a request may have reached the ECU


def _logged_overrides(meta: dict[str, str], log: Path) -> list[str]:
    """The `overrides` key of the log's `hil` metadata (a JSON list of "KEY=VALUE"); [] where absent."""
    from hil.errors import LogError

    text = meta.get("overrides")
    if not text:
        return []
    try:
        items = json.loads(text)
    except json.JSONDecodeError as exc:
        raise LogError(f"metadata 'hil' key 'overrides' is not JSON: {exc}", file=str(log),
                       expected='a JSON list of "KEY=VALUE" strings') from None
    if not isinstance(items, list) or not all(isinstance(x, str) for x in items):
        raise LogError(f"metadata 'hil' key 'overrides' is {text!r}", file=str(log),
                       expected='a JSON list of "KEY=VALUE" strings')
    return items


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


def check(log: Path, *, profile_path: Path | None = None, tolerance: float = 1.0,
          overrides: list[str] | tuple[str, ...] = ()) -> dict[str, Any]:
    from ecu_sim.ecu import EcuProcess
    from hil.can.codec import FrameCodec, load_dbc
    from hil.can.roles import RoleMap
    from hil.errors import InputError, LogError
    from hil.log.reader import RunLogReader
    from hil.profile import load_profile

    with RunLogReader(log) as reader, tempfile.TemporaryDirectory(prefix="hil-replay-") as tmp:
        meta = reader.metadata.get("hil", {})
        if profile_path is None:
            tomls = [(n, d) for n, m, d in reader.attachments if m == "application/toml"]
            if not tomls:
                raise LogError("the log holds no profile attachment (application/toml)", file=str(log),
                               expected="a log written by hil run, or --profile")
            name, data = tomls[0]
            profile_path = Path(tmp) / Path(name).name
            profile_path.write_bytes(data)
            # the profile names its DBC relative to itself: put the log's DBC beside it
            for n, m, d in reader.attachments:
                if m == "text/x-dbc":
                    (Path(tmp) / Path(n).name).write_bytes(d)
            # the run's `--set` overrides are in the log's metadata: the profile as the run had it
            applied = [*_logged_overrides(meta, log), *overrides]
        else:
            applied = list(overrides)
        try:
            profile = load_profile(profile_path, applied)
            st = profile.station
            roles = st.role_map() if hasattr(st, "role_map") else RoleMap().with_e2e(st.e2e)
            codec = FrameCodec(load_dbc(st.dbc), roles, dbc_path=str(st.dbc))
            ecu = EcuProcess(profile.ecu, profile.run, None, codec)  # type: ignore[arg-type]  # handle() never sends
        except InputError as exc:  # name the log's attachment, not the temporary copy of it
            raise type(exc)(str(exc).replace(f"{tmp}/", f"{log.name}: attachment ")) from None

        plant: list[_Input] = []
        bench: list[_Input] = []
        commands: list[_Logged] = []
        t0: float | None = None
        for seq, (msg, sender) in enumerate(reader.iter_frames()):
            if t0 is None:
                t0 = msg.timestamp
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
                commands.append(_Logged(msg.timestamp, float(v["duty"]), int(v["enable"]), len(plant), len(bench)))
        problems = list(reader.problems)
        mode = meta.get("mode", "realtime")
    rerun = _Rerun(ecu, codec, plant, bench, commands, strict=mode == "lockstep")
    outs, reordered, late = rerun.run()
    if mode != "lockstep" and any(not rerun._matches(o, j) for j, o in enumerate(outs)):
        # the search takes the first assignment that fits a stretch of commands; a saturated output
        # fits several, and the one taken can leave a controller's hidden state (an integrator, a
        # speed estimate) off in a way that shows only later: search once more in the other order
        # and keep the assignment that reproduces more commands
        other = _Rerun(ecu, codec, plant, bench, commands, strict=False, longest_first=True)
        other.start_core = rerun.start_core
        outs2, reordered2, late2 = other.run()
        if sum(map(other._matches, outs2, range(len(outs2)))) > sum(map(rerun._matches, outs, range(len(outs)))):
            outs, reordered, late = outs2, reordered2, late2
    step = rerun.step
    diffs: list[float] = []
    first_div = first_diff = None
    enable_mismatches = 0
    for c, (duty, enable, _) in zip(commands, outs, strict=True):
        d = duty - c.duty
        diffs.append(d)
        at = c.t - (t0 or 0.0)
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
            "diverged": first_div is not None, "profile": str(profile.path.name), "overrides": applied,
            "problems": problems}


def main(argv: list[str] | None = None) -> int:
    from hil.errors import HilError

    parser = argparse.ArgumentParser(prog="python -m ecu_sim.replay_check", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("log", type=Path, help="an MCAP run log")
    parser.add_argument("--profile", type=Path, help="re-run with this profile (default: the log's own)")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="override a profile key for the re-run (after the run's own; repeatable)")
    parser.add_argument("--tolerance", type=float, default=1.0, metavar="PCT",
                        help="duty difference (percent points) beyond which the commands diverge (default 1)")
    args = parser.parse_args(argv)
    try:
        result = check(args.log, profile_path=args.profile, tolerance=args.tolerance, overrides=args.overrides)
    except HilError as exc:
        print(f"replay_check: error: {exc}", file=sys.stderr)
        return exc.exit_code
    print(json.dumps(result))
    return 1 if result["diverged"] else 0


if __name__ == "__main__":
    sys.exit(main())
