"""Sensors between the true plant state and the bus: lag -> noise -> saturation -> quantisation.

The order is the physical one: the transducer's bandwidth acts on the true value,
electrical noise adds to its output, the ADC clips at its range and rounds to its
resolution. Defaults are "ideal but quantised": no noise, no lag, the resolution of
the DBC signal that carries the value (so what the ECU sees is exactly what the
frame can encode) and the DBC signal's range.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from hil.errors import ProfileError
from hil.plant.base import PlantState


@dataclass(frozen=True)
class SensorSpec:
    """One sensor channel, in the unit of the measured quantity (rad, A or N).

    resolution: quantisation step [unit]; 0 means not quantised
    range_min, range_max: output saturation limits [unit]
    noise_std: standard deviation of additive white Gaussian noise [unit]; 0 = none
    lag: time constant of a first-order lag on the true value [s]; 0 = none
    """

    resolution: float = 0.0
    range_min: float = -math.inf
    range_max: float = math.inf
    noise_std: float = 0.0
    lag: float = 0.0

    def __post_init__(self) -> None:
        for label in ("resolution", "noise_std", "lag"):
            value = getattr(self, label)
            if not (value >= 0.0 and math.isfinite(value)):
                raise ValueError(f"sensor {label} must be >= 0 and finite, got {value!r}")
        if not self.range_min < self.range_max:
            raise ValueError(f"sensor range_min must be < range_max, got {self.range_min!r}, {self.range_max!r}")


class Sensor:
    """Measures one true value per frame through a SensorSpec.

    rng: numpy Generator for the noise (inject a seeded one for reproducible runs);
    required when spec.noise_std > 0.
    """

    def __init__(self, spec: SensorSpec, rng: np.random.Generator | None = None) -> None:
        if spec.noise_std > 0.0 and rng is None:
            raise ValueError("a noisy sensor needs a numpy Generator (pass rng=np.random.default_rng(seed))")
        self.spec = spec
        self._rng = rng
        self._y: float | None = None

    def reset(self) -> None:
        """Forget the lag state: the next measurement starts at the true value."""
        self._y = None

    def measure(self, true_value: float, dt: float) -> float:
        """The sensor output after dt seconds more of `true_value` (dt: time since the last call)."""
        spec = self.spec
        if spec.lag > 0.0:
            if self._y is None:
                self._y = true_value
            else:
                if not dt > 0.0:
                    raise ValueError(f"dt must be positive, got {dt!r}")
                # exact discretisation of tau y' = x - y with x held over dt
                self._y += (true_value - self._y) * (1.0 - math.exp(-dt / spec.lag))
            y = self._y
        else:
            y = true_value
        if spec.noise_std > 0.0:
            y += spec.noise_std * float(self._rng.standard_normal())  # type: ignore[union-attr]
        if y < spec.range_min:
            y = spec.range_min
        elif y > spec.range_max:
            y = spec.range_max
        res = spec.resolution
        if res > 0.0:
            y = math.floor(y / res + 0.5) * res
            # rounding to the grid must not leave the range
            if y > spec.range_max:
                y -= res
            elif y < spec.range_min:
                y += res
        return y


#: which PlantState attribute each IEPB sensor measures
SENSOR_SOURCES: dict[str, str] = {
    "shaft_angle": "shaft_angle",
    "motor_current": "current",
    "clamp_force": "clamp_force",
}

#: IEPB defaults: ideal but quantised to the DBC's scaling, clipped to its signal ranges
IEPB_DEFAULT_SENSORS: dict[str, SensorSpec] = {
    "shaft_angle": SensorSpec(resolution=0.001, range_min=-1.0e6, range_max=1.0e6),    # rad, potentiometer
    "motor_current": SensorSpec(resolution=0.01, range_min=-320.0, range_max=320.0),   # A, shunt
    "clamp_force": SensorSpec(resolution=0.1, range_min=-8.0e5, range_max=8.0e5),      # N, force sensor
}


#: FIXEWB defaults: the same DBC signals (drive-shaft potentiometer, shunt, pad force sensor)
FIXEWB_DEFAULT_SENSORS: dict[str, SensorSpec] = {
    "shaft_angle": SensorSpec(resolution=0.001, range_min=-1.0e6, range_max=1.0e6),    # rad, potentiometer
    "motor_current": SensorSpec(resolution=0.01, range_min=-320.0, range_max=320.0),   # A, shunt
    "clamp_force": SensorSpec(resolution=0.1, range_min=-8.0e5, range_max=8.0e5),      # N, force sensor
}

#: default sensors per plant registry name
DEFAULT_SENSORS: dict[str, dict[str, SensorSpec]] = {"iepb": IEPB_DEFAULT_SENSORS, "fixewb": FIXEWB_DEFAULT_SENSORS}


#: sensor -> (role, field) of the DBC signal that carries it
SENSOR_SIGNALS: dict[str, tuple[str, str]] = {"shaft_angle": ("sensors", "angle"),
                                              "motor_current": ("sensors", "current"), "clamp_force": ("force", "force")}


def dbc_sensor_defaults(codec: Any) -> dict[str, SensorSpec]:
    """Sensors quantised to the resolution of the DBC signal that carries each, clipped to its range.

    The defaults of a plant the bench does not know (an FMU): what the ECU sees is exactly what
    the frame can encode. A role's `[roles.<role>.scale]` (signal unit -> bench unit) scales both;
    a signal without min/max takes the range its raw bits can hold; an absent role leaves its sensor
    ideal (nobody reads it).
    """
    out = {}
    for name, (role, field_) in SENSOR_SIGNALS.items():
        rc = codec.get(role)
        if rc is None or field_ not in rc.spec.signals:
            out[name] = SensorSpec()
            continue
        sig = rc.dbc_message.get_signal_by_name(rc.spec.signals[field_])
        k = float(rc.spec.scale.get(field_, 1.0))
        lo, hi = sig.minimum, sig.maximum
        if lo is None or hi is None:
            n = 2 ** sig.length
            raw = (-(n // 2), n // 2 - 1) if sig.is_signed else (0, n - 1)
            lo, hi = (sig.conversion.raw_to_scaled(r, False) for r in raw)
        ends = sorted((float(lo) * k, float(hi) * k))
        res = 0.0 if sig.is_float else abs(float(sig.conversion.scale) * k)
        out[name] = SensorSpec(resolution=res, range_min=ends[0], range_max=ends[1])
    return out


def build_sensors(actuator: str, configs: Mapping[str, Any] | None = None,
                  rng: np.random.Generator | None = None,
                  defaults: Mapping[str, SensorSpec] | None = None) -> dict[str, Sensor]:
    """The plant's sensors: its defaults (or `defaults`), with what `configs` sets (per sensor name).

    A config has resolution / range_min / range_max (None: keep the default),
    noise_std and lag, like SensorSpec; unknown sensor names raise ProfileError.
    """
    defaults = DEFAULT_SENSORS.get(actuator) if defaults is None else dict(defaults)
    if defaults is None:
        raise ProfileError(f"no sensor defaults for plant {actuator!r}", key="actuator",
                           expected="one of " + ", ".join(sorted(DEFAULT_SENSORS)))
    configs = dict(configs or {})
    unknown = sorted(set(configs) - set(defaults))
    if unknown:
        raise ProfileError(f"unknown sensor {unknown[0]!r}", key=f"sensors.{unknown[0]}",
                           expected="one of " + ", ".join(defaults))
    sensors = {}
    for name, spec in defaults.items():
        cfg = configs.get(name)
        if cfg is not None:
            changes = {k: getattr(cfg, k) for k in ("resolution", "range_min", "range_max", "noise_std", "lag")
                       if getattr(cfg, k, None) is not None}
            try:
                spec = replace(spec, **changes)
            except ValueError as exc:
                raise ProfileError(f"invalid sensor: {exc}", key=f"sensors.{name}") from exc
        sensors[name] = Sensor(spec, rng)
    return sensors


class SensorSet:
    """The sensors of one plant: measures a PlantState into {sensor name: value}."""

    def __init__(self, specs: Mapping[str, SensorSpec] | None = None,
                 rng: np.random.Generator | None = None,
                 sources: Mapping[str, str] | None = None) -> None:
        specs = dict(IEPB_DEFAULT_SENSORS if specs is None else specs)
        self.sources = dict(SENSOR_SOURCES if sources is None else sources)
        unknown = sorted(set(specs) - set(self.sources))
        if unknown:
            raise ValueError(f"no source for sensor(s) {unknown}; known: {sorted(self.sources)}")
        self.sensors = {name: Sensor(spec, rng) for name, spec in specs.items()}

    def reset(self) -> None:
        for sensor in self.sensors.values():
            sensor.reset()

    def measure(self, state: PlantState, dt: float) -> dict[str, float]:
        return {name: sensor.measure(float(getattr(state, self.sources[name])), dt)
                for name, sensor in self.sensors.items()}
