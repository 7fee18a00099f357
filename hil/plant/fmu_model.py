"""An FMU file as the bench sees it: its model description, its variables and the platforms it has binaries for.

Read once when the profile is loaded (so every bad FMU is bad input, exit 2, before anything starts)
and again by the plant that runs it. FMPy reads and validates the model description
(`fmpy.read_model_description`); what the bench needs of it is kept in plain frozen types here,
so `hil check` and the log's metadata need no FMPy object. Bus-free, profile-free.

The bench runs co-simulation FMUs, FMI 2.0 and 3.0. A model-exchange-only FMU is refused (it would
need a solver the bench does not choose for the user; exporting it for co-simulation brings the
tool's own solver, which is what the tool's user validated).
"""

from __future__ import annotations

import difflib
import hashlib
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hil.errors import InputError

#: FMI variable types the bench can set and read as numbers
FLOAT_TYPES = ("Real", "Float64", "Float32")
INTEGER_TYPES = ("Integer", "Int8", "UInt8", "Int16", "UInt16", "Int32", "UInt32", "Int64", "UInt64")
NUMERIC_TYPES = (*FLOAT_TYPES, *INTEGER_TYPES, "Boolean")
#: above this the log keeps the FMU's SHA-256 and path instead of the file
ATTACH_LIMIT = 16 * 1024 * 1024


class FmuFileError(InputError):
    """An FMU that cannot be run here: not a zip, not an FMU, no binary for this platform, ..."""


@dataclass(frozen=True)
class FmuVariable:
    """One model variable: what `hil check` lists and the plant needs to set or read it."""

    name: str
    vr: int
    type: str
    causality: str
    variability: str
    unit: str
    start: str | None
    initial: str | None = None

    @property
    def numeric(self) -> bool:
        return self.type in NUMERIC_TYPES


@dataclass(frozen=True)
class FmuInfo:
    """What the bench knows of an FMU file."""

    path: Path
    fmi_version: str
    model_name: str
    identifier: str
    generator: str
    guid: str
    variables: dict[str, FmuVariable]
    platforms: tuple[str, ...]
    default_step: float | None
    size: int
    sha256: str
    #: the log categories the FMU declares (the plant asks for the error and warning ones only)
    log_categories: tuple[str, ...] = ()

    @property
    def major(self) -> int:
        return int(self.fmi_version.split(".")[0])

    def nearest(self, name: str, n: int = 4) -> list[str]:
        """The variable names closest to `name` (for an unknown one)."""
        names = list(self.variables)
        close = difflib.get_close_matches(name, names, n=n, cutoff=0.4)
        return close or names[:n]

    def metadata(self, attached: bool) -> dict[str, str]:
        """The log's `hil` metadata keys that say which FMU the run ran."""
        return {"fmu.name": self.model_name, "fmu.fmi_version": self.fmi_version, "fmu.generator": self.generator,
                "fmu.guid": self.guid, "fmu.path": str(self.path), "fmu.size": str(self.size),
                "fmu.sha256": self.sha256, "fmu.attached": "true" if attached else "false"}


def host_platforms() -> tuple[str, str]:
    """This machine's binaries folder names: FMI 2.0's ("linux64") and FMI 3.0's ("x86_64-linux")."""
    import fmpy

    return fmpy.platform, fmpy.platform_tuple


def sha256_of(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def read_fmu(path: Path) -> FmuInfo:
    """The FMU at `path`, checked to be a co-simulation FMU (2.0 or 3.0) with a binary for this platform."""
    names = _zip_names(path)
    if "modelDescription.xml" not in names:
        raise FmuFileError(f"{path.name} is a zip without modelDescription.xml: not an FMU",
                           expected="an FMU (a zip with modelDescription.xml, binaries/)")
    md = _model_description(path)
    if md.fmiVersion is None or md.fmiVersion.split(".")[0] not in ("2", "3"):
        raise FmuFileError(f"{path.name} is an FMI {md.fmiVersion} FMU", expected="an FMI 2.0 or 3.0 FMU")
    if md.coSimulation is None:
        kinds = "model exchange" if md.modelExchange is not None else "no co-simulation interface"
        raise FmuFileError(f"{path.name} offers {kinds} only: the bench runs co-simulation FMUs",
                           expected="an FMU exported for co-simulation (the tool's own solver inside)")
    identifier = md.coSimulation.modelIdentifier
    platforms = _platforms(names, identifier)
    major = int(md.fmiVersion.split(".")[0])
    here = host_platforms()[0 if major == 2 else 1]
    if here not in platforms:
        has = ", ".join(platforms) or "none"
        raise FmuFileError(f"{path.name} has no binary for this platform ({here}); it has: {has}",
                           expected=f"an FMU with binaries/{here}/{identifier}.so (export it on or for {here})")
    de = md.defaultExperiment
    step = float(de.stepSize) if de is not None and de.stepSize not in (None, "") else None
    return FmuInfo(path=path, fmi_version=md.fmiVersion, model_name=md.modelName or identifier,
                   identifier=identifier, generator=md.generationTool or "-", guid=md.guid or "-",
                   variables={v.name: _variable(v) for v in md.modelVariables}, platforms=tuple(platforms),
                   default_step=step, size=path.stat().st_size, sha256=sha256_of(path),
                   log_categories=tuple(str(c.name) for c in md.logCategories or ()))


def _zip_names(path: Path) -> list[str]:
    if not path.is_file():
        raise FmuFileError(f"file {path} does not exist", expected="a path to an FMU, relative to the profile")
    try:
        with zipfile.ZipFile(path) as zf:
            bad = zf.testzip()
            if bad is not None:
                raise FmuFileError(f"{path.name} is a corrupt zip ({bad} fails its CRC)", expected="an intact FMU")
            return zf.namelist()
    except (zipfile.BadZipFile, EOFError, OSError) as exc:
        raise FmuFileError(f"{path.name} is not a zip file ({exc}): not an FMU",
                           expected="an FMU (a zip with modelDescription.xml)") from None


def _model_description(path: Path) -> Any:
    from fmpy import read_model_description

    try:
        return read_model_description(str(path), validate=True)
    except Exception as exc:  # FMPy's ValidationError, lxml's XMLSyntaxError, ...: all the same to the user
        first = str(exc).strip().splitlines()
        text = " ".join(line.strip("- ") for line in first[:3])
        raise FmuFileError(f"{path.name}: its modelDescription.xml does not validate: {text}",
                           expected="a valid FMI 2.0 or 3.0 model description") from None


def _platforms(names: list[str], identifier: str) -> list[str]:
    """The binaries/<platform> folders that hold the model's shared library (and 'c-code' for sources)."""
    out = []
    for n in names:
        parts = n.split("/")
        if len(parts) == 3 and parts[0] == "binaries" and parts[2].startswith(identifier + ".") and parts[1] not in out:
            out.append(parts[1])
    if any(n.startswith("sources/") and n.endswith(".c") for n in names):
        out.append("c-code")
    return out


def _variable(v: Any) -> FmuVariable:
    return FmuVariable(name=v.name, vr=int(v.valueReference), type=str(v.type), causality=str(v.causality),
                       variability=str(v.variability), unit=str(v.unit or (v.declaredType.unit if getattr(
                           v.declaredType, "unit", None) else "")), start=None if v.start is None else str(v.start),
                       initial=None if v.initial is None else str(v.initial))


def variable_rows(info: FmuInfo, mapped: dict[str, str]) -> list[str]:
    """`hil check`'s listing: one line per variable (name, causality, type, unit, start) and what maps it."""
    width = max([len(n) for n in info.variables] + [8])
    rows = []
    for v in info.variables.values():
        role = mapped.get(v.name, "")
        rows.append(f"  {v.name:<{width}} {v.causality:<20} {v.type:<8} {v.unit or '-':<8} "
                    f"{'-' if v.start is None else v.start:<12} {role}".rstrip())
    return rows


__all__ = ["ATTACH_LIMIT", "FLOAT_TYPES", "FmuFileError", "FmuInfo", "FmuVariable", "INTEGER_TYPES",
           "NUMERIC_TYPES", "host_platforms", "read_fmu", "sha256_of", "variable_rows"]
