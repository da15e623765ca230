"""COMMAND_LONG / COMMAND_INT / SET_MODE handling of the sim autopilot, with the real results.

Each handler returns ``(MAV_RESULT, extra outputs)``; :func:`handle_command` adds the COMMAND_ACK first.
Results follow the autopilots' sources (ArduPilot ``GCS_Common.cpp`` / vehicle ``GCS_Mavlink.cpp``, PX4
``Commander.cpp``): an unknown command is ``MAV_RESULT_UNSUPPORTED``; a refused state change is
``FAILED`` on ArduPilot and ``TEMPORARILY_REJECTED`` on PX4; bad parameters are ``DENIED``.
DO_REPOSITION sent as COMMAND_LONG is read as ArduPilot does (frame GLOBAL_RELATIVE_ALT, lat/lon in
degrees in param5/6) or PX4 does (AMSL).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from companion.mavlink.dialect import MAVLinkMessage
from companion.mavlink.dialect import mavlink as mav
from companion.mavlink.units import INT32_MAX
from sim_vehicles.protocol import Out
from sim_vehicles.state import AutopilotState

ARM_FORCE_MAGIC = 21196.0
_ACCEPTED = mav.MAV_RESULT_ACCEPTED
_DENIED = mav.MAV_RESULT_DENIED
_FAILED = mav.MAV_RESULT_FAILED
_UNSUPPORTED = mav.MAV_RESULT_UNSUPPORTED


@dataclass(frozen=True, slots=True)
class Command:
    """COMMAND_LONG and COMMAND_INT in one shape; ``lat``/``lon`` degrees or NaN when not given."""

    command: int
    params: tuple[float, float, float, float, float, float, float]
    is_int: bool
    frame: int
    lat: float
    lon: float
    alt: float
    src_system: int
    src_component: int

    @staticmethod
    def from_msg(msg: MAVLinkMessage, autopilot: str) -> Command:
        h = msg.get_header()
        if msg.get_msgId() == mav.MAVLINK_MSG_ID_COMMAND_INT:
            unset = (INT32_MAX, -INT32_MAX - 1)
            lat = math.nan if msg.x in unset else msg.x / 1e7
            lon = math.nan if msg.y in unset else msg.y / 1e7
            p = (msg.param1, msg.param2, msg.param3, msg.param4, lat, lon, msg.z)
            return Command(
                msg.command, p, True, msg.frame, lat, lon, float(msg.z), h.srcSystem, h.srcComponent
            )
        p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        frame = mav.MAV_FRAME_GLOBAL_RELATIVE_ALT if autopilot == "ardupilot" else mav.MAV_FRAME_GLOBAL
        return Command(
            msg.command, p, False, frame, msg.param5, msg.param6, msg.param7, h.srcSystem, h.srcComponent
        )


Result = tuple[int, list[Out]]
Handler = Callable[["AutopilotState", Command, float], Result]


def handle_command(ap: AutopilotState, msg: MAVLinkMessage, now_s: float) -> list[Out]:
    cmd = Command.from_msg(msg, ap.p.name)
    ap.stats.commands += 1
    handler = HANDLERS.get(cmd.command)
    extra: list[Out]
    if handler is None:
        ap.stats.reject("unsupported command")
        result, extra = _UNSUPPORTED, []
    else:
        result, extra = handler(ap, cmd, now_s)
    ap.stats.acks[result] = ap.stats.acks.get(result, 0) + 1
    ack = mav.MAVLink_command_ack_message(cmd.command, result, 0, 0, cmd.src_system, cmd.src_component)
    return [Out(ack), *extra]


def handle_set_mode_message(ap: AutopilotState, msg: MAVLinkMessage, now_s: float) -> list[Out]:
    """SET_MODE (id 11): ArduPilot acks it with a COMMAND_ACK whose command is 11."""
    if ap.p.name == "px4":
        p2, p3 = float((msg.custom_mode >> 16) & 0xFF), float((msg.custom_mode >> 24) & 0xFF)
    else:
        p2, p3 = float(msg.custom_mode), 0.0
    result, extra = _set_mode(ap, float(msg.base_mode), p2, p3, now_s)
    ap.stats.acks[result] = ap.stats.acks.get(result, 0) + 1
    h = msg.get_header()
    ack = mav.MAVLink_command_ack_message(
        mav.MAVLINK_MSG_ID_SET_MODE, result, 0, 0, h.srcSystem, h.srcComponent
    )
    return [Out(ack), *extra]


def _refuse(ap: AutopilotState, result: int, text: str, key: str, now_s: float) -> Result:
    ap.stats.reject(key)
    return result, ap.say(text, key, now_s)


def _set_mode(ap: AutopilotState, base: float, p2: float, p3: float, now_s: float) -> Result:
    mode, result = ap.p.mode_from_command(ap.kind, base, p2, p3)
    if mode is None:
        return _refuse(ap, result, f"Mode change failed: no mode {p2:g}/{p3:g}", "unknown mode", now_s)
    result, reason = ap.set_mode(mode, now_s)
    if result != _ACCEPTED:
        return _refuse(ap, result, reason, "mode refused", now_s)
    return _ACCEPTED, []


def _do_set_mode(ap: AutopilotState, c: Command, now_s: float) -> Result:
    return _set_mode(ap, c.params[0], c.params[1], c.params[2], now_s)


def _arm_disarm(ap: AutopilotState, c: Command, now_s: float) -> Result:
    p1, p2 = c.params[0], c.params[1]
    forced = math.isfinite(p2) and round(p2) == ARM_FORCE_MAGIC
    if p1 == 1.0:
        ap.armed = True
        return _ACCEPTED, []
    if p1 != 0.0:
        return _refuse(ap, _UNSUPPORTED, f"Unsupported ARM_DISARM param {p1!r}", "bad arm param", now_s)
    if not ap.armed:
        return _ACCEPTED, []
    if ap.vehicle.airborne and not forced:
        return _refuse(ap, ap.p.refused_result, "Disarming denied: vehicle is flying", "disarm in air", now_s)
    ap.armed = False
    ap.vehicle.deactivate()
    return _ACCEPTED, []


def _takeoff(ap: AutopilotState, c: Command, now_s: float) -> Result:
    if ap.kind == "ground":
        return _UNSUPPORTED, []
    if not ap.armed:
        return _refuse(ap, ap.p.refused_result, "Takeoff denied: not armed", "takeoff not armed", now_s)
    p7 = c.params[6]
    if ap.p.name == "px4":  # AMSL altitude, NaN = MIS_TAKEOFF_ALT above home
        up = ap.settings.takeoff_up_m if not math.isfinite(p7) else p7 - ap.home_geo[2]
        mode = ap.p.mode_for(ap.kind, "takeoff")
    else:  # ArduPilot: relative altitude; copter must already be in GUIDED, plane switches to TAKEOFF
        up = p7 if math.isfinite(p7) and p7 > 0 else ap.settings.takeoff_up_m
        if ap.kind == "multirotor":
            if ap.mode.behaviour != "guided":
                return _refuse(ap, _FAILED, "Takeoff needs GUIDED", "takeoff not guided", now_s)
            mode = ap.mode
        else:
            mode = ap.p.mode_for(ap.kind, "takeoff")
    result, reason = ap.set_mode(mode, now_s)
    if result != _ACCEPTED:
        return _refuse(ap, result, reason, "mode refused", now_s)
    v = ap.vehicle
    if v.active:
        v.command_altitude(up)
    else:
        v.activate(up)
    return _ACCEPTED, []


def _reposition(ap: AutopilotState, c: Command, now_s: float) -> Result:
    from sim_vehicles.guidance import wire_to_enu

    flags = c.params[1]
    change_mode = math.isfinite(flags) and int(flags) & mav.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE != 0
    v = ap.vehicle
    lat, lon, alt = c.lat, c.lon, c.alt
    if ap.p.name == "px4":
        if not change_mode or int(flags) & ~1:
            return _refuse(
                ap, _UNSUPPORTED, "Reposition needs change-mode flag only", "reposition flags", now_s
            )
        if math.isnan(lat) and math.isnan(lon):  # PX4: keep the current horizontal position
            lat, lon = ap.last_fix_geo[0], ap.last_fix_geo[1]
        if not math.isfinite(alt):
            alt, c_frame = v.up_m, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT
        else:
            c_frame = c.frame
    else:
        in_guided = ap.mode.behaviour == "guided"
        if not in_guided and not change_mode:
            result = _FAILED if ap.kind == "fixed_wing" else _DENIED
            return _refuse(
                ap, result, "Reposition needs GUIDED or the change-mode flag", "reposition mode", now_s
            )
        if not math.isfinite(alt):
            return _refuse(ap, _DENIED, "Reposition: altitude missing", "bad coordinates", now_s)
        c_frame = c.frame
    try:
        x, y, up = wire_to_enu(ap, c_frame, lat, lon, alt)
    except ValueError as exc:
        return _refuse(ap, _DENIED, f"Reposition rejected: {exc}", "bad coordinates", now_s)
    target = ap.p.mode_for(ap.kind, "hold" if ap.p.name == "px4" else "guided")
    result, reason = ap.set_mode(target, now_s)
    if result != _ACCEPTED:
        return _refuse(ap, result, reason, "mode refused", now_s)
    speed, radius = c.params[0], c.params[2]
    if math.isfinite(speed) and speed > 0:
        v.set_cruise_speed(speed)
    v.command_loiter(x, y, radius if math.isfinite(radius) and radius > 0 else 0.0, up)
    ap.launch_if_armed(up)
    ap.stats.setpoints_accepted += 1
    return _ACCEPTED, []


def _change_speed(ap: AutopilotState, c: Command, now_s: float) -> Result:
    speed = c.params[1]
    if not math.isfinite(speed):
        return _refuse(ap, _DENIED, "Change speed: speed is not a number", "bad speed", now_s)
    if speed > 0:
        ap.vehicle.set_cruise_speed(speed)
    return _ACCEPTED, []


def _rtl(ap: AutopilotState, c: Command, now_s: float) -> Result:
    result, reason = ap.set_mode(ap.p.mode_for(ap.kind, "rtl"), now_s)
    return (_ACCEPTED, []) if result == _ACCEPTED else _refuse(ap, result, reason, "mode refused", now_s)


def _land(ap: AutopilotState, c: Command, now_s: float) -> Result:
    if ap.kind != "multirotor":
        return _UNSUPPORTED, []
    result, reason = ap.set_mode(ap.p.mode_for(ap.kind, "land"), now_s)
    return (_ACCEPTED, []) if result == _ACCEPTED else _refuse(ap, result, reason, "mode refused", now_s)


def _msg_id(value: float) -> int | None:
    return int(value) if math.isfinite(value) and 0 <= value < 2**24 and value == int(value) else None


def _request_message(ap: AutopilotState, c: Command, now_s: float) -> Result:
    mid = _msg_id(c.params[0])
    if mid is None:
        return _refuse(ap, _DENIED, "Request message: bad message id", "bad message id", now_s)
    if mid == mav.MAVLINK_MSG_ID_MESSAGE_INTERVAL:
        return _get_interval_of(ap, _msg_id(c.params[1]), now_s)
    msg = ap.telemetry(mid, now_s)
    if msg is None:
        return _UNSUPPORTED, []
    return _ACCEPTED, [Out(msg)]


def _get_home(ap: AutopilotState, c: Command, now_s: float) -> Result:
    """MAV_CMD_GET_HOME_POSITION (deprecated, still sent by MAVProxy's wp module)."""
    home = ap.telemetry(mav.MAVLINK_MSG_ID_HOME_POSITION, now_s)
    return _ACCEPTED, [Out(home)] if home is not None else []


def _capabilities(ap: AutopilotState, c: Command, now_s: float) -> Result:
    if c.params[0] != 1.0:
        return _ACCEPTED, []
    return _ACCEPTED, [Out(ap.autopilot_version())]


def _set_interval(ap: AutopilotState, c: Command, now_s: float) -> Result:
    mid = _msg_id(c.params[0])
    if mid is None or not ap.streams.set_interval_us(mid, c.params[1]):
        return _refuse(ap, _DENIED, f"No stream for message {c.params[0]:g}", "bad message interval", now_s)
    return _ACCEPTED, []


def _get_interval_of(ap: AutopilotState, mid: int | None, now_s: float) -> Result:
    if mid is None or not ap.streams.known(mid):
        return _refuse(ap, _DENIED, "No stream for that message", "bad message interval", now_s)
    interval = ap.streams.interval(mid)
    us = -1 if interval is None else round(interval * 1e6)
    return _ACCEPTED, [Out(mav.MAVLink_message_interval_message(mid, us))]


def _get_interval(ap: AutopilotState, c: Command, now_s: float) -> Result:
    return _get_interval_of(ap, _msg_id(c.params[0]), now_s)


HANDLERS: dict[int, Handler] = {
    mav.MAV_CMD_COMPONENT_ARM_DISARM: _arm_disarm,
    mav.MAV_CMD_DO_SET_MODE: _do_set_mode,
    mav.MAV_CMD_NAV_TAKEOFF: _takeoff,
    mav.MAV_CMD_DO_REPOSITION: _reposition,
    mav.MAV_CMD_DO_CHANGE_SPEED: _change_speed,
    mav.MAV_CMD_NAV_RETURN_TO_LAUNCH: _rtl,
    mav.MAV_CMD_NAV_LAND: _land,
    mav.MAV_CMD_REQUEST_MESSAGE: _request_message,
    mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: _capabilities,
    mav.MAV_CMD_GET_HOME_POSITION: _get_home,
    mav.MAV_CMD_SET_MESSAGE_INTERVAL: _set_interval,
    mav.MAV_CMD_GET_MESSAGE_INTERVAL: _get_interval,
}
