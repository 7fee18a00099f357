"""`python -m ecu_sim.replay_check LOG.mcap [--profile P.toml] [--tolerance PCT]`: re-run the
virtual ECU on a run log's inputs and print one JSON line: where its commands diverge
from the logged ones.

Why this route (and not a child ECU on a bus): bus-free and deterministic. A replay
onto a bus into `python -m ecu_sim` would make the re-run depend on the scheduling of
this machine (which sensor frames the ECU's loop finds together in its mailbox), so
the same ECU on the same log would diverge from run to run. Here the logged input
frames (PLANT_Sensors, PLANT_Force, the bench's requests) go through `EcuProcess.handle`
(the very decoding, E2E checks and `EcuCore` the process runs) in log order, with the
frame's log time as the ECU's clock, and one control step runs wherever the log holds
an ECU_MotorCommand: the logged ECU computed that command from the inputs it had by
then, so the re-run consumes exactly the inputs the bench logged before it (the
mailbox batching of the real-time ECU is reproduced, not guessed). One interleaving
the log cannot show: an input frame (say the bench's request) the bench logged just
before a command may have reached the ECU just after it computed that command, and
after a stall of the ECU's sending, several commands reach the bench in one burst,
each logged after inputs it was not computed from. Where
the command consuming all inputs since the previous one does not match, the re-run
tries the ECU having seen up to 16 fewer of them (they then go into the next command)
and keeps the first that matches; such commands are counted (`reordered_commands`,
`late_inputs`), so a re-run that needs this often says so. A changed controller
cannot hide behind it: it only shifts inputs by one command, never drops them. The re-run's
command (encoded and decoded through the DBC, so both go through the same
quantisation) is compared with the logged one.

`hil` may not import `ecu_sim` (DESIGN); the bench runs this as a program by module
name (`hil.log.replay.replay_against_ecu`), as it starts the ECU.

The JSON line: commands (compared), first_divergence_s (first command whose duty
differs by more than the tolerance, seconds from the log's first frame; null if none),
first_difference_s (first one differing at all beyond a DBC step), max_duty_diff_pct,
rms_duty_diff_pct, enable_mismatches, tolerance_pct, diverged, problems (what of the
log could not be read). Exit 0 within the tolerance, 1 beyond it, 2 bad input.

Without --profile, the ECU is built from the log's own profile attachment with the run's
`--set` overrides (the `overrides` key of the log's `hil` metadata) applied, as the run had it.
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import sys
import tempfile
from pathlib import Path
from typing import Any

_INPUT_ROLES = ("sensors", "force", "request")
_MAX_LATE = 16  # inputs logged before a command that the ECU may not have seen when it computed it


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


def check(log: Path, *, profile_path: Path | None = None, tolerance: float = 1.0) -> dict[str, Any]:
    from ecu_sim.ecu import EcuProcess
    from hil.can.codec import FrameCodec, load_dbc
    from hil.can.roles import RoleMap
    from hil.errors import LogError
    from hil.log.reader import RunLogReader
    from hil.profile import load_profile

    with RunLogReader(log) as reader, tempfile.TemporaryDirectory(prefix="hil-replay-") as tmp:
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
            overrides = _logged_overrides(reader.metadata.get("hil", {}), log)
        else:
            overrides = []
        profile = load_profile(profile_path, overrides)
        st = profile.station
        roles = st.role_map() if hasattr(st, "role_map") else RoleMap().with_e2e(st.e2e)
        codec = FrameCodec(load_dbc(st.dbc), roles, dbc_path=str(st.dbc))
        ecu = EcuProcess(profile, None, codec)  # type: ignore[arg-type]  # handle() never sends
        cmd = codec["command"]
        step = cmd.dbc_message.get_signal_by_name(cmd.spec.signals["duty"]).scale
        t0: float | None = None
        diffs: list[float] = []
        first_div = first_diff = None
        enable_mismatches = reordered = late_inputs = 0
        pending: list[tuple[Any, float]] = []  # inputs logged since the last logged command

        def feed(items: list[tuple[Any, float]]) -> None:
            for m, t in items:
                ecu.handle(m, t)
                ecu.core.tick(t)

        def rerun(now: float) -> dict[str, float]:
            ecu.core.control(now)
            c = ecu.core.command
            return cmd.decode(cmd.encode({"duty": c.duty * 100.0, "enable": 1 if c.enable else 0}, 0)).values

        def same(a: dict[str, float], b: dict[str, float]) -> bool:
            return abs(float(a["duty"]) - float(b["duty"])) <= step * 1.01 and int(a["enable"]) == int(b["enable"])

        for msg, sender in reader.iter_frames():
            now = msg.timestamp
            if t0 is None:
                t0 = now
            rc = codec.lookup(msg)
            if rc is None:
                continue
            if rc.role in _INPUT_ROLES and sender != "ecu":
                pending.append((msg, now))
            elif rc.role == "command" and sender in ("ecu", None):
                try:
                    logged = rc.decode(msg).values
                except Exception:  # noqa: BLE001, S112  # a corrupt logged command: nothing to compare
                    continue
                snapshot = copy.deepcopy(ecu.core) if pending else None
                feed(pending)
                mine, used = rerun(now), len(pending)
                if snapshot is not None and not same(mine, logged):
                    # an input logged just before this command may have reached the ECU just after it
                    # computed it, or the command was held up on its way to the bench (a burst of
                    # commands after a stall): try the ECU having seen fewer of the inputs so far
                    full = ecu.core
                    # every logged command (outside FAULT) is one control step on >= 1 new sensor
                    # frame: try the shortest such prefix first (one sensor frame per command of a burst)
                    ends = [i + 1 for i, (m, _) in enumerate(pending) if codec.lookup(m).role == "sensors"]
                    for k in [k for k in ends if k < len(pending) and len(pending) - k <= _MAX_LATE]:
                        ecu.core = copy.deepcopy(snapshot)
                        feed(pending[:k])
                        trial = rerun(now)
                        if same(trial, logged):
                            mine, used = trial, k
                            late_inputs += len(pending) - k
                            reordered += 1
                            break
                    else:
                        ecu.core = full
                pending = pending[used:]
                d = float(mine["duty"]) - float(logged["duty"])
                diffs.append(d)
                if int(mine["enable"]) != int(logged["enable"]):
                    enable_mismatches += 1
                if first_diff is None and abs(d) > step * 1.01:
                    first_diff = now - t0
                if first_div is None and abs(d) > tolerance:
                    first_div = now - t0
        problems = list(reader.problems)
    max_d = max((abs(d) for d in diffs), default=0.0)
    rms = math.sqrt(sum(d * d for d in diffs) / len(diffs)) if diffs else 0.0
    return {"commands": len(diffs), "first_divergence_s": first_div, "first_difference_s": first_diff,
            "max_duty_diff_pct": max_d, "rms_duty_diff_pct": rms, "enable_mismatches": enable_mismatches,
            "tolerance_pct": tolerance, "reordered_commands": reordered, "late_inputs": late_inputs, "diverged": max_d > tolerance, "profile": str(profile.path.name),
            "problems": problems}


def main(argv: list[str] | None = None) -> int:
    from hil.errors import HilError

    parser = argparse.ArgumentParser(prog="python -m ecu_sim.replay_check", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("log", type=Path, help="an MCAP run log")
    parser.add_argument("--profile", type=Path, help="re-run with this profile (default: the log's own)")
    parser.add_argument("--tolerance", type=float, default=1.0, metavar="PCT",
                        help="duty difference (percent points) beyond which the commands diverge (default 1)")
    args = parser.parse_args(argv)
    try:
        result = check(args.log, profile_path=args.profile, tolerance=args.tolerance)
    except HilError as exc:
        print(f"replay_check: error: {exc}", file=sys.stderr)
        return exc.exit_code
    print(json.dumps(result))
    return 1 if result["diverged"] else 0


if __name__ == "__main__":
    sys.exit(main())
