"""A user's FMU as the bench's plant: `actuator = "fmu"`, run by FMPy (FMI 2.0 and 3.0 co-simulation).

`FmuPlant` owns one FMPy slave for its life: the FMU unpacked to a temporary folder, instantiated
with a logger that keeps the FMU's own messages, start values set, initialised at t = 0; every
`step(u, dt)` sets the mapped inputs (signed duty, bridge enable) and advances `dt / step` whole
communication steps, then reads the mapped outputs into a PlantState (SI, through `scale`).
`close()` terminates and frees the instance and removes the folder, also after a failure.

An FMU that fails in doStep (status error, fatal or discard, or FMI 3.0's terminate request)
raises `FmuStepError`, a bench failure (exit 3) that carries the FMU's last log messages: the
plant process ends its run there, and the bench reports ERROR with the log finished.

Plant faults reach an FMU only through `[plant.fmu.parameters]` (bench parameter -> tunable FMU
variable): `params` holds their values, `set_params` sets them between steps. Bus-free: no clock.
"""

from __future__ import annotations

import collections
import ctypes
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace
from typing import Any

from hil.errors import HilError
from hil.plant.base import Plant, PlantInput, PlantState
from hil.plant.fmu_model import FmuInfo, read_fmu

#: FMU log messages kept for an error report
KEEP_MESSAGES = 20
_STATUS = ("OK", "WARNING", "DISCARD", "ERROR", "FATAL", "PENDING")


class FmuStepError(HilError):
    """The FMU failed mid-run (doStep or a set/get): a bench failure, exit 3, with the FMU's own messages."""


@dataclass(frozen=True)
class FmuParams:
    """The FMU plant has no parameters of the bench's: its own are `[plant.fmu.start]` (and `parameters`)."""

    @property
    def brake_torque_per_newton(self) -> None:
        """None: the log has no brake torque (the FMU's force is a clamp force)."""
        return None


class FmuPlant(Plant):
    """An FMU's co-simulation slave behind the Plant interface: duty and enable in, angle/speed/current/force out."""

    name = "fmu"
    params_type = FmuParams

    def __init__(self, params: FmuParams | None = None, *, fmu: Any, frame_period: float | None = None) -> None:
        super().__init__()
        self.section = fmu
        self.info: FmuInfo = fmu.info if fmu.info is not None else read_fmu(Path(fmu.path))
        self.h = float(fmu.step if fmu.step is not None else frame_period)
        self.messages: collections.deque[str] = collections.deque(maxlen=KEEP_MESSAGES)
        self.steps = 0
        self._dir: str | None = None
        self._slave: Any = None
        self._open()

    # ------------------------------------------------------------ life of the slave
    def _open(self) -> None:
        import fmpy

        info, s = self.info, self.section
        self._dir = tempfile.mkdtemp(prefix="hil-fmu-")
        try:
            fmpy.extract(str(info.path), self._dir)
            self._slave = _instantiate(info, self._dir, self._logged)
            _quiet(self._slave, info)
            self._io = _Io(self._slave, info, dict(s.inputs))
            self._do_step = _stepper(self._slave, info.major)
            for name, value in s.start.items():
                self._io.set([name], [value])
            _initialise(self._slave, info.major)
        except HilError:
            self.close()
            raise
        except Exception as exc:
            self.close()
            raise self._failure("initialisation", exc) from None
        self._tc = 0  # communication points done
        self._outs = [s.outputs[k] for k in ("shaft_angle", "speed", "current", "clamp_force", "stage", "voltage")
                      if k in s.outputs]
        self._scales = [float(s.scale.get(k, 1.0)) for k in ("shaft_angle", "speed", "current", "clamp_force",
                                                             "stage", "voltage") if k in s.outputs]
        self._has = {k: i for i, k in enumerate(k for k in ("shaft_angle", "speed", "current", "clamp_force",
                                                             "stage", "voltage") if k in s.outputs)}
        self._prev_angle: float | None = None
        self.params = SimpleNamespace(**dict(zip(s.parameters, self._io.get(list(s.parameters.values())))))
        self._state = self._read(0.0, 0.0)

    def close(self) -> None:
        """Terminate and free the instance, remove its folder (idempotent; safe after a failure)."""
        slave, self._slave = self._slave, None
        if slave is not None:
            for call in (slave.terminate, slave.freeInstance):
                try:
                    call()
                except Exception:  # a failed FMU may refuse to terminate: it is freed all the same
                    pass
        if self._dir is not None:
            shutil.rmtree(self._dir, ignore_errors=True)
            self._dir = None

    def _logged(self, status: int, category: bytes | None, message: bytes | None) -> None:
        label = _STATUS[status] if 0 <= status < len(_STATUS) else str(status)
        text = (message or b"").decode("utf-8", "replace").strip()
        self.messages.append(f"[{label}] {text}")

    def _failure(self, where: str, exc: BaseException) -> FmuStepError:
        said = "; ".join(self.messages) or "the FMU logged nothing"
        return FmuStepError(f"the FMU {self.info.model_name} ({self.info.path.name}) failed in {where} at "
                            f"t = {self._tc * self.h if hasattr(self, '_tc') else 0.0:.6g} s: {exc}; "
                            f"its log: {said}")

    # ------------------------------------------------------------ the Plant interface
    def _advance(self, u: PlantInput, dt: float) -> None:
        n = round(dt / self.h)
        if n < 1 or abs(n * self.h - dt) > 1e-9 * max(dt, 1e-3):
            raise ValueError(f"dt {dt!r} is not a whole number of the FMU's {self.h:g} s steps")
        if self._slave is None:
            raise FmuStepError(f"the FMU {self.info.model_name} is closed")
        try:
            self._io.set_inputs(u)
            do_step = self._do_step
            h = self.h
            for _ in range(n):
                do_step(self._tc * h, h)
                self._tc += 1
            self.steps += n
            self._state = self._read(self.t + dt, dt)
        except (HilError, ValueError):
            raise
        except Exception as exc:
            raise self._failure("doStep", exc) from None

    def _read(self, t: float, dt: float) -> PlantState:
        raw = self._io.get_outputs(self._outs)
        v = [x * k for x, k in zip(raw, self._scales)]
        has = self._has
        angle = v[has["shaft_angle"]]
        if "speed" in has:
            speed = v[has["speed"]]
        else:
            speed = 0.0 if self._prev_angle is None or dt <= 0 else (angle - self._prev_angle) / dt
        self._prev_angle = angle
        return PlantState(t=t, shaft_angle=angle, speed=speed,
                          current=v[has["current"]] if "current" in has else 0.0,
                          clamp_force=v[has["clamp_force"]] if "clamp_force" in has else 0.0,
                          stage=int(round(v[has["stage"]])) if "stage" in has else 0,
                          voltage=v[has["voltage"]] if "voltage" in has else 0.0)

    @property
    def state(self) -> PlantState:
        return self._state

    def reset(self) -> None:
        """Back to the FMU's initial state: a fresh instance (FMI's reset is optional to implement well)."""
        self.close()
        self._t = 0.0
        self.steps = 0
        self._open()

    def logged(self) -> dict[str, float]:
        """The `[plant.fmu] log` variables now, by name (the plant process logs them every truth period)."""
        names = list(self.section.log)
        return dict(zip(names, self._io.get(names))) if names and self._slave is not None else {}

    def report(self) -> dict[str, object]:
        return {"fmu": {"name": self.info.model_name, "fmi_version": self.info.fmi_version, "steps": self.steps,
                        "step_s": self.h}}

    def set_params(self, **changes: float) -> None:
        """A plant fault's new values, set on the mapped FMU variables (the state is the FMU's own)."""
        if not changes:
            return
        names = [self.section.parameters[k] for k in changes]
        try:
            self._io.set(names, list(changes.values()))
        except Exception as exc:
            raise self._failure("setting " + ", ".join(names), exc) from None
        for k, v in changes.items():
            setattr(self.params, k, float(v))


def _instantiate(info: FmuInfo, unzipped: str, log: Any) -> Any:
    """The FMPy slave, instantiated with a logger that hands the FMU's messages to `log(status, category, text)`."""
    kw = dict(guid=info.guid, unzipDirectory=unzipped, modelIdentifier=info.identifier, instanceName="plant")
    if info.major == 3:
        from fmpy.fmi3 import FMU3Slave

        slave = FMU3Slave(**kw)
        slave.instantiate(loggingOn=True, logMessage=lambda env, status, category, message: log(status, category,
                                                                                                 message))
        return slave
    from fmpy import calloc, free
    from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                           fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)
    from fmpy.logging import addLoggerProxy

    slave = FMU2Slave(**kw)
    callbacks = fmi2CallbackFunctions()
    callbacks.logger = fmi2CallbackLoggerTYPE(lambda comp, name, status, category, message: log(status, category,
                                                                                                message))
    callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
    callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
    addLoggerProxy(ctypes.byref(callbacks))  # formats the FMU's printf-style messages
    slave.instantiate(callbacks=callbacks, loggingOn=True)
    slave._hil_callbacks = callbacks  # kept alive as long as the slave
    return slave


def _stepper(slave: Any, major: int) -> Any:
    """doStep(t, h) on the FMU's own function, its arguments prepared once (FMPy's wrapper makes them per call:
    a third of a C FMU's step); a status above warning, or FMI 3.0's terminate request, raises."""
    comp = slave.component
    if major == 2:
        f2 = slave._functions["fmi2DoStep"]

        def step2(t: float, h: float) -> None:
            status = f2(comp, t, h, 1)
            if status > 1:
                raise RuntimeError(f"fmi2DoStep returned {_STATUS[status] if status < len(_STATUS) else status}")
        return step2
    from fmpy.fmi3 import fmi3Boolean, fmi3Float64

    f3 = slave._functions["fmi3DoStep"]
    event, terminate, early, last = fmi3Boolean(), fmi3Boolean(), fmi3Boolean(), fmi3Float64()
    refs = (ctypes.byref(event), ctypes.byref(terminate), ctypes.byref(early), ctypes.byref(last))
    yes = fmi3Boolean(True)

    def step3(t: float, h: float) -> None:
        status = f3(comp, t, h, yes, *refs)
        if status > 1:
            raise RuntimeError(f"fmi3DoStep returned {_STATUS[status] if status < len(_STATUS) else status}")
        if terminate.value:
            raise RuntimeError("the FMU asked to terminate the simulation (fmi3DoStep terminateSimulation)")
    return step3


#: words in a log category's name that make it one the bench keeps (FMI's logStatusError, Dymola's, ...)
_KEPT_CATEGORIES = ("error", "warning", "fatal", "discard")


def _quiet(slave: Any, info: FmuInfo) -> None:
    """Logging on (so the FMU's own error message reaches the bench) for the error and warning categories only,
    where the FMU declares categories: a chatty FMU's debug messages would cost every step."""
    kept = [c for c in info.log_categories if any(w in c.lower() for w in _KEPT_CATEGORIES)]
    if kept:
        slave.setDebugLogging(True, kept)


def _initialise(slave: Any, major: int) -> None:
    if major == 2:
        slave.setupExperiment(startTime=0.0)
        slave.enterInitializationMode()
    else:
        slave.enterInitializationMode(startTime=0.0)
    slave.exitInitializationMode()


_CTYPES = {"Real": ctypes.c_double, "Float64": ctypes.c_double, "Float32": ctypes.c_float,
           "Int8": ctypes.c_int8, "UInt8": ctypes.c_uint8, "Int16": ctypes.c_int16, "UInt16": ctypes.c_uint16,
           "Int32": ctypes.c_int32, "UInt32": ctypes.c_uint32, "Int64": ctypes.c_int64, "UInt64": ctypes.c_uint64}


class _Group:
    """Variables of one type, set or read in one call of the FMU's own function on prepared arrays."""

    def __init__(self, slave: Any, major: int, kind: str, vrs: list[int], read: bool):
        if major == 2:
            name = {"Real": "Real", "Integer": "Integer", "Enumeration": "Integer", "Boolean": "Boolean"}[kind]
            ctype = ctypes.c_double if name == "Real" else ctypes.c_int
        else:
            name = "Int64" if kind == "Enumeration" else kind
            ctype = ctypes.c_bool if name == "Boolean" else _CTYPES[name]
        self.fn = slave._functions[f"fmi{major}{'Get' if read else 'Set'}{name}"]
        self.comp, self.major, self.n = slave.component, major, len(vrs)
        self.vrs = (ctypes.c_uint32 * self.n)(*vrs)
        self.vals = (ctype * self.n)()
        self.cast = bool if name == "Boolean" else (float if ctype in (ctypes.c_double, ctypes.c_float) else int)
        self.what = f"fmi{major}{'Get' if read else 'Set'}{name}"

    def call(self) -> None:
        args = (self.comp, self.vrs, self.n, self.vals) + ((self.n,) if self.major == 3 else ())
        status = self.fn(*args)
        if status > 1:
            raise RuntimeError(f"{self.what} returned {_STATUS[status] if status < len(_STATUS) else status}")


class _Channel:
    """Named variables of any numeric types, read or written together (a group per type, in one call each)."""

    def __init__(self, slave: Any, info: FmuInfo, names: list[str], read: bool):
        kinds: dict[str, list[int]] = {}
        for k, name in enumerate(names):
            kinds.setdefault(info.variables[name].type, []).append(k)
        self.groups = [(_Group(slave, info.major, kind, [info.variables[names[k]].vr for k in pos], read), pos)
                       for kind, pos in kinds.items()]
        self.n = len(names)

    def read(self) -> list[float]:
        out = [0.0] * self.n
        for g, pos in self.groups:
            g.call()
            vals = g.vals
            for j, k in enumerate(pos):
                out[k] = float(vals[j])
        return out

    def write(self, values: list[Any]) -> None:
        for g, pos in self.groups:
            vals, cast = g.vals, g.cast
            for j, k in enumerate(pos):
                vals[j] = cast(values[k])
            g.call()


class _Io:
    """Sets and reads the FMU's variables by name, on channels prepared once (the per-frame inputs and outputs)."""

    def __init__(self, slave: Any, info: FmuInfo, inputs: dict[str, str]):
        self.slave, self.info, self.inputs = slave, info, inputs
        self._channels: dict[tuple[bool, tuple[str, ...]], _Channel] = {}
        self._in = [inputs["duty"], *([inputs["enable"]] if "enable" in inputs else [])]

    def _channel(self, names: list[str], read: bool) -> _Channel:
        key = (read, tuple(names))
        ch = self._channels.get(key)
        if ch is None:
            ch = self._channels[key] = _Channel(self.slave, self.info, list(names), read)
        return ch

    def set(self, names: list[str], values: list[Any]) -> None:
        if names:
            self._channel(names, False).write(values)

    def get(self, names: list[str]) -> list[float]:
        return self._channel(names, True).read() if names else []

    def set_inputs(self, u: PlantInput) -> None:
        """The signed duty and, where mapped, the bridge's enable (Boolean, or a number 1/0)."""
        self._channel(self._in, False).write([u.duty, u.enable] if len(self._in) == 2 else [u.duty])

    def get_outputs(self, names: list[str]) -> list[float]:
        return self._channel(names, True).read()


__all__ = ["FmuParams", "FmuPlant", "FmuStepError"]
