"""`hil report`: time series out of real run logs, the figures (real PNGs by matplotlib), the tables,
suite summaries, bad input and the path without matplotlib.

The logs are real MCAP files: frames encoded by cantools from the real DBC through the
bench's FrameCodec, written by RunLogWriter with the events, metadata, attachments and
verdict record `hil run` writes, read back by RunLogReader.
"""

from __future__ import annotations

import json
import math
import struct
import sys
from pathlib import Path

import numpy as np
import pytest

from hil.can.codec import DEFAULT_DBC, FrameCodec, enum_value, load_dbc
from hil.cli.main import main
from hil.log.reader import RunLogReader
from hil.log.writer import RunLogWriter
from hil.report import series as rs
from hil.report.suite import SETPOINT, family, param_number, plan
from hil.report.summary import load_summary, parse_summary

T0 = 1_700_000_000.0  # the run start, epoch seconds (bus time)
PLANT_START = -0.05  # the plant sends this long before the run starts
REQUEST_AT = 0.1
RISE = 0.3  # s, the apply's duration
TPN = 0.075  # 2 mu R_eff of the wedge brake: 2 x 0.25 x 0.15 m
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
FINAL_ERROR = {"smc": -0.01, "bangbang": 4.5, "np": -2.0}  # rad, the paper's signs at 492 rad


@pytest.fixture(scope="module")
def db():
    return load_dbc()


@pytest.fixture(scope="module")
def codec(db):
    return FrameCodec(db)


class Trajectory:
    """A plausible brake apply, sampled every 1 ms (1 kHz frames) and 10 ms (status, truth, request)."""

    def __init__(self, actuator: str, target: float, final_error: float, duration: float):
        self.actuator, self.target, self.final_error, self.duration = actuator, target, final_error, duration

    def angle(self, t: float) -> float:
        if t < REQUEST_AT:
            return 0.0
        goal = self.target + self.final_error if self.actuator == "iepb" else self.target / 4.0
        x = min(1.0, (t - REQUEST_AT) / RISE)
        return goal * (3 * x * x - 2 * x * x * x)  # smooth, peak speed 1.5 goal / RISE (2500 rad/s)

    def duty(self, t: float) -> float:
        if t < REQUEST_AT:
            return 0.0
        return 100.0 if self.angle(t) < 0.97 * self.angle(self.duration) else 0.0

    def current(self, t: float) -> float:
        return 0.0 if self.duty(t) == 0 else round(5.0 + 20.0 * math.exp(-(t - REQUEST_AT) / 0.02), 2)

    def force(self, t: float) -> float:
        if self.actuator == "fixewb":  # the torque follows the demand with a lag
            return 0.0 if t < REQUEST_AT else self.target * (1 - math.exp(-(t - REQUEST_AT) / 0.05)) / TPN
        return max(0.0, (self.angle(t) - 47.0) * 30.0)

    def speed(self, t: float) -> float:
        return (self.angle(t + 1e-4) - self.angle(t)) / 1e-4

    def state(self, t: float) -> str:
        if t < REQUEST_AT + 0.01:
            return "IDLE"
        return "APPLY" if self.duty(t) > 0 else "HOLD"


def write_run_log(path: Path, db, codec, *, actuator: str = "iepb", controller: str = "smc", target: float = 492.0,
                  duration: float = 0.5, tpn: bool = True, profile_text: str | None = None,
                  outcome: str = "PASS") -> Trajectory:
    """A run log as `hil run` writes it (frames, events, metadata, attachments, verdict)."""
    err = FINAL_ERROR.get(controller, 0.0) * (492.0 / target if controller == "bangbang" else 1.0)
    tr = Trajectory(actuator, target, err, duration)
    ttype = "BRAKE_TORQUE" if actuator == "fixewb" else "MOTOR_ANGLE"
    label = {"smc": "SMC", "bangbang": "BANGBANG", "np": "NONLINEAR_P", "cascade": "CASCADE_PID"}[controller]
    num = {
        "mode": {m: enum_value(db, "BENCH_BrakeRequest", "Mode", m) for m in ("OFF", "APPLY")},
        "ttype": enum_value(db, "BENCH_BrakeRequest", "TargetType", ttype),
        "state": {s: enum_value(db, "ECU_Status", "State", s) for s in ("IDLE", "APPLY", "HOLD")},
        "ctrl": enum_value(db, "ECU_Status", "ActiveController", label),
    }
    meta = {"profile": f"{actuator}_{controller}_{target:g}", "mode": "lockstep", "seed": "1", "actuator": actuator,
            "overrides": "[]"}
    if actuator == "fixewb" and tpn:
        meta["torque_per_newton_m"] = f"{TPN:.9g}"
    text = profile_text or (f'[profile]\nname = "{meta["profile"]}"\nactuator = "{actuator}"\nduration = "1 s"\n'
                            f'[ecu]\ncontroller = "{controller}"\n')
    counters: dict[str, int] = {}

    def frame(role: str, t: float, values: dict) -> None:
        n = counters.get(role, 0)
        counters[role] = n + 1
        msg = codec[role].encode(values, n % 15, timestamp=T0 + t)
        writer.write_frame(msg, {"command": "ecu", "status": "ecu", "request": "bench"}.get(role, "plant"))

    with RunLogWriter(path, db, metadata=meta, profile_name=meta["profile"],
                      attachments=[("brake_hil.dbc", "text/x-dbc", DEFAULT_DBC.read_bytes()),
                                   (f"{meta['profile']}.toml", "application/toml", text.encode())],
                      topic_aliases={"PLANT_Truth": "/plant/truth", "ECU_Internals": "/ecu/internals"}) as writer:
        ns = lambda t: round((T0 + t) * 1e9)  # noqa: E731
        writer.write_json("/bench/events", ns(PLANT_START), {"kind": "process_start", "t": T0 + PLANT_START,
                                                              "process": "plant"})
        writer.write_json("/bench/events", ns(0.0), {"kind": "run_start", "t": T0, "t0": T0})
        last_state = None
        steps = round((duration - PLANT_START) / 1e-3)
        for k in range(steps + 1):
            t = round(PLANT_START + k * 1e-3, 9)
            if k % 10 == 0:
                frame("truth", t, {"stage": 0, "angle": tr.angle(t), "force": tr.force(t), "speed": tr.speed(t)})
                state = tr.state(t)
                frame("status", t, {"state": num["state"][state], "fault_code": 0,
                                    "active_controller": num["ctrl"] if state != "IDLE" else 0})
                if state != last_state:  # as the bench's logger writes them
                    writer.write_json("/bench/events", ns(t), {"kind": "ecu_state", "t": t if t >= 0 else None,
                                                               "state": state, "fault_code": 0})
                    last_state = state
                if t >= 0:
                    mode = "APPLY" if t >= REQUEST_AT else "OFF"
                    if abs(t - REQUEST_AT) < 1e-9:
                        writer.write_json("/bench/events", ns(t), {
                            "kind": "request", "t": t, "mode": "apply", "target": target,
                            "target_type": ttype.lower(), "controller": None})
                    frame("request", t, {"mode": num["mode"][mode], "target_type": num["ttype"],
                                         "target": target if mode == "APPLY" else 0.0, "controller": 0})
            frame("force", t, {"force": tr.force(t)})
            frame("sensors", t, {"angle": tr.angle(t), "current": tr.current(t)})
            frame("command", t + 2e-4, {"duty": tr.duty(t), "enable": 1})
        metrics = [{"name": "final_angle_error", "value": err, "unit": "rad", "passed": True},
                   {"name": "overshoot", "value": max(err, 0.0), "unit": "rad"},
                   {"name": "settling_time", "value": 0.3 + target / 5000, "unit": "s"},
                   {"name": "final_force", "value": tr.force(duration), "unit": "N"}]
        if actuator == "fixewb":
            metrics = [{"name": "torque_overshoot", "value": 1.5, "unit": "%", "passed": True},
                       {"name": "torque_rise_time", "value": 0.11, "unit": "s"},
                       {"name": "final_torque", "value": tr.force(duration) * TPN, "unit": "Nm"}]
        verdicts = [{"metric": metrics[0]["name"], "value": metrics[0]["value"], "unit": metrics[0]["unit"],
                     "min": -10.0, "max": 10.0, "passed": outcome == "PASS", "name": metrics[0]["name"]}]
        writer.write_json("/bench/verdict", ns(duration + 0.05), {
            "outcome": outcome, "exit_code": 0 if outcome == "PASS" else 1, "error": None,
            "profile": meta["profile"], "verdicts": verdicts, "metrics": metrics})
    return tr


@pytest.fixture(scope="module")
def iepb_log(tmp_path_factory, db, codec):
    path = tmp_path_factory.mktemp("logs") / "iepb_smc_492.mcap"
    tr = write_run_log(path, db, codec)
    return path, tr


@pytest.fixture(scope="module")
def fixewb_log(tmp_path_factory, db, codec):
    path = tmp_path_factory.mktemp("logs") / "fixewb_step_400.mcap"
    tr = write_run_log(path, db, codec, actuator="fixewb", controller="cascade", target=400.0, duration=0.5)
    return path, tr


def png_size(path: Path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == PNG_MAGIC, f"{path} is not a PNG"
    assert data[12:16] == b"IHDR"
    return struct.unpack(">II", data[16:24])


def assert_sane_png(path: Path) -> None:
    import matplotlib.image

    width, height = png_size(path)
    assert 600 <= width <= 3000 and 400 <= height <= 4000, (path, width, height)
    pixels = matplotlib.image.imread(path)  # decodes: a whole, valid PNG
    assert pixels.shape[:2] == (height, width)
    assert pixels.std() > 0.05  # not a blank canvas


# -- series out of a log -----------------------------------------------------------------------
def test_series_from_a_run_log(iepb_log):
    path, tr = iepb_log
    run = rs.load_run(path)
    assert run.complete and run.problems == []
    assert (run.profile, run.actuator, run.mode, run.outcome) == ("iepb_smc_492", "iepb", "lockstep", "PASS")
    assert run.controller == "smc"  # from ECU_Status.ActiveController
    assert abs(run.t0_ns - round(T0 * 1e9)) < 1000  # epoch seconds in a double: ~0.2 us apart
    times = np.round(np.arange(0, round(tr.duration / 1e-3) + 1) * 1e-3, 9)  # from the run start on
    for q, expected, resolution, unit in (("angle", tr.angle, 1e-3, "rad"), ("current", tr.current, 0.01, "A"),
                                          ("force", tr.force, 0.1, "N")):
        s = run.series[q]
        assert s.unit == unit and len(s) == len(times), q
        assert np.allclose(s.t, times, atol=1e-6), q
        assert np.allclose(s.y, [expected(t) for t in times], atol=resolution), q
    duty = run.series["duty"]
    assert duty.unit == "%" and len(duty) == len(times)
    assert np.allclose(duty.t, times + 2e-4, atol=1e-6)
    assert np.allclose(duty.y, [tr.duty(t) for t in times])
    speed = run.series["speed"]
    assert speed.source == "/plant/truth.MotorSpeed" and speed.unit == "rad/s"
    assert len(speed) == len(times[::10])
    assert np.allclose(speed.y, [tr.speed(t) for t in times[::10]], atol=0.1)
    assert "torque" not in run.series  # not a wedge brake


def test_target_and_states_from_a_run_log(iepb_log):
    path, tr = iepb_log
    run = rs.load_run(path)
    assert list(run.targets) == ["angle"]
    target = run.targets["angle"]
    assert len(target) == len(np.arange(0, tr.duration + 1e-9, 0.01))
    off = target.t < REQUEST_AT - 1e-6
    assert np.isnan(target.y[off]).all() and off.sum() == 10
    assert (target.y[~off] == 492.0).all()
    assert run.tracked == "angle"
    assert [s.state for s in run.states] == ["IDLE", "APPLY", "HOLD"]
    assert run.states[0].start == 0.0  # the IDLE before the run start is cut at 0
    assert run.states[1].start == pytest.approx(0.11, abs=1e-6)
    assert run.states[-1].end == pytest.approx(run.end_s)
    hold_from = next(t for t in np.arange(0.11, tr.duration, 0.01) if tr.state(round(t, 9)) == "HOLD")
    assert run.states[2].start == pytest.approx(hold_from, abs=1e-6)
    assert [r["t"] for r in run.requests] == [pytest.approx(REQUEST_AT)]
    assert run.metric("final_angle_error") == (pytest.approx(-0.01), "rad")


def test_brake_torque_is_clamp_force_times_torque_per_newton(fixewb_log):
    path, tr = fixewb_log
    run = rs.load_run(path)
    assert run.torque_per_newton == pytest.approx(TPN)
    force, torque = run.series["force"], run.series["torque"]
    assert torque.unit == "Nm" and np.array_equal(torque.t, force.t)
    assert np.array_equal(torque.y, force.y * TPN)
    assert torque.final() == pytest.approx(tr.force(tr.duration) * TPN, abs=0.01)
    assert list(run.targets) == ["torque"] and run.tracked == "torque"
    assert np.nanmax(run.targets["torque"].y) == 400.0
    assert run.controller == "cascade"
    assert run.series["angle"].label == "drive-shaft angle"


def test_old_wedge_log_without_torque_per_newton_uses_the_profile(tmp_path, db, codec):
    path = tmp_path / "old.mcap"
    text = '[profile]\nname = "old"\nactuator = "fixewb"\nduration = "1 s"\n[plant]\npad_friction = 0.3\n'
    write_run_log(path, db, codec, actuator="fixewb", controller="cascade", target=400.0, tpn=False,
                  profile_text=text)
    run = rs.load_run(path)
    assert run.torque_per_newton == pytest.approx(2 * 0.3 * 0.15)
    assert any("predates" in n for n in run.notes)
    assert np.allclose(run.series["torque"].y, run.series["force"].y * 0.09)


def test_run_start_ns():
    first = 5
    ecu_state = (1_000_000_500, {"kind": "ecu_state", "t": 0.0000005, "state": "APPLY"})
    run_start = (1_000_000_000, {"kind": "run_start", "t": 1.0, "t0": 0.9})
    assert rs.run_start_ns([run_start, ecu_state], first) == 1_000_000_000  # exact: log time - run time
    assert rs.run_start_ns([run_start], first) == 900_000_000  # the run_start event's t0
    epoch_state = (1_000_000_500, {"kind": "ecu_state", "t": 1.7e9, "state": "IDLE"})  # old logs: epoch "t"
    assert rs.run_start_ns([epoch_state], first) == first
    assert rs.run_start_ns([], first) == first
    assert rs.event_time(3_000_000_000, {"t": 0.25}, 1_000_000_000) == 0.25
    assert rs.event_time(3_000_000_000, {"t": None}, 1_000_000_000) == 2.0


def test_target_series_only_while_tracking():
    t = np.arange(6) * 0.01
    modes, types = {0: "OFF", 1: "APPLY", 2: "HOLD", 3: "RELEASE"}, {0: "MOTOR_ANGLE", 1: "CLAMP_FORCE"}
    out = rs.target_series(t, np.array([0, 1, 1, 2, 3, 1]), np.array([0, 0, 0, 0, 0, 1]),
                           np.array([9, 300, 300, 300, 0, 5000.0]), modes, types)
    assert sorted(out) == ["angle", "force"]
    assert np.array_equal(out["angle"].y, [np.nan, 300, 300, 300, np.nan, np.nan], equal_nan=True)
    assert np.array_equal(out["force"].y, [np.nan] * 5 + [5000.0], equal_nan=True)
    assert out["force"].unit == "N"


def test_state_spans_merge_cut_and_end():
    spans = rs.state_spans([(-0.2, "IDLE"), (0.1, "APPLY"), (0.1, "APPLY"), (0.5, "HOLD"), (2.0, "IDLE")], 1.0)
    assert spans == [rs.StateSpan("IDLE", 0.0, 0.1), rs.StateSpan("APPLY", 0.1, 0.5), rs.StateSpan("HOLD", 0.5, 1.0)]
    changes = rs.state_changes_from_frames(np.array([0, 0.01, 0.02, 0.03]), np.array([0, 0, 1, 4.0]),
                                           {0: "IDLE", 1: "APPLY", 4: "FAULT"})
    assert changes == [(0.0, "IDLE"), (0.02, "APPLY"), (0.03, "FAULT")]


def test_tracking_error_holds_the_target_between_request_frames():
    target = rs.Series("angle_target", "", "rad", np.array([0.1, 0.2]), np.array([100.0, 200.0]))
    measured = rs.Series("angle", "", "rad", np.array([0.05, 0.1, 0.15, 0.25]), np.array([0, 90, 95, 205.0]))
    err = rs.tracking_error(measured, target)
    assert np.array_equal(err.y, [np.nan, -10, -5, 5], equal_nan=True)
    assert rs.final_segment(target) == (200.0, 0.2, 0.2)


def test_role_map_from_the_profile_attachment():
    text = '[roles.sensors]\nmessage = "ACME_Pos"\nsignals = { angle = "Pos", current = "Amps" }\n' \
           '[roles.command]\nsignals = { duty = "Pwm" }\nscale = { duty = 100.0 }\n'
    topics = ["/can/ACME_Pos", "/can/ECU_MotorCommand", "/can/PLANT_Sensors", "/plant/truth", "/can/PLANT_Truth"]
    ch = rs.role_channels(text, topics)
    assert ch["sensors"]["angle"] == rs.Channel("/can/ACME_Pos", "Pos")
    assert ch["command"]["duty"] == rs.Channel("/can/ECU_MotorCommand", "Pwm", 100.0)
    assert ch["truth"]["speed"].topic == "/plant/truth"
    assert "force" not in ch  # PLANT_ClampForce is not in the log
    assert rs.role_channels(None, ["/can/PLANT_Sensors"])["sensors"]["angle"].signal == "ShaftAngle"


def test_controller_of_falls_back_to_requests_overrides_and_the_profile():
    none = (np.array([0.0, 1.0]), np.array([0.0, 0.0]))
    assert rs.controller_of(none, {0: "NONE"}, [{"controller": "np"}], [], None) == "np"
    assert rs.controller_of(None, {}, [], ["ecu.controller=bangbang"], '[ecu]\ncontroller = "smc"\n') == "bangbang"
    assert rs.controller_of(None, {}, [], [], '[ecu]\ncontroller = "cascade"\n') == "cascade"
    assert rs.controller_of(None, {}, [], [], None) is None


# -- the report of a run log --------------------------------------------------------------------
def test_report_of_a_run_log_writes_figures_and_prints_the_table(iepb_log, tmp_path, capsys):
    path, _ = iepb_log
    out = tmp_path / "figs"
    assert main(["report", str(path), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "final_angle_error" in printed and "PASS" in printed and "SMC" in printed
    pngs = sorted(out.glob("*.png"))
    assert [p.name for p in pngs] == ["iepb_smc_492_timeseries.png", "iepb_smc_492_tracking.png"]
    for p in pngs:
        assert str(p) in printed
        assert_sane_png(p)


def test_report_of_a_wedge_brake_log_defaults_next_to_the_log(fixewb_log, tmp_path, capsys):
    src, _ = fixewb_log
    path = tmp_path / src.name
    path.write_bytes(src.read_bytes())
    assert main(["report", str(path)]) == 0
    out = tmp_path / "fixewb_step_400_report"
    assert sorted(p.name for p in out.glob("*.png")) == ["fixewb_step_400_timeseries.png",
                                                         "fixewb_step_400_tracking.png"]
    for p in out.glob("*.png"):
        assert_sane_png(p)
    assert "torque_overshoot" in capsys.readouterr().out


def test_truncated_log_reports_what_could_be_read(iepb_log, tmp_path, capsys):
    path, _ = iepb_log
    cut = tmp_path / "killed.mcap"
    data = path.read_bytes()
    cut.write_bytes(data[: int(len(data) * 0.6)])
    run = rs.load_run(cut)
    assert not run.complete and run.problems and run.verdict is None
    assert 0 < len(run.series["angle"]) < 500
    assert main(["report", str(cut), "--out", str(tmp_path / "r")]) == 0
    printed = capsys.readouterr().out
    assert "recovered" in printed and "no verdict" in printed
    for p in (tmp_path / "r").glob("*.png"):
        assert_sane_png(p)
    assert len(list((tmp_path / "r").glob("*.png"))) == 2


@pytest.mark.parametrize("name, content, says", [
    ("notmcap.mcap", b"hello, this is not a log\n", "not an MCAP file"),
    ("half.mcap", b"\x89MCA", "truncated"),
    ("empty.mcap", b"", "empty file"),
    ("bad.json", b"{not json", "not JSON"),
    ("list.json", b"[1, 2]", "a JSON object"),
    ("nocases.json", json.dumps({"suite": "s"}).encode(), "key 'cases'"),
    ("data.bin", bytes(range(256)), "neither an MCAP run log nor a suite summary"),
])
def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys, name, content, says):
    path = tmp_path / name
    path.write_bytes(content)
    assert main(["report", str(path)]) == 2
    err = capsys.readouterr().err
    assert says in err and "Traceback" not in err and len(err.strip().splitlines()) == 1, err


def test_missing_file_is_exit_2(tmp_path, capsys):
    assert main(["report", str(tmp_path / "nope.mcap")]) == 2
    assert "file not found" in capsys.readouterr().err


def test_without_matplotlib_the_table_then_how_to_install(iepb_log, tmp_path, capsys, monkeypatch):
    path, _ = iepb_log
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # `import matplotlib` now fails
    assert main(["report", str(path), "--out", str(tmp_path / "r")]) == 2
    out = capsys.readouterr()
    assert "final_angle_error" in out.out  # the table came first
    assert "pip install 'brake-hil[plot]'" in out.err and "Traceback" not in out.err
    assert not list(tmp_path.glob("r/*.png"))
    assert main(["report", str(path), "--no-figures"]) == 0
    capsys.readouterr()


def test_without_matplotlib_a_suite_table_then_how_to_install(summary_path, tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "matplotlib", None)
    monkeypatch.setenv("COLUMNS", "160")  # rich: a terminal this wide (the table's rows one line each)
    assert main(["report", str(summary_path), "--out", str(tmp_path / "r")]) == 2
    out = capsys.readouterr()
    assert "smc_300" in out.out and "bangbang_492" in out.out and "NOT_RUN" in out.out
    assert "pip install 'brake-hil[plot]'" in out.err and not (tmp_path / "r").exists()


def test_a_suite_case_with_a_killed_log_is_noted(summary_path, tmp_path, capsys):
    data = json.loads(summary_path.read_text())
    cut = tmp_path / "cut.mcap"
    whole = (summary_path.parent / data["cases"][0]["log"]).read_bytes()
    cut.write_bytes(whole[: len(whole) // 2])
    data["cases"] = data["cases"][:2]
    data["cases"][0]["log"] = str(cut)
    data["cases"][1]["log"] = str(summary_path.parent / data["cases"][1]["log"])
    path = tmp_path / "summary.json"
    path.write_text(json.dumps(data))
    assert main(["report", str(path), "--no-figures"]) == 0
    assert "its log was not finished" in capsys.readouterr().out


# -- suites ---------------------------------------------------------------------------------------
def write_summary(folder: Path, db, codec, controllers=("smc", "bangbang"), targets=(300.0, 400.0, 492.0)) -> Path:
    """A summary.json in the contract's format: controllers x targets, each case with a real log."""
    (folder / "logs").mkdir(parents=True, exist_ok=True)
    cases = []
    for c in controllers:
        for target in targets:
            name = f"{c}_{target:g}"
            log = folder / "logs" / f"{name}.mcap"
            write_run_log(log, db, codec, controller=c, target=target, duration=0.45)
            run = rs.load_run(log, series=False)
            metrics = {m["name"]: m["value"] for m in run.verdict["metrics"]}
            cases.append({"name": name, "profile": "bench_profiles/iepb_smc_492.toml", "profile_name": "iepb_smc_492",
                          "actuator": "iepb", "params": {"controller": c, "request.target": f"{target:g} rad"},
                          "overrides": [f"ecu.controller={c}", f"request.target={target:g} rad"],
                          "outcome": "PASS", "exit_code": 0, "error": None, "log": f"logs/{name}.mcap",
                          "wall_s": 0.5, "metrics": metrics, "units": {"final_angle_error": "rad", "overshoot": "rad",
                                                                       "settling_time": "s", "final_force": "N"},
                          "verdicts": run.verdict["verdicts"]})
    cases.append({"name": "np_492", "profile": "bench_profiles/iepb_np_492.toml", "profile_name": "iepb_np_492",
                  "actuator": "iepb", "params": {"controller": "np", "request.target": 492}, "overrides": [],
                  "outcome": "NOT_RUN", "exit_code": None, "error": None, "log": None, "wall_s": None,
                  "metrics": {}, "units": {}, "verdicts": []})
    summary = {"suite": "iepb_fig12", "suite_path": "suites/iepb_fig12.toml", "mode": "lockstep",
               "started": "2026-12-15T05:00:00+00:00", "wall_s": 3.5, "interrupted": True, "cases": cases}
    path = folder / "summary.json"
    path.write_text(json.dumps(summary, indent=1))
    return path


@pytest.fixture(scope="module")
def summary_path(tmp_path_factory, db, codec):
    return write_summary(tmp_path_factory.mktemp("suite"), db, codec)


def test_suite_plan_from_params(summary_path):
    summary = load_summary(summary_path)
    p = plan(summary, lambda case: rs.load_run(case.log, series=False))
    assert [i.controller for i in p.infos] == ["smc"] * 3 + ["bangbang"] * 3 + ["np"]
    assert [i.setpoint for i in p.infos] == [300.0, 400.0, 492.0] * 2 + [492.0]
    (e,) = p.experiments  # one grid: the same parameter keys and profile family
    assert e.varying == ["request.target"]
    assert e.error_figures == [("request.target", "final_angle_error")]
    assert e.x_unit("request.target") == "rad"
    assert e.bar_metrics == ["overshoot", "settling_time"]
    assert p.condition(p.infos[0]) == "300 rad"
    assert [(o.kind, [i.case.name for i in o.cases]) for o in e.overlays] == [
        ("controllers", ["smc_300", "bangbang_300"]), ("controllers", ["smc_400", "bangbang_400"]),
        ("controllers", ["smc_492", "bangbang_492"])]
    assert e.overlays[0].title == "iepb_fig12: 300 rad"
    assert p.notes == []  # the NOT_RUN case has no log, and needs none


def test_report_of_a_suite(summary_path, tmp_path, capsys):
    out = tmp_path / "figs"
    assert main(["report", str(summary_path), "--out", str(out), "--metric", "final_force"]) == 0
    printed = capsys.readouterr().out
    for text in ("smc_300", "bangbang_492", "NOT_RUN", "Interrupted", "final"):
        assert text in printed
    names = sorted(p.name for p in out.glob("*.png"))
    assert names == ["final_angle_error_vs_target.png", "overlay_01_iepb_fig12_300_rad.png",
                     "overlay_02_iepb_fig12_400_rad.png", "overlay_03_iepb_fig12_492_rad.png", "step_metrics.png"]
    for name in names:
        assert str(out / name) in printed
        assert_sane_png(out / name)


def test_suite_of_two_grids_is_two_experiments(summary_path, tmp_path):
    """As suites/iepb_paper.toml: a grid over target x controller (Fig. 12), one over screw friction
    x controller at 492 rad (Fig. 13): each gets its own figures, named after its grid."""
    cases = json.loads(summary_path.read_text())["cases"][:6]
    for c in cases:
        c["name"] = f"fig12-target={c['params']['request.target'].replace(' ', '')}-controller={c['params']['controller']}"
        c["log"] = str(summary_path.parent / c["log"])
    for mu, c in ((0.25, "smc"), (0.25, "bangbang"), (0.4, "smc"), (0.4, "bangbang")):
        cases.append({**cases[2 if c == "smc" else 5], "name": f"fig13-screw_friction={mu}-controller={c}",
                      "params": {"request.target": "492 rad", "plant.screw_friction": mu, "controller": c},
                      "metrics": {"final_angle_error": {"smc": -0.02, "bangbang": 4.8 if mu == 0.25 else 0.6}[c]}})
    path = tmp_path / "summary.json"
    path.write_text(json.dumps({"suite": "iepb_paper", "suite_path": "", "mode": "lockstep", "started": "",
                                "wall_s": 1.0, "interrupted": False, "cases": cases}))
    p = plan(load_summary(path), lambda case: rs.load_run(case.log, series=False))
    assert [(e.label, len(e.infos), e.varying) for e in p.experiments] == [
        ("fig12", 6, ["request.target"]), ("fig13", 4, ["plant.screw_friction"])]
    assert p.experiments[1].error_figures == [("plant.screw_friction", "final_angle_error")]
    assert p.condition(p.infos[-1]) == "screw friction=0.4"
    assert [o.title for o in p.experiments[1].overlays] == ["iepb_paper fig13: screw friction=0.25",
                                                            "iepb_paper fig13: screw friction=0.4"]
    assert main(["report", str(path), "--out", str(tmp_path / "r")]) == 0
    names = sorted(f.name for f in (tmp_path / "r").glob("*.png"))
    assert "fig12_final_angle_error_vs_target.png" in names and "fig12_step_metrics.png" in names
    assert "fig13_step_metrics.png" not in names  # its cases have no step metrics
    assert "fig13_final_angle_error_vs_screw_friction.png" in names
    assert len([n for n in names if n.startswith("overlay_")]) == 5  # 300, 400, 492 rad; friction 0.25, 0.4
    assert_sane_png(tmp_path / "r" / "fig13_final_angle_error_vs_screw_friction.png")


def test_suite_family_overlay_without_params(tmp_path, db, codec, capsys):
    cases = []
    for target in (400.0, 800.0):
        name = f"fixewb_step_{target:g}"
        write_run_log(tmp_path / f"{name}.mcap", db, codec, actuator="fixewb", controller="cascade", target=target,
                      duration=0.3)
        cases.append({"name": name, "profile": f"{name}.toml", "profile_name": name, "actuator": "fixewb",
                      "params": {}, "overrides": [], "outcome": "PASS", "exit_code": 0, "error": None,
                      "log": f"{name}.mcap", "wall_s": 1.0, "metrics": {"torque_overshoot": 1.5},
                      "units": {"torque_overshoot": "%"}, "verdicts": []})
    validation = {**cases[0], "name": "fig10-fixewb_validation_step", "profile_name": "fixewb_validation_step",
                  "metrics": {}}
    path = tmp_path / "summary.json"
    path.write_text(json.dumps({"suite": "fixewb_steps", "suite_path": "", "mode": "realtime", "started": "",
                                "wall_s": 1.0, "interrupted": False, "cases": [*cases, validation]}))
    p = plan(load_summary(path), lambda case: rs.load_run(case.log, series=False))
    e, alone = p.experiments  # the steps, and the validation run of another profile family
    assert e.varying == [SETPOINT] and [i.setpoint for i in e.infos] == [400.0, 800.0]
    assert [(o.kind, len(o.cases)) for o in e.overlays] == [("family", 2)]
    assert [i.case.name for i in alone.infos] == ["fig10-fixewb_validation_step"] and not alone.has_figures
    assert main(["report", str(path)]) == 0
    out = tmp_path / "summary_report"
    assert sorted(f.name for f in out.glob("*.png")) == ["case_fig10_fixewb_validation_step_timeseries.png",
                                                         "overlay_01_fixewb_steps_cascade_pid.png",
                                                         "step_metrics.png"]
    for f in out.glob("*.png"):
        assert_sane_png(f)


def test_summary_that_is_not_the_format_names_the_key(tmp_path):
    good = {"suite": "s", "suite_path": "", "mode": "lockstep", "started": "", "wall_s": 1.0, "interrupted": False,
            "cases": [{"name": "a", "profile": "p", "profile_name": "p", "actuator": "iepb", "params": {},
                       "overrides": [], "outcome": "PASS", "exit_code": 0, "error": None, "log": None,
                       "wall_s": None, "metrics": {"x": None}, "units": {}, "verdicts": []}]}
    assert parse_summary(good, tmp_path / "s.json").cases[0].metric("x") is None
    for change, says in ((lambda d: d["cases"][0].update(outcome="MAYBE"), "cases[0].outcome"),
                         (lambda d: d["cases"][0].pop("metrics"), "cases[0].metrics"),
                         (lambda d: d["cases"][0]["params"].update(k=[1]), "cases[0].params.k"),
                         (lambda d: d.update(mode="fast"), "key 'mode'"),
                         (lambda d: d.update(interrupted="no"), "key 'interrupted'")):
        bad = json.loads(json.dumps(good))
        change(bad)
        with pytest.raises(ValueError, match=r"not a suite summary") as exc:
            parse_summary(bad, tmp_path / "s.json")
        assert says in str(exc.value) and "s.json" in str(exc.value)


def test_param_number_and_family():
    assert param_number("450 rad") == (450.0, "rad")
    assert param_number("150 mm") == (pytest.approx(0.15), "m")
    assert param_number(0.4) == (0.4, "")
    assert param_number("0.4") == (0.4, "")
    assert param_number("smc") is None and param_number(True) is None
    assert family("fixewb_step_400") == "fixewb_step" and family("iepb_smc_492") == "iepb"
    assert family("iepb_np_492_release") == "iepb_release" and family("fixewb_step_400_paper_gains") != "fixewb_step"


# -- a real run ------------------------------------------------------------------------------------
@pytest.mark.slow
def test_report_of_a_real_hil_run(tmp_path):
    """`hil run` (ECU and plant processes, embedded bus, real time) then `hil report` on its log.

    The shipped profile passes: exit 0 (a run the machine stalled, "lost real time", is made once
    more and counted by tests/hilrun.py; a bench error any other time is a failure).
    """
    from hilrun import hil

    root = Path(__file__).resolve().parents[1]
    res = hil("run", str(root / "bench_profiles" / "iepb_smc_492.toml"), "--out", str(tmp_path), "--no-live",
              cwd=tmp_path, timeout=120)
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
    (log,) = tmp_path.glob("*.mcap")
    run = rs.load_run(log)
    assert run.controller == "smc" and run.complete and run.actuator == "iepb"
    assert run.states and run.states[0].start == 0.0
    angle, target = run.series["angle"], run.targets["angle"]
    with RunLogReader(log) as reader:  # every sensor frame from the run start on, and nothing else
        expected = [(t - run.t0_ns) / 1e9 for t, _ in reader.iter_json("/can/PLANT_Sensors") if t >= run.t0_ns]
    assert np.array_equal(angle.t, expected) and len(angle) > 100 and angle.t[0] >= 0
    assert np.nanmax(target.y) == 492.0
    first = target.t[np.isfinite(target.y)][0]
    assert first == pytest.approx(run.requests[0]["t"], abs=0.012)
    err, unit = run.metric("final_angle_error")
    assert unit == "rad" and angle.final() - 492.0 == pytest.approx(err, abs=0.02)  # series and metric agree
    res = hil("report", str(log), "--out", str(tmp_path / "r"), cwd=tmp_path, timeout=120,
              retry_lost_real_time=False)
    assert res.returncode == 0, res.stderr
    for p in (tmp_path / "r").glob("*.png"):
        assert_sane_png(p)
    assert len(list((tmp_path / "r").glob("*.png"))) == 2
