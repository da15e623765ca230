"""Software vehicle physics: :class:`SimVehicle`, steppable, deterministic, no I/O and no MAVLink.

A :class:`SimVehicle` is what the offline replay steps directly and what the MAVLink
:class:`~sim_vehicles.autopilot.Autopilot` wraps. Everything is SI and local ENU about the profile origin:
``x_m`` east, ``y_m`` north, ``up_m`` up (0 = the ground / home level), ENU yaw (0 = east, CCW), seconds of
vehicle time.

* fixed-wing: :func:`companion.core.kinematics.fixed_wing_step` (speed in [min, max], turn-rate limit),
  altitude follows its target at ``climb_rate_mps``;
* multirotor and ground: :func:`companion.core.kinematics.point_mass_step` (speed cap, bounded accel);
  a ground vehicle stays at ``up_m = 0``;
* scripted (Chapter 5 track, CSV track, Random Waypoint walker): the state is the script's state until
  :meth:`SimVehicle.release_script` hands the vehicle to its flight controller.

Guidance (``command_*``) replaces the plan (:mod:`sim_vehicles.motion`); a vehicle that is not
``active`` (on the ground, disarmed) does not move. :meth:`SimVehicle.measurement` adds white Gaussian
noise (per axis, seeded by the caller's ``numpy.random.Generator``); :meth:`SimVehicle.truth` is exact.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np

from companion.core.frames import heading_to_yaw_enu
from companion.core.kinematics import (
    FixedWingLimits,
    PlanarState,
    fixed_wing_step,
    point_mass_step,
    wrap_angle,
)
from sim_vehicles.motion import (
    Loiter,
    Plan,
    PosVel,
    Scripted,
    Source,
    Velocity,
    fixed_wing_command,
    point_mass_command,
)

Kind = Literal["fixed_wing", "multirotor", "ground"]
KINDS: tuple[Kind, ...] = ("fixed_wing", "multirotor", "ground")
GRAVITY_MPS2 = 9.80665
DEFAULT_MAX_STEP_S = 0.2  # largest physics sub-step of advance_to (a 3 deg heading change at 15 deg/s)


@dataclass(frozen=True, slots=True)
class VehicleLimits:
    """Envelope of a vehicle (SI). A multirotor / ground vehicle uses ``min_speed_mps = 0``.

    ``loiter_radius_m`` 0 means "the smallest comfortable circle": 1.2 x cruise / turn rate.
    """

    min_speed_mps: float = 20.0
    max_speed_mps: float = 40.0
    cruise_speed_mps: float = 30.0
    max_turn_rate_rps: float = math.radians(15.0)
    max_accel_mps2: float = 5.0
    climb_rate_mps: float = 5.0
    loiter_radius_m: float = 0.0

    def __post_init__(self) -> None:
        for name in (
            "max_speed_mps",
            "cruise_speed_mps",
            "max_turn_rate_rps",
            "max_accel_mps2",
            "climb_rate_mps",
        ):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be finite and > 0, got {v!r}")
        if not (math.isfinite(self.min_speed_mps) and 0 <= self.min_speed_mps <= self.cruise_speed_mps):
            raise ValueError("need 0 <= min_speed_mps <= cruise_speed_mps")
        if self.cruise_speed_mps > self.max_speed_mps:
            raise ValueError("need cruise_speed_mps <= max_speed_mps")
        if not (math.isfinite(self.loiter_radius_m) and self.loiter_radius_m >= 0):
            raise ValueError(f"loiter_radius_m must be finite and >= 0, got {self.loiter_radius_m!r}")

    @property
    def min_turn_radius_m(self) -> float:
        """Radius of the tightest turn at cruise speed (m)."""
        return self.cruise_speed_mps / self.max_turn_rate_rps

    def bank_limit_rad(self) -> float:
        """Bank angle of a coordinated turn at cruise speed and the turn-rate limit."""
        return math.atan(self.cruise_speed_mps * self.max_turn_rate_rps / GRAVITY_MPS2)


@dataclass(frozen=True)
class VehicleSpec:
    """Static description of one vehicle. ``heading_rad`` is a compass heading (0 = north, clockwise)."""

    sysid: int
    name: str
    role: str = "tracker"
    kind: Kind = "fixed_wing"
    autopilot: str = "ardupilot"
    x_m: float = 0.0
    y_m: float = 0.0
    up_m: float = 1000.0
    heading_rad: float = 0.0
    limits: VehicleLimits = field(default_factory=VehicleLimits)
    source: Source | None = None  # scripted horizontal motion, or None for a guided vehicle


@dataclass(frozen=True, slots=True)
class Truth:
    """Exact state at ``t_s``: ENU position (m), velocity (m/s, ``vz`` up), yaw of motion (ENU rad)."""

    t_s: float
    x_m: float
    y_m: float
    up_m: float
    vx_mps: float
    vy_mps: float
    vz_mps: float
    yaw_rad: float
    speed_mps: float
    turn_rate_rps: float
    airborne: bool


@dataclass(frozen=True, slots=True)
class Measurement:
    """A noisy GPS-like fix of :class:`Truth` (same units)."""

    t_s: float
    x_m: float
    y_m: float
    up_m: float
    vx_mps: float
    vy_mps: float
    vz_mps: float


class SimVehicle:
    """One vehicle's physics and flight controller. Deterministic: same calls, same results."""

    def __init__(self, spec: VehicleSpec, *, t0_s: float = 0.0, active: bool = True) -> None:
        self.spec = spec
        self.t_s = float(t0_s)
        self._limits = spec.limits
        self._fw_limits = self._make_fw_limits(spec.limits)
        self.cruise_mps = spec.limits.cruise_speed_mps
        self.active = bool(active) or spec.source is not None
        yaw = heading_to_yaw_enu(spec.heading_rad)
        speed = self.cruise_mps if (self.active and spec.kind == "fixed_wing") else 0.0
        self._s = PlanarState(spec.x_m, spec.y_m, yaw, speed)
        self._vx, self._vy = self._s.vx_mps, self._s.vy_mps
        on_ground = not self.active or spec.kind == "ground"
        self.up_m = 0.0 if on_ground else float(spec.up_m)
        self.target_up_m = self.up_m
        self._vz = 0.0
        self._turn_rate = 0.0
        self.plan: Plan = Loiter(spec.x_m, spec.y_m)
        if spec.source is not None:
            self.plan = Scripted(spec.source)
            self._apply_script(self.t_s)

    # --- properties -----------------------------------------------------------------------------------
    @property
    def limits(self) -> VehicleLimits:
        return self._limits

    @property
    def kind(self) -> Kind:
        return self.spec.kind

    @property
    def scripted(self) -> bool:
        return isinstance(self.plan, Scripted)

    @property
    def airborne(self) -> bool:
        return self.active and self.spec.kind != "ground" and self.up_m > 0.5

    @property
    def loiter_radius_m(self) -> float:
        lim = self._limits
        return max(lim.loiter_radius_m, 1.2 * self.cruise_mps / lim.max_turn_rate_rps)

    @property
    def yaw_rad(self) -> float:
        """ENU yaw of the motion (rad)."""
        return self._s.yaw_rad

    @property
    def position_m(self) -> tuple[float, float, float]:
        return self._s.x_m, self._s.y_m, self.up_m

    @staticmethod
    def _make_fw_limits(lim: VehicleLimits) -> FixedWingLimits:
        return FixedWingLimits(
            lim.min_speed_mps, lim.max_speed_mps, lim.max_turn_rate_rps, lim.max_accel_mps2
        )

    # --- time -----------------------------------------------------------------------------------------
    def step(self, dt_s: float) -> None:
        """Advance ``dt_s`` seconds (> 0) under the current plan."""
        if dt_s > 0:
            self._step_to(self.t_s + dt_s)

    def advance_to(self, t_s: float, max_step_s: float = DEFAULT_MAX_STEP_S) -> None:
        """Step until vehicle time ``t_s`` in sub-steps of at most ``max_step_s`` (no-op if in the past).

        The last sub-step ends exactly at ``t_s`` (a scripted vehicle is evaluated at ``t_s`` itself)."""
        target = float(t_s)
        while self.t_s < target - 1e-9:
            t1 = self.t_s + max_step_s
            self._step_to(target if t1 >= target - 1e-6 else t1)
        if abs(self.t_s - target) <= 1e-9:
            self.t_s = target

    def _step_to(self, t1: float) -> None:
        dt_s = t1 - self.t_s
        if isinstance(self.plan, Scripted):
            self._apply_script(t1)
        elif not self.active:
            self._vx = self._vy = self._vz = self._turn_rate = 0.0
            self._s = PlanarState(self._s.x_m, self._s.y_m, self._s.yaw_rad, 0.0)
        elif self.spec.kind == "fixed_wing":
            self._step_fixed_wing(dt_s)
        else:
            self._step_point_mass(dt_s)
        if self.active and self.spec.kind != "ground":
            err = self.target_up_m - self.up_m
            lim = self._limits.climb_rate_mps * dt_s
            dz = max(-lim, min(lim, err))
            self.up_m += dz
            self._vz = dz / dt_s
        else:
            self._vz = 0.0
        self.t_s = t1

    def _step_fixed_wing(self, dt_s: float) -> None:
        yaw_cmd, v_cmd, self.plan = fixed_wing_command(
            self._s, self.plan, self.t_s, self.cruise_mps, self.loiter_radius_m
        )
        old_yaw = self._s.yaw_rad
        self._s = fixed_wing_step(self._s, yaw_cmd, v_cmd, dt_s, self._fw_limits)
        self._turn_rate = wrap_angle(self._s.yaw_rad - old_yaw) / dt_s
        self._vx, self._vy = self._s.vx_mps, self._s.vy_mps

    def _step_point_mass(self, dt_s: float) -> None:
        s, lim = self._s, self._limits
        vx_cmd, vy_cmd, self.plan = point_mass_command(
            s.x_m, s.y_m, self.plan, self.t_s, lim.max_speed_mps, lim.max_accel_mps2
        )
        x, y, vx, vy = point_mass_step(
            s.x_m, s.y_m, self._vx, self._vy, vx_cmd, vy_cmd, dt_s, lim.max_speed_mps, lim.max_accel_mps2
        )
        speed = math.hypot(vx, vy)
        yaw = math.atan2(vy, vx) if speed > 0.1 else s.yaw_rad
        self._turn_rate = wrap_angle(yaw - s.yaw_rad) / dt_s
        self._s = PlanarState(x, y, yaw, speed)
        self._vx, self._vy = vx, vy

    def _apply_script(self, t_s: float) -> None:
        assert isinstance(self.plan, Scripted)
        x, y, vx, vy = self.plan.source.state_at(t_s)
        speed = math.hypot(vx, vy)
        yaw = math.atan2(vy, vx) if speed > 0.1 else self._s.yaw_rad
        dt = t_s - self.t_s
        self._turn_rate = wrap_angle(yaw - self._s.yaw_rad) / dt if dt > 0 else 0.0
        self._s = PlanarState(x, y, yaw, speed)
        self._vx, self._vy = vx, vy

    # --- observation ----------------------------------------------------------------------------------
    def truth(self) -> Truth:
        s = self._s
        return Truth(
            self.t_s,
            s.x_m,
            s.y_m,
            self.up_m,
            self._vx,
            self._vy,
            self._vz,
            s.yaw_rad,
            math.hypot(self._vx, self._vy),
            self._turn_rate,
            self.airborne,
        )

    def measurement(
        self, rng: np.random.Generator, gps_noise_m: float = 3.0, vel_noise_mps: float = 0.3
    ) -> Measurement:
        """Truth plus independent N(0, sigma^2) per axis: ``gps_noise_m`` on x, y, up and ``vel_noise_mps``
        on vx, vy, vz. Draws exactly six normals from ``rng`` (in that order)."""
        n = rng.standard_normal(6)
        s = self._s
        return Measurement(
            self.t_s,
            s.x_m + gps_noise_m * float(n[0]),
            s.y_m + gps_noise_m * float(n[1]),
            self.up_m + gps_noise_m * float(n[2]),
            self._vx + vel_noise_mps * float(n[3]),
            self._vy + vel_noise_mps * float(n[4]),
            self._vz + vel_noise_mps * float(n[5]),
        )

    # --- control --------------------------------------------------------------------------------------
    def release_script(self) -> None:
        """Stop following the script; the flight controller takes over, holding where the vehicle is."""
        if isinstance(self.plan, Scripted):
            self.plan = Loiter(self._s.x_m, self._s.y_m)
            self.active = True

    def activate(self, target_up_m: float | None = None) -> None:
        """Start moving (armed and launched); climb to ``target_up_m`` if given."""
        self.active = True
        if target_up_m is not None and self.spec.kind != "ground":
            self.target_up_m = max(0.0, float(target_up_m))

    def deactivate(self) -> None:
        """Stop where it is: on the ground, not moving (a disarm; in the air it falls)."""
        self.active = False
        self.up_m = self.target_up_m = 0.0
        self._vx = self._vy = self._vz = 0.0
        self._s = PlanarState(self._s.x_m, self._s.y_m, self._s.yaw_rad, 0.0)

    def command_loiter(
        self, x_m: float, y_m: float, radius_m: float = 0.0, up_m: float | None = None
    ) -> None:
        """Fly to ``(x_m, y_m)`` and stay there (circle at ``radius_m``, 0 = default, for a fixed-wing)."""
        self.release_script()
        self.plan = Loiter(float(x_m), float(y_m), max(0.0, float(radius_m)))
        if up_m is not None:
            self.command_altitude(up_m)

    def command_hold(self, radius_m: float = 0.0) -> None:
        """Loiter / hover about the current position."""
        self.command_loiter(self._s.x_m, self._s.y_m, radius_m)

    def command_velocity(self, vx_mps: float, vy_mps: float, duration_s: float = math.inf) -> None:
        self.release_script()
        self.plan = Velocity(float(vx_mps), float(vy_mps), self.t_s + duration_s)

    def command_posvel(
        self, x_m: float, y_m: float, vx_mps: float, vy_mps: float, duration_s: float = math.inf
    ) -> None:
        self.release_script()
        self.plan = PosVel(
            float(x_m), float(y_m), float(vx_mps), float(vy_mps), self.t_s, self.t_s + duration_s
        )

    def command_altitude(self, up_m: float) -> None:
        if self.spec.kind != "ground":
            self.target_up_m = max(0.0, float(up_m))

    def command_guided(
        self,
        x_m: float | None = None,
        y_m: float | None = None,
        up_m: float | None = None,
        vx_mps: float | None = None,
        vy_mps: float | None = None,
        duration_s: float = math.inf,
    ) -> Plan:
        """Position, velocity or position + velocity guidance (``None`` = not given); returns the plan.

        A velocity lasts ``duration_s`` (then the vehicle holds); ``up_m`` alone changes only altitude.
        """
        has_pos = x_m is not None and y_m is not None
        has_vel = vx_mps is not None and vy_mps is not None
        if has_pos and has_vel:
            self.command_posvel(x_m, y_m, vx_mps, vy_mps, duration_s)  # type: ignore[arg-type]
        elif has_pos:
            self.command_loiter(x_m, y_m)  # type: ignore[arg-type]
        elif has_vel:
            self.command_velocity(vx_mps, vy_mps, duration_s)  # type: ignore[arg-type]
        if up_m is not None:
            self.command_altitude(up_m)
        return self.plan

    def set_cruise_speed(self, speed_mps: float) -> float:
        """Set the cruise speed, clamped to [min, max]; returns the value used."""
        lim = self._limits
        self.cruise_mps = max(lim.min_speed_mps, min(lim.max_speed_mps, float(speed_mps)))
        return self.cruise_mps

    def set_limits(self, **changes: float) -> VehicleLimits:
        """Replace fields of :class:`VehicleLimits` (validated); the cruise speed is re-clamped."""
        self._limits = replace(self._limits, **changes)
        self._fw_limits = self._make_fw_limits(self._limits)
        self.set_cruise_speed(changes.get("cruise_speed_mps", self.cruise_mps))
        return self._limits
