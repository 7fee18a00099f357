"""hil.bench.logged_run: a run log opened for the ECU re-run (`python -m ecu_sim.replay_check`), bus-free."""

from __future__ import annotations

import json
from pathlib import Path

import can
import pytest

from hil.bench.logged_run import open_logged_run
from hil.can.codec import DEFAULT_DBC, load_dbc
from hil.errors import InputError, LogError
from hil.log.writer import RunLogWriter

ROOT = Path(__file__).resolve().parents[1]
PROFILE = ROOT / "bench_profiles" / "iepb_smc_492.toml"


def _log(path: Path, *, overrides: list[str] | None = None, profile: bool = True, mode: str = "lockstep") -> Path:
    """A run log as hil run writes it, with its profile (and DBC) attached; one frame."""
    meta = {"mode": mode}
    if overrides is not None:
        meta["overrides"] = json.dumps(overrides)
    attachments = [("brake_hil.dbc", "text/x-dbc", DEFAULT_DBC.read_bytes())]
    if profile:
        attachments.append(("iepb_smc_492.toml", "application/toml", PROFILE.read_bytes()))
    db = load_dbc()
    with RunLogWriter(path, db, metadata=meta, attachments=attachments) as w:
        msg = db.get_message_by_name("PLANT_Sensors")
        w.write_frame(can.Message(arbitration_id=msg.frame_id, data=bytes(msg.length), timestamp=1.0), "plant")
    return path


def test_the_log_s_own_profile_with_the_run_s_overrides_then_the_given_ones(tmp_path):
    log = _log(tmp_path / "run.mcap", overrides=["controller=np"])
    with open_logged_run(log, overrides=["seed=7"]) as run:
        assert run.applied == ["controller=np", "seed=7"]
        assert run.profile.ecu.controller == "np" and run.profile.seed == 7
        assert run.mode == "lockstep"
        assert [sender for _, sender in run.frames()] == ["plant"]
        assert run.problems == []


def test_another_profile_takes_the_given_overrides_only(tmp_path):
    log = _log(tmp_path / "run.mcap", overrides=["controller=np"], mode="realtime")
    with open_logged_run(log, profile_path=PROFILE) as run:
        assert run.applied == [] and run.profile.ecu.controller == "smc" and run.mode == "realtime"


def test_a_log_without_its_profile_is_refused_naming_the_file(tmp_path):
    log = _log(tmp_path / "bare.mcap", profile=False)
    with pytest.raises(LogError, match="no profile attachment") as ei, open_logged_run(log):
        pass
    assert ei.value.exit_code == 2 and "bare.mcap" in str(ei.value)


def test_a_bad_override_names_the_log_s_attachment_not_its_temporary_copy(tmp_path):
    log = _log(tmp_path / "run.mcap")
    with pytest.raises(InputError) as ei, open_logged_run(log, overrides=["plant.screw_fricton=0.4"]):
        pass
    text = str(ei.value)
    assert text.startswith("run.mcap: attachment iepb_smc_492.toml: ") and "screw_friction" in text
    assert ei.value.exit_code == 2 and "hil-replay-" not in text and "\n" not in text


def test_the_ecu_s_own_rejection_inside_names_the_attachment_too(tmp_path):
    """The ECU checks its controller's gains when it is built from its section (inside the block)."""
    from ecu_sim.ecu import EcuProcess

    log = _log(tmp_path / "run.mcap")
    with pytest.raises(InputError) as ei, open_logged_run(log, overrides=["ecu.smc.h1_clmp=5"]) as run:
        EcuProcess(run.profile.ecu, run.profile.run, None, run.codec)  # type: ignore[arg-type]
    text = str(ei.value)
    assert text.startswith("run.mcap: attachment iepb_smc_492.toml: ") and "h1_clmp" in text and "h1_clamp" in text
    assert ei.value.exit_code == 2 and "hil-replay-" not in text
