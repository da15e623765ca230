"""Small types shared by the sim autopilot's modules: outputs, counters, validated setpoints, constants."""

from __future__ import annotations

from dataclasses import dataclass, field

from companion.mavlink.dialect import MAVLinkMessage
from companion.mavlink.dialect import mavlink as mav

COMPONENT_ID = mav.MAV_COMP_ID_AUTOPILOT1
STATUSTEXT_MIN_INTERVAL_S = 2.0  # per reason, vehicle time
STATUSTEXT_INFO_INTERVAL_S = 60.0  # for expected, informational repeats (setpoint fields a mode ignores)
STATUSTEXT_CHUNK = 50

#: Messages that must be signed when the vehicle has a signing key (commands and guidance).
PROTECTED = frozenset(
    {
        mav.MAVLINK_MSG_ID_COMMAND_LONG,
        mav.MAVLINK_MSG_ID_COMMAND_INT,
        mav.MAVLINK_MSG_ID_SET_MODE,
        mav.MAVLINK_MSG_ID_SET_POSITION_TARGET_GLOBAL_INT,
        mav.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED,
        mav.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET,
        mav.MAVLINK_MSG_ID_MISSION_ITEM_INT,
        mav.MAVLINK_MSG_ID_MISSION_ITEM,
        mav.MAVLINK_MSG_ID_MISSION_COUNT,
        mav.MAVLINK_MSG_ID_MISSION_CLEAR_ALL,
        mav.MAVLINK_MSG_ID_PARAM_SET,
        mav.MAVLINK_MSG_ID_REQUEST_DATA_STREAM,
    }
)


@dataclass(slots=True)
class Out:
    """A message to send: ``reply`` True = to the peer the request came from, False = to every peer."""

    msg: MAVLinkMessage
    reply: bool = True


@dataclass
class AutopilotStats:
    """Counters (monotonic). ``rejected`` maps a short reason to how often it happened."""

    messages_in: int = 0
    commands: int = 0
    acks: dict[int, int] = field(default_factory=dict)  # MAV_RESULT -> count
    setpoints_accepted: int = 0
    setpoints_rejected: int = 0
    setpoints_signal_only: int = 0  # PX4: valid setpoints received outside OFFBOARD (proof of life only)
    unsigned_dropped: int = 0
    wrong_target: int = 0
    statustext_sent: int = 0
    statustext_suppressed: int = 0
    failsafes: int = 0
    rejected: dict[str, int] = field(default_factory=dict)

    def reject(self, reason: str) -> None:
        self.rejected[reason] = self.rejected.get(reason, 0) + 1

    @property
    def rejected_total(self) -> int:
        return sum(self.rejected.values())


@dataclass(frozen=True, slots=True)
class Setpoint:
    """A validated guidance target in ENU (None = not given). ``t_s`` is when it was received."""

    t_s: float
    x_m: float | None = None
    y_m: float | None = None
    up_m: float | None = None
    vx_mps: float | None = None
    vy_mps: float | None = None
    frame: int = mav.MAV_FRAME_GLOBAL_INT
    type_mask: int = 0
    lat_deg: float = 0.0
    lon_deg: float = 0.0
    alt_m: float = 0.0
