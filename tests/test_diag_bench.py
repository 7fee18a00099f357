"""The bench's end-of-run DTC read: the [diag] section, dtcs verdicts, and runs judging the ECU's DTCs.

(The UDS client, the ISO-TP links and the virtual ECU's server have their own tests:
test_diag_client.py, test_uds_server.py.)
"""

from __future__ import annotations

import math
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from ecu_sim.uds import DTC_OF_FAULT, REQUEST_ID, RESPONSE_ID
from hil.bench.dtc_read import diag_for
from hil.bench.junit import junit_tree
from hil.bench.verdicts import evaluate
from hil.can.codec import load_dbc
from hil.can.embedded import start_embedded_bus_process
from hil.errors import ProfileError
from hil.log.reader import RunLogReader
from hil.profile import load_profile
from hil.sections import VIRTUAL_ECU_REQUEST_ID, VIRTUAL_ECU_RESPONSE_ID, DiagSection, VerdictSpec
from tests.hilrun import hil

ROOT = Path(__file__).resolve().parent.parent
FOREIGN_ECU = ROOT / "tests" / "foreign_ecu" / "ecu.py"
HEAD = """
[profile]
duration = "0.3 s"

[[requests]]
at = "0.05 s"
mode = "apply"
target = "300 rad"
"""
C1100_87 = DTC_OF_FAULT["SENSOR_TIMEOUT"]


def write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "p.toml"
    p.write_text(textwrap.dedent(HEAD) + textwrap.dedent(text))
    return p


# ------------------------------------------------------------------ the section

def test_the_sections_defaults_are_the_virtual_ecus_ids():
    assert (VIRTUAL_ECU_REQUEST_ID, VIRTUAL_ECU_RESPONSE_ID) == (REQUEST_ID, RESPONSE_ID)
    assert diag_for(None, ecu_internal=True) == DiagSection()
    assert diag_for(None, ecu_internal=False) is None
    given = DiagSection(request_id=0x7E0, response_id=0x7E8)
    assert diag_for(given, ecu_internal=False) is given


def test_a_diag_section_is_read_with_its_keys(tmp_path):
    p = load_profile(write(tmp_path, """
        [diag]
        request_id = 0x7E0
        response_id = 0x18DAF110
        padding = 0xCC
        fd = true
        timeout = "500 ms"
        """))
    assert p.diag == DiagSection(0x7E0, 0x18DAF110, 0xCC, True, 0.5)
    assert load_profile(write(tmp_path, "")).diag is None
    assert load_profile(write(tmp_path, "[diag]\n")).diag == DiagSection()


def test_a_dbc_may_declare_the_diagnostic_messages_on_the_uds_ids(tmp_path):
    """The bench's DBC with a diagnostic request/response pair on the [diag] IDs, as real DBCs often have
    (tests/byo_ecu's does): not a clash."""
    dbc = (ROOT / "dbc" / "brake_hil.dbc").read_text()
    dbc += ("\nBO_ 2564428017 EPB_DiagRequest: 8 BENCH\n SG_ DiagData : 0|64@1+ (1,0) [0|0] \"\" ECU\n"
            "\nBO_ 2564485392 EPB_DiagResponse: 8 ECU\n SG_ DiagData : 0|64@1+ (1,0) [0|0] \"\" BENCH\n")
    (tmp_path / "with_diag.dbc").write_text(dbc)
    assert {0x18DA10F1, 0x18DAF110} <= {m.frame_id for m in load_dbc(tmp_path / "with_diag.dbc").messages}
    p = load_profile(write(tmp_path, '[station]\ndbc = "with_diag.dbc"\n[diag]\nrequest_id = 0x18DA10F1\n'
                           'response_id = 0x18DAF110\n'))
    assert p.diag == DiagSection()


@pytest.mark.parametrize("body, key, says", [
    ("request_id = 0x20000000", "diag.request_id", "0..0x1FFFFFFF"),
    ("request_id = \"0x7E0\"", "diag.request_id", "an integer"),
    ("response_id = -1", "diag.response_id", "0..0x1FFFFFFF"),
    ("padding = 256", "diag.padding", "a byte 0..0xFF"),
    ("fd = 1", "diag.fd", "true or false"),
    ("timeout = \"0 s\"", "diag.timeout", "at least"),
    ("request_id = 0x7E8\nresponse_id = 0x7E8", "diag.response_id", "two different CAN IDs"),
    ("addressing = \"normal\"", "diag.addressing", "one of clear_at_start, fd, padding, request_id, response_id, timeout"),
])
def test_a_bad_diag_section_is_exit_2_naming_the_key(tmp_path, body, key, says):
    path = write(tmp_path, "[diag]\n" + body + "\n")
    with pytest.raises(ProfileError) as ei:
        load_profile(path)
    text = str(ei.value)
    assert ei.value.exit_code == 2 and "\n" not in text
    assert str(path) in text and f"'{key}'" in text and says in text, text


# ------------------------------------------------------------------ dtcs verdicts

def test_dtcs_verdicts_take_a_code_or_a_list_in_any_written_form(tmp_path):
    p = load_profile(write(tmp_path, """
        [[verdicts]]
        metric = "dtcs"
        includes = 0x510087
        [[verdicts]]
        metric = "dtcs"
        includes = ["C1100-87", "C11100"]
        excludes = "0x510287"
        """))
    assert [(v.includes, v.excludes) for v in p.verdicts] == [((0x510087,), None),
                                                              ((0x510087, 0xC11100), (0x510287,))]


@pytest.mark.parametrize("body, key, says", [
    ('metric = "dtcs"\nmax = 1', "verdicts[0].max", "includes and/or excludes"),
    ('metric = "dtcs"\nequals = 1', "verdicts[0].equals", "includes and/or excludes"),
    ('metric = "dtcs"', "verdicts[0].includes", "includes and/or excludes"),
    ('metric = "dtcs"\nincludes = []', "verdicts[0].includes", "a DTC or a list"),
    ('metric = "dtcs"\nincludes = "C9100-87"', "verdicts[0].includes", "SAE letter form"),
    ('metric = "dtcs"\nexcludes = 0x1000000', "verdicts[0].excludes", "0..0xFFFFFF"),
    ('metric = "dtcs"\nincludes = 0x510087\nexcludes = "C1100-87"', "verdicts[0].excludes", "in one of them"),
    ('metric = "peak_current"\nincludes = 0x510087', "verdicts[0].includes", 'metric = "dtcs" only'),
    ('metric = "ecu_fault_code"\nexcludes = 0x510087', "verdicts[0].excludes", 'metric = "dtcs" only'),
])
def test_a_bad_dtcs_verdict_is_exit_2_naming_the_key(tmp_path, body, key, says):
    path = write(tmp_path, "[[verdicts]]\n" + body + "\n")
    with pytest.raises(ProfileError) as ei:
        load_profile(path)
    text = str(ei.value)
    assert ei.value.exit_code == 2 and "\n" not in text
    assert str(path) in text and f"'{key}'" in text and says in text, text


def test_includes_needs_every_code_and_excludes_none():
    inc = VerdictSpec(metric="dtcs", includes=(C1100_87,))
    exc = VerdictSpec(metric="dtcs", excludes=(0x510287,))
    got = {"dtcs": [C1100_87, 0x510287]}
    a, b = evaluate((inc, exc), got)
    assert a.passed and not b.passed
    assert a.codes == ("C1100-87", "C1102-87") and a.limits_text() == "includes C1100-87"
    a, b = evaluate((inc, exc), {"dtcs": []})
    assert not a.passed and b.passed and a.codes == ()


def test_includes_any_needs_one_of_its_codes():
    any_ = VerdictSpec(metric="dtcs", includes_any=(C1100_87, 0x510187))
    (a,) = evaluate((any_,), {"dtcs": [0x510187]})
    (b,) = evaluate((any_,), {"dtcs": [0x510287]})
    (c,) = evaluate((any_,), {"dtcs": []})
    assert a.passed and not b.passed and not c.passed
    assert a.limits_text() == "includes any of C1100-87, C1101-87"
    assert a.as_dict()["includes_any"] == ("C1100-87", "C1101-87")
    (d,) = evaluate((VerdictSpec(metric="dtcs", includes=(C1100_87,)),), {"dtcs": [C1100_87]})
    assert "includes_any" not in d.as_dict()  # the records of other verdicts are as they were


def test_includes_any_is_read_and_checked_against_excludes(tmp_path):
    p = load_profile(write(tmp_path, """
        [[verdicts]]
        metric = "dtcs"
        includes_any = ["C1100-87", 0x510187]
        """))
    assert p.verdicts[0].includes_any == (0x510087, 0x510187)
    path = write(tmp_path, '[[verdicts]]\nmetric = "dtcs"\nincludes_any = 0x510087\nexcludes = "C1100-87"\n')
    with pytest.raises(ProfileError) as ei:
        load_profile(path)
    assert "'verdicts[0].excludes'" in str(ei.value) and "in one of them" in str(ei.value)


def test_dtcs_not_read_fail_with_the_reason():
    why = "no UDS response in 0.2 s to read DTCs (0x19 0x02) (request ID 0x700, response ID 0x708)"
    (r,) = evaluate((VerdictSpec(metric="dtcs", excludes=(C1100_87,)),), {}, dtc_error=why)
    assert not r.passed and r.detail == why and r.codes is None and math.isnan(r.value)
    line = junit_tree({"cases": [{"name": "c", "outcome": "FAIL", "verdicts": [r.as_dict()]}]})
    text = "".join(line.getroot().itertext())
    assert "dtcs = not read (no UDS response in 0.2 s" in text and "excludes C1100-87" in text


# ------------------------------------------------------------------ runs

def _dtcs_logged(log: Path) -> list[dict]:
    with RunLogReader(log) as r:
        return [v for _t, v in r.iter_json("/diag/dtcs")]


@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_a_fault_profile_judges_the_dtc_of_its_fault_code(tmp_path, mode):
    log = tmp_path / "run.mcap"
    # real time: the profile's reaction-time limits widened, this shared machine may be loaded
    flags = ["--lockstep"] if mode == "lockstep" else ["--set", "verdicts[1].max=1 s", "--set", "verdicts[2].max=1 s"]
    res = hil("run", "bench_profiles/fault_frames_stop_sensors.toml", *flags, "--log", str(log), cwd=ROOT,
              timeout=180, logs=tmp_path)
    out = res.stdout + res.stderr
    assert res.returncode == 0, out[-1500:]
    assert "includes C1100-87" in out and "C1100-87" in out
    (readout,) = _dtcs_logged(log)
    assert readout["error"] is None and C1100_87 in readout["confirmed_or_failed"]
    (rec,) = [d for d in readout["dtcs"] if d["code"] == C1100_87]
    assert rec["code_str"] == "C1100-87" and rec["status"] == 0x2F and rec["status_bits"]["confirmedDTC"]
    with RunLogReader(log) as r:
        verdict = [v for _t, v in r.iter_json("/bench/verdict")][-1]
    (entry,) = [m for m in verdict["metrics"] if m["name"] == "dtcs"]
    assert entry["value"] == readout["confirmed_or_failed"] and "C1100-87" in entry["codes"]


def test_an_ecu_that_does_not_answer_fails_the_dtcs_verdict_and_the_run_ends_cleanly(tmp_path):
    """tests/foreign_ecu/ecu.py closes the loop on the bench's DBC but has no UDS: nobody answers."""
    path = write(tmp_path, """
        [diag]
        request_id = 0x18DA10F1
        response_id = 0x18DAF110
        timeout = "200 ms"

        [[verdicts]]
        metric = "dtcs"
        excludes = "C1100-87"
        """)
    log = tmp_path / "run.mcap"
    with start_embedded_bus_process() as server:
        ecu = subprocess.Popen([sys.executable, str(FOREIGN_ECU), "-i", "remote", "-c", server.url,
                                "--sensor-timeout", "0.15"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                               stdin=subprocess.DEVNULL, text=True)
        try:
            res = hil("run", str(path), "--ecu", "external", "--bus", f"remote:{server.url}", "--log", str(log),
                      "--no-live", cwd=ROOT, timeout=120, logs=tmp_path)
        finally:
            ecu.send_signal(signal.SIGINT)
            try:
                ecu.communicate(timeout=10)
            except subprocess.TimeoutExpired:
                ecu.kill()
                ecu.communicate()
    out = res.stdout + res.stderr
    assert res.returncode == 1, out[-1500:]
    assert "no UDS response in 0.2 s to read DTCs" in out and "request ID 0x18da10f1" in out
    (readout,) = _dtcs_logged(log)
    assert readout["dtcs"] == [] and readout["error"].startswith("no UDS response in 0.2 s")


def test_an_external_ecu_without_diag_cannot_have_a_dtcs_verdict(tmp_path):
    path = write(tmp_path, """
        [[verdicts]]
        metric = "dtcs"
        excludes = "C1100-87"
        """)
    res = hil("run", str(path), "--ecu", "external", "--log", str(tmp_path / "x.mcap"), cwd=ROOT, timeout=60)
    out = res.stdout + res.stderr
    assert res.returncode == 2, out[-1500:]
    assert str(path) in out and "[diag]" in out and "dtcs verdict" in out


def test_an_ecu_killed_by_the_profile_is_not_asked_and_its_dtcs_verdict_fails(tmp_path):
    path = write(tmp_path, """
        [[faults]]
        kind = "kill"
        target = "ecu"
        start = "0.1 s"

        [[verdicts]]
        metric = "dtcs"
        excludes = "C1100-87"
        """)
    log = tmp_path / "run.mcap"
    res = hil("run", str(path), "--log", str(log), "--no-live", cwd=ROOT, timeout=120, logs=tmp_path)
    out = res.stdout + res.stderr
    assert res.returncode == 1, out[-1500:]
    assert "not asked: the ECU was killed (faults[0])" in out
    assert _dtcs_logged(log) == []
