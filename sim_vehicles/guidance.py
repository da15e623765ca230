"""Guidance the sim autopilot accepts, per personality and vehicle kind (SET_POSITION_TARGET_GLOBAL_INT,
MISSION_ITEM_INT guided waypoints) and how wire coordinates become ENU targets.

What each one takes (as the real autopilots do):

=====================  ==============================================  =================================
autopilot / kind       SET_POSITION_TARGET_GLOBAL_INT (GUIDED/OFFBOARD)  also steered by
=====================  ==============================================  =================================
ArduPlane              altitude only (lat/lon/velocity ignored)          DO_REPOSITION, MISSION_ITEM_INT
                                                                         current=2 (GUIDED only)
ArduCopter / Rover     position, velocity, position+velocity; a          DO_REPOSITION, MISSION_ITEM_INT
                       velocity lasts GUID_TIMEOUT (3 s) then holds      current=2
PX4 fixed-wing         position (velocity ignored; loiter type 12288 ok) DO_REPOSITION (-> HOLD)
PX4 multicopter/rover  position, velocity, position+velocity            DO_REPOSITION (-> HOLD)
=====================  ==============================================  =================================

Frames: ArduPilot 0/5 (AMSL), 3/6 (relative to home), 10/11 (terrain = flat ground at home); PX4 only
5, 6, 11 (its docs). type_mask: x and y together, acceleration/force not supported, bits >= 12 only PX4
fixed-wing's loiter setpoint; anything else is rejected with a STATUSTEXT and counted, and the vehicle
keeps flying its last valid plan. ArduPilot ignores setpoints outside GUIDED (counted, STATUSTEXT).
PX4 counts every valid setpoint as offboard proof of life in any mode but flies it only in OFFBOARD;
entering OFFBOARD needs a setpoint younger than :data:`OFFBOARD_ENTRY_MAX_AGE_S` (a > 2 Hz stream), and
COM_OF_LOSS_T (1 s) without one triggers the failsafe (HOLD unless COM_OBL_RC_ACT says RTL/LAND).
"""

from __future__ import annotations

import math

from companion.mavlink.dialect import MAVLinkMessage
from companion.mavlink.dialect import mavlink as mav
from companion.mavlink.units import lat_lon_from_e7
from sim_vehicles.protocol import STATUSTEXT_INFO_INTERVAL_S, Out, Setpoint
from sim_vehicles.state import AutopilotState

OFFBOARD_ENTRY_MAX_AGE_S = 0.5
MAX_ABS_ALT_M = 100_000.0
AMSL_FRAMES = frozenset({mav.MAV_FRAME_GLOBAL, mav.MAV_FRAME_GLOBAL_INT})
RELATIVE_FRAMES = frozenset(
    {
        mav.MAV_FRAME_GLOBAL_RELATIVE_ALT,
        mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        mav.MAV_FRAME_GLOBAL_TERRAIN_ALT,
        mav.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
    }
)
PX4_FW_LOITER_SETPOINT = 0x3000


# --- coordinates ----------------------------------------------------------------------------------------


def _check_lat_lon(lat: float, lon: float) -> None:
    if not (math.isfinite(lat) and math.isfinite(lon)):
        raise ValueError("latitude/longitude missing or not a number")
    if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
        raise ValueError(f"latitude/longitude out of range ({lat:g}, {lon:g})")


def wire_to_enu(
    ap: AutopilotState, frame: int, lat: float, lon: float, alt: float
) -> tuple[float, float, float]:
    """Geodetic target in MAVLink ``frame`` -> ENU (x, y, up) metres; ValueError if unusable.

    AMSL frames: exactly ``LocalFrame.to_enu``. Relative / terrain frames: the point at (lat, lon) whose
    ENU ``up`` equals ``alt`` (the inverse of how the sim reports ``relative_alt``), found by a fixed-point
    iteration on the geodetic height (the error shrinks by 1 - cos(distance / earth radius) per step: 4
    steps to below 0.1 mm at 400 km).
    """
    _check_lat_lon(lat, lon)
    if not (math.isfinite(alt) and abs(alt) <= MAX_ABS_ALT_M):
        raise ValueError(f"altitude {alt!r} not usable")
    if frame in AMSL_FRAMES:
        e, n, u = ap.frame.to_enu(lat, lon, alt)
        return float(e), float(n), float(u)
    if frame not in RELATIVE_FRAMES:
        raise ValueError(f"unsupported frame {frame}")
    h = ap.home_geo[2] + alt
    for _ in range(8):
        e, n, u = ap.frame.to_enu(lat, lon, h)
        if abs(alt - float(u)) < 1e-5:
            break
        h += alt - float(u)
    return float(e), float(n), float(alt)


def wire_alt_to_up(ap: AutopilotState, frame: int, alt: float) -> float:
    """A target altitude alone -> ENU up at the vehicle's last reported position."""
    if not (math.isfinite(alt) and abs(alt) <= MAX_ABS_ALT_M):
        raise ValueError(f"altitude {alt!r} not usable")
    if frame in AMSL_FRAMES:
        lat, lon, _ = ap.last_fix_geo
        return float(ap.frame.to_enu(lat, lon, alt)[2])
    if frame in RELATIVE_FRAMES:
        return float(alt)
    raise ValueError(f"unsupported frame {frame}")


# --- SET_POSITION_TARGET_GLOBAL_INT ---------------------------------------------------------------------


def parse_setpoint(ap: AutopilotState, msg: MAVLinkMessage, now_s: float) -> Setpoint | str:
    """A validated :class:`Setpoint`, or the reason it is rejected."""
    frame, mask = int(msg.coordinate_frame), int(msg.type_mask)
    if frame not in ap.p.setpoint_frames:
        if ap.p.name == "ardupilot":
            return "Invalid coord frame in SET_POSITION_TARGET_GLOBAL_INT"
        return f"Setpoint frame {frame} unsupported (use 5, 6 or 11)"
    high = mask & 0xF000
    if high and not (ap.p.name == "px4" and ap.kind == "fixed_wing" and high == PX4_FW_LOITER_SETPOINT):
        return f"Setpoint type_mask 0x{mask:04x} unsupported"
    pos, vel, acc = mask & 7, (mask >> 3) & 7, (mask >> 6) & 7
    if acc != 7 or mask & mav.POSITION_TARGET_TYPEMASK_FORCE_SET:
        return "Acceleration/force setpoints unsupported"
    if pos & 3 not in (0, 3) or vel & 3 not in (0, 3):
        return f"Setpoint type_mask 0x{mask:04x}: x and y must go together"
    use_xy, use_z, use_v = pos & 3 == 0, pos & 4 == 0, vel & 3 == 0
    if not (use_xy or use_z or use_v):
        return "Setpoint type_mask ignores every field"
    x = y = up = vx = vy = None
    lat = lon = 0.0
    try:
        if use_xy:
            lat, lon = lat_lon_from_e7(int(msg.lat_int), int(msg.lon_int))
            alt_for_xy = float(msg.alt) if use_z else ap.vehicle.up_m
            xy_frame = frame if use_z else mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
            x, y, up_xy = wire_to_enu(ap, xy_frame, lat, lon, alt_for_xy)
            up = up_xy if use_z else None
        elif use_z:
            up = wire_alt_to_up(ap, frame, float(msg.alt))
    except ValueError as exc:
        return f"Setpoint rejected: {exc}"
    if use_v:
        vn, ve = float(msg.vx), float(msg.vy)
        limit = 3.0 * max(ap.vehicle.limits.max_speed_mps, 1.0)
        if not (math.isfinite(vn) and math.isfinite(ve)) or math.hypot(vn, ve) > limit:
            return f"Setpoint velocity out of range (> {limit:g} m/s)"
        vx, vy = ve, vn  # NED (north, east) -> ENU (east, north)
    return Setpoint(now_s, x, y, up, vx, vy, frame, mask, lat, lon, float(msg.alt))


def offboard_signal_ok(ap: AutopilotState, now_s: float) -> bool:
    sp = ap.last_setpoint
    limit = min(OFFBOARD_ENTRY_MAX_AGE_S, ap.settings.offboard_loss_s)
    return sp is not None and now_s - sp.t_s <= limit


def apply_setpoint(ap: AutopilotState, sp: Setpoint, now_s: float) -> None:
    """Fly ``sp`` the way this personality / vehicle kind does (see the module table)."""
    v = ap.vehicle
    has_xy, has_v = sp.x_m is not None, sp.vx_mps is not None
    if ap.p.name == "ardupilot" and ap.kind == "fixed_wing":
        has_xy = has_v = False  # ArduPlane GUIDED takes only the altitude
    elif ap.p.name == "px4" and ap.kind == "fixed_wing":
        has_v = False
    duration = ap.settings.guided_timeout_s if ap.p.name == "ardupilot" else math.inf
    if has_xy and has_v:
        v.command_posvel(sp.x_m, sp.y_m, sp.vx_mps, sp.vy_mps, duration)  # type: ignore[arg-type]
    elif has_xy:
        v.command_loiter(sp.x_m, sp.y_m)  # type: ignore[arg-type]
    elif has_v:
        v.command_velocity(sp.vx_mps, sp.vy_mps, duration)  # type: ignore[arg-type]
    if sp.up_m is not None:
        v.command_altitude(sp.up_m)
    if has_xy or has_v or sp.up_m is not None:
        ap.launch_if_armed(sp.up_m)
        ap.target = sp


def handle_setpoint(ap: AutopilotState, msg: MAVLinkMessage, now_s: float) -> list[Out]:
    sp = parse_setpoint(ap, msg, now_s)
    if isinstance(sp, str):
        ap.stats.setpoints_rejected += 1
        ap.stats.reject("bad setpoint")
        return ap.say(sp, "bad setpoint", now_s)
    v_only = sp.x_m is None and sp.up_m is None
    if ap.p.name == "px4":
        if ap.kind == "fixed_wing" and v_only:
            ap.stats.setpoints_rejected += 1
            ap.stats.reject("velocity setpoint for fixed-wing")
            return ap.say("Fixed-wing offboard needs a position setpoint", "fw velocity setpoint", now_s)
        ap.last_setpoint = sp  # proof of life in any mode
        if ap.mode.behaviour != "offboard":
            ap.stats.setpoints_signal_only += 1
            return []
        apply_setpoint(ap, sp, now_s)
        ap.stats.setpoints_accepted += 1
        return []
    if ap.mode.behaviour != "guided":
        ap.stats.setpoints_rejected += 1
        ap.stats.reject("setpoint outside GUIDED")
        return ap.say(
            f"Setpoint ignored in {ap.mode.name} (needs GUIDED)",
            "not guided",
            now_s,
            mav.MAV_SEVERITY_INFO,
            interval_s=STATUSTEXT_INFO_INTERVAL_S,
        )
    out: list[Out] = []
    if ap.kind == "fixed_wing":
        if sp.up_m is None:
            ap.stats.setpoints_rejected += 1
            ap.stats.reject("ArduPlane setpoint without altitude")
            return ap.say(
                "ArduPlane uses only the setpoint altitude; steer with DO_REPOSITION",
                "plane setpoint",
                now_s,
                mav.MAV_SEVERITY_INFO,
                interval_s=STATUSTEXT_INFO_INTERVAL_S,
            )
        if sp.x_m is not None or sp.vx_mps is not None:
            ap.stats.reject("ArduPlane ignores setpoint position")
            out = ap.say(
                "ArduPlane: setpoint lat/lon ignored, altitude used",
                "plane setpoint",
                now_s,
                mav.MAV_SEVERITY_INFO,
                interval_s=STATUSTEXT_INFO_INTERVAL_S,
            )
    apply_setpoint(ap, sp, now_s)
    ap.stats.setpoints_accepted += 1
    return out


# --- MISSION_ITEM_INT with current = 2 / 3 and the bits of the mission protocol a GCS asks for -------------


def _mission_ack(msg: MAVLinkMessage, result: int) -> Out:
    h = msg.get_header()
    return Out(
        mav.MAVLink_mission_ack_message(h.srcSystem, h.srcComponent, result, getattr(msg, "mission_type", 0))
    )


def handle_mission_item(ap: AutopilotState, msg: MAVLinkMessage, now_s: float) -> list[Out]:
    """ArduPilot guided waypoint (current = 2) / altitude change (current = 3), acked by MISSION_ACK."""

    def refuse(result: int, text: str, key: str) -> list[Out]:
        ap.stats.setpoints_rejected += 1
        ap.stats.reject(key)
        return [_mission_ack(msg, result), *ap.say(text, key, now_s)]

    if msg.mission_type != mav.MAV_MISSION_TYPE_MISSION:
        return refuse(mav.MAV_MISSION_UNSUPPORTED, "Only mission items are supported", "mission type")
    if msg.current not in (2, 3):
        return refuse(mav.MAV_MISSION_ERROR, "Mission upload not supported by the sim", "mission upload")
    if ap.p.name != "ardupilot":
        return refuse(
            mav.MAV_MISSION_UNSUPPORTED,
            "Guided waypoints (current=2) unsupported; use DO_REPOSITION",
            "guided waypoint unsupported",
        )
    if msg.command != mav.MAV_CMD_NAV_WAYPOINT:
        return refuse(
            mav.MAV_MISSION_UNSUPPORTED,
            f"Guided item must be NAV_WAYPOINT, got {msg.command}",
            "guided item command",
        )
    frame = int(msg.frame)
    if frame not in AMSL_FRAMES | RELATIVE_FRAMES:
        return refuse(
            mav.MAV_MISSION_UNSUPPORTED_FRAME,
            f"Guided waypoint frame {frame} unsupported",
            "guided item frame",
        )
    if ap.mode.behaviour != "guided":
        return refuse(
            mav.MAV_MISSION_ERROR, f"Guided waypoint needs GUIDED (in {ap.mode.name})", "not guided"
        )
    z = float(msg.z)
    if not (math.isfinite(z) and abs(z) <= MAX_ABS_ALT_M):
        return refuse(
            mav.MAV_MISSION_INVALID_PARAM7, "Guided waypoint altitude not usable", "bad coordinates"
        )
    if msg.current == 3:
        ap.vehicle.command_altitude(wire_alt_to_up(ap, frame, z))
        return [_mission_ack(msg, mav.MAV_MISSION_ACCEPTED)]
    try:
        lat, lon = lat_lon_from_e7(int(msg.x), int(msg.y))
    except ValueError as exc:
        bad_lat = "latitude" in str(exc) or "INT32_MAX" in str(exc)
        return refuse(
            mav.MAV_MISSION_INVALID_PARAM5_X if bad_lat else mav.MAV_MISSION_INVALID_PARAM6_Y,
            f"Guided waypoint rejected: {exc}",
            "bad coordinates",
        )
    x, y, up = wire_to_enu(ap, frame, lat, lon, z)
    ap.vehicle.command_loiter(x, y, 0.0, up)
    ap.launch_if_armed(up)
    ap.target = Setpoint(now_s, x, y, up, None, None, frame, 0, lat, lon, z)
    ap.stats.setpoints_accepted += 1
    return [_mission_ack(msg, mav.MAV_MISSION_ACCEPTED)]


def handle_mission_protocol(ap: AutopilotState, msg: MAVLinkMessage, now_s: float) -> list[Out]:
    """The sim has no stored mission: list = 0 items, clear = ok, uploads refused."""
    mid = msg.get_msgId()
    h = msg.get_header()
    if mid == mav.MAVLINK_MSG_ID_MISSION_REQUEST_LIST:
        return [Out(mav.MAVLink_mission_count_message(h.srcSystem, h.srcComponent, 0, msg.mission_type))]
    if mid == mav.MAVLINK_MSG_ID_MISSION_CLEAR_ALL or (
        mid == mav.MAVLINK_MSG_ID_MISSION_COUNT and msg.count == 0
    ):
        return [_mission_ack(msg, mav.MAV_MISSION_ACCEPTED)]
    ap.stats.reject("mission upload")
    return [
        _mission_ack(msg, mav.MAV_MISSION_UNSUPPORTED),
        *ap.say("Mission upload not supported by the sim", "mission upload", now_s),
    ]
