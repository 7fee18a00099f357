"""What the tests of real DBCs share: tests/foreign_fd.dbc (29-bit IDs, Motorola signed and float signals,
a multiplexed message, a 64-byte CAN FD frame with bit-rate switch and E2E, a 12-byte one without), a role
map onto it, and frames of every kind to send through the log, replay, export and the buses."""

from __future__ import annotations

from pathlib import Path

import can

from hil.can.codec import FrameCodec, load_dbc
from hil.can.roles import MessageRole, RoleMap

FD_DBC = Path(__file__).resolve().parent / "foreign_fd.dbc"

FD_ROLES = RoleMap({
    "feedback": MessageRole("BRK_Feedback", {"counter": "FbCtr", "crc": "FbCrc", "state": "FbState",
                                             "position": "FbPosition", "torque": "FbTorque", "current": "FbCurrent",
                                             "speed": "FbSpeed", "odometer": "FbOdometer"}, e2e=True),
    "demand": MessageRole("VCU_BrakeDemand", {"mode": "DemandMode", "force": "DemandForce", "gain": "DemandGain",
                                              "level": "DemandLevel"}),
    "diag": MessageRole("BRK_Diag", {"page": "DiagPage", "temp": "DiagTemp", "volt": "DiagVolt",
                                     "flags": "DiagFlags"}),
    "info": MessageRole("VCU_Info", {"speed": "InfoSpeed", "slope": "InfoSlope"}),
})


def fd_codec() -> FrameCodec:
    return FrameCodec(load_dbc(FD_DBC), FD_ROLES, dbc_path=str(FD_DBC), required_roles=())


def fd_frames(t0: float = 1_800_000_000.0, n: int = 20) -> list[can.Message]:
    """n rounds of: the 64-byte FD feedback (29-bit, BRS), the 29-bit classic demand, the multiplexed diag
    (both pages), the 12-byte FD info (no BRS), an FD frame with ESI set, and a classic 11-bit frame of no
    message; 1 ms apart, timestamps in s."""
    codec = fd_codec()
    out = []
    for k in range(n):
        t = t0 + k * 6e-3
        out += [
            codec["feedback"].encode({"state": k % 5, "position": k * 0.25, "torque": -k * 1.5, "current": 2.5,
                                      "speed": 10.0 - k, "odometer": 1000.0 + k}, k % 15, timestamp=t),
            codec["demand"].encode({"mode": k % 4, "force": 50.0 * k, "gain": 0.5 * k}, timestamp=t + 1e-3),
            codec["diag"].encode({"page": k % 2, "temp": 21.5, "volt": 12.5, "flags": k}, timestamp=t + 2e-3),
            codec["info"].encode({"speed": 3.0 * k, "slope": -1.25}, timestamp=t + 3e-3),
            can.Message(arbitration_id=0x1F0, is_extended_id=False, is_fd=True, bitrate_switch=True,
                        error_state_indicator=True, data=bytes(range(k, k + 16)), timestamp=t + 4e-3),
            can.Message(arbitration_id=0x7AB, is_extended_id=False, data=bytes([k, 2]), timestamp=t + 5e-3),
        ]
    return out


def flags(m: can.Message) -> tuple:
    """What a frame is on the wire (its time apart)."""
    return (m.arbitration_id, m.is_extended_id, m.is_fd, m.bitrate_switch, m.error_state_indicator,
            m.is_remote_frame, bytes(m.data))
