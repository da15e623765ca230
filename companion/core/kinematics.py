"""Constant-altitude vehicle kinematics shared by the planner and the software vehicles.

Thesis model (4.22)-(4.25): a relay flies at speed V in [V_min, V_max] along yaw theta, and per step of
``step_s`` seconds picks a speed from a finite set and a yaw change from a finite set of at most theta_max.
Positions are ENU metres, yaw is ENU (0 = east, counter-clockwise) radians, speeds m/s, times seconds.

The same unicycle update drives the sim vehicles with continuous commands (:func:`fixed_wing_step`),
so a plan made with the discrete model is flyable by the sim relay.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from companion.errors import ParameterError

FloatArray = NDArray[np.float64]


def wrap_angle(a: float) -> float:
    """Wrap radians to [-pi, pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@dataclass(frozen=True, slots=True)
class ControlSet:
    """The relay's per-step control alternatives (thesis: 20/30/40 m/s, -30/0/+30 deg per 2 s step)."""

    speeds_mps: tuple[float, ...] = (20.0, 30.0, 40.0)
    yaw_changes_rad: tuple[float, ...] = (-math.pi / 6, 0.0, math.pi / 6)
    step_s: float = 2.0

    def __post_init__(self) -> None:
        if not self.speeds_mps:
            raise ParameterError("speeds_mps", "the control set needs at least one speed")
        if not self.yaw_changes_rad:
            raise ParameterError("heading_changes_deg", "the control set needs at least one heading change")
        if any(not (math.isfinite(v) and v > 0) for v in self.speeds_mps):
            raise ParameterError("speeds_mps", f"speeds must be finite and > 0 m/s, got {self.speeds_mps}")
        if any(not math.isfinite(a) for a in self.yaw_changes_rad):
            raise ParameterError("heading_changes_deg", "heading changes must be finite")
        if not (math.isfinite(self.step_s) and self.step_s > 0):
            raise ParameterError("step_s", f"must be > 0 s, got {self.step_s}")

    @classmethod
    def from_degrees(
        cls, speeds_mps: tuple[float, ...], heading_changes_deg: tuple[float, ...], step_s: float
    ) -> ControlSet:
        return cls(tuple(speeds_mps), tuple(math.radians(d) for d in heading_changes_deg), step_s)

    @property
    def size(self) -> int:
        """Number of alternatives per step (|speeds| x |yaw changes|)."""
        return len(self.speeds_mps) * len(self.yaw_changes_rad)

    def controls(self) -> tuple[FloatArray, FloatArray]:
        """Every (speed_mps, yaw_change_rad) pair, as two flat arrays of length :attr:`size`."""
        v, dy = np.meshgrid(np.asarray(self.speeds_mps), np.asarray(self.yaw_changes_rad), indexing="ij")
        return v.ravel().astype(float), dy.ravel().astype(float)

    @property
    def max_speed_mps(self) -> float:
        return max(self.speeds_mps)

    @property
    def min_speed_mps(self) -> float:
        return min(self.speeds_mps)

    @property
    def max_turn_rate_rps(self) -> float:
        return max(abs(a) for a in self.yaw_changes_rad) / self.step_s


def unicycle_step(
    x_m: FloatArray | float,
    y_m: FloatArray | float,
    yaw_rad: FloatArray | float,
    speed_mps: FloatArray | float,
    yaw_change_rad: FloatArray | float,
    dt_s: float,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """One thesis step: turn by ``yaw_change_rad`` then fly ``speed_mps * dt_s`` along the new yaw.

    (4.22)-(4.23) with the heading chosen at the start of the step. Broadcasts over arrays.
    """
    new_yaw = np.asarray(yaw_rad) + np.asarray(yaw_change_rad)
    dist = np.asarray(speed_mps) * dt_s
    return np.asarray(x_m) + dist * np.cos(new_yaw), np.asarray(y_m) + dist * np.sin(new_yaw), new_yaw


@dataclass(frozen=True, slots=True)
class ControlTree:
    """Every control sequence of ``depth`` steps, expanded breadth first.

    ``offsets[k]`` has shape ``(size**(k+1), 2)``: the relay's displacement in metres after step k+1 for
    every prefix, in a body frame whose yaw is 0 (rotate by the current yaw to use); ``yaws[k]`` the yaw
    change accumulated. Prefix ordering is C order, so ``offsets[k].reshape(size, ..., size, 2)``.
    """

    control_set: ControlSet
    depth: int
    offsets: tuple[FloatArray, ...]
    yaws: tuple[FloatArray, ...]

    @classmethod
    def build(cls, control_set: ControlSet, depth: int) -> ControlTree:
        if depth < 1:
            raise ParameterError("horizon_steps", f"a control tree needs depth >= 1, got {depth}")
        v, dy = control_set.controls()
        offsets: list[FloatArray] = []
        yaws: list[FloatArray] = []
        x = np.zeros(1)
        y = np.zeros(1)
        yaw = np.zeros(1)
        for _ in range(depth):
            nx, ny, nyaw = unicycle_step(
                x[:, None], y[:, None], yaw[:, None], v[None, :], dy[None, :], control_set.step_s
            )
            x, y, yaw = nx.ravel(), ny.ravel(), nyaw.ravel()
            offsets.append(np.stack([x, y], axis=1))
            yaws.append(yaw.copy())
        return cls(control_set, depth, tuple(offsets), tuple(yaws))

    def positions(self, x_m: float, y_m: float, yaw_rad: float, level: int) -> FloatArray:
        """Absolute ENU positions (n, 2) of every prefix of ``level + 1`` steps from the given state."""
        c, s = math.cos(yaw_rad), math.sin(yaw_rad)
        off = self.offsets[level]
        return np.stack([x_m + c * off[:, 0] - s * off[:, 1], y_m + s * off[:, 0] + c * off[:, 1]], axis=1)


# --- continuous-command vehicles (sim) -------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class FixedWingLimits:
    """Fixed-wing envelope: speed in [min, max] m/s, |yaw rate| <= max_turn_rate_rps, constant altitude."""

    min_speed_mps: float = 20.0
    max_speed_mps: float = 40.0
    max_turn_rate_rps: float = math.radians(15.0)
    max_accel_mps2: float = 5.0


@dataclass(slots=True)
class PlanarState:
    """Horizontal state of a vehicle: ENU position (m), yaw (rad, ENU) and ground speed (m/s)."""

    x_m: float
    y_m: float
    yaw_rad: float
    speed_mps: float

    @property
    def vx_mps(self) -> float:
        return self.speed_mps * math.cos(self.yaw_rad)

    @property
    def vy_mps(self) -> float:
        return self.speed_mps * math.sin(self.yaw_rad)


def fixed_wing_step(
    state: PlanarState, cmd_yaw_rad: float, cmd_speed_mps: float, dt_s: float, limits: FixedWingLimits
) -> PlanarState:
    """Advance ``dt_s`` seconds turning toward ``cmd_yaw_rad`` at most at the turn-rate limit and changing
    speed toward ``cmd_speed_mps`` (clamped to the envelope) at most at ``max_accel_mps2``.

    Uses the thesis's turn-then-fly unicycle update, so at ``dt_s = step_s`` with a reachable command it is
    exactly :func:`unicycle_step`.
    """
    err = wrap_angle(cmd_yaw_rad - state.yaw_rad)
    max_turn = limits.max_turn_rate_rps * dt_s
    dyaw = max(-max_turn, min(max_turn, err))
    target_v = max(limits.min_speed_mps, min(limits.max_speed_mps, cmd_speed_mps))
    dv_max = limits.max_accel_mps2 * dt_s
    v = state.speed_mps + max(-dv_max, min(dv_max, target_v - state.speed_mps))
    x, y, yaw = unicycle_step(state.x_m, state.y_m, state.yaw_rad, v, dyaw, dt_s)
    return PlanarState(float(x), float(y), wrap_angle(float(yaw)), v)


def point_mass_step(
    x_m: float,
    y_m: float,
    vx_mps: float,
    vy_mps: float,
    cmd_vx_mps: float,
    cmd_vy_mps: float,
    dt_s: float,
    max_speed_mps: float,
    max_accel_mps2: float,
) -> tuple[float, float, float, float]:
    """Multirotor / ground vehicle: velocity moves toward the speed-clamped command, bounded acceleration."""
    cs = math.hypot(cmd_vx_mps, cmd_vy_mps)
    if cs > max_speed_mps > 0:
        cmd_vx_mps, cmd_vy_mps = cmd_vx_mps * max_speed_mps / cs, cmd_vy_mps * max_speed_mps / cs
    dvx, dvy = cmd_vx_mps - vx_mps, cmd_vy_mps - vy_mps
    dv = math.hypot(dvx, dvy)
    lim = max_accel_mps2 * dt_s
    if dv > lim > 0:
        dvx, dvy = dvx * lim / dv, dvy * lim / dv
    nvx, nvy = vx_mps + dvx, vy_mps + dvy
    return x_m + 0.5 * (vx_mps + nvx) * dt_s, y_m + 0.5 * (vy_mps + nvy) * dt_s, nvx, nvy
