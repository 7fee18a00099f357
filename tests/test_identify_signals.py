"""Signals of a run log by DBC name (hil.identify.signals) and the reader's one-pass read of several topics."""

from __future__ import annotations

import numpy as np
import pytest

from hil.can.codec import FrameCodec, load_dbc
from hil.errors import InputError
from hil.identify.signals import read_signals, split_name
from hil.log.reader import RunLogReader
from hil.log.writer import RunLogWriter


@pytest.fixture
def log(tmp_path):
    """Sensors every 1 ms from t0 + 5 ms, force every 2 ms (odd times), one command frame first, at t0."""
    codec = FrameCodec.from_file()
    t0 = 1.8e9
    path = tmp_path / "x.mcap"
    with RunLogWriter(path, load_dbc()) as w:
        w.write_frame(codec["command"].encode({"duty": 10.0, "enable": 1}, 0, timestamp=t0), "ecu")
        for k in range(100):
            w.write_frame(codec["sensors"].encode({"angle": 0.01 * k, "current": 1.0}, k % 15,
                                                  timestamp=t0 + 5e-3 + k * 1e-3), "plant")
            if k % 2:
                w.write_frame(codec["force"].encode({"force": 3.0 * k}, k % 15, timestamp=t0 + 5e-3 + k * 1e-3),
                              "plant")
    return path


def test_signals_come_with_their_log_times_from_the_first_frame_and_their_units(log):
    got = read_signals(log, [("--input", "PLANT_Sensors.ShaftAngle"), ("--output", "PLANT_ClampForce.ClampForce")])
    a, f = got["PLANT_Sensors.ShaftAngle"], got["PLANT_ClampForce.ClampForce"]
    assert a.unit == "rad" and f.unit == "N"
    assert a.t[0] == pytest.approx(5e-3, abs=1e-6) and np.diff(a.t) == pytest.approx(np.full(99, 1e-3), abs=1e-6)
    assert a.y[10] == pytest.approx(0.1) and len(f.t) == 50 and f.y[0] == pytest.approx(3.0)
    assert f.t[0] == pytest.approx(6e-3, abs=1e-6)
    w = a.window(0.0495, 0.0605)  # (the stamps carry the float rounding of their epoch seconds, ~0.1 us)
    assert w.t[0] >= 0.0495 and w.t[-1] <= 0.0605 and len(w.t) == 11


def test_the_one_pass_read_is_each_topic_read_alone(log):
    topics = ["/can/PLANT_Sensors", "/can/PLANT_ClampForce", "/can/ECU_MotorCommand"]
    with RunLogReader(log) as r:
        together = list(r.iter_json_topics(topics))
        alone = {t: list(r.iter_json(t)) for t in topics}
        assert list(r.iter_json_topics(["/can/Nothing"])) == []
    for t in topics:
        assert [(lt, o) for tp, lt, o in together if tp == t] == alone[t]
    times = [lt for _tp, lt, _o in together]
    assert times == sorted(times) and len(together) == 151


@pytest.mark.parametrize("text", ["ShaftAngle", ".ShaftAngle", "PLANT_Sensors.", "A.B.C"])
def test_a_name_that_is_not_msg_signal(text):
    with pytest.raises(InputError, match="MSG.SIGNAL"):
        split_name(text, "--input")
