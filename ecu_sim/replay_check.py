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
name (`hil.log.replay.replay_against_ecu`), as it starts the ECU. This module is that program's
entry, not a part of ecu_sim's library: it opens the log and rebuilds the profile with the bench's
`hil.bench.logged_run` and hands the re-run (`ecu_sim.rerun`) the ECU built from the profile's
`ecu` and `run` sections only.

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
import json
import sys
from pathlib import Path
from typing import Any

from ecu_sim.ecu import EcuProcess
from ecu_sim.rerun import compare, read_inputs
from hil.bench.logged_run import open_logged_run
from hil.errors import HilError


def check(log: Path, *, profile_path: Path | None = None, tolerance: float = 1.0,
          overrides: list[str] | tuple[str, ...] = ()) -> dict[str, Any]:
    """The JSON line's figures for `log` (see the module doc)."""
    with open_logged_run(log, profile_path=profile_path, overrides=overrides) as run:
        # the ECU gets its sections only; handle() never sends (no bus)
        ecu = EcuProcess(run.profile.ecu, run.profile.run, None, run.codec)  # type: ignore[arg-type]
        found = read_inputs(run.codec, run.frames())
        problems, applied, name = run.problems, run.applied, run.profile.path.name
    result = compare(ecu, run.codec, found, run.mode, tolerance)
    return {**result, "profile": str(name), "overrides": applied, "problems": problems}


def main(argv: list[str] | None = None) -> int:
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
