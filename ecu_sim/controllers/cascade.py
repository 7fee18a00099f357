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

import math
from dataclasses import dataclass

from ecu_sim.controllers.base import Controller, ControlOutput, Measurement
from ecu_sim.controllers.pid import Pid
from ecu_sim.controllers.speed import SpeedEstimator
from hil.params import ANY_SIGN, Params, param

DEG = math.pi / 180.0


# -- parameters -----------------------------------------------------------------------------------
@dataclass(frozen=True)
class PositionParams(Params):
    """Inner loops: position PID -> shaft speed reference -> speed P -> duty (bench-tuned on FixewbPlant,
    docs/fixewb.md)."""

    position_kp: float = param(60.0, "1/s", "calibrated", "position PID P: shaft angle error -> speed reference")
    position_ki: float = param(5.0, "1/s^2", "calibrated", "position PID I: removes the speed P's and the wedge "
                               "load's offset", strict=False)
    position_kd: float = param(0.0, "1", "calibrated", "position PID D: not needed with the speed loop inside",
                               strict=False)
    position_tau: float = param(0.005, "s", "assumed", "derivative filter of the position PID", strict=False)
    speed_limit: float = param(220.0, "rad/s", "derived", "|speed reference| limit, 91 % of the no-load shaft speed")
    speed_kp: float = param(0.03, "1/(rad/s)", "calibrated", "speed P: duty per rad/s of shaft speed error")
    duty_limit: float = param(1.0, "1", "assumed", "|duty| limit; 1 = full bridge", maximum=1.0)
    speed_tau: float = param(0.002, "s", "assumed", "speed-estimate filter", strict=False)
    angle_min: float = param(0.0, "rad", "assumed", "lowest angle reference (A0, the gap fully open)",
                             minimum=ANY_SIGN)
    angle_max: float = param(280.0, "rad", "assumed", "highest angle reference, inside the stroke")

    def _check(self) -> None:
        if not self.angle_min < self.angle_max:
            raise ValueError(f"angle_min must be < angle_max, got {self.angle_min!r} >= {self.angle_max!r}")


@dataclass(frozen=True)
class CascadeParams(PositionParams):
    """Torque PID on top of the inner loops (bench-tuned defaults, docs/fixewb.md).

    The torque PID turns the brake torque error into a drive-shaft angle reference
    (derivative on the measured torque), limited to [gap_hold_angle, angle_max].
    """

    torque_kp: float = param(0.32, "rad/(N m)", "calibrated", "torque PID P (relay + ZN, then refined bus-free)")
    torque_ki: float = param(0.21, "rad/(N m s)", "calibrated", "torque PID I", strict=False)
    torque_kd: float = param(0.23, "rad s/(N m)", "calibrated", "torque PID D on the measured torque: damps G(s)'s "
                             "resonance", strict=False)
    torque_tau: float = param(0.075, "s", "calibrated", "torque derivative filter; keeps force-sensor noise harmless",
                              strict=False)
    torque_b: float = param(0.68, "1", "calibrated", "setpoint weight of the torque P: takes the step kick off")
    demand_rate: float = param(0.0, "N m/s", "assumed", "slew-rate limit on the demand; 0 = off", strict=False)
    pad_friction: float = param(0.25, "1", "paper", "mu the ECU assumes for Tb = 2 mu Fc R_eff")
    effective_radius: float = param(0.15, "m", "paper", "R_eff the ECU assumes")
    gap_hold_angle: float = param(0.0, "rad", "paper", "shaft angle the position loop holds at zero demand",
                                  minimum=ANY_SIGN)
    hold_demand: float = param(1.0, "N m", "assumed", "demands at or below it count as zero (position hold)",
                               strict=False)

    def _check(self) -> None:
        super()._check()
        if not self.angle_min <= self.gap_hold_angle < self.angle_max:
            raise ValueError(f"gap_hold_angle must be within [angle_min, angle_max), got {self.gap_hold_angle!r}")


@dataclass(frozen=True)
class RelayParams(PositionParams):
    """Relay feedback on the torque loop (Astrom-Hagglund), inner loops active (docs/fixewb.md).

    The bias angle is the ECU's static model, contact + demand / (2 mu R_eff force_gain),
    trimmed slowly by bias_ki so the oscillation centres on the demand.
    """

    amplitude: float = param(2.0, "rad", "calibrated", "relay output d in rad of drive-shaft angle reference, "
                             "around the bias")
    hysteresis: float = param(0.2, "N m", "assumed", "the relay switches when the torque error leaves "
                              "+-hysteresis", strict=False)
    contact_angle: float = param(5.862, "rad", "derived", "the ECU's idea of where the pads touch", strict=False)
    force_gain: float = param(115.3, "N/rad", "paper", "G(s)'s DC gain, for the bias angle")
    bias_ki: float = param(0.005, "rad/(N m s)", "assumed", "slow integral trim of the bias", strict=False)
    pad_friction: float = param(0.25, "1", "paper", "mu the ECU assumes, as in CascadeParams")
    effective_radius: float = param(0.15, "m", "paper", "R_eff the ECU assumes, as in CascadeParams")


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
    params: PositionParams
    tracking = True

    def _build(self) -> None:
        self._inner = _InnerLoops(self.params)

    def _reset(self) -> None:
        self._inner.reset()

    def _step(self, meas: Measurement, target: float, dt: float) -> ControlOutput:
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
    params: CascadeParams
    tracking = True

    def _build(self) -> None:
        p = self.params
        self._inner = _InnerLoops(p)
        self._torque = Pid(p.torque_kp, p.torque_ki, p.torque_kd, tau=p.torque_tau,
                           output_limits=(p.gap_hold_angle, p.angle_max), setpoint_weight=p.torque_b)
        self._tb_per_newton = 2.0 * p.pad_friction * p.effective_radius

    def _reset(self) -> None:
        self._inner.reset()
        self._torque.reset()
        self._braking = False
        self._angle_ref = self.params.gap_hold_angle
        self._demand = 0.0

    def brake_torque(self, clamp_force: float) -> float:
        """The ECU's brake torque from a measured clamp force, 2 mu Fc R_eff [N m] (Fc < 0 counts as 0)."""
        return self._tb_per_newton * (clamp_force if clamp_force > 0.0 else 0.0)

    def _step(self, meas: Measurement, target: float, dt: float) -> ControlOutput:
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
    params: RelayParams
    tracking = True

    def _build(self) -> None:
        self._inner = _InnerLoops(self.params)
        self._tb_per_newton = 2.0 * self.params.pad_friction * self.params.effective_radius

    def _reset(self) -> None:
        self._inner.reset()
        self._trim = 0.0
        self._side = 1.0

    def _step(self, meas: Measurement, target: float, dt: float) -> ControlOutput:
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
