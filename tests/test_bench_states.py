"""The ECU's states come from the DBC's value table, not from numbers in the bench."""

from __future__ import annotations

import numpy as np

from hil.bench.metrics import compute_metrics
from hil.bench.record import RunRecord
from hil.bench.states import EcuStates
from hil.can.codec import FrameCodec


def test_the_bench_dbc_labels_its_states():
    st = EcuStates.of(FrameCodec.from_file())
    assert {st.number(s) for s in ("IDLE", "APPLY", "HOLD", "RELEASE", "FAULT")} == {0, 1, 2, 3, 4}
    assert st.name(st.number("HOLD")) == "HOLD" and st.name(99) == "99" and st.number("PARKED") is None
    assert list(st.mask(np.array([0.0, 2.0, 4.0]), "FAULT")) == [False, False, True]
    assert not EcuStates().mask(np.array([2.0]), "HOLD").any()  # no value table: no state is known


def test_metrics_read_the_states_as_the_dbc_numbers_them():
    """Another numbering (HOLD = 7) moves the power-cut time with it; the bench's 2 means nothing then."""
    codec = FrameCodec.from_file()
    rec = RunRecord()
    rec.t0 = 0.0
    for k in range(100):
        t = k * 1e-2
        msg = codec["status"].encode({"state": 2 if t >= 0.5 else 1}, k % 15)
        rec.add(t, msg.arbitration_id, bytes(msg.data), False, codec["status"].name, codec.decode(msg))
    req = [(0.0, "apply", 492.0, "motor_angle")]
    common = dict(start=0.0, end=1.0, bitrate=1e6, frame_period=1e-3)
    assert abs(compute_metrics(rec, req, **common)["power_cut_time"] - 0.5) < 1e-9
    other = EcuStates({1: "APPLY", 7: "HOLD", 2: "RELEASE"})
    assert "power_cut_time" not in compute_metrics(rec, req, **common, states=other)
