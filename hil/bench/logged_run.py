"""A run log opened for a re-run of the ECU on it: the profile as the run had it, its codec, its frames.

`python -m ecu_sim.replay_check` (run by `hil replay --against-ecu`) re-runs the virtual ECU on
a log's inputs. The bench's part of that is here: read the log, rebuild the profile from the
log's own attachment (its DBC put beside it, the run's `--set` overrides from the log's `hil`
metadata applied, then the given ones) or load another profile, and build the codec. The ECU's
part gets only what it needs of the profile (`profile.ecu`, `profile.run`) from its entry, so
ecu_sim's library never imports a profile loader.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can

from hil.can.codec import FrameCodec, load_dbc
from hil.bench.plant_log import FMU_MEDIA_TYPE
from hil.can.roles import RoleMap
from hil.errors import InputError, LogError
from hil.log.reader import RunLogReader
from hil.plant.fmu_model import sha256_of
from hil.profile import Profile, load_profile


@dataclass(frozen=True)
class LoggedRun:
    """What a re-run takes from a log (valid inside `open_logged_run`)."""

    profile: Profile            # as the run had it (or the one given), with `applied`
    applied: list[str]          # the --set overrides applied: the run's own (from the log), then the given ones
    codec: FrameCodec
    mode: str                   # "lockstep" or "realtime", as the log's metadata says
    reader: RunLogReader

    def frames(self) -> Iterator[tuple[can.Message, str | None]]:
        """(frame, sender) in log order."""
        return self.reader.iter_frames()

    @property
    def problems(self) -> list[str]:
        """What of the log could not be read (so far: read it after the frames)."""
        return list(self.reader.problems)


@contextlib.contextmanager
def open_logged_run(log: Path, *, profile_path: Path | None = None,
                    overrides: Sequence[str] = ()) -> Iterator[LoggedRun]:
    """The log opened for a re-run; an InputError raised inside names the log's attachment, not its copy.

    profile_path None: the log's own profile attachment (LogError if it has none) with the run's
    overrides, then `overrides`; else that profile with `overrides` only.
    """
    with RunLogReader(log) as reader, tempfile.TemporaryDirectory(prefix="hil-replay-") as tmp:
        meta = reader.metadata.get("hil", {})
        if profile_path is None:
            profile_path = _unpack_profile(reader, log, Path(tmp))
            # the run's `--set` overrides are in the log's metadata: the profile as the run had it
            applied = [*logged_overrides(meta, log), *overrides]
        else:
            applied = list(overrides)
        try:
            profile = load_profile(profile_path, applied)
            st = profile.station
            roles = st.role_map() if hasattr(st, "role_map") else RoleMap().with_e2e(st.e2e)
            codec = FrameCodec(load_dbc(st.dbc), roles, dbc_path=str(st.dbc))
            yield LoggedRun(profile, applied, codec, meta.get("mode", "realtime"), reader)
        except InputError as exc:  # name the log's attachment, not the temporary copy of it
            raise type(exc)(str(exc).replace(f"{tmp}/", f"{log.name}: attachment ")) from None


def _unpack_profile(reader: RunLogReader, log: Path, folder: Path) -> Path:
    """The log's profile attachment written to `folder`, with the log's DBC beside it; its path."""
    tomls = [(n, d) for n, m, d in reader.attachments if m == "application/toml"]
    if not tomls:
        raise LogError("the log holds no profile attachment (application/toml)", file=str(log),
                       expected="a log written by hil run, or --profile")
    name, data = tomls[0]
    home = _fmu_home(reader, folder)  # where the profile goes so that its FMU's relative path stays in folder
    path = home / Path(name).name
    path.write_bytes(data)
    # the profile names its DBC relative to itself: put the log's DBC beside it
    for n, m, d in reader.attachments:
        if m == "text/x-dbc":
            (home / Path(n).name).write_bytes(d)
    _put_fmu(reader, home)
    return path


def _fmu_home(reader: RunLogReader, folder: Path) -> Path:
    """folder, or a folder as deep in it as the FMU's path climbs out of the profile's ("../fmus/x.fmu")."""
    name = reader.metadata.get("hil", {}).get("fmu.attachment") or ""
    up = 0
    for part in Path(os.path.normpath(name)).parts:
        if part != "..":
            break
        up += 1
    home = folder.joinpath(*(["p"] * up))
    home.mkdir(parents=True, exist_ok=True)
    return home


def _put_fmu(reader: RunLogReader, home: Path) -> None:
    """An FMU plant's run: its FMU where the profile names it, from the log's attachment; a log that keeps only
    its SHA-256 (an FMU over 16 MB) takes a copy of the original path's file if it still has that SHA-256."""
    meta = reader.metadata.get("hil", {})
    name = meta.get("fmu.attachment")
    if not name:
        return
    target = home / name
    data = next((d for n, m, d in reader.attachments if m == FMU_MEDIA_TYPE), None)
    original = Path(meta.get("fmu.path", ""))
    if data is None and not (original.is_file() and sha256_of(original) == meta.get("fmu.sha256")):
        return  # nothing to put back: the profile's load says which file is missing
    target.parent.mkdir(parents=True, exist_ok=True)
    if data is not None:
        target.write_bytes(data)
    else:  # a copy, not a link: the profile's path must resolve inside its folder
        shutil.copyfile(original, target)


def logged_overrides(meta: dict[str, str], log: Path) -> list[str]:
    """The `overrides` key of the log's `hil` metadata (a JSON list of "KEY=VALUE"); [] where absent."""
    text = meta.get("overrides")
    if not text:
        return []
    try:
        items: Any = json.loads(text)
    except json.JSONDecodeError as exc:
        raise LogError(f"metadata 'hil' key 'overrides' is not JSON: {exc}", file=str(log),
                       expected='a JSON list of "KEY=VALUE" strings') from None
    if not isinstance(items, list) or not all(isinstance(x, str) for x in items):
        raise LogError(f"metadata 'hil' key 'overrides' is {text!r}", file=str(log),
                       expected='a JSON list of "KEY=VALUE" strings')
    return items


__all__ = ["LoggedRun", "logged_overrides", "open_logged_run"]
