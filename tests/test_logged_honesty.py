"""What a run log says is what happened: the bench's own UDS frames are diagnostics, not unknown frames; an
ECU_Internals signal the controller does not have is SNA (null in the log), not a measured 0; the FIXEWB's
stage while the ECU applies is an applying one; an IEPB apply has its 10-90 % rise time. Real lockstep runs
of shipped profiles, read back with the bench's reader."""

from __future__ import annotations

import bisect
import json
import math
from pathlib import Path

import numpy as np
import pytest

from hil.bench.metrics import rise_time
from hil.bench.record import RunRecord
from hil.can.codec import FrameCodec, load_dbc
from hil.cli.main import main
from hil.log.reader import RunLogReader
from hil.log.writer import RunLogWriter, message_schema
from hil.sections import DiagSection
from tests.hilrun import hil

ROOT = Path(__file__).resolve().parents[1]
PROFILES = ROOT / "bench_profiles"
I2_CLAMP, APPLY = 2, 1


def _run(tmp_path_factory, profile: str, *flags: str) -> Path:
    log = tmp_path_factory.mktemp("honest") / f"{profile}.mcap"
    res = hil("run", str(PROFILES / f"{profile}.toml"), "--lockstep", "--log", str(log), "--no-live", *flags,
              cwd=ROOT, timeout=120)
    assert res.returncode == 0, res.stdout + res.stderr
    return log


@pytest.fixture(scope="module")
def smc(tmp_path_factory):
    return _run(tmp_path_factory, "iepb_smc_492")


@pytest.fixture(scope="module")
def cascade(tmp_path_factory):
    return _run(tmp_path_factory, "fixewb_step_400", "--set", "duration=6")


def _metrics(log: Path) -> dict[str, float]:
    with RunLogReader(log) as r:
        verdict = [v for _, v in r.iter_json("/bench/verdict")][-1]
    return {m["name"]: m["value"] for m in verdict["metrics"]}


def test_the_dtc_read_is_the_benchs_diagnostics_not_unknown_frames(smc, capsys):
    m = _metrics(smc)
    with RunLogReader(smc) as r:
        frames = sum(1 for _ in r.iter_frames())
        stats = r.metadata["hil.log.stats"]
    assert m["frames_unknown"] == 0 and m["frames_total"] == frames
    assert stats["undecodable"] == "0"
    assert json.loads(stats["raw_frames"]) == {"UDS request": 1, "UDS response": 1}
    assert main(["info", str(smc)]) == 0
    out = " ".join(capsys.readouterr().out.split())
    assert "0 not decodable with the DBC, 2 the bench's diagnostics (UDS request 1, UDS response 1)" in out


def test_the_record_counts_a_uds_frame_as_diagnostics():
    rec = RunRecord(diag_frames=DiagSection().frames())
    rec.add(1.0, 0x18DA10F1, b"\x03\x19\x02\xff", True, None, None)
    rec.add(1.0, 0x18DA10F1, b"\x03\x19\x02\xff", False, None, None)  # the same number as an 11-bit ID is not it
    assert (rec.diag_frames, rec.unknown_frames) == (1, 1)


def test_internals_the_cascade_does_not_have_are_null_not_zero(cascade):
    with RunLogReader(cascade) as r:
        internals = [o for _, o in r.iter_json("/ecu/internals")]
        raw = [f for f, _ in r.iter_frames() if f.arbitration_id == 0x210]
    assert internals and all(o["SlidingSurface1"] is None and o["SlidingSurface2"] is None
                             and o["DesiredCurrent"] is None for o in internals)
    assert any(isinstance(o["SpeedEstimate"], float) for o in internals)  # what the cascade has is there
    assert all(bytes(f.data[:2]) == b"\x00\x80" for f in raw)  # raw -32768: SNA on the bus too


def test_the_smcs_sliding_surfaces_are_logged_as_numbers(smc):
    with RunLogReader(smc) as r:
        internals = [o for _, o in r.iter_json("/ecu/internals")]
    numbers = [o["SlidingSurface1"] for o in internals if o["SlidingSurface1"] is not None]
    assert len(numbers) > len(internals) / 2 and max(abs(x) for x in numbers) > 1.0


def test_the_fixewb_stage_while_the_ecu_applies_a_step_is_clamping(cascade):
    with RunLogReader(cascade) as r:
        truth = [(t, o["Stage"]) for t, o in r.iter_json("/can/PLANT_Truth")]
        status = [(t, o["State"]) for t, o in r.iter_json("/can/ECU_Status")]
    times = [t for t, _ in status]
    contact = next(k for k, (_, stage) in enumerate(truth) if stage == I2_CLAMP)
    applying = [stage for t, stage in truth[contact:] if status[bisect.bisect_right(times, t) - 1][1] == APPLY]
    assert len(applying) > 300 and set(applying) == {I2_CLAMP}  # was I3_RELEASE 40 % of the time


def test_an_iepb_apply_has_its_rise_time(smc):
    m = _metrics(smc)
    assert 0.0 < m["rise_time"] < m["settling_time"]
    t = np.linspace(0.0, 1.0, 1001)
    assert rise_time(t, 100.0 * t, 0.0, 100.0) == pytest.approx(0.8)
    assert math.isnan(rise_time(t, 50.0 * t, 0.0, 100.0))  # never at 90 %


def test_the_writer_logs_sna_as_null_and_says_so_in_the_schema(tmp_path):
    db = load_dbc()
    codec = FrameCodec(db)
    path = tmp_path / "x.mcap"
    with RunLogWriter(path, db) as w:
        w.write_frame(codec["internals"].encode({"speed": 2.0}, timestamp=1.0), "ecu")
        w.write_frame(codec["internals"].encode({"s1": 1.5, "s2": -0.25, "i_desired": 3.0, "speed": 4.0},
                                                timestamp=1.01), "ecu")
    with RunLogReader(path) as r:
        got = [o for _, o in r.iter_json("/can/ECU_Internals")]
        schema = r.schema("/can/ECU_Internals")
    assert got == [{"SlidingSurface1": None, "SlidingSurface2": None, "DesiredCurrent": None, "SpeedEstimate": 2.0},
                   {"SlidingSurface1": 1.5, "SlidingSurface2": -0.25, "DesiredCurrent": 3.0, "SpeedEstimate": 4.0}]
    assert schema["properties"]["SlidingSurface1"]["type"] == ["number", "null"]
    assert message_schema(db.get_message_by_name("ECU_Status"))["properties"]["State"]["type"] == "number"
