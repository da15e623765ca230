"""What a sim vehicle is trying to do (its *plan*) and the control laws that fly it. Pure, SI units, ENU.

Plans are small frozen values; :class:`~sim_vehicles.models.SimVehicle` keeps one and asks the laws here
for a command at every physics step:

* :class:`Loiter` - fly to a point and stay there: a fixed-wing circles it (clockwise, like ArduPilot's
  and PX4's positive loiter radius), a multirotor or ground vehicle stops on it.
* :class:`Velocity` - fly a velocity until ``expires_s`` (vehicle time), then hold where it is.
* :class:`PosVel` - track a point moving at a constant velocity (position + velocity feed-forward, as
  ArduCopter's guided pos+vel target); at ``expires_s`` the point stops and the vehicle holds on it.
* :class:`Scripted` - follow a scripted source (a :class:`TrackSource` or a :class:`WalkerSource`);
  not a control law: the vehicle's state *is* the script's state.

Scripted sources read the public arrays of :class:`companion.core.tracks.Tracks` (uniform grid) with an
O(1) index lookup, because ``Tracks.state_at`` (two ``np.interp`` per axis) is too slow for thousands of
messages per second.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

from companion.core.kinematics import PlanarState, wrap_angle
from companion.core.tracks import Tracks

# Gains of the laws below (chosen so the laws are stable at the speed/turn limits of the profiles).
POSITION_GAIN_PER_S = 0.5  # multirotor: commanded speed per metre of position error
LOITER_LOOKAHEAD_FRACTION = 0.5  # fixed-wing: radial lookahead as a fraction of the loiter radius
ARRIVAL_DECEL_FRACTION = 0.8  # multirotor: use 80 % of the braking acceleration when arriving


@dataclass(frozen=True, slots=True)
class Loiter:
    """Fly to ``(x_m, y_m)`` and stay: circle it at ``radius_m`` (fixed-wing) or stop on it."""

    x_m: float
    y_m: float
    radius_m: float = 0.0  # 0: the vehicle's default loiter radius


@dataclass(frozen=True, slots=True)
class Velocity:
    """Fly ENU velocity ``(vx_mps, vy_mps)`` until vehicle time ``expires_s``, then hold position."""

    vx_mps: float
    vy_mps: float
    expires_s: float = math.inf


@dataclass(frozen=True, slots=True)
class PosVel:
    """Track the point ``(x_m, y_m) + v * (t - t_set_s)``; it stops moving at ``expires_s``."""

    x_m: float
    y_m: float
    vx_mps: float
    vy_mps: float
    t_set_s: float
    expires_s: float = math.inf

    def point_at(self, t_s: float) -> tuple[float, float]:
        dt = min(t_s, self.expires_s) - self.t_set_s
        return self.x_m + self.vx_mps * dt, self.y_m + self.vy_mps * dt


class Source(Protocol):
    """A scripted horizontal motion: ENU position (m) and velocity (m/s) at vehicle time ``t_s``."""

    def state_at(self, t_s: float) -> tuple[float, float, float, float]: ...


@dataclass(frozen=True, slots=True)
class Scripted:
    """Follow ``source`` (the vehicle's horizontal state is the script's)."""

    source: Source


Plan = Loiter | Velocity | PosVel | Scripted


class TrackSource:
    """Vehicle ``index`` of a :class:`Tracks`, linearly interpolated; before/after the grid: the end
    sample, with zero velocity after the end (the script is over, the vehicle has stopped)."""

    def __init__(self, tracks: Tracks, index: int) -> None:
        if not 0 <= index < tracks.n:
            raise ValueError(f"track index {index} out of range [0, {tracks.n})")
        self._t0 = float(tracks.t_s[0])
        self._step = tracks.step_s
        self._last = tracks.n_samples - 1
        self._pos = tracks.pos_m[index].tolist()  # lists: float indexing is ~10x faster than numpy
        self._vel = tracks.vel_mps[index].tolist()
        self.name = tracks.names[index]

    def state_at(self, t_s: float) -> tuple[float, float, float, float]:
        if self._last == 0 or t_s <= self._t0:
            (x, y), (vx, vy) = self._pos[0], self._vel[0]
            return x, y, vx, vy
        u = (t_s - self._t0) / self._step
        k = int(u)
        if k >= self._last:
            x, y = self._pos[self._last]
            return x, y, 0.0, 0.0
        f = u - k
        (x0, y0), (x1, y1) = self._pos[k], self._pos[k + 1]
        (vx0, vy0), (vx1, vy1) = self._vel[k], self._vel[k + 1]
        return x0 + f * (x1 - x0), y0 + f * (y1 - y0), vx0 + f * (vx1 - vx0), vy0 + f * (vy1 - vy0)


class WalkerSource:
    """Adapter for ``companion.core.mobility.RandomWaypointWalker``-like objects (``state_at(t) -> x, y,
    vx, vy``), offset so that the walker's ``(0, 0)`` corner sits at ``origin_m`` in the profile frame."""

    def __init__(self, walker: Source, origin_m: tuple[float, float] = (0.0, 0.0)) -> None:
        self._walker = walker
        self._ox, self._oy = origin_m

    def state_at(self, t_s: float) -> tuple[float, float, float, float]:
        x, y, vx, vy = self._walker.state_at(t_s)
        return float(x) + self._ox, float(y) + self._oy, float(vx), float(vy)


# --- fixed-wing laws ------------------------------------------------------------------------------------


def loiter_yaw(state: PlanarState, cx_m: float, cy_m: float, radius_m: float) -> float:
    """ENU yaw command that converges onto the clockwise circle of ``radius_m`` about ``(cx, cy)``.

    Far away it points at the centre; on the circle it is the clockwise tangent; inside it points out.
    The radial error is turned into a heading offset ``atan(err / L)`` with ``L = radius / 2``.
    """
    dx, dy = state.x_m - cx_m, state.y_m - cy_m
    d = math.hypot(dx, dy)
    if d < 1e-6:
        return state.yaw_rad
    phi = math.atan2(dy, dx)  # bearing centre -> vehicle (ENU)
    lookahead = max(radius_m * LOITER_LOOKAHEAD_FRACTION, 1.0)
    return wrap_angle(phi - math.pi / 2 - math.atan2(d - radius_m, lookahead))


def fixed_wing_command(
    state: PlanarState, plan: Plan, t_s: float, cruise_mps: float, loiter_radius_m: float
) -> tuple[float, float, Plan]:
    """(yaw_cmd_rad, speed_cmd_mps, next_plan) for a fixed-wing flying ``plan`` at vehicle time ``t_s``.

    An expired :class:`Velocity` becomes a :class:`Loiter` about the current position (the next plan).
    """
    if isinstance(plan, Loiter):
        r = plan.radius_m if plan.radius_m > 0 else loiter_radius_m
        return loiter_yaw(state, plan.x_m, plan.y_m, r), cruise_mps, plan
    if isinstance(plan, Velocity):
        if t_s >= plan.expires_s:
            hold = Loiter(state.x_m, state.y_m, 0.0)
            return fixed_wing_command(state, hold, t_s, cruise_mps, loiter_radius_m)
        speed = math.hypot(plan.vx_mps, plan.vy_mps)
        if speed < 1e-6:
            return state.yaw_rad, cruise_mps, plan
        return math.atan2(plan.vy_mps, plan.vx_mps), speed, plan
    if isinstance(plan, PosVel):
        px, py = plan.point_at(t_s)
        return loiter_yaw(state, px, py, loiter_radius_m), cruise_mps, plan
    return state.yaw_rad, cruise_mps, plan  # Scripted is not flown by a law


# --- multirotor / ground laws ---------------------------------------------------------------------------


def _approach(dx: float, dy: float, max_speed_mps: float, max_accel_mps2: float) -> tuple[float, float]:
    """Velocity toward the offset ``(dx, dy)``: proportional, capped so the vehicle can brake in time."""
    d = math.hypot(dx, dy)
    if d < 1e-6:
        return 0.0, 0.0
    v = min(
        POSITION_GAIN_PER_S * d, math.sqrt(2.0 * ARRIVAL_DECEL_FRACTION * max_accel_mps2 * d), max_speed_mps
    )
    return dx / d * v, dy / d * v


def point_mass_command(
    x_m: float, y_m: float, plan: Plan, t_s: float, max_speed_mps: float, max_accel_mps2: float
) -> tuple[float, float, Plan]:
    """(vx_cmd, vy_cmd, next_plan) for a multirotor / ground vehicle at ``(x_m, y_m)``."""
    if isinstance(plan, Loiter):
        vx, vy = _approach(plan.x_m - x_m, plan.y_m - y_m, max_speed_mps, max_accel_mps2)
        return vx, vy, plan
    if isinstance(plan, Velocity):
        if t_s >= plan.expires_s:
            return 0.0, 0.0, Loiter(x_m, y_m)
        return plan.vx_mps, plan.vy_mps, plan
    if isinstance(plan, PosVel):
        px, py = plan.point_at(t_s)
        ffx, ffy = (0.0, 0.0) if t_s >= plan.expires_s else (plan.vx_mps, plan.vy_mps)
        cx, cy = _approach(px - x_m, py - y_m, max_speed_mps, max_accel_mps2)
        return ffx + cx, ffy + cy, plan
    return 0.0, 0.0, plan
