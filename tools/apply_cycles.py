"""Per-apply figures of a run log with repeated applies (bench_profiles/iepb_thermal_cycles.toml).

    python tools/apply_cycles.py RUN.mcap

For each APPLY request in the log (BENCH_BrakeRequest's Mode turning APPLY): the winding temperature
and resistance at its start (PLANT_Thermal, where the plant sent it), the peak motor current until the
next request, the time from the request to the measured angle within 0.5 rad of its target, and the
clamp force at the next request. A markdown table on stdout.
"""

from __future__ import annotations

import argparse
import bisect
import math

from hil.log.reader import RunLogReader

APPLY = 1


def _series(r: RunLogReader, topic: str) -> list[tuple[float, dict]]:
    return [(t * 1e-9, v) for t, v in r.iter_json(topic)]


def _at(series: list[tuple[float, dict]], times: list[float], t: float) -> dict | None:
    k = bisect.bisect_right(times, t) - 1
    return series[k][1] if k >= 0 else None


def cycles(path: str) -> list[dict[str, float]]:
    with RunLogReader(path) as r:
        req = _series(r, "/can/BENCH_BrakeRequest")
        sens = _series(r, "/can/PLANT_Sensors")
        force = _series(r, "/can/PLANT_ClampForce")
        thermal = _series(r, "/can/PLANT_Thermal")
    starts, prev = [], None
    for t, v in req:
        if v["Mode"] != prev:
            starts.append((t, v["Mode"], v["Target"]))
            prev = v["Mode"]
    th_t, f_t = [t for t, _ in thermal], [t for t, _ in force]
    out = []
    for k, (t0, mode, target) in enumerate(starts):
        if mode != APPLY:
            continue
        t1 = starts[k + 1][0] if k + 1 < len(starts) else math.inf
        window = [(t, v) for t, v in sens if t0 <= t < t1]
        reach = next((t - t0 for t, v in window if abs(v["ShaftAngle"] - target) <= 0.5), math.nan)
        th = _at(thermal, th_t, t0) or {}
        end = _at(force, f_t, min(t1, window[-1][0])) or {}
        out.append({"t": t0 - starts[0][0], "temperature": th.get("WindingTemperature", math.nan),
                    "resistance": th.get("WindingResistance", math.nan),
                    "peak_current": max(abs(v["MotorCurrent"]) for _, v in window),
                    "reach": reach, "force": end.get("ClampForce", math.nan)})
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("log")
    a = ap.parse_args(argv)
    print("| apply | at [s] | winding [C] | Ra [ohm] | peak current [A] | to target +-0.5 rad [s] | force [kN] |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for n, c in enumerate(cycles(a.log), 1):
        print(f"| {n} | {c['t']:.1f} | {c['temperature']:.1f} | {c['resistance']:.4f} | {c['peak_current']:.2f} | "
              f"{c['reach']:.3f} | {c['force'] / 1e3:.2f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
