"""FMU plants (`actuator = "fmu"`, hil/plant/fmu.py): the FMPy slave against physics, the profile's checks of
every bad input, and runs through the bench (lockstep, real time) that log, judge and replay like a built-in plant.

The FMUs are built here (tests/fmu_builders.py): FMI 2.0 from Python models with pythonfmu, FMI 3.0 from our
own C with gcc.
"""

from __future__ import annotations

import hashlib
import math
import re
import shutil
import textwrap
import zipfile
from pathlib import Path

import pytest

import hil.bench.plant_log as plant_log
from hil.bench.logged_run import open_logged_run
from hil.bench.suite import load_suite
from hil.can.codec import FrameCodec, load_station_dbc
from hil.cli.main import main
from hil.errors import ProfileError
from hil.log.reader import RunLogReader
from hil.plant.base import PlantInput
from hil.plant.fmu import FmuPlant, FmuStepError
from hil.plant.sensors import dbc_sensor_defaults
from hil.profile import load_profile
from tests.fmu_builders import build_c_fmu3, build_python_fmu
from hil.plant.iepb import IepbPlant
from tests.fmu_models import FIRST_ORDER, FIRST_ORDER_C, IEPB_C, IEPB_WRAPPED
from tests.hilrun import hil

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session")
def fmus(tmp_path_factory) -> dict[str, Path]:
    out = tmp_path_factory.mktemp("fmus")
    return {"fmi2": build_python_fmu(FIRST_ORDER, out, "FirstOrder"), "fmi3": build_c_fmu3(FIRST_ORDER_C, out),
            "iepb": build_python_fmu(IEPB_WRAPPED, out, "IepbWrapped"), "iepb_c": build_c_fmu3(IEPB_C, out)}


FIRST_ORDER_TABLES = """
[plant.fmu]
path = "{fmu}"
{step}
[plant.fmu.inputs]
duty = "u_pwm"
enable = "bridge_on"

[plant.fmu.outputs]
shaft_angle = "phi_m"
speed = "omega_m"

[plant.fmu.start]
tau = 0.02
"""

HEAD = """
[profile]
actuator = "fmu"
duration = "0.6 s"

[ecu]
controller = "bangbang"
plausibility = false  # the first-order FMU has no current: a driven motor that draws none is implausible

[[requests]]
at = "0.05 s"
mode = "apply"
target = "100 rad"

[[verdicts]]
metric = "final_angle_error"
min = "0 rad"
max = "40 rad"
description = "bang-bang cuts at the target and the unloaded motor coasts past it"
"""


def first_order_profile(folder: Path, fmu: Path, *, step: str = 'step = "0.25 ms"', tables: str | None = None,
                        extra: str = "") -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    if fmu.parent != folder:
        shutil.copy(fmu, folder / fmu.name)
    text = HEAD + (tables if tables is not None else FIRST_ORDER_TABLES).format(fmu=fmu.name, step=step) + extra
    path = folder / "fmu.toml"
    path.write_text(text)
    return path


def plant_of(profile: Path) -> FmuPlant:
    p = load_profile(profile)
    return FmuPlant(fmu=p.plant.fmu, frame_period=p.plant.frame_period)


# ---------------------------------------------------------------- the plant alone, against physics

@pytest.mark.parametrize("version", ["fmi2", "fmi3"])
def test_first_order_fmu_follows_its_analytic_step_response(fmus, tmp_path, version):
    plant = plant_of(first_order_profile(tmp_path, fmus[version]))
    try:
        K, tau, u = 1000.0, 0.02, 0.5  # K the FMU's start value, tau the profile's [plant.fmu.start]
        for k in range(1, 301):
            s = plant.step(PlantInput(duty=u, enable=True), 1e-3)
            t = k * 1e-3
            assert s.speed == pytest.approx(K * u * (1 - math.exp(-t / tau)), rel=1e-9, abs=1e-9)
            assert s.shaft_angle == pytest.approx(K * u * (t - tau * (1 - math.exp(-t / tau))), rel=1e-9, abs=1e-9)
        assert plant.steps == 4 * 300  # 0.25 ms steps, whole per frame
        w = s.speed
        s = plant.step(PlantInput(duty=0.9, enable=False), 1e-3)  # the bridge open: no drive, the speed decays
        assert s.speed == pytest.approx(w * math.exp(-1e-3 / tau), rel=1e-9)
        assert s.current == 0.0 and s.clamp_force == 0.0  # not mapped
    finally:
        plant.close()
    assert plant._slave is None and plant._dir is None


def test_scale_converts_the_fmus_unit_and_a_frame_is_whole_steps(fmus, tmp_path):
    tables = FIRST_ORDER_TABLES + "\n[plant.fmu.scale]\nshaft_angle = 0.0174533\n"
    plant = plant_of(first_order_profile(tmp_path, fmus["fmi3"], tables=tables))
    ref = plant_of(first_order_profile(tmp_path / "ref", fmus["fmi3"]))
    try:
        for _ in range(50):
            s, r = plant.step(PlantInput(0.3, True), 1e-3), ref.step(PlantInput(0.3, True), 1e-3)
        assert s.shaft_angle == pytest.approx(r.shaft_angle * 0.0174533, rel=1e-12)
        assert s.speed == r.speed
        with pytest.raises(ValueError, match="whole number"):
            plant.step(PlantInput(0.3, True), 0.6e-3)
    finally:
        plant.close()
        ref.close()


@pytest.mark.parametrize("version", ["fmi2", "fmi3"])
def test_a_failing_dostep_is_a_bench_error_with_the_fmus_own_message(fmus, tmp_path, version):
    plant = plant_of(first_order_profile(tmp_path, fmus[version], extra="fail_at = 0.0105\n"))
    try:
        with pytest.raises(FmuStepError) as e:
            for _ in range(20):
                plant.step(PlantInput(0.5, True), 1e-3)
        assert e.value.exit_code == 3
        assert "winding model diverged at t = 0.0105 s" in str(e.value) and "doStep" in str(e.value)
    finally:
        plant.close()


def test_a_plant_fault_reaches_the_fmu_through_its_mapped_parameter(fmus, tmp_path):
    tables = FIRST_ORDER_TABLES + '\n[plant.fmu.parameters]\nsupply_voltage = "K"\n'
    plant = plant_of(first_order_profile(tmp_path, fmus["fmi2"], tables=tables))
    try:
        assert plant.params.supply_voltage == 1000.0  # read from the FMU
        plant.set_params(supply_voltage=500.0)
        for _ in range(400):
            s = plant.step(PlantInput(1.0, True), 1e-3)
        assert s.speed == pytest.approx(500.0, rel=1e-6)  # K u at steady state: the FMU took the new K
    finally:
        plant.close()


# ---------------------------------------------------------------- the profile: every bad input is exit 2

def _rezip(src: Path, dst: Path, drop=lambda n: False, edit=lambda n, d: d) -> Path:
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for n in zin.namelist():
            if not drop(n):
                zout.writestr(n, edit(n, zin.read(n)))
    return dst


def _bad_files(fmus: dict[str, Path], folder: Path) -> dict[str, Path]:
    folder.mkdir(parents=True, exist_ok=True)
    src = fmus["fmi2"]
    corrupt = folder / "corrupt.fmu"
    data = bytearray(src.read_bytes())
    with zipfile.ZipFile(src) as zf:  # flip bytes inside the shared library's compressed data: its CRC fails
        info = zf.getinfo(next(n for n in zf.namelist() if n.startswith("binaries/linux64/")))
    data[info.header_offset + 200:info.header_offset + 260] = bytes(60)
    corrupt.write_bytes(bytes(data))
    truncated = folder / "truncated.fmu"
    truncated.write_bytes(src.read_bytes()[:4000])
    text = folder / "notes.fmu"
    text.write_text("this is not an FMU\n")
    no_md = _rezip(src, folder / "nomd.fmu", drop=lambda n: n == "modelDescription.xml")
    win_only = _rezip(src, folder / "win_only.fmu", drop=lambda n: n.startswith("binaries/linux64"))
    me_only = _rezip(fmus["fmi3"], folder / "me_only.fmu", edit=lambda n, d: re.sub(
        rb"<CoSimulation [^>]*/>", b'<ModelExchange modelIdentifier="FirstOrder3"/>', d)
        if n == "modelDescription.xml" else d)
    return {"corrupt": corrupt, "truncated": truncated, "text": text, "nomd": no_md, "win_only": win_only,
            "me_only": me_only}


@pytest.mark.parametrize(("name", "fragment"), [
    ("corrupt", "corrupt zip"),
    ("truncated", "not a zip file"),
    ("text", "not a zip file"),
    ("nomd", "without modelDescription.xml: not an FMU"),
    ("win_only", "has no binary for this platform (linux64); it has: win64"),
    ("me_only", "offers model exchange only"),
])
def test_an_fmu_file_that_cannot_run_is_refused_naming_the_path_key(fmus, tmp_path, name, fragment):
    bad = _bad_files(fmus, tmp_path / "bad")[name]
    profile = first_order_profile(tmp_path / "bad", bad)
    with pytest.raises(ProfileError) as e:
        load_profile(profile)
    assert e.value.key == "plant.fmu.path"
    assert fragment in str(e.value)


@pytest.mark.parametrize(("old", "new", "key", "fragments"), [
    ('shaft_angle = "phi_m"', 'shaft_angle = "phi"', "plant.fmu.outputs.shaft_angle",
     ("has no variable 'phi'", "nearest: phi_m")),
    ('shaft_angle = "phi_m"', 'shaft_angle = "u_pwm"', "plant.fmu.outputs.shaft_angle",
     ("u_pwm is an input of the FMU, not an output", "phi_m, omega_m, i_m")),
    ('duty = "u_pwm"', 'duty = "phi_m"', "plant.fmu.inputs.duty",
     ("phi_m is an output of the FMU, not an input", "u_pwm, bridge_on")),
    ('speed = "omega_m"', 'speed = "label"', "plant.fmu.outputs.speed", ("label is a String variable, not a number",)),
    ('duty = "u_pwm"', 'duty = "bridge_on"', "plant.fmu.inputs.duty", ("bridge_on is a Boolean input",)),
    ('duty = "u_pwm"\n', "", "plant.fmu.inputs.duty", ("missing",)),
    ("tau = 0.02", 'tau = "fast"', "plant.fmu.start.tau", ("got str 'fast'",)),
    ("tau = 0.02", "tua = 0.02", "plant.fmu.start.tua", ("has no variable 'tua'", "nearest: tau")),
    ("tau = 0.02", "phi_m = 1.0", "plant.fmu.start.phi_m", ("without a start value to set",)),
    ('step = "0.25 ms"', 'step = "0.3 ms"', "plant.fmu.step", ("does not divide the frame period",)),
    ('step = "0.25 ms"', 'stepp = "0.25 ms"', "plant.fmu.stepp", ("unknown key",)),
    ('speed = "omega_m"', 'torque = "omega_m"', "plant.fmu.outputs.torque", ("not a bench output",)),
    ('path = "FirstOrder.fmu"', 'path = "Missing.fmu"', "plant.fmu.path", ("does not exist",)),
    ('path = "FirstOrder.fmu"', 'path = "../FirstOrder.fmu"', "plant.fmu.path", ("outside the profile's folder",)),
])
def test_a_bad_mapping_is_one_line_naming_the_key_and_what_the_fmu_offers(fmus, tmp_path, old, new, key, fragments):
    profile = first_order_profile(tmp_path, fmus["fmi2"])
    shutil.copy(fmus["fmi2"], tmp_path.parent / "FirstOrder.fmu")
    text = profile.read_text()
    assert old in text
    profile.write_text(text.replace(old, new, 1))
    with pytest.raises(ProfileError) as e:
        load_profile(profile)
    assert e.value.key == key, str(e.value)
    for f in fragments:
        assert f in str(e.value)


def test_log_of_a_non_numeric_variable_is_refused(fmus, tmp_path):
    profile = first_order_profile(tmp_path, fmus["fmi2"], step='log = ["omega_m", "label"]')
    with pytest.raises(ProfileError, match="label is a String variable") as e:
        load_profile(profile)
    assert e.value.key == "plant.fmu.log"


def test_a_plant_fault_needs_its_parameter_mapped_and_a_built_in_plant_has_no_fmu(fmus, tmp_path):
    fault = '\n[[faults]]\nkind = "supply_sag"\nstart = "0.2 s"\nvoltage = "10 V"\n'
    profile = first_order_profile(tmp_path, fmus["fmi2"], extra=fault)
    with pytest.raises(ProfileError, match="supply_voltage, which the FMU plant does not map") as e:
        load_profile(profile)
    assert e.value.key == "faults[0].kind"
    tables = FIRST_ORDER_TABLES + '\n[plant.fmu.parameters]\nsupply_voltage = "K"\n'
    ok = load_profile(first_order_profile(tmp_path / "ok", fmus["fmi2"], tables=tables, extra=fault))
    assert ok.faults[0].kind == "supply_sag" and ok.plant.fmu.parameters == {"supply_voltage": "K"}
    tables = FIRST_ORDER_TABLES + '\n[plant.fmu.parameters]\nsupply_voltage = "phi_m"\n'
    with pytest.raises(ProfileError, match="cannot change mid-run"):
        load_profile(first_order_profile(tmp_path / "out", fmus["fmi2"], tables=tables))
    iepb = tmp_path / "iepb.toml"
    iepb.write_text(profile.read_text().replace('actuator = "fmu"', 'actuator = "iepb"'))
    with pytest.raises(ProfileError, match="built-in model") as e:
        load_profile(iepb)
    assert e.value.key == "plant.fmu"


def test_bad_input_is_exit_2_with_one_line(fmus, tmp_path, capsys):
    profile = first_order_profile(tmp_path, fmus["fmi3"])
    profile.write_text(profile.read_text().replace('shaft_angle = "phi_m"', 'shaft_angle = "phi_n"'))
    assert main(["check", str(profile)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "plant.fmu.outputs.shaft_angle" in err[0] and "nearest: phi_m" in err[0]


# ---------------------------------------------------------------- what the profile gives

def test_without_a_clamp_force_output_the_force_role_is_absent_and_sensors_follow_the_dbc(fmus, tmp_path):
    p = load_profile(first_order_profile(tmp_path, fmus["fmi2"]))
    assert not p.station.has("force")
    roles = p.station.role_map()
    codec = FrameCodec(load_station_dbc(p.station.dbc, roles), roles)
    specs = dbc_sensor_defaults(codec)
    sig = codec.db.get_message_by_name("PLANT_Sensors").get_signal_by_name("ShaftAngle")
    assert specs["shaft_angle"].resolution == sig.scale == 0.001
    assert (specs["shaft_angle"].range_min, specs["shaft_angle"].range_max) == (sig.minimum, sig.maximum)
    cur = codec.db.get_message_by_name("PLANT_Sensors").get_signal_by_name("MotorCurrent")
    assert specs["motor_current"].resolution == cur.scale
    assert specs["clamp_force"].resolution == 0.0  # the force role is absent: nobody reads it


def test_start_values_are_set_and_monte_carlo_keys(fmus, tmp_path):
    profile = first_order_profile(tmp_path, fmus["fmi3"])
    p = load_profile(profile, ["plant.fmu.start.tau=0.05", 'plant.fmu.start."screw.mu"=0.4'])
    assert p.plant.fmu.start == {"tau": 0.05, "screw.mu": 0.4}
    with pytest.raises(ProfileError, match="nearest: tau") as e:
        load_profile(profile, ["plant.fmu.start.tua=0.05"])
    assert "--set plant.fmu.start.tua=0.05" in str(e.value)
    suite = tmp_path / "mc.toml"
    suite.write_text(textwrap.dedent(f"""\
        [[montecarlo]]
        profile = "{profile.name}"
        name = "mc"
        samples = 4
        seed = 3
        [montecarlo.vary]
        "plant.fmu.start.tau" = {{ dist = "uniform", low = 0.01, high = 0.03 }}
        'plant.fmu.start."screw.mu"' = {{ dist = "normal", mean = 0.25, sd = 0.02 }}
        """))
    cases = load_suite(suite).cases
    assert len(cases) == 4 and all(0.01 <= c.params["plant.fmu.start.tau"] <= 0.03 for c in cases)
    for c in cases:  # each case's overrides load, and reach the FMU's start values
        items = [f"{k}={v!r}" for k, v in c.params.items()]
        got = load_profile(profile, items).plant.fmu.start
        assert got["tau"] == c.params["plant.fmu.start.tau"] and got["screw.mu"] == c.params[
            'plant.fmu.start."screw.mu"']


def test_hil_check_lists_the_fmus_variables_and_the_mapping(fmus, tmp_path, capsys):
    assert main(["check", str(first_order_profile(tmp_path, fmus["fmi3"]))]) == 0
    out = capsys.readouterr().out
    assert "plant: FMU FirstOrder3 (FirstOrder3.fmu), FMI 3.0 co-simulation" in out
    assert "step 0.25 ms (4 per 1 ms frame)" in out
    rows = {line.split()[0]: line for line in out.splitlines() if line.startswith("  ") and len(line.split()) >= 5}
    assert rows["phi_m"].split()[1:4] == ["output", "Float64", "rad"] and "outputs.shaft_angle" in rows["phi_m"]
    assert rows["tau"].split()[1:5] == ["parameter", "Float64", "s", "0.05"] and "start = 0.02" in rows["tau"]
    assert "inputs.enable" in rows["bridge_on"] and "  force " not in out  # the force role is absent


# ---------------------------------------------------------------- through the bench

def _final_angle(log: Path) -> float:
    with RunLogReader(log) as r:
        return [o for _, o in r.iter_json("/can/PLANT_Sensors")][-1]["ShaftAngle"]


IEPB_TABLES = """
[plant.fmu]
path = "{fmu}"
log = ["omega_m", "stage"]

[plant.fmu.inputs]
duty = "u_pwm"
enable = "bridge_on"

[plant.fmu.outputs]
shaft_angle = "phi_m"
speed = "omega_m"
current = "i_m"
clamp_force = "F_clamp"
stage = "stage"
"""

#: a drive through every stage: apply, short (self-locking), release, open bridge, re-apply, return, end stop
DRIVE = ((0.0, 1.0, True), (0.6, 0.0, True), (0.7, -1.0, True), (1.0, 0.0, False), (1.1, 0.3, True),
         (1.3, 0.0, True), (1.4, -1.0, True), (1.9, 0.0, False))


def test_the_independent_iepb_fmu_follows_the_built_in_iepb_open_loop(fmus, tmp_path):
    """IEPB_C is the IEPB's physics written again in C from docs/parameters.md, with its own integrator (RK4 at
    1 us, stick/slip by the friction band), FMI 3.0: against IepbPlant on a drive through every stage, each
    frame's angle and force agree within the sensors' resolution (0.001 rad, 0.1 N)."""
    shutil.copy(fmus["iepb_c"], tmp_path / "IepbC.fmu")
    (tmp_path / "p.toml").write_text(HEAD + IEPB_TABLES.format(fmu="IepbC.fmu"))
    fmu, ref = plant_of(tmp_path / "p.toml"), IepbPlant()
    stages = set()
    try:
        worst_angle = worst_force = 0.0
        for k in range(2200):
            _, duty, enable = [x for x in DRIVE if x[0] <= k * 1e-3 + 1e-12][-1]
            a, b = fmu.step(PlantInput(duty, enable), 1e-3), ref.step(PlantInput(duty, enable), 1e-3)
            worst_angle = max(worst_angle, abs(a.shaft_angle - b.shaft_angle))
            worst_force = max(worst_force, abs(a.clamp_force - b.clamp_force))
            assert a.stage == b.stage, k
            stages.add(b.stage)
    finally:
        fmu.close()
    assert stages == {0, 1, 2, 3, 4}
    assert worst_angle < 0.001 and worst_force < 0.1, (worst_angle, worst_force)
    assert b.shaft_angle == -3.0  # the end stop


@pytest.mark.slow
def test_an_fmu_of_the_iepbs_physics_ends_where_the_iepb_does_on_iepb_smc_492(fmus, tmp_path):
    """iepb_smc_492 in lockstep on `actuator = "iepb"` and on two FMUs of its physics: IEPB_C (independent: our
    C from the equations, FMI 3.0) and IEPB_WRAPPED (the bench's own model inside a pythonfmu FMU, FMI 2.0: the
    physics held equal, the FMU path tested). Each ends at the IEPB's final angle within the angle sensor's
    resolution (0.001 rad); the FMU run logs its variables, attaches the FMU and re-runs from the log alone."""
    src = (ROOT / "bench_profiles" / "iepb_smc_492.toml").read_text()
    for key, fmu in (("c", "IepbC.fmu"), ("wrapped", "IepbWrapped.fmu")):
        shutil.copy(fmus["iepb_c" if key == "c" else "iepb"], tmp_path / fmu)
        (tmp_path / f"{key}.toml").write_text(src.replace('actuator = "iepb"', 'actuator = "fmu"')
                                              + IEPB_TABLES.format(fmu=fmu))
    (tmp_path / "iepb.toml").write_text(src)
    logs = {}
    for name in ("c", "wrapped", "iepb"):
        res = hil("run", f"{name}.toml", "--lockstep", "--log", f"{name}.mcap", cwd=tmp_path)
        assert res.returncode == 0, res.stdout + res.stderr
        logs[name] = tmp_path / f"{name}.mcap"
    final = {k: _final_angle(v) for k, v in logs.items()}
    assert abs(final["c"] - final["iepb"]) <= 0.001 and abs(final["wrapped"] - final["iepb"]) <= 0.001, final
    assert final["iepb"] == pytest.approx(492.0, abs=0.5)
    with RunLogReader(logs["c"]) as r:
        meta = r.metadata["hil"]
        assert meta["fmu.name"] == "IepbC" and meta["fmu.fmi_version"] == "3.0"
        assert meta["fmu.attached"] == "true"
        assert [n for n, m, _ in r.attachments if m == "application/x-fmu"] == ["IepbC.fmu"]
        fmu_topic = [o for _, o in r.iter_json("/plant/fmu")]
        truth = [o for _, o in r.iter_json("/plant/truth")]
    assert len(fmu_topic) == len(truth) == 160  # every truth period of 1.6 s
    assert fmu_topic[-1]["stage"] == truth[-1]["Stage"] == 2
    info = hil("info", "c.mcap", cwd=tmp_path)
    assert "IepbC (FMI 3.0, by brake-hil tests" in info.stdout
    # the log alone re-runs: the FMU comes back from its attachment, its original gone
    (tmp_path / "IepbC.fmu").unlink()
    with open_logged_run(logs["c"]) as run:
        assert run.profile.plant.fmu.info.sha256 == meta["fmu.sha256"]
        assert run.profile.plant.fmu.path.name == "IepbC.fmu"


@pytest.mark.slow
def test_an_fmi3_fmu_runs_in_lockstep_in_both_engines_and_a_failing_one_ends_as_error(fmus, tmp_path):
    first_order_profile(tmp_path, fmus["fmi3"], step='step = "0.25 ms"\nlog = ["omega_m"]')
    for engine in ("turns", "processes"):
        res = hil("run", "fmu.toml", "--lockstep", "--engine", engine, "--log", f"{engine}.mcap", cwd=tmp_path)
        assert res.returncode == 0, res.stdout + res.stderr
    assert _final_angle(tmp_path / "turns.mcap") == _final_angle(tmp_path / "processes.mcap")
    before = set(Path("/tmp").glob("hil-fmu-*"))
    for engine in ("turns", "processes"):  # in the bench's process, and in the plant's own
        res = hil("run", "fmu.toml", "--lockstep", "--engine", engine, "--set", "plant.fmu.start.fail_at=0.3",
                  "--log", f"fail-{engine}.mcap", cwd=tmp_path)
        assert res.returncode == 3, res.stdout + res.stderr
        assert "winding model diverged at t = 0.3000 s" in " ".join((res.stdout + res.stderr).split())
        with RunLogReader(tmp_path / f"fail-{engine}.mcap") as r:
            assert r.complete
            verdict = [o for _, o in r.iter_json("/bench/verdict")][-1]
        assert verdict["outcome"] == "ERROR" and verdict["exit_code"] == 3 and "diverged" in verdict["error"]
    assert set(Path("/tmp").glob("hil-fmu-*")) <= before  # the instance freed, its folder removed


@pytest.mark.slow
def test_an_fmu_plant_runs_in_real_time(fmus, tmp_path):
    first_order_profile(tmp_path, fmus["fmi3"])
    res = hil("run", "fmu.toml", "--no-live", "--log", "rt.mcap", cwd=tmp_path)
    assert res.returncode == 0, res.stdout + res.stderr
    with RunLogReader(tmp_path / "rt.mcap") as r:
        assert r.metadata["hil"]["mode"] == "realtime" and r.metadata["hil"]["fmu.name"] == "FirstOrder3"
    final = _final_angle(tmp_path / "rt.mcap")
    assert 100.0 <= final <= 140.0, (final, res.stdout)  # bang-bang: cut at 100 rad, the unloaded motor coasts


def test_an_fmu_over_the_attach_limit_is_kept_by_its_sha256(fmus, tmp_path, monkeypatch):
    p = load_profile(first_order_profile(tmp_path, fmus["fmi2"]))
    attachments, meta = plant_log.fmu_log_parts(p)
    assert [(n, m) for n, m, _ in attachments] == [("FirstOrder.fmu", "application/x-fmu")]
    assert attachments[0][2] == fmus["fmi2"].read_bytes()
    monkeypatch.setattr(plant_log, "ATTACH_LIMIT", 1000)
    attachments, meta = plant_log.fmu_log_parts(p)
    assert attachments == [] and meta["fmu.attached"] == "false"
    assert meta["fmu.sha256"] == hashlib.sha256(fmus["fmi2"].read_bytes()).hexdigest()


def test_a_log_that_keeps_only_the_sha256_re_runs_from_the_original_path_while_it_matches(fmus, tmp_path,
                                                                                            monkeypatch, capsys):
    """Above the attach limit (here lowered to 1 kB) the log keeps the FMU's SHA-256 and path: a re-run from
    the log alone takes the file there while its SHA-256 matches, and says which file is missing once not."""
    profile = first_order_profile(tmp_path, fmus["fmi3"])
    monkeypatch.setattr(plant_log, "ATTACH_LIMIT", 1000)
    log = tmp_path / "run.mcap"
    assert main(["run", str(profile), "--lockstep", "--no-live", "--log", str(log)]) == 0
    capsys.readouterr()
    with RunLogReader(log) as r:
        assert r.metadata["hil"]["fmu.attached"] == "false"
        assert not [n for n, m, _ in r.attachments if m == "application/x-fmu"]
    with open_logged_run(log) as run:
        assert run.profile.plant.fmu.info.sha256 == hashlib.sha256(fmus["fmi3"].read_bytes()).hexdigest()
    (tmp_path / fmus["fmi3"].name).write_bytes(fmus["fmi2"].read_bytes())  # another FMU at that path now
    with pytest.raises(ProfileError, match="does not exist"):
        with open_logged_run(log):
            pass
