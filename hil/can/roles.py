"""The role map: which DBC message and signals carry each quantity on the bus.

Code never names a CAN ID: it asks for a role ("command", "sensors", ...) and a
field ("duty", "angle", ...); this map says which message and signal that is.
The defaults map onto `dbc/brake_hil.dbc`; a user with a foreign ECU supplies
their own DBC and map (profile `[roles]`), checked against the DBC at start.

Only command, sensors and request are required: an ECU without a force sensor, a status
frame, internals or the plant truth says `present = false` for the role, and nobody sends it
or waits for it. A labelled field's values go through the role's value map, bench label =
the ECU's own value (`[roles.request.values.mode] APPLY = "Close"`, `[roles.status.values.state]
HOLD = 6`): one direction for what the bench sends and what it reads.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, replace

from hil.errors import DbcError


@dataclass(frozen=True)
class MessageRole:
    """One role: a DBC message, the signal of each field, and its E2E protection."""

    message: str
    signals: Mapping[str, str]
    #: alive counter + CRC-8 on this message (signals "counter" and "crc" must exist)
    e2e: bool = False
    #: data ID for the CRC; None = the DBC's E2EDataID attribute
    data_id: int | None = None
    #: which fields must be present (others are optional in a foreign DBC)
    required: tuple[str, ...] = ()
    #: field -> factor from the DBC signal's physical value to the bench's unit (a foreign ECU's
    #: duty as a fraction is scale 100 into %); unlisted fields are 1
    scale: Mapping[str, float] = field(default_factory=dict)
    #: False: the ECU under test has no such frame (`[roles.<role>] present = false`): nobody sends it,
    #: nobody waits for it, the metrics that need it are not measured (only OPTIONAL_ROLES may be absent)
    present: bool = True
    #: field -> {bench label -> the ECU's own raw value} (`[roles.<role>.values.<field>]`): how a labelled
    #: field's values are numbered on this ECU's bus; a field not here uses the DBC's labels as the bench's
    values: Mapping[str, Mapping[str, int]] = field(default_factory=dict)


def _role(message: str, e2e: bool, required: tuple[str, ...], **signals: str) -> MessageRole:
    if e2e:
        signals = {"counter": "AliveCounter", "crc": "Crc8", **signals}
    return MessageRole(message=message, signals=signals, e2e=e2e, required=required)


#: role name -> MessageRole for the bench's own DBC
DEFAULT_ROLES: dict[str, MessageRole] = {
    "command": _role("ECU_MotorCommand", True, ("duty",), duty="MotorDuty", enable="MotorEnable"),
    "sensors": _role("PLANT_Sensors", True, ("angle", "current"), angle="ShaftAngle", current="MotorCurrent"),
    "force": _role("PLANT_ClampForce", True, ("force",), force="ClampForce"),
    "request": _role("BENCH_BrakeRequest", True, ("mode", "target"), mode="Mode", target_type="TargetType",
                     target="Target", controller="Controller"),
    "status": _role("ECU_Status", True, ("state",), state="State", fault_code="FaultCode",
                    active_controller="ActiveController", rejected="RejectedFrames",
                    tracking_error="TrackingError"),
    "internals": _role("ECU_Internals", False, (), s1="SlidingSurface1", s2="SlidingSurface2",
                       i_desired="DesiredCurrent", speed="SpeedEstimate"),
    "truth": _role("PLANT_Truth", False, (), stage="Stage", angle="TrueAngle", force="TrueForce",
                   speed="MotorSpeed"),
    # the motor's winding and driver, beside the truth while the model has them on (PLANT_Truth is full)
    "thermal": _role("PLANT_Thermal", False, (), temperature="WindingTemperature",
                     resistance="WindingResistance", limited="CurrentLimited"),
}

#: the roles a closed loop cannot run without
REQUIRED_ROLES = ("command", "sensors", "request")
#: the roles a profile may declare absent (`present = false`)
OPTIONAL_ROLES = ("force", "status", "internals", "truth", "thermal")
#: roles whose messages the bench brings from its own DBC when a foreign DBC lacks them
BENCH_ROLES = ("truth", "internals")


@dataclass(frozen=True)
class RoleMap:
    roles: Mapping[str, MessageRole] = field(default_factory=lambda: dict(DEFAULT_ROLES))

    def __getitem__(self, role: str) -> MessageRole:
        try:
            return self.roles[role]
        except KeyError:
            raise DbcError(f"no role '{role}' in the role map", expected=f"one of {sorted(self.roles)}") from None

    def __contains__(self, role: str) -> bool:
        return role in self.roles

    def with_e2e(self, enabled: bool) -> RoleMap:
        """The same map with E2E generation/checks switched on or off for every role that has it."""
        out = {}
        for name, r in self.roles.items():
            has = "counter" in r.signals and "crc" in r.signals
            out[name] = replace(r, e2e=enabled and has)
        return RoleMap(out)

    def present(self) -> RoleMap:
        """The map without the roles the ECU under test does not have (`present = false`)."""
        return RoleMap({name: r for name, r in self.roles.items() if r.present})
