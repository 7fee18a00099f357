"""Bus-free closed loop for tests: plant + sensors + controller at a fixed frame period.

Timing is the real bus loop's: at frame k the plant's state at t_k is measured
(quantised like the DBC does), the controller computes its command, and that
command drives the plant from period k+1 on, i.e. over [t_(k+1), t_(k+2)]
(`command_delay` = 1 frame, as a plant that reads commands once per cycle after
sending its sensors; see shared notes/embedded-bus.md). Until the first command
arrives the bridge is open.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from ecu_sim.controllers.base import Controller, Measurement
from hil.plant.base import Plant, PlantInput
from hil.plant.iepb import IepbPlant
from hil.plant.sensors import SensorSet, SensorSpec

OFF = PlantInput(duty=0.0, enable=False)


@dataclass
class LoopResult:
    """Traces at the frame instants t_1 .. t_n (true state) and the commands applied before them."""

    t: np.ndarray
    angle: np.ndarray
    speed: np.ndarray
    current: np.ndarray
    force: np.ndarray
    stage: np.ndarray
    duty: np.ndarray        # duty applied over the period ending at t
    enable: np.ndarray
    done: np.ndarray        # controller's done flag at the frame that ended at t
    internals: dict[str, np.ndarray]

    @property
    def final_angle(self) -> float:
        return float(self.angle[-1])

    @property
    def final_force(self) -> float:
        return float(self.force[-1])

    def done_time(self) -> float | None:
        """First frame time at which the controller reported done [s]."""
        idx = np.flatnonzero(self.done)
        return float(self.t[idx[0]]) if idx.size else None

    def first_time_at(self, angle: float) -> float | None:
        idx = np.flatnonzero(self.angle >= angle)
        return float(self.t[idx[0]]) if idx.size else None


def run_closed_loop(controller: Controller, target: float, *, plant: Plant | None = None,
                    duration: float = 1.0, dt: float = 1.0e-3, command_delay: int = 1,
                    sensors: Mapping[str, SensorSpec] | None = None,
                    rng: np.random.Generator | None = None) -> LoopResult:
    """Run `controller` against `plant` (default: a fresh IepbPlant) for `duration` seconds."""
    if command_delay < 0:
        raise ValueError(f"command_delay must be >= 0, got {command_delay}")
    plant = plant if plant is not None else IepbPlant()
    sensor_set = SensorSet(sensors, rng)
    controller.reset()
    n = int(round(duration / dt))
    pending: deque[PlantInput] = deque([OFF] * command_delay)
    state = plant.state
    meas = sensor_set.measure(state, dt)
    cols = {k: np.empty(n) for k in ("t", "angle", "speed", "current", "force", "stage", "duty")}
    enable = np.empty(n, dtype=bool)
    done = np.empty(n, dtype=bool)
    internals: dict[str, list[float]] = {}
    for k in range(n):
        out = controller.step(Measurement(meas["shaft_angle"], meas["motor_current"], meas["clamp_force"]),
                              target, dt)
        for key, value in out.internals.items():
            internals.setdefault(key, []).append(value)
        pending.append(PlantInput(duty=out.duty, enable=out.enable))
        u = pending.popleft()
        state = plant.step(u, dt)
        meas = sensor_set.measure(state, dt)
        cols["t"][k] = state.t
        cols["angle"][k] = state.shaft_angle
        cols["speed"][k] = state.speed
        cols["current"][k] = state.current
        cols["force"][k] = state.clamp_force
        cols["stage"][k] = state.stage
        cols["duty"][k] = u.duty
        enable[k] = u.enable
        done[k] = out.done
    return LoopResult(t=cols["t"], angle=cols["angle"], speed=cols["speed"], current=cols["current"],
                      force=cols["force"], stage=cols["stage"].astype(int), duty=cols["duty"],
                      enable=enable, done=done,
                      internals={k: np.asarray(v) for k, v in internals.items()})
