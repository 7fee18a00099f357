"""FIXEWB cascaded control (paper 001, section 3, Fig. 13): torque PID -> position PID -> speed P -> duty.

How the cascade is read (docs/fixewb.md): the paper names three loops - a brake
torque PID, a speed P "allowing the motor to rotate at high speed" and a position
PID "to maintain the gap distance between the pad and the disc". They are nested:

    Tb_meas  = 2 mu Fc_meas R_eff                              (eq. 13 with R_eff)
    theta_r  = PID_T(Tb_demand - Tb_meas)                       drive-shaft angle reference [rad]
    omega_r  = PID_P(theta_r - theta_meas), |omega_r| <= limit  shaft speed reference [rad/s]
    duty     = clip(Kv (omega_r - omega_hat), +-duty_limit)

With the demand at ~0 the torque PID is off and the angle reference is the
retracted gap position (`gap_hold_angle`): the position loop holds the pad gap.
When a demand comes, the torque PID starts bumplessly from the active angle
reference (its integral is set so its first output equals it). The torque
integral is frozen while the position loop's speed reference is saturated in the
direction the torque error pushes (cascade anti-windup).

The paper's Table 1 gains read in its own units (deg, deg/s, V) are
`PAPER_TABLE1_GAINS`; what they do on this plant is in docs/fixewb.md.

`PositionController` ("position") is the inner position + speed loops alone
(target = shaft angle), for the paper's model-validation inputs (Fig. 10-12).
`RelayController` ("relay") replaces the torque PID with a relay for
Astrom-Hagglund auto-tuning (`hil tune`; the analysis is `hil.bench.tuning`).

All three are tracking controllers (`tracking = True`): never done; the ECU keeps
them across target changes and only updates the target.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from ecu_sim.controllers.base import Controller, ControlOutput, Measurement
from ecu_sim.controllers.pid import Pid
from ecu_sim.controllers.speed import SpeedEstimator

DEG = math.pi / 180.0


def _check(obj: object, *, nonnegative: tuple[str, ...] = (), anysign: tuple[str, ...] = ()) -> None:
    """Every float field finite; > 0 unless listed as >= 0 or any sign. ValueError names the field."""
    for f in dataclasses.fields(obj):  # type: ignore[arg-type]
        value = getattr(obj, f.name)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"{f.name} must be a number, got {value!r}")
        object.__setattr__(obj, f.name, float(value))
        if not math.isfinite(value):
            raise ValueError(f"{f.name} must be finite, got {value!r}")
        if f.name in anysign:
            continue
        if f.name in nonnegative:
            if not value >= 0.0:
                raise ValueError(f"{f.name} must be >= 0, got {value!r}")
        elif not value > 0.0:
            raise ValueError(f"{f.name} must be positive, got {value!r}")


# -- parameters -----------------------------------------------------------------------------------
_INNER_NONNEG = ("position_ki", "position_kd", "position_tau", "speed_tau")
_INNER_ANY = ("angle_min",)


@dataclass(frozen=True)
class PositionParams:
    """Inner loops (bench-tuned on FixewbPlant, docs/fixewb.md).

    position_kp [1/s], position_ki [1/s^2], position_kd [1]: position PID, shaft angle error [rad]
    -> shaft speed reference [rad/s]; position_tau: its derivative filter [s];
    speed_limit: |speed reference| limit [rad/s]; speed_kp: speed P, duty per rad/s of shaft
    speed error [s/rad]; duty_limit: |duty| limit [1]; speed_tau: speed-estimate filter [s];
    angle_min / angle_max: the angle reference is clipped to these [rad].
    """

    position_kp: float = 60.0
    position_ki: float = 5.0
    position_kd: float = 0.0
    position_tau: float = 0.005
    speed_limit: float = 220.0
    speed_kp: float = 0.03
    duty_limit: float = 1.0
    speed_tau: float = 0.002
    angle_min: float = 0.0
    angle_max: float = 280.0

    def __post_init__(self) -> None:
        _check(self, nonnegative=_INNER_NONNEG, anysign=_INNER_ANY)
        _check_inner(self)


def _check_inner(p: PositionParams) -> None:
    if p.duty_limit > 1.0:
        raise ValueError(f"duty_limit must be <= 1, got {p.duty_limit!r}")
    if not p.angle_min < p.angle_max:
        raise ValueError(f"angle_min must be < angle_max, got {p.angle_min!r} >= {p.angle_max!r}")


@dataclass(frozen=True)
class CascadeParams(PositionParams):
    """Torque loop on top of the inner loops (bench-tuned defaults, docs/fixewb.md).

    torque_kp [rad/(N m)], torque_ki [rad/(N m s)], torque_kd [rad s/(N m)]: torque PID,
    brake torque error -> drive-shaft angle reference (derivative on the measured torque);
    torque_tau: its derivative filter [s]; torque_b: its setpoint weight on P [1];
    demand_rate: slew-rate limit on the demand [N m/s], 0 = off; pad_friction [1],
    effective_radius [m]: what the ECU assumes to turn the measured clamp force into brake
    torque (Tb = 2 mu Fc R_eff); gap_hold_angle: the retracted shaft angle the position loop
    holds at zero demand [rad]; hold_demand: demands at or below it count as zero [N m].
    The torque loop's output is limited to [gap_hold_angle, angle_max].
    """

    torque_kp: float = 0.32
    torque_ki: float = 0.21
    torque_kd: float = 0.23
    torque_tau: float = 0.075
    torque_b: float = 0.68
    demand_rate: float = 0.0
    pad_friction: float = 0.25
    effective_radius: float = 0.15
    gap_hold_angle: float = 0.0
    hold_demand: float = 1.0

    def __post_init__(self) -> None:
        _check(self, nonnegative=_INNER_NONNEG + ("torque_ki", "torque_kd", "torque_tau", "hold_demand",
                                                  "demand_rate"),
               anysign=_INNER_ANY + ("gap_hold_angle",))
        _check_inner(self)
        if not self.angle_min <= self.gap_hold_angle < self.angle_max:
            raise ValueError(f"gap_hold_angle must be within [angle_min, angle_max), got {self.gap_hold_angle!r}")


@dataclass(frozen=True)
class RelayParams(PositionParams):
    """Relay feedback on the torque loop (Astrom-Hagglund), inner loops active.

    amplitude: relay output d, in rad of drive-shaft angle reference (the torque loop's output),
    around the bias; hysteresis: relay switches when the torque error leaves +-hysteresis [N m];
    contact_angle [rad], force_gain [N/rad]: the ECU's static model for the bias angle
    (contact + demand / (2 mu R_eff force_gain)); bias_ki: slow integral trim of the bias
    [rad/(N m s)] that centres the oscillation on the demand; pad_friction, effective_radius: as
    in CascadeParams.
    """

    amplitude: float = 2.0
    hysteresis: float = 0.2
    contact_angle: float = 5.862
    force_gain: float = 115.3
    bias_ki: float = 0.005
    pad_friction: float = 0.25
    effective_radius: float = 0.15

    def __post_init__(self) -> None:
        _check(self, nonnegative=_INNER_NONNEG + ("hysteresis", "bias_ki", "contact_angle"), anysign=_INNER_ANY)
        _check_inner(self)


#: The paper's Table 1 as CascadeParams overrides, read in the paper's units: the torque PID
#: outputs a shaft angle in deg per N m (G(s) takes deg), the position PID a speed in deg/s per
#: deg (unit-free ratios: unchanged in rad), the speed P a motor voltage in V per deg/s
#: (duty = V / 12 V); a plain PID (setpoint weight 1). What they do on FixewbPlant (a
#: lightly damped ~50 % overshoot that takes minutes to settle): docs/fixewb.md.
PAPER_TABLE1_GAINS: dict[str, float] = {
    "torque_kp": 0.5411 * DEG,
    "torque_ki": 3.809 * DEG,
    "torque_kd": 0.02623 * DEG,
    "torque_b": 1.0,
    "position_kp": 30.0,
    "position_ki": 2.0,
    "position_kd": 1.0,
    "speed_kp": 0.01 / DEG / 12.0,
}


# -- the loops ----------------------------------------------------------------------------------------
class _InnerLoops:
    """Position PID -> speed reference -> speed P -> duty, with the shaft-speed estimate."""

    def __init__(self, p: PositionParams) -> None:
        self.p = p
        self.speed = SpeedEstimator(p.speed_tau)
        self.position = Pid(p.position_kp, p.position_ki, p.position_kd, tau=p.position_tau,
                            output_limits=(-p.speed_limit, p.speed_limit))

    def reset(self) -> None:
        self.speed.reset()
        self.position.reset()

    def step(self, angle_ref: float, angle: float, dt: float) -> tuple[float, float, float]:
        """(duty, speed reference, speed estimate) for this period."""
        p = self.p
        speed = self.speed.update(angle, dt)
        speed_ref = self.position(angle_ref, angle, dt)
        duty = p.speed_kp * (speed_ref - speed)
        lim = p.duty_limit
        duty = lim if duty > lim else -lim if duty < -lim else duty
        return duty, speed_ref, speed


class PositionController(Controller):
    """Drive-shaft angle control (inner loops alone): target = shaft angle [rad]."""

    name = "position"
    params_type = PositionParams
    tracking = True

    def __init__(self, params: PositionParams | None = None) -> None:
        self.params = params if params is not None else PositionParams()
        self._inner = _InnerLoops(self.params)
        self.reset()

    def reset(self) -> None:
        self._inner.reset()

    def step(self, meas: Measurement, target: float, dt: float) -> ControlOutput:
        p = self.params
        ref = min(p.angle_max, max(p.angle_min, target))
        duty, speed_ref, speed = self._inner.step(ref, meas.shaft_angle, dt)
        return ControlOutput(duty=duty, enable=True, done=False,
                             internals={"angle_ref": ref, "speed_ref": speed_ref, "speed": speed,
                                        "error": ref - meas.shaft_angle})


class CascadeController(Controller):
    """Brake-torque tracking: target = brake torque demand [N m]."""

    name = "cascade"
    params_type = CascadeParams
    tracking = True

    def __init__(self, params: CascadeParams | None = None) -> None:
        self.params = p = params if params is not None else CascadeParams()
        self._inner = _InnerLoops(p)
        self._torque = Pid(p.torque_kp, p.torque_ki, p.torque_kd, tau=p.torque_tau,
                           output_limits=(p.gap_hold_angle, p.angle_max), setpoint_weight=p.torque_b)
        self._tb_per_newton = 2.0 * p.pad_friction * p.effective_radius
        self.reset()

    def reset(self) -> None:
        self._inner.reset()
        self._torque.reset()
        self._braking = False
        self._angle_ref = self.params.gap_hold_angle
        self._demand = 0.0

    def brake_torque(self, clamp_force: float) -> float:
        """The ECU's brake torque from a measured clamp force, 2 mu Fc R_eff [N m] (Fc < 0 counts as 0)."""
        return self._tb_per_newton * (clamp_force if clamp_force > 0.0 else 0.0)

    def step(self, meas: Measurement, target: float, dt: float) -> ControlOutput:
        p = self.params
        tb = self.brake_torque(meas.clamp_force)
        if p.demand_rate > 0.0:      # slew-rate limit on the demand (0: off)
            step = p.demand_rate * dt
            self._demand = min(self._demand + step, max(self._demand - step, target))
        else:
            self._demand = target
        target = self._demand
        braking = target > p.hold_demand
        if braking and not self._braking:
            # bumpless: the torque PID starts as if it had been holding the active reference at
            # zero demand; the new demand then acts through its P (weighted by torque_b) and I
            self._torque.reset(output=self._angle_ref, measurement=tb, setpoint=0.0)
        self._braking = braking
        if braking:
            sat = self._inner.position.saturated
            error = target - tb
            freeze = (sat > 0 and error > 0.0) or (sat < 0 and error < 0.0)
            ref = self._torque(target, tb, dt, integrate=not freeze)
        else:
            ref = p.gap_hold_angle
        self._angle_ref = ref
        duty, speed_ref, speed = self._inner.step(ref, meas.shaft_angle, dt)
        tp, ti, td = self._torque.components
        return ControlOutput(duty=duty, enable=True, done=False,
                             internals={"brake_torque": tb, "torque_error": target - tb, "angle_ref": ref,
                                        "speed_ref": speed_ref, "speed": speed, "mode": 1.0 if braking else 0.0,
                                        "torque_p": tp, "torque_i": ti, "torque_d": td})


class RelayController(Controller):
    """Relay feedback on the torque loop: angle reference = bias +- amplitude; target = demand [N m]."""

    name = "relay"
    params_type = RelayParams
    tracking = True

    def __init__(self, params: RelayParams | None = None) -> None:
        self.params = p = params if params is not None else RelayParams()
        self._inner = _InnerLoops(p)
        self._tb_per_newton = 2.0 * p.pad_friction * p.effective_radius
        self.reset()

    def reset(self) -> None:
        self._inner.reset()
        self._trim = 0.0
        self._side = 1.0

    def step(self, meas: Measurement, target: float, dt: float) -> ControlOutput:
        p = self.params
        tb = self._tb_per_newton * max(0.0, meas.clamp_force)
        error = target - tb
        if error > p.hysteresis:
            self._side = 1.0
        elif error < -p.hysteresis:
            self._side = -1.0
        self._trim += p.bias_ki * error * dt
        bias = p.contact_angle + max(0.0, target) / (self._tb_per_newton * p.force_gain) + self._trim
        ref = min(p.angle_max, max(p.angle_min, bias + p.amplitude * self._side))
        duty, speed_ref, speed = self._inner.step(ref, meas.shaft_angle, dt)
        return ControlOutput(duty=duty, enable=True, done=False,
                             internals={"brake_torque": tb, "torque_error": error, "angle_ref": ref,
                                        "bias": bias, "relay": self._side, "speed_ref": speed_ref,
                                        "speed": speed})
