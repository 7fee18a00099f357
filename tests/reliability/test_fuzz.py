"""Fuzzing what the bench reads from outside: profiles, frames, logs (issue 6, item 4).

- the profile loader: random TOML documents (over the profile's own vocabulary), random
  mutations of every shipped profile, random `--set` overrides -> a Profile or a
  ProfileError, never anything else;
- the frame decoders: random IDs, DLCs, flags and bytes -> a DecodedFrame (finite values,
  a counter in range) or a clean rejection (None from FrameCodec.decode, BadFrame from
  RoleCodec.decode);
- the MCAP reader and `recover_log`: truncated, bit-flipped and overwritten copies of a
  real lockstep run's log -> RunLogReader reads what it can and says what it skipped, never
  raises anything but LogError, never hangs (a 10 s alarm per example); what it reads of a
  cut or singly-flipped copy is what the real log holds; a recovered copy always reads
  back with the plain mcap reader.

Repeatable: derandomized, no example database. Each test records its examples in the
reliability summary ("bad input").
"""

from __future__ import annotations

import contextlib
import math
import random
import signal
import time
import tomllib
from pathlib import Path

import can
import pytest
from bench_process import PROFILE, ROOT, BenchProcess
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from reliability_summary import record

from hil.can.codec import BadFrame, DecodedFrame, FrameCodec, load_dbc
from hil.errors import LogError, ProfileError
from hil.log.reader import RunLogReader
from hil.log.recover import recover_log
from hil.profile import Profile, load_profile
from hil.toml_out import dumps

FUZZ = settings(derandomize=True, database=None, deadline=None, print_blob=False,
                suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow,
                                       HealthCheck.filter_too_much])
PROFILES = sorted((ROOT / "bench_profiles").glob("*.toml"))
COUNTS: dict[str, int] = {}
OUTCOMES: dict[str, dict[str, int]] = {}


def _count(name: str, outcome: str = "") -> None:
    COUNTS[name] = COUNTS.get(name, 0) + 1
    if outcome:
        OUTCOMES.setdefault(name, {}).setdefault(outcome, 0)
        OUTCOMES[name][outcome] += 1


@pytest.fixture(scope="module", autouse=True)
def _report_counts():
    yield
    for name, n in sorted(COUNTS.items()):
        split = ", ".join(f"{k} {v}" for k, v in sorted(OUTCOMES.get(name, {}).items()))
        record("bad input", bad_inputs=n, note=f"fuzz {name}: {n} examples" + (f" ({split})" if split else ""))


@contextlib.contextmanager
def time_bound(seconds: float, what: str):
    """Fail (not hang) if the block runs longer than `seconds` (SIGALRM; main thread, Unix)."""
    if not hasattr(signal, "setitimer"):
        yield
        return

    def expired(_signum, _frame):
        raise TimeoutError(f"{what} took more than {seconds:g} s")

    previous = signal.signal(signal.SIGALRM, expired)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


# ---------------------------------------------------------------- profiles

def _load_or_reject(path: Path, overrides: tuple[str, ...] = ()) -> str:
    try:
        with time_bound(10, f"load_profile({path.name})"):
            profile = load_profile(path, overrides)
    except ProfileError as exc:
        text = str(exc)
        assert text and "Traceback" not in text
        return "rejected"
    assert isinstance(profile, Profile)
    return "loaded"


_KEYS = ["profile", "name", "description", "actuator", "duration", "seed", "station", "dbc", "bitrate", "e2e",
         "roles", "plant", "frame_period", "truth_period", "command_timeout", "max_catch_up", "supply_voltage",
         "screw_friction", "sensors", "shaft_angle", "noise", "ecu", "controller", "smc", "overcurrent",
         "sensor_timeout", "requests", "at", "mode", "target", "target_type", "signal", "shape", "amplitude",
         "period", "verdicts", "metric", "min", "max", "faults", "kind", "start", "stop", "x-unknown", "Δ"]
_WORDS = ["apply", "hold", "release", "off", "smc", "bangbang", "np", "cascade", "iepb", "fixewb", "motor_angle",
          "brake_torque", "sine", "step", "final_angle_error", "ecu_faults", "../x.dbc", "/etc/passwd", ""]
_UNITS = ["s", "ms", "rad", "deg", "N", "kN", "Nm", "V", "A", "%", "kg", "rad/s", "", "Hz", "bit/s"]

_scalar = st.one_of(
    st.booleans(), st.integers(-10**12, 10**12), st.floats(allow_nan=False, allow_infinity=False, width=32),
    st.sampled_from(_WORDS), st.text(max_size=12),
    st.builds(lambda x, u: f"{x:g} {u}".strip(), st.floats(-1e7, 1e7, allow_nan=False), st.sampled_from(_UNITS)),
)
_value = st.one_of(_scalar, st.lists(_scalar, max_size=3))
_key = st.one_of(st.sampled_from(_KEYS), st.text(min_size=1, max_size=8))


def _table(depth: int):
    if depth == 0:
        return st.dictionaries(_key, _value, max_size=5)
    sub = _table(depth - 1)
    return st.dictionaries(_key, st.one_of(_value, sub, st.lists(sub, min_size=1, max_size=2)), max_size=5)


def _perturb(doc: dict, draw, n: int) -> dict:
    """A shipped profile's data with n random changes: a value replaced (any type), a key removed or added."""
    for _ in range(n):
        table, parents = doc, 0
        while True:  # walk down to a random table
            subs = [v for v in table.values() if isinstance(v, dict)]
            subs += [x for v in table.values() if isinstance(v, list) for x in v if isinstance(x, dict)]
            if not subs or draw(st.booleans()) or parents > 3:
                break
            table = draw(st.sampled_from(subs))
            parents += 1
        op = draw(st.integers(0, 2))
        if op == 0 and table:
            table[draw(st.sampled_from(sorted(table)))] = draw(_value)
        elif op == 1 and table:
            del table[draw(st.sampled_from(sorted(table)))]
        else:
            table[draw(_key)] = draw(st.one_of(_value, _table(1)))
    return doc


@st.composite
def _documents(draw):
    if draw(st.integers(0, 3)) == 0:
        return draw(_table(2))  # anything at all
    text = PROFILES[draw(st.integers(0, len(PROFILES) - 1))].read_text(encoding="utf-8")
    return _perturb(tomllib.loads(text), draw, draw(st.integers(1, 3)))


@settings(FUZZ, max_examples=150)
@given(doc=_documents())
def test_random_toml_documents_load_or_are_a_profile_error(tmp_path, doc):
    try:
        text = dumps(doc)
    except TypeError:
        assume(False)  # not writable as TOML (e.g. a table array inside a list): not a document
    path = tmp_path / "random.toml"
    path.write_text(text, encoding="utf-8")
    _count("profile: random TOML documents", _load_or_reject(path))


_BAD_VALUES = ["0", "-1", "1e309", "nan", "inf", "true", "[]", "{}", '""', '"x"', '"-5 s"', '"1e9 rad"', '"3 kg"',
               "99999999999999999999", '"../../etc/passwd"', "[1, 2]", '"2 s"', "false", '"smc"']
_HEADERS = ["[profile]", "[[requests]]", "[[verdicts]]", "[ecu.smc]", "[plant]", "[x]", "[[faults]]",
            "[requests.signal]", "[station.roles.command]", "[station]", "[sensors.shaft_angle]"]


def _mutate(text: str, rng: random.Random, n: int) -> str:
    lines = text.splitlines()
    for _ in range(n):
        op = rng.randrange(9)
        i = rng.randrange(len(lines)) if lines else 0
        if op == 0 and lines:
            del lines[i]
        elif op == 1 and lines:
            lines.insert(i, lines[i])
        elif op == 2 and lines and "=" in lines[i]:
            lines[i] = lines[i].split("=", 1)[0] + "= " + rng.choice(_BAD_VALUES)
        elif op == 3:
            lines.insert(i, rng.choice(_KEYS) + " = " + rng.choice(_BAD_VALUES))
        elif op == 4:
            lines.insert(i, rng.choice(_HEADERS))
        elif op == 5 and lines:
            j = rng.randrange(len(lines))
            lines[i], lines[j] = lines[j], lines[i]
        elif op == 6:
            joined = "\n".join(lines)
            lines = joined[:rng.randrange(len(joined) + 1)].splitlines()
        elif op == 7 and lines and lines[i]:
            k = rng.randrange(len(lines[i]))
            lines[i] = lines[i][:k] + rng.choice("=[]\"'#\\{}, .\x00é0") + lines[i][k + 1:]
        elif op == 8 and lines:
            for unit in ("rad", " s\"", "Nm", "N\"", "ms", "deg", "V\""):
                if unit in lines[i]:
                    lines[i] = lines[i].replace(unit, rng.choice(["kg", "", "m/s", "rad", "s", "%"]), 1)
                    break
    return "\n".join(lines) + "\n"


@settings(FUZZ, max_examples=250)
@given(index=st.integers(0, len(PROFILES) - 1), seed=st.integers(0, 2**32 - 1), n=st.integers(1, 4))
def test_mutated_shipped_profiles_load_or_are_a_profile_error(tmp_path, index, seed, n):
    source = PROFILES[index]
    path = tmp_path / source.name
    path.write_text(_mutate(source.read_text(encoding="utf-8"), random.Random(seed), n), encoding="utf-8")
    _count("profile: mutated shipped profiles", _load_or_reject(path))


_override_keys = st.sampled_from(["target", "duration", "seed", "controller", "request.target", "profile.duration",
                                  "plant.screw_friction", "plant.supply_voltage", "ecu.overcurrent",
                                  "ecu.smc.g", "requests[0].at", "requests[9].at", "verdicts[0].max",
                                  "sensors.shaft_angle.noise", "station.dbc", "nope", "", "a..b", "requests[-1].x"])
_override_values = st.one_of(st.sampled_from(["0", "-1", "1e400", "nan", "inf", "450rad", "450 rad", "12V", "smc",
                                              "\"smc\"", "true", "[1]", "{a=1}", "", "1 kg", "/etc/passwd"]),
                             st.text(max_size=10))


@settings(FUZZ, max_examples=120)
@given(items=st.lists(st.one_of(st.builds(lambda k, v: f"{k}={v}", _override_keys, _override_values),
                                st.text(max_size=12)), min_size=1, max_size=3))
def test_random_overrides_load_or_are_a_profile_error(items):
    _count("profile: random --set overrides", _load_or_reject(PROFILE, tuple(items)))


# ---------------------------------------------------------------- frames

@pytest.fixture(scope="module")
def codec() -> FrameCodec:
    return FrameCodec(load_dbc(), load_profile(PROFILE).station.role_map(None))


def _frames(codec: FrameCodec):
    """Frames of a role's ID and length with random bytes (they decode: what do they decode to?), and any frame."""
    roles = sorted(codec.by_role.values(), key=lambda rc: rc.frame_id)
    exact = st.sampled_from(roles).flatmap(lambda rc: st.tuples(
        st.just(rc.frame_id), st.just(rc.is_extended), st.binary(min_size=rc.length, max_size=rc.length),
        st.just(False), st.just(False)))
    anything = st.tuples(
        st.one_of(st.sampled_from([rc.frame_id for rc in roles]), st.integers(0, 0x7FF), st.integers(0, 0x1FFFFFFF)),
        st.booleans(), st.one_of(st.binary(max_size=8), st.binary(min_size=9, max_size=64)),
        st.booleans(), st.booleans())
    return st.one_of(exact, anything)


@settings(FUZZ, max_examples=800)
@given(data=st.data())
def test_frame_decoders_decode_or_reject_any_frame(codec, data):
    arb, ext, payload, rtr, err = data.draw(_frames(codec))
    if ext is False and arb > 0x7FF:
        arb &= 0x7FF
    msg = can.Message(arbitration_id=arb, is_extended_id=ext, data=payload, is_fd=len(payload) > 8,
                      is_remote_frame=rtr and not err and len(payload) <= 8, is_error_frame=err,
                      dlc=len(payload))
    decoded = codec.decode(msg)
    rc = codec.lookup(msg)
    if rc is None:
        assert decoded is None
    else:
        try:
            direct = rc.decode(msg)
        except BadFrame as exc:
            assert decoded is None and rc.name in str(exc)
        else:
            assert decoded == direct
    if decoded is not None:
        assert isinstance(decoded, DecodedFrame) and decoded.role in codec.by_role
        assert len(msg.data) == rc.length and not msg.is_remote_frame and not msg.is_error_frame
        assert all(isinstance(v, (int, float)) and math.isfinite(v) for v in decoded.values.values())
        assert decoded.counter is None or 0 <= decoded.counter <= 15
        assert isinstance(decoded.crc_ok, bool)
        assert set(decoded.out_of_range) <= set(rc.spec.signals)
    _count("frames: random IDs, DLCs, flags, bytes", "decoded" if decoded is not None else "rejected")


# ---------------------------------------------------------------- logs

@pytest.fixture(scope="module")
def real_log(tmp_path_factory) -> bytes:
    """The log of a real (lockstep, 0.3 s) run: the bench, the ECU and the plant as processes."""
    tmp = tmp_path_factory.mktemp("fuzzlog")
    with BenchProcess(tmp, lockstep=True, duration=0.3) as bench:
        rc = bench.finish(120)
    assert rc == 1, bench.out + bench.err  # lockstep: 0.3 s is too short for the profile's verdicts, a FAIL every time
    return bench.log.read_bytes()


@pytest.fixture(scope="module")
def original(real_log, tmp_path_factory) -> set[tuple[str, int, bytes]]:
    path = tmp_path_factory.mktemp("orig") / "orig.mcap"
    path.write_bytes(real_log)
    with RunLogReader(path) as log:
        assert log.complete and not log.problems
        return {(topic, t, _raw(obj)) for topic in log.topics() for t, obj in log.iter_json(topic)}


def _raw(obj) -> bytes:
    import json

    return json.dumps(obj, sort_keys=True).encode()


def _read_all(path: Path) -> tuple[RunLogReader | None, set[tuple[str, int, bytes]]]:
    """Everything RunLogReader gives of `path` (None: LogError); within a 10 s bound."""
    got: set[tuple[str, int, bytes]] = set()
    with time_bound(10, f"RunLogReader({path.name})"):
        try:
            log = RunLogReader(path)
        except LogError as exc:
            assert str(path) in str(exc)
            return None, got
        with log:
            topics = log.topics()
            assert all(isinstance(n, int) and n >= 0 for n in topics.values())
            _ = (log.metadata, log.attachments, log.time_range(), log.profile, log.library)
            for topic in topics:
                log.schema(topic)
                for t, obj in log.iter_json(topic):
                    got.add((topic, t, _raw(obj)))
            for frame, sender in log.iter_frames():
                assert isinstance(frame, can.Message) and (sender is None or isinstance(sender, str))
            assert all(isinstance(p, str) and p for p in log.problems)
    return log, got


def _recover_and_check(path: Path, out: Path) -> None:
    with time_bound(10, f"recover_log({path.name})"):
        try:
            rec = recover_log(path, out, overwrite=True)  # (hypothesis: each example recovers to the same file)
        except LogError:
            return
    with open(out, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        n = sum(1 for _ in reader.iter_messages())
    assert summary is not None and summary.statistics.message_count == n == rec.messages


def _damage(data: bytes, draw) -> tuple[bytes, bool]:
    """(damaged copy, exact): exact when every byte read is the original's (a cut, or one flipped bit).

    Where the damage falls is uniform over the file (a seeded generator): hypothesis's own
    integers favour the first bytes, which only ever hit the header.
    """
    kind = draw(st.sampled_from(["cut", "flip", "flips", "overwrite", "cut+flips"]))
    rng = random.Random(draw(st.integers(0, 2**32 - 1)))
    buf = bytearray(data)
    exact = False
    if kind in ("flip", "flips", "cut+flips"):
        n = 1 if kind == "flip" else rng.randint(2, 20)
        for _ in range(n):
            buf[rng.randrange(len(buf))] ^= 1 << rng.randrange(8)
        exact = kind == "flip"
    if kind == "overwrite":
        start = rng.randrange(len(buf))
        junk = rng.randbytes(rng.randint(1, 512))
        buf[start:start + len(junk)] = junk
    if kind in ("cut", "cut+flips"):
        buf = buf[:rng.randrange(len(buf) + 1)]
        exact = kind == "cut"
    return bytes(buf), exact


@settings(FUZZ, max_examples=90)
@given(data=st.data())
def test_damaged_logs_read_what_is_there_and_raise_only_log_error(real_log, original, tmp_path, data):
    damaged, exact = _damage(real_log, data.draw)
    path = tmp_path / "damaged.mcap"
    path.write_bytes(damaged)
    started = time.monotonic()
    log, got = _read_all(path)
    if log is not None:
        if len(damaged) < len(real_log):
            assert not log.complete and log.problems
        if exact:  # nothing was invented: every message read is one the run wrote
            assert got <= original, sorted(got - original)[:3]
    _recover_and_check(path, tmp_path / "recovered.mcap")
    assert time.monotonic() - started < 20
    _count("logs: truncated, bit-flipped, overwritten copies of a real log",
           "LogError" if log is None else "complete" if log.complete and not log.problems else "read with problems")


@settings(FUZZ, max_examples=30)
@given(junk=st.one_of(st.binary(max_size=64), st.builds(lambda b: b"\x89MCAP0\r\n" + b, st.binary(max_size=256))))
def test_files_that_are_not_logs_are_log_error_or_read_empty(tmp_path, junk):
    path = tmp_path / "junk.mcap"
    path.write_bytes(junk)
    log, got = _read_all(path)
    assert log is None or not got
    _count("logs: random bytes, with and without the MCAP magic")


def test_the_fuzzed_log_is_a_real_run(real_log, original):
    assert len(real_log) > 10_000 and any(topic == "/can/frames" for topic, _, _ in original)
