"""Gear, screw-nut and clamp of the IEPB (paper eq. 4-19), seen from the motor shaft.

Kinematics: the nut advances p/(2 pi N) per radian of motor angle (eq. 17). The
first `gap_angle` radians only clear the clearance d1 + d3 (stage I1/I4, no force);
beyond it the pads are compressed by d4 and push back with the clamp force
(eq. 15/19)

    F = k_brake d4 + b_brake d4',   F >= 0.

The screw friction is Coulomb with coefficient mu = tan(phi) (eq. 10-11): the
torque the load puts on the motor is

    forward  (nut advancing):  T = F r tan(alpha + phi) / N  > 0
    backward (nut retracting): T = F r tan(alpha - phi) / N  < 0 when alpha < phi

and any motor torque between the two leaves the screw standing: that band
contains 0, which is the self-locking that holds the force with the power off.
Without load (I1/I4) the nut only drags viscously along the thread; paper eq. 8
reflects that as c_v r^2 / (N cos alpha)^2 onto the motor (sliding speed along the
helix, not the axial speed). The nut's mass is reflected with the axial kinematics
(p / 2 pi N)^2; it is ~3e-8 of the rotor's inertia (paper eq. 25's factor
would give ~1e-5): negligible either way.
"""

from __future__ import annotations

import math
from enum import IntEnum


class Stage(IntEnum):
    """The paper's stages (Figure 3), as the PlantState.stage ints."""

    REST = 0
    GAP_TRAVEL = 1  # I1: nut advancing through the clearance, no force
    CLAMPING = 2    # I2: pads compressed, force rising (or held, self-locked)
    RELEASING = 3   # I3: pads compressed, nut retracting, force falling
    RETURN = 4      # I4: nut retracting through the clearance


class ScrewNut:
    """Gear + screw-nut + clamp stiffness: forces and torques as functions of motor angle and speed."""

    def __init__(self, *, gear_ratio: float, pitch: float, radius: float, friction: float,
                 nut_viscous: float, nut_mass: float, gap_angle: float,
                 stiffness: float, damping: float) -> None:
        for label, value in (("gear_ratio", gear_ratio), ("pitch", pitch), ("radius", radius),
                             ("stiffness", stiffness)):
            if not (value > 0.0 and math.isfinite(value)):
                raise ValueError(f"screw-nut {label} must be positive and finite, got {value!r}")
        for label, value in (("friction", friction), ("nut_viscous", nut_viscous),
                             ("nut_mass", nut_mass), ("gap_angle", gap_angle), ("damping", damping)):
            if not (value >= 0.0 and math.isfinite(value)):
                raise ValueError(f"screw-nut {label} must be >= 0 and finite, got {value!r}")
        self.gear_ratio = gear_ratio
        self.pitch = pitch
        self.radius = radius
        self.friction = friction
        self.gap_angle = gap_angle
        self.stiffness = stiffness
        self.damping = damping
        #: lead angle alpha = atan(p / (2 pi r)) [rad]
        self.lead_angle = math.atan(pitch / (2.0 * math.pi * radius))
        #: friction angle phi = atan(mu) [rad]
        self.friction_angle = math.atan(friction)
        #: nut travel per radian of motor angle [m/rad]
        self.travel_per_rad = pitch / (2.0 * math.pi * gear_ratio)
        #: clamp force per radian past the gap [N/rad] and per rad/s [N s/rad]
        self.force_per_rad = stiffness * self.travel_per_rad
        self.force_per_speed = damping * self.travel_per_rad
        #: load torque at the motor per newton of clamp force [N m / N], forward and backward
        self.torque_per_newton_fwd = radius * math.tan(self.lead_angle + self.friction_angle) / gear_ratio
        self.torque_per_newton_bwd = radius * math.tan(self.lead_angle - self.friction_angle) / gear_ratio
        #: thread viscous drag and nut mass reflected onto the motor shaft
        self.reflected_viscous = nut_viscous * (radius / (gear_ratio * math.cos(self.lead_angle))) ** 2
        self.reflected_inertia = nut_mass * self.travel_per_rad ** 2

    @property
    def self_locking(self) -> bool:
        """True when the spring cannot back-drive the screw (alpha < phi)."""
        return self.lead_angle < self.friction_angle

    def nut_travel(self, angle: float) -> float:
        """Nut displacement from the initial point A0 [m] (eq. 14, 17)."""
        return angle * self.travel_per_rad

    def compression(self, angle: float) -> float:
        """Pad/calliper compression d4 [m] (eq. 18), 0 inside the gap."""
        excess = angle - self.gap_angle
        return excess * self.travel_per_rad if excess > 0.0 else 0.0

    def clamp_force(self, angle: float, speed: float) -> float:
        """F = k d4 + b d4', clipped at 0 (the pads cannot pull) [N] (eq. 15, 19)."""
        excess = angle - self.gap_angle
        if excess <= 0.0:
            return 0.0
        force = self.force_per_rad * excess + self.force_per_speed * speed
        return force if force > 0.0 else 0.0

    def load_torque(self, force: float, direction: int) -> float:
        """Torque the clamp force puts on the motor while moving in `direction` [N m] (eq. 10-12)."""
        if force <= 0.0:
            return 0.0
        return force * (self.torque_per_newton_fwd if direction > 0 else self.torque_per_newton_bwd)

    def holding_band(self, force: float) -> tuple[float, float]:
        """(lowest, highest) motor-side torque the screw resists without moving at `force` [N m]."""
        if force <= 0.0:
            return (0.0, 0.0)
        return (force * self.torque_per_newton_bwd, force * self.torque_per_newton_fwd)

    def spring_energy(self, angle: float) -> float:
        """Energy stored in the clamp stiffness, k d4^2 / 2 [J]."""
        d4 = self.compression(angle)
        return 0.5 * self.stiffness * d4 * d4

    def stage(self, angle: float, direction: int, standing: bool, previous: int) -> Stage:
        """The paper's stage from contact and direction of motion.

        Standing in contact keeps I2/I3 (clamped, self-locked); standing in the gap is REST.
        """
        contact = angle > self.gap_angle
        if standing:
            if contact:
                return Stage(previous) if previous in (Stage.CLAMPING, Stage.RELEASING) else Stage.CLAMPING
            return Stage.REST
        if contact:
            return Stage.CLAMPING if direction > 0 else Stage.RELEASING
        return Stage.GAP_TRAVEL if direction > 0 else Stage.RETURN
