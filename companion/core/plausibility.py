"""Plausibility gates for position reports, by vehicle class (pure: no I/O, SI units).

A GLOBAL_POSITION_INT that decodes is not yet a position: MAVLink lets a sender put anything in range of
its integer fields. Before a fix reaches the estimator it must pass, in order (the first failure is the
reason, counted by the caller):

===============  ===========================================================================================
``null_island``  lat = lon = 0 exactly (an autopilot without a GPS fix, or a careless spoof)
``altitude``     AMSL altitude outside the class's range (INT32_MAX mm is 2,147 km)
``velocity``     horizontal or vertical speed above the class's limit (int16 cm/s reaches +-327 m/s)
``heading``      ``hdg`` above 35999 cdeg and not 65535 (65535 = unknown, accepted as "no heading")
``jump``         further from the last accepted fix than the class's top speed allows in the elapsed time
===============  ===========================================================================================

The jump gate compares with the last *accepted* fix (:class:`JumpGate`), so one wild report cannot drag
the reference; ``reanchor_after`` consecutive rejected reports that agree with each other re-anchor it (a
vehicle really was moved while silent, or its GPS re-converged).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

HEADING_UNKNOWN_CDEG = 65535
HEADING_MAX_CDEG = 35999


@dataclass(frozen=True, slots=True)
class ClassLimits:
    """What a vehicle of one class can plausibly do (generous: a gate against nonsense, not a filter)."""

    max_speed_mps: float  # horizontal ground speed
    max_climb_mps: float  # vertical speed, either way
    min_alt_m: float  # AMSL
    max_alt_m: float
    jump_slack_m: float = 100.0  # GPS glitches and rounding on top of speed x time


LIMITS: dict[str, ClassLimits] = {
    "fixed_wing": ClassLimits(max_speed_mps=120.0, max_climb_mps=40.0, min_alt_m=-500.0, max_alt_m=15_000.0),
    "multirotor": ClassLimits(max_speed_mps=60.0, max_climb_mps=30.0, min_alt_m=-500.0, max_alt_m=10_000.0),
    "ground": ClassLimits(max_speed_mps=60.0, max_climb_mps=20.0, min_alt_m=-500.0, max_alt_m=9_000.0),
    "other": ClassLimits(max_speed_mps=150.0, max_climb_mps=50.0, min_alt_m=-500.0, max_alt_m=20_000.0),
}


def limits_for(vehicle_class: str) -> ClassLimits:
    return LIMITS.get(vehicle_class, LIMITS["other"])


def check_report(
    lat_deg: float,
    lon_deg: float,
    alt_m: float,
    vn_mps: float,
    ve_mps: float,
    vd_mps: float,
    heading_cdeg: int,
    limits: ClassLimits,
) -> str | None:
    """The first gate one position report fails (see the module docstring), or None when plausible."""
    if lat_deg == 0.0 and lon_deg == 0.0:
        return "null_island"
    if not (math.isfinite(alt_m) and limits.min_alt_m <= alt_m <= limits.max_alt_m):
        return "altitude"
    if not math.isfinite(vn_mps + ve_mps + vd_mps):
        return "velocity"
    if math.hypot(vn_mps, ve_mps) > limits.max_speed_mps or abs(vd_mps) > limits.max_climb_mps:
        return "velocity"
    if heading_cdeg != HEADING_UNKNOWN_CDEG and not 0 <= heading_cdeg <= HEADING_MAX_CDEG:
        return "heading"
    return None


def heading_rad(heading_cdeg: int) -> float:
    """MAVLink ``hdg`` (centidegrees, 65535 unknown) -> radians, NaN when unknown."""
    return math.nan if heading_cdeg == HEADING_UNKNOWN_CDEG else math.radians(heading_cdeg / 100.0)


def reachable_m(limits: ClassLimits, dt_s: float) -> float:
    """How far a vehicle of this class can get in ``dt_s`` (at least 1 s of flight), plus the slack."""
    return limits.max_speed_mps * max(abs(dt_s), 1.0) + limits.jump_slack_m


class JumpGate:
    """The jump gate of one vehicle: positions (local metres, service seconds) against the last accepted."""

    def __init__(self, *, reanchor_after: int = 5) -> None:
        if reanchor_after < 1:
            raise ValueError(f"reanchor_after must be >= 1, got {reanchor_after!r}")
        self.reanchor_after = reanchor_after
        self._last: tuple[float, float, float] | None = None  # t_s, x_m, y_m
        self._rejected: list[tuple[float, float, float]] = []

    def reset(self) -> None:
        self._last = None
        self._rejected.clear()

    @property
    def last(self) -> tuple[float, float, float] | None:
        return self._last

    def check(self, t_s: float, x_m: float, y_m: float, limits: ClassLimits) -> bool:
        """True (and the reference moves here) when the position is reachable from the last accepted one."""
        last = self._last
        if last is None or _reachable(last, (t_s, x_m, y_m), limits):
            self._last = (t_s, x_m, y_m)
            self._rejected.clear()
            return True
        rej = self._rejected
        if rej and not _reachable(rej[-1], (t_s, x_m, y_m), limits):
            rej.clear()
        rej.append((t_s, x_m, y_m))
        if len(rej) >= self.reanchor_after:  # consistent with each other: the reference was wrong
            self._last = rej[-1]
            rej.clear()
        return False


def _reachable(a: tuple[float, float, float], b: tuple[float, float, float], limits: ClassLimits) -> bool:
    return math.hypot(b[1] - a[1], b[2] - a[2]) <= reachable_m(limits, b[0] - a[0])
