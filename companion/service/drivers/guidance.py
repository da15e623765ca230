"""What guidance each autopilot gets, and the MAVLink messages that carry it (pure: no I/O, no clock).

Which guidance (``setpoint``, ``reposition``, ``mission_item``) and which mode each autopilot family gets
is data in :mod:`companion.service.drivers.autopilots` (the table is there); this module builds the
messages.

The planned path (:class:`PlannedPath`) is the engine's plan: the thesis step model turns by the
planned yaw change at the start of a step and flies straight, so the path is the polyline through the
relay's position at plan time and the planned positions, flown at the planned speeds. A multirotor is
given the point *on* the path at the send time with the segment's velocity; a fixed-wing cannot hover on a
point, so it is given a *carrot*: the point ``carrot_s`` seconds ahead along the current segment's
velocity (the first planned control), which it steers towards; the plan is refreshed every step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.core.frames import LocalFrame
from companion.mavlink.dialect import MAVLinkMessage
from companion.mavlink.dialect import mavlink as mav
from companion.mavlink.units import deg_to_e7
from companion.service.drivers.autopilots import ModeRequest, VehicleClass

# type_mask bits: 1 = ignore. Position + velocity, no acceleration, no yaw / yaw rate.
MASK_POS_VEL = (
    mav.POSITION_TARGET_TYPEMASK_AX_IGNORE
    | mav.POSITION_TARGET_TYPEMASK_AY_IGNORE
    | mav.POSITION_TARGET_TYPEMASK_AZ_IGNORE
    | mav.POSITION_TARGET_TYPEMASK_YAW_IGNORE
    | mav.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
)
MASK_ALT_ONLY = MASK_POS_VEL | (
    mav.POSITION_TARGET_TYPEMASK_X_IGNORE
    | mav.POSITION_TARGET_TYPEMASK_Y_IGNORE
    | mav.POSITION_TARGET_TYPEMASK_VX_IGNORE
    | mav.POSITION_TARGET_TYPEMASK_VY_IGNORE
    | mav.POSITION_TARGET_TYPEMASK_VZ_IGNORE
)
FRAME = mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT  # altitude above home: the sim's ENU up


@dataclass(frozen=True)
class PlannedPath:
    """The relay's planned polyline: ``points_m`` (K+1, 2) at ``times_s`` (K+1,), ENU m / service s.

    ``points_m[0]`` is the relay at plan time ``times_s[0]``; the others the planned positions.
    """

    times_s: np.ndarray
    points_m: np.ndarray
    up_m: float

    @classmethod
    def from_plan(
        cls,
        t_s: float,
        start_xy_m: tuple[float, float],
        times_s: np.ndarray,
        positions_m: np.ndarray,
        up_m: float,
    ) -> PlannedPath:
        times = np.concatenate([[float(t_s)], np.asarray(times_s, dtype=float)])
        pts = np.vstack([np.asarray(start_xy_m, dtype=float)[None, :], np.asarray(positions_m, dtype=float)])
        return cls(times, pts, float(up_m))

    def at(self, t_s: float) -> tuple[float, float, float, float]:
        """(x_m, y_m, vx_mps, vy_mps) on the path at ``t_s``; straight extrapolation past either end."""
        tt, pp = self.times_s, self.points_m
        k = int(np.searchsorted(tt, t_s, side="right")) - 1
        k = min(max(k, 0), len(tt) - 2)
        dt = float(tt[k + 1] - tt[k])
        vx = float(pp[k + 1, 0] - pp[k, 0]) / dt
        vy = float(pp[k + 1, 1] - pp[k, 1]) / dt
        f = t_s - float(tt[k])
        return float(pp[k, 0]) + vx * f, float(pp[k, 1]) + vy * f, vx, vy

    @property
    def end_s(self) -> float:
        return float(self.times_s[-1])


@dataclass(frozen=True, slots=True)
class Target:
    """One guidance target: where to be (ENU m), the velocity there (m/s), and the planned speed."""

    x_m: float
    y_m: float
    up_m: float
    vx_mps: float
    vy_mps: float

    @property
    def speed_mps(self) -> float:
        return math.hypot(self.vx_mps, self.vy_mps)


def target_on_path(path: PlannedPath, t_s: float, cls: VehicleClass, carrot_s: float) -> Target:
    """The point to command at ``t_s``: on the path (multirotor, ground), or for a fixed-wing the carrot
    ``carrot_s`` seconds ahead along the *current* planned segment (the first control: turn, then fly
    straight)."""
    x, y, vx, vy = path.at(t_s)
    if cls == "fixed_wing" and carrot_s > 0:
        return Target(x + vx * carrot_s, y + vy * carrot_s, path.up_m, vx, vy)
    return Target(x, y, path.up_m, vx, vy)


class GuidanceEncoder:
    """Builds the guidance messages for one target vehicle (``target_system``/``target_component``)."""

    def __init__(self, frame: LocalFrame, target_system: int, target_component: int = 1) -> None:
        self.frame = frame
        self.target_system = target_system
        self.target_component = target_component

    def _geo(self, x_m: float, y_m: float) -> tuple[int, int]:
        lat, lon, _ = self.frame.to_geodetic(x_m, y_m, 0.0)
        return deg_to_e7(float(lat)), deg_to_e7(float(lon))

    def setpoint(self, time_boot_ms: int, t: Target) -> MAVLinkMessage:
        """SET_POSITION_TARGET_GLOBAL_INT, position + velocity (NED velocity), relative altitude."""
        lat, lon = self._geo(t.x_m, t.y_m)
        return mav.MAVLink_set_position_target_global_int_message(
            time_boot_ms & 0xFFFFFFFF,
            self.target_system,
            self.target_component,
            FRAME,
            MASK_POS_VEL,
            lat,
            lon,
            float(t.up_m),
            float(t.vy_mps),
            float(t.vx_mps),
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
        )

    def altitude_only(self, time_boot_ms: int, up_m: float) -> MAVLinkMessage:
        """SET_POSITION_TARGET_GLOBAL_INT with only the altitude (what ArduPlane in GUIDED uses of it)."""
        return mav.MAVLink_set_position_target_global_int_message(
            time_boot_ms & 0xFFFFFFFF,
            self.target_system,
            self.target_component,
            FRAME,
            MASK_ALT_ONLY,
            0,
            0,
            float(up_m),
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
        )

    def reposition(self, t: Target, *, speed_mps: float = -1.0, change_mode: bool = False) -> MAVLinkMessage:
        """COMMAND_INT MAV_CMD_DO_REPOSITION: param1 ground speed (-1 default), param2 flags, param3 loiter
        radius (0 default), param4 loiter direction 0 (clockwise)."""
        lat, lon = self._geo(t.x_m, t.y_m)
        flags = float(mav.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE) if change_mode else 0.0
        return mav.MAVLink_command_int_message(
            self.target_system,
            self.target_component,
            FRAME,
            mav.MAV_CMD_DO_REPOSITION,
            0,
            0,
            float(speed_mps),
            flags,
            0.0,
            0.0,
            lat,
            lon,
            float(t.up_m),
        )

    def mission_item(self, t: Target) -> MAVLinkMessage:
        """MISSION_ITEM_INT NAV_WAYPOINT with current = 2: an ArduPilot guided-mode "goto"."""
        lat, lon = self._geo(t.x_m, t.y_m)
        return mav.MAVLink_mission_item_int_message(
            self.target_system,
            self.target_component,
            0,
            FRAME,
            mav.MAV_CMD_NAV_WAYPOINT,
            2,
            1,
            0.0,
            0.0,
            0.0,
            0.0,
            lat,
            lon,
            float(t.up_m),
            mav.MAV_MISSION_TYPE_MISSION,
        )

    def change_speed(self, speed_mps: float, *, ground: bool = True) -> MAVLinkMessage:
        """COMMAND_LONG MAV_CMD_DO_CHANGE_SPEED (param1 speed type: 1 ground, 0 air; param2 m/s)."""
        return mav.MAVLink_command_long_message(
            self.target_system,
            self.target_component,
            mav.MAV_CMD_DO_CHANGE_SPEED,
            0,
            1.0 if ground else 0.0,
            float(speed_mps),
            -1.0,
            0.0,
            0.0,
            0.0,
            0.0,
        )

    def set_mode(self, request: ModeRequest) -> MAVLinkMessage:
        return mav.MAVLink_command_long_message(
            self.target_system,
            self.target_component,
            mav.MAV_CMD_DO_SET_MODE,
            0,
            request.param1,
            request.param2,
            request.param3,
            0.0,
            0.0,
            0.0,
            0.0,
        )
