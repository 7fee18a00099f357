"""The best fit a model can have on a bench log with sensor noise on: the plant's own truth against the sensor.

`python tools/fit_ceiling.py LOG.mcap [MEASURED TRUE]` (default PLANT_ClampForce.ClampForce against
PLANT_Truth.TrueForce): the NRMSE fit % (as `hil identify` reports it) of the noise-free truth, taken at
the truth's stamps (every 10 ms) from the measured signal of the same tick. A model fitting as well as
this is as good as the plant itself; docs/bring-your-own-plant.md quotes it beside the identified fits.
"""

from __future__ import annotations

import sys

import numpy as np

from hil.identify.fitting import fit_percent
from hil.identify.signals import read_signals


def ceiling(log: str, measured: str = "PLANT_ClampForce.ClampForce", true: str = "PLANT_Truth.TrueForce") -> float:
    got = read_signals(log, [("MEASURED", measured), ("TRUE", true)])
    m, t = got[measured], got[true]
    idx = np.clip(np.searchsorted(m.t, t.t), 0, len(m.t) - 1)
    same = np.abs(m.t[idx] - t.t) < 1e-6  # the same tick
    return fit_percent(m.y[idx[same]], t.y[same])


if __name__ == "__main__":
    print(f"{ceiling(*sys.argv[1:]):.2f} %")
