"""Telemetry streams: which messages a sim autopilot sends how often, and how each one is built.

Rates are in *vehicle time*. Due times sit on an absolute grid (``k * interval``), so every vehicle
streaming a message at the same rate sends it at the same vehicle instants: deterministic, and the
runner can convert a whole batch of positions to geodetic in one vectorised call.

``SET_MESSAGE_INTERVAL`` (``interval_us``: -1 off, 0 default, > 0) and ArduPilot's legacy
``REQUEST_DATA_STREAM`` (stream groups as in ArduPilot's ``GCS_MAVLINK::all_stream_entries``) change the
table; HEARTBEAT stays at 1 Hz. Rates are capped at :data:`MAX_RATE_HZ`.

Builders take SI values in the ENU frame and convert at the edge: NED velocities in cm/s, compass
headings in centidegrees, altitudes in mm (``companion.mavlink.units``).
"""

from __future__ import annotations

import math

from companion.mavlink.dialect import MAVLinkMessage
from companion.mavlink.dialect import mavlink as mav
from companion.mavlink.units import deg_to_e7, m_to_mm, mps_to_cms, rad_to_cdeg
from sim_vehicles.models import GRAVITY_MPS2, Measurement, Truth

MAX_RATE_HZ = 50.0
HEARTBEAT_INTERVAL_S = 1.0

HEARTBEAT = mav.MAVLINK_MSG_ID_HEARTBEAT
SYS_STATUS = mav.MAVLINK_MSG_ID_SYS_STATUS
SYSTEM_TIME = mav.MAVLINK_MSG_ID_SYSTEM_TIME
GPS_RAW_INT = mav.MAVLINK_MSG_ID_GPS_RAW_INT
ATTITUDE = mav.MAVLINK_MSG_ID_ATTITUDE
GLOBAL_POSITION_INT = mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
VFR_HUD = mav.MAVLINK_MSG_ID_VFR_HUD
HOME_POSITION = mav.MAVLINK_MSG_ID_HOME_POSITION
EXTENDED_SYS_STATE = mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE
POSITION_TARGET_GLOBAL_INT = mav.MAVLINK_MSG_ID_POSITION_TARGET_GLOBAL_INT

#: Messages whose content is a (noisy) position: built in two phases so positions convert in batches.
POSITION_MESSAGES = frozenset({GLOBAL_POSITION_INT, GPS_RAW_INT})

#: REQUEST_DATA_STREAM groups (ArduPilot): MAV_DATA_STREAM id -> messages of ours in that group.
DATA_STREAMS: dict[int, tuple[int, ...]] = {
    mav.MAV_DATA_STREAM_EXTENDED_STATUS: (SYS_STATUS, GPS_RAW_INT, POSITION_TARGET_GLOBAL_INT),
    mav.MAV_DATA_STREAM_POSITION: (GLOBAL_POSITION_INT,),
    mav.MAV_DATA_STREAM_EXTRA1: (ATTITUDE,),
    mav.MAV_DATA_STREAM_EXTRA2: (VFR_HUD,),
    mav.MAV_DATA_STREAM_EXTRA3: (SYSTEM_TIME, EXTENDED_SYS_STATE),
    mav.MAV_DATA_STREAM_RAW_SENSORS: (),
    mav.MAV_DATA_STREAM_RC_CHANNELS: (),
    mav.MAV_DATA_STREAM_RAW_CONTROLLER: (),
}


def default_intervals(position_hz: float) -> dict[int, float | None]:
    """Default interval (s) per streamable message; None = not sent until asked for."""
    return {
        HEARTBEAT: HEARTBEAT_INTERVAL_S,
        GLOBAL_POSITION_INT: 1.0 / min(position_hz, MAX_RATE_HZ),
        ATTITUDE: 0.5,
        VFR_HUD: 1.0,
        GPS_RAW_INT: 1.0,
        SYS_STATUS: 1.0,
        EXTENDED_SYS_STATE: 1.0,
        SYSTEM_TIME: 2.0,
        HOME_POSITION: 10.0,
        POSITION_TARGET_GLOBAL_INT: None,
    }


class StreamTable:
    """Per-vehicle intervals; every change bumps the message's generation and is queued in
    :attr:`changed` so the scheduler can drop stale entries and schedule the new rate."""

    def __init__(self, position_hz: float = 5.0) -> None:
        self._defaults = default_intervals(position_hz)
        self.intervals: dict[int, float | None] = dict(self._defaults)
        self.generation: dict[int, int] = dict.fromkeys(self.intervals, 0)
        self.changed: list[int] = []

    def known(self, msg_id: int) -> bool:
        return msg_id in self.intervals

    def interval(self, msg_id: int) -> float | None:
        return self.intervals.get(msg_id)

    def set_interval(self, msg_id: int, interval_s: float | None) -> None:
        """Set the interval (s, clamped to the rate cap) or None to stop; ``msg_id`` must be known."""
        if interval_s is not None:
            interval_s = max(float(interval_s), 1.0 / MAX_RATE_HZ)
        if self.intervals[msg_id] == interval_s:
            return
        self.intervals[msg_id] = interval_s
        self.generation[msg_id] += 1
        self.changed.append(msg_id)

    def set_interval_us(self, msg_id: int, interval_us: float) -> bool:
        """SET_MESSAGE_INTERVAL semantics (-1 stop, 0 default, > 0 microseconds); False if invalid."""
        if not self.known(msg_id) or msg_id == HEARTBEAT or not math.isfinite(interval_us):
            return False
        if interval_us == -1:
            self.set_interval(msg_id, None)
        elif interval_us == 0:
            self.set_interval(msg_id, self._defaults[msg_id])
        elif interval_us > 0:
            self.set_interval(msg_id, interval_us * 1e-6)
        else:
            return False
        return True

    def set_data_stream(self, stream_id: int, rate_hz: float, start: bool) -> bool:
        """REQUEST_DATA_STREAM: ``stream_id`` 0 = all groups; rate 0 or ``start`` False stops them."""
        if stream_id == mav.MAV_DATA_STREAM_ALL:
            ids = [m for group in DATA_STREAMS.values() for m in group]
        elif stream_id in DATA_STREAMS:
            ids = list(DATA_STREAMS[stream_id])
        else:
            return False
        if not math.isfinite(rate_hz) or rate_hz < 0:
            return False
        for msg_id in ids:
            self.set_interval(msg_id, 1.0 / rate_hz if (start and rate_hz > 0) else None)
        return True


def next_due(interval_s: float, after_s: float) -> float:
    """First grid time ``k * interval_s`` strictly after ``after_s``."""
    return (math.floor(after_s / interval_s + 1e-9) + 1) * interval_s


def first_due(interval_s: float, from_s: float) -> float:
    """First grid time ``k * interval_s`` at or after ``from_s``."""
    return math.ceil(from_s / interval_s - 1e-9) * interval_s


# --- builders --------------------------------------------------------------------------------------------

_SENSORS = (
    mav.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mav.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mav.MAV_SYS_STATUS_SENSOR_3D_MAG
    | mav.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mav.MAV_SYS_STATUS_SENSOR_GPS
    | mav.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | mav.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | mav.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | mav.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | mav.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | mav.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | mav.MAV_SYS_STATUS_SENSOR_RC_RECEIVER
    | mav.MAV_SYS_STATUS_AHRS
    | mav.MAV_SYS_STATUS_SENSOR_BATTERY
    | mav.MAV_SYS_STATUS_PREARM_CHECK
)


def sys_status() -> MAVLinkMessage:
    """Every sensor present, enabled and healthy, pre-arm checks passing (MAVSDK: health all OK).

    The geofence bit is healthy but not present (no fence), as ArduPilot reports it; MAVProxy's fence
    module reads a missing health bit as a breach."""
    health = _SENSORS | mav.MAV_SYS_STATUS_GEOFENCE
    return mav.MAVLink_sys_status_message(_SENSORS, _SENSORS, health, 200, 12600, -1, 90, 0, 0, 0, 0, 0, 0)


def extended_sys_state(airborne: bool) -> MAVLinkMessage:
    landed = mav.MAV_LANDED_STATE_IN_AIR if airborne else mav.MAV_LANDED_STATE_ON_GROUND
    return mav.MAVLink_extended_sys_state_message(mav.MAV_VTOL_STATE_UNDEFINED, landed)


def system_time(unix_s: float, boot_ms: int) -> MAVLinkMessage:
    return mav.MAVLink_system_time_message(int(unix_s * 1e6), boot_ms)


def _ned_velocity_cms(vx_east: float, vy_north: float, vz_up: float) -> tuple[int, int, int]:
    return mps_to_cms(vy_north), mps_to_cms(vx_east), mps_to_cms(-vz_up)


def _heading_cdeg(yaw_enu_rad: float) -> int:
    return rad_to_cdeg(math.pi / 2.0 - yaw_enu_rad)


def global_position_int(
    boot_ms: int, lat_deg: float, lon_deg: float, alt_m: float, m: Measurement, yaw_enu_rad: float
) -> MAVLinkMessage:
    """GLOBAL_POSITION_INT of a measurement; ``relative_alt`` is the ENU up above home/ground."""
    vx, vy, vz = _ned_velocity_cms(m.vx_mps, m.vy_mps, m.vz_mps)
    return mav.MAVLink_global_position_int_message(
        boot_ms,
        deg_to_e7(lat_deg),
        deg_to_e7(lon_deg),
        m_to_mm(alt_m),
        m_to_mm(m.up_m),
        vx,
        vy,
        vz,
        _heading_cdeg(yaw_enu_rad),
    )


def gps_raw_int(
    time_us: int, lat_deg: float, lon_deg: float, alt_m: float, m: Measurement, sigma_m: float
) -> MAVLinkMessage:
    ground = math.hypot(m.vx_mps, m.vy_mps)
    cog = _heading_cdeg(math.atan2(m.vy_mps, m.vx_mps)) if ground > 0.5 else 0
    h_acc = m_to_mm(max(sigma_m, 0.01))
    return mav.MAVLink_gps_raw_int_message(
        time_us,
        mav.GPS_FIX_TYPE_3D_FIX,
        deg_to_e7(lat_deg),
        deg_to_e7(lon_deg),
        m_to_mm(alt_m),
        80,
        120,
        mps_to_cms(ground),
        cog,
        14,
        m_to_mm(alt_m),
        h_acc,
        int(h_acc * 1.5),
        300,
        0,
        0,
    )


def attitude(boot_ms: int, t: Truth, fixed_wing: bool) -> MAVLinkMessage:
    """Coordinated-turn bank (right turn = positive roll), flight-path pitch, NED yaw in [-pi, pi)."""
    if fixed_wing:
        roll = math.atan(-t.turn_rate_rps * t.speed_mps / GRAVITY_MPS2)
        pitch = math.atan2(t.vz_mps, max(t.speed_mps, 1.0))
    else:
        roll = pitch = 0.0
    yaw_ned = (math.pi / 2.0 - t.yaw_rad + math.pi) % (2.0 * math.pi) - math.pi
    return mav.MAVLink_attitude_message(boot_ms, roll, pitch, yaw_ned, 0.0, 0.0, -t.turn_rate_rps)


def vfr_hud(t: Truth, alt_m: float, armed: bool) -> MAVLinkMessage:
    heading = round(math.degrees(math.pi / 2.0 - t.yaw_rad)) % 360
    throttle = (55 if t.airborne else 15) if armed else 0
    return mav.MAVLink_vfr_hud_message(t.speed_mps, t.speed_mps, heading, throttle, alt_m, t.vz_mps)


def home_position(lat_deg: float, lon_deg: float, alt_m: float, time_us: int) -> MAVLinkMessage:
    return mav.MAVLink_home_position_message(
        deg_to_e7(lat_deg),
        deg_to_e7(lon_deg),
        m_to_mm(alt_m),
        0.0,
        0.0,
        0.0,
        [1.0, 0.0, 0.0, 0.0],
        0.0,
        0.0,
        0.0,
        time_us,
    )


def position_target_global_int(
    boot_ms: int, frame: int, type_mask: int, lat_deg: float, lon_deg: float, alt_m: float
) -> MAVLinkMessage:
    return mav.MAVLink_position_target_global_int_message(
        boot_ms, frame, type_mask, deg_to_e7(lat_deg), deg_to_e7(lon_deg), alt_m, 0, 0, 0, 0, 0, 0, 0, 0
    )
