"""What a lockstep log must keep byte for byte across refactors: every bus, truth and
internals payload in log order, and the verdict without its wall-clock figures.

`python -m tests.lockstep_golden` runs every shipped profile that runs in lockstep on the processes
engine (the parties as processes on the embedded bus: the reference the default turns engine is held
to) and writes their digests to tests/golden/lockstep.json; `tests/test_lockstep_golden.py`
runs them again and compares. Regenerate only for a change meant to alter behaviour,
and say so in its commit.
"""

from __future__ import annotations

import hashlib
import json
import sys
import tempfile
from pathlib import Path

from mcap.reader import make_reader

from hil.log.reader import RunLogReader
from tests.hilrun import hil

ROOT = Path(__file__).resolve().parent.parent
PROFILES = ROOT / "bench_profiles"
GOLDEN = ROOT / "tests" / "golden" / "lockstep.json"
#: the verdict's keys that hold wall time, not behaviour
WALL_KEYS = ("run",)


def digest(path: Path) -> dict[str, object]:
    """sha256 of the log's non-bench payloads in log order, and of the verdict less wall time."""
    h = hashlib.sha256()
    count = 0
    with path.open("rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages(log_time_order=True):
            if channel.topic.startswith("/bench/"):
                continue
            h.update(channel.topic.encode() + b"\0" + len(message.data).to_bytes(4, "little") + message.data)
            count += 1
    with RunLogReader(path) as r:
        verdict = [v for _t, v in r.iter_json("/bench/verdict")][-1]
    for k in WALL_KEYS:
        verdict.pop(k, None)
    v = json.dumps(verdict, sort_keys=True).encode()
    return {"messages": count, "payloads": h.hexdigest(), "verdict": hashlib.sha256(v).hexdigest(),
            "outcome": verdict["outcome"]}


def run_profile(profile: Path, out: Path, *flags: str) -> tuple[int, str, dict[str, object] | None]:
    """(exit code, output tail, digest or None) of a lockstep run of one shipped profile (flags: more `hil run`
    flags, e.g. the engine)."""
    log = out / f"{profile.stem}.mcap"
    res = hil("run", str(profile), "--lockstep", "--log", str(log), *flags, cwd=ROOT, timeout=300,
              retry_lost_real_time=False)
    if res.returncode == 2:  # a real-time-only profile: lockstep refuses it
        return res.returncode, (res.stdout + res.stderr)[-400:], None
    return res.returncode, (res.stdout + res.stderr)[-400:], digest(log)


def main() -> int:
    table: dict[str, object] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for profile in sorted(PROFILES.glob("*.toml")):
            rc, tail, d = run_profile(profile, Path(tmp), "--engine", "processes")
            table[profile.stem] = None if d is None else {"exit_code": rc, **d}
            print(profile.stem, rc, d if d else tail.strip().splitlines()[-1:], flush=True)
    GOLDEN.write_text(json.dumps(table, indent=1, sort_keys=True) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
