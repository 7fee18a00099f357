"""Test FMUs, built by the tests themselves (no binary is committed): pythonfmu (FMI 2.0) and C with gcc (FMI 3.0).

- `build_python_fmu(source, out)`: `pythonfmu build` of a Python model (its wheel ships the FMI 2.0
  binary, so no compiler is needed).
- `build_c_fmu3(model, out)`: a small FMI 3.0 co-simulation FMU from our own C: the glue below (the
  FMI 3.0 functions a co-simulation slave needs, Float64 and Boolean variables by value reference),
  the model's `model_init`/`model_step`, and FMPy's copy of the FMI headers (BSD-2, from the installed
  package, not committed here). Every other FMI 3.0 function exists as a stub returning fmi3Error,
  since FMPy binds them all.

The models (tests/fmu_models.py) are written for the tests, from their equations.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import uuid
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import fmpy
import fmpy.fmi3

HEADERS = Path(fmpy.__file__).parent / "c-code"


def build_python_fmu(source: str, out: Path, name: str) -> Path:
    """`pythonfmu build -f <name>.py -d out`: the FMU out/<Class>.fmu (the class is `name`)."""
    out.mkdir(parents=True, exist_ok=True)
    script = out / f"{name}.py"
    script.write_text(source)
    subprocess.run([sys.executable, "-m", "pythonfmu", "build", "-f", str(script), "-d", str(out)], check=True,
                   capture_output=True, text=True, timeout=120)
    return out / f"{name}.fmu"


@dataclass(frozen=True)
class Var:
    """One FMI 3.0 variable of a C model: Float64 (vr < 100) or Boolean (vr >= 100)."""

    name: str
    vr: int
    causality: str
    start: float | bool | None = None
    variability: str | None = None
    unit: str = ""


@dataclass(frozen=True)
class CModel:
    identifier: str
    variables: tuple[Var, ...]
    code: str  # defines model_init(M *m) and int model_step(M *m, double t, double h)
    name: str = ""
    units: tuple[str, ...] = field(default=("rad", "rad/s", "A", "N", "s", "1"))


GLUE = r"""
#include <stdlib.h>
#include <string.h>
#include <stdio.h>
#include "fmi3FunctionTypes.h"
#define NV 100
#define NB 16
typedef struct {
    double v[NV]; bool b[NB]; double t;
    fmi3InstanceEnvironment env; fmi3LogMessageCallback log; char msg[256];
} M;
static void model_init(M *m);
static int model_step(M *m, double t, double h);
#define FAIL(...) do { snprintf(m->msg, sizeof m->msg, __VA_ARGS__); return 1; } while (0)

const char *fmi3GetVersion(void) { return "3.0"; }
fmi3Status fmi3SetDebugLogging(fmi3Instance i, fmi3Boolean on, size_t n, const fmi3String c[]) { return fmi3OK; }
fmi3Instance fmi3InstantiateCoSimulation(fmi3String name, fmi3String token, fmi3String res, fmi3Boolean visible,
        fmi3Boolean loggingOn, fmi3Boolean eventMode, fmi3Boolean early, const fmi3ValueReference req[], size_t nreq,
        fmi3InstanceEnvironment env, fmi3LogMessageCallback log, fmi3IntermediateUpdateCallback upd) {
    M *m = calloc(1, sizeof(M));
    m->env = env; m->log = log;
    model_init(m);
    return m;
}
void fmi3FreeInstance(fmi3Instance i) { free(i); }
fmi3Status fmi3EnterInitializationMode(fmi3Instance i, fmi3Boolean td, fmi3Float64 tol, fmi3Float64 t0,
        fmi3Boolean sd, fmi3Float64 stop) { ((M *)i)->t = t0; return fmi3OK; }
fmi3Status fmi3ExitInitializationMode(fmi3Instance i) { return fmi3OK; }
fmi3Status fmi3Terminate(fmi3Instance i) { return fmi3OK; }
fmi3Status fmi3Reset(fmi3Instance i) { M *m = i; memset(m->v, 0, sizeof m->v); model_init(m); m->t = 0; return fmi3OK; }
fmi3Status fmi3GetFloat64(fmi3Instance i, const fmi3ValueReference vr[], size_t n, fmi3Float64 v[], size_t nv) {
    M *m = i; for (size_t k = 0; k < n; k++) { if (vr[k] >= NV) return fmi3Error; v[k] = m->v[vr[k]]; } return fmi3OK; }
fmi3Status fmi3SetFloat64(fmi3Instance i, const fmi3ValueReference vr[], size_t n, const fmi3Float64 v[], size_t nv) {
    M *m = i; for (size_t k = 0; k < n; k++) { if (vr[k] >= NV) return fmi3Error; m->v[vr[k]] = v[k]; } return fmi3OK; }
fmi3Status fmi3GetBoolean(fmi3Instance i, const fmi3ValueReference vr[], size_t n, fmi3Boolean v[], size_t nv) {
    M *m = i; for (size_t k = 0; k < n; k++) { if (vr[k] < 100 || vr[k] >= 100 + NB) return fmi3Error;
    v[k] = m->b[vr[k] - 100]; } return fmi3OK; }
fmi3Status fmi3SetBoolean(fmi3Instance i, const fmi3ValueReference vr[], size_t n, const fmi3Boolean v[], size_t nv) {
    M *m = i; for (size_t k = 0; k < n; k++) { if (vr[k] < 100 || vr[k] >= 100 + NB) return fmi3Error;
    m->b[vr[k] - 100] = v[k]; } return fmi3OK; }
fmi3Status fmi3DoStep(fmi3Instance i, fmi3Float64 t, fmi3Float64 h, fmi3Boolean noSet, fmi3Boolean *event,
        fmi3Boolean *terminate, fmi3Boolean *early, fmi3Float64 *last) {
    M *m = i;
    *event = false; *terminate = false; *early = false;
    if (model_step(m, t, h)) {
        if (m->log) m->log(m->env, fmi3Error, "logStatusError", m->msg);
        *last = t;
        return fmi3Error;
    }
    m->t = t + h; *last = m->t;
    return fmi3OK;
}
"""

IMPLEMENTED = {"fmi3GetVersion", "fmi3SetDebugLogging", "fmi3InstantiateCoSimulation", "fmi3FreeInstance",
               "fmi3EnterInitializationMode", "fmi3ExitInitializationMode", "fmi3Terminate", "fmi3Reset",
               "fmi3GetFloat64", "fmi3SetFloat64", "fmi3GetBoolean", "fmi3SetBoolean", "fmi3DoStep"}


def _stubs() -> str:
    names = sorted(n for n in dir(fmpy.fmi3.FMU3Slave) if n.startswith("fmi3") and n not in IMPLEMENTED)
    return "\n".join(f"int {n}(void) {{ return 3; }}" for n in names)


def model_description(model: CModel, token: str) -> str:
    units = "".join(f'<Unit name="{u}"/>' for u in model.units)
    rows = ['<Float64 name="time" valueReference="999" causality="independent" variability="continuous"/>']
    for v in model.variables:
        kind = "Boolean" if v.vr >= 100 else "Float64"
        attrs = f'name="{v.name}" valueReference="{v.vr}" causality="{v.causality}"'
        if v.variability:
            attrs += f' variability="{v.variability}"'
        elif kind == "Boolean":
            attrs += ' variability="discrete"'
        if v.unit and kind == "Float64":
            attrs += f' unit="{v.unit}"'
        if v.start is not None:
            attrs += f' start="{str(v.start).lower() if isinstance(v.start, bool) else repr(float(v.start))}"'
        rows.append(f"<{kind} {attrs}/>")
    outputs = "".join(f'<Output valueReference="{v.vr}"/>' for v in model.variables if v.causality == "output")
    return (f'<?xml version="1.0" encoding="UTF-8"?>\n<fmiModelDescription fmiVersion="3.0" '
            f'modelName="{model.name or model.identifier}" instantiationToken="{token}" '
            f'generationTool="brake-hil tests (gcc, FMI 3.0 glue)">\n'
            f'<CoSimulation modelIdentifier="{model.identifier}" canHandleVariableCommunicationStepSize="true"/>\n'
            f'<UnitDefinitions>{units}</UnitDefinitions>\n<ModelVariables>\n' + "\n".join(rows)
            + f'\n</ModelVariables>\n<ModelStructure>{outputs}</ModelStructure>\n</fmiModelDescription>\n')


def _starts(model: CModel) -> str:
    lines = []
    for v in model.variables:
        if v.start is not None:
            lines.append(f"m->b[{v.vr - 100}] = {'true' if v.start else 'false'};" if v.vr >= 100
                         else f"m->v[{v.vr}] = {float(v.start)!r};")
    return "static void set_starts(M *m) { " + " ".join(lines) + " }\n"


def build_c_fmu3(model: CModel, out: Path) -> Path:
    """The FMU out/<identifier>.fmu: gcc builds binaries/x86_64-linux/<identifier>.so from our C."""
    if shutil.which("gcc") is None:
        raise RuntimeError("gcc is needed to build the FMI 3.0 test FMUs")
    work = out / f"{model.identifier}.build"
    lib = work / "binaries" / fmpy.platform_tuple / f"{model.identifier}.so"
    lib.parent.mkdir(parents=True, exist_ok=True)
    src = work / f"{model.identifier}.c"
    src.write_text(GLUE + _starts(model) + model.code + "\n" + _stubs() + "\n")
    subprocess.run(["gcc", "-shared", "-fPIC", "-O2", "-std=gnu11", "-w", f"-I{HEADERS}", str(src), "-lm", "-o",
                    str(lib)], check=True, capture_output=True, text=True, timeout=120)
    fmu = out / f"{model.identifier}.fmu"
    with zipfile.ZipFile(fmu, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("modelDescription.xml", model_description(model, "{" + str(uuid.uuid4()) + "}"))
        zf.write(lib, f"binaries/{fmpy.platform_tuple}/{model.identifier}.so")
    return fmu


__all__ = ["CModel", "Var", "build_c_fmu3", "build_python_fmu", "model_description"]
