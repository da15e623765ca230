"""Which ground-station messages to the relay take it from the companion, or hand it back (pure).

The ingest passes every message of :data:`OPERATOR_MESSAGE_IDS` that a GCS link sends to the relay;
:func:`operator_intent` says what it means for the engagement machine: ``(to_guided, what)``, or None when
it neither takes nor returns control (a parameter read, a message-rate request, a camera command...).

Takes control: a mode change to any mode but the companion's, return-to-launch, land, loiter, mission
start, a reposition or guided waypoint of the operator's own, arm/disarm, pause/continue, flight
termination, the operator's own setpoints, and manual control / RC override. Hands back: a mode change to
the guided mode (GUIDED / OFFBOARD).
"""

from __future__ import annotations

from companion.mavlink.dialect import MAVLinkMessage
from companion.mavlink.dialect import mavlink as mav
from companion.service.drivers.autopilots import Family, VehicleClass, guided_mode, mode_matches, mode_name

OPERATOR_MESSAGE_IDS = frozenset({
    mav.MAVLINK_MSG_ID_SET_MODE, mav.MAVLINK_MSG_ID_COMMAND_LONG, mav.MAVLINK_MSG_ID_COMMAND_INT,
    mav.MAVLINK_MSG_ID_SET_POSITION_TARGET_GLOBAL_INT, mav.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED,
    mav.MAVLINK_MSG_ID_MISSION_ITEM_INT, mav.MAVLINK_MSG_ID_MISSION_ITEM, mav.MAVLINK_MSG_ID_MANUAL_CONTROL,
    mav.MAVLINK_MSG_ID_RC_CHANNELS_OVERRIDE,
})  # fmt: skip
_TAKEOVER_COMMANDS = {
    mav.MAV_CMD_NAV_RETURN_TO_LAUNCH: "RTL command",
    mav.MAV_CMD_NAV_LAND: "LAND command",
    mav.MAV_CMD_NAV_LOITER_UNLIM: "LOITER command",
    mav.MAV_CMD_NAV_LOITER_TIME: "LOITER command",
    mav.MAV_CMD_NAV_TAKEOFF: "TAKEOFF command",
    mav.MAV_CMD_MISSION_START: "MISSION_START",
    mav.MAV_CMD_DO_REPOSITION: "DO_REPOSITION",
    mav.MAV_CMD_COMPONENT_ARM_DISARM: "ARM/DISARM",
    mav.MAV_CMD_DO_PAUSE_CONTINUE: "PAUSE/CONTINUE",
    mav.MAV_CMD_DO_FLIGHTTERMINATION: "FLIGHT TERMINATION",
    mav.MAV_CMD_DO_SET_MISSION_CURRENT: "SET_MISSION_CURRENT",
}
_RC_FIELDS = tuple(f"chan{i}_raw" for i in range(1, 9))
_COMMANDS = {mav.MAVLINK_MSG_ID_COMMAND_LONG, mav.MAVLINK_MSG_ID_COMMAND_INT}


def _custom_mode(fam: Family, param2: float, param3: float) -> int:
    """DO_SET_MODE's custom mode: ArduPilot param2; PX4 main mode param2, sub mode param3."""
    if fam == "px4":
        return (int(param2) & 0xFF) << 16 | (int(param3) & 0xFF) << 24
    return int(param2)


def _mode_change(fam: Family, cls: VehicleClass, custom: int, how: str) -> tuple[bool, str]:
    req = guided_mode(fam, cls)
    to_guided = req is not None and mode_matches(fam, req, custom)
    return to_guided, f"{how} {mode_name(fam, cls, custom)}"


def operator_intent(msg: MAVLinkMessage, fam: Family, cls: VehicleClass) -> tuple[bool, str] | None:
    """``(to_guided, what)`` for a GCS message to the relay that takes or returns control, else None."""
    mid = msg.get_msgId()
    if mid == mav.MAVLINK_MSG_ID_SET_MODE:
        return _mode_change(fam, cls, int(msg.custom_mode), "SET_MODE")
    if mid in _COMMANDS:
        cmd = int(msg.command)
        if cmd == mav.MAV_CMD_DO_SET_MODE:
            custom = _custom_mode(fam, float(msg.param2), float(msg.param3))
            return _mode_change(fam, cls, custom, "DO_SET_MODE")
        what = _TAKEOVER_COMMANDS.get(cmd)
        return None if what is None else (False, what)
    if mid in (mav.MAVLINK_MSG_ID_MISSION_ITEM_INT, mav.MAVLINK_MSG_ID_MISSION_ITEM):
        return (False, "guided waypoint") if int(msg.current) == 2 else None
    if mid == mav.MAVLINK_MSG_ID_RC_CHANNELS_OVERRIDE:  # 0 and UINT16_MAX release a channel
        held = any(0 < int(getattr(msg, f, 0)) < 0xFFFF for f in _RC_FIELDS)
        return (False, "RC override") if held else None
    if mid == mav.MAVLINK_MSG_ID_MANUAL_CONTROL:
        return False, "manual control"
    if mid in OPERATOR_MESSAGE_IDS:
        return False, "setpoint"
    return None
