"""What an FMU plant adds to a run's log: the FMU itself (or its SHA-256 and path), which FMU it was, its logged variables.

- The FMU is attached (media type `application/x-fmu`, named by its path as the profile writes it),
  so a log replays and re-judges without the FMU's original path (hil.bench.logged_run unpacks it
  beside the profile); above `ATTACH_LIMIT` (16 MB) the log keeps its SHA-256, size and path only.
- The `hil` metadata record gets `fmu.name`, `fmu.fmi_version`, `fmu.generator`, `fmu.guid`,
  `fmu.path`, `fmu.size`, `fmu.sha256`, `fmu.attached` (`hil info` shows them).
- The plant's report carries its `[plant.fmu] log` variables, sampled every truth period in run time
  (`plant_log`); they are written to their topic (`/plant/fmu`) at the run's time base plus t.
"""

from __future__ import annotations

import os
import threading
from typing import Any

from hil.plant.fmu_model import ATTACH_LIMIT
from hil.profile import Profile

FMU_MEDIA_TYPE = "application/x-fmu"


def fmu_attachment_name(p: Profile) -> str:
    """The FMU's path relative to the profile's folder (where a re-run puts it back), else its file name."""
    path = p.plant.fmu.path
    try:
        return os.path.relpath(path, p.path.parent)
    except ValueError:  # another drive
        return path.name


def fmu_log_parts(p: Profile) -> tuple[list[tuple[str, str, bytes]], dict[str, str]]:
    """(attachments, `hil` metadata keys) of a run of profile p: nothing for a built-in plant."""
    fmu = p.plant.fmu
    if fmu is None or fmu.info is None:
        return [], {}
    attached = fmu.info.size <= ATTACH_LIMIT
    meta = fmu.info.metadata(attached)
    name = fmu_attachment_name(p)
    meta["fmu.attachment"] = name  # where a re-run puts it, relative to the profile (attached or not)
    return ([(name, FMU_MEDIA_TYPE, fmu.path.read_bytes())] if attached else []), meta


def write_plant_log(writer: Any, lock: threading.Lock, t0_wall: float, report: dict[str, Any]) -> int:
    """The plant's `plant_log` samples (popped from its report) on their topic; how many were written."""
    series = report.pop("plant_log", None)
    if not series:
        return 0
    topic, names = str(series["topic"]), list(series["names"])
    n = 0
    with lock:
        for t, values in zip(series["t"], series["values"]):
            writer.write_json(topic, int((t0_wall + float(t)) * 1e9), {"t": t, **dict(zip(names, values))})
            n += 1
    return n


__all__ = ["FMU_MEDIA_TYPE", "fmu_attachment_name", "fmu_log_parts", "write_plant_log"]
