"""Random Waypoint mobility (thesis 3.2, [32]): pick a destination uniformly in the map, fly to it in a
straight line at a speed drawn uniformly from [lo, hi], pause for a time drawn uniformly from [lo, hi],
repeat. Pure code: positions in metres in the map frame [0, width_m] x [0, length_m] (local ENU, x east),
velocities in m/s, times in seconds.

Two faces of the same model, with identical trajectories for the same seed:

* :class:`RandomWaypointWalker`, a streaming walker for the software vehicles and the live replay:
  ``state_at(t_s)`` for non-decreasing ``t_s`` (legs are drawn lazily, so memory stays constant);
* :func:`random_waypoint_tracks`, N walkers sampled on a uniform grid as a
  :class:`~companion.core.tracks.Tracks`. Walker ``i`` uses ``numpy.random.SeedSequence(seed).spawn(n)[i]``,
  so ``RandomWaypointWalker(..., rng_or_seed=SeedSequence(seed).spawn(n)[i])`` replays track ``i``.

The start position is uniform in the map unless given. Known property of the model (not corrected here):
the long-run spatial density peaks in the middle of the map and the time-average speed is below the mean
of the speed range, because slow legs last longer.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from companion.core.tracks import Tracks
from companion.errors import ParameterError

FloatArray = NDArray[np.float64]
Seed = int | np.random.SeedSequence | np.random.Generator


def _range(name: str, value: tuple[float, float], *, positive: bool) -> tuple[float, float]:
    try:
        lo, hi = (float(v) for v in value)
    except (TypeError, ValueError):
        raise ParameterError(name, f"must be a (low, high) pair, got {value!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi)) or lo > hi:
        raise ParameterError(name, f"must be finite with low <= high, got {value!r}")
    if (positive and lo <= 0) or (not positive and lo < 0):
        raise ParameterError(name, f"low must be {'> 0' if positive else '>= 0'}, got {lo!r}")
    return lo, hi


def _rng(seed: Seed) -> np.random.Generator:
    if isinstance(seed, np.random.Generator):
        return seed
    return np.random.default_rng(seed)


@dataclass(frozen=True, slots=True)
class Leg:
    """One move-then-pause leg: from ``start_m`` at ``t0_s`` to ``end_m`` at ``t_arrive_s`` at constant
    velocity, then still until ``t_end_s``."""

    t0_s: float
    t_arrive_s: float
    t_end_s: float
    start_m: tuple[float, float]
    end_m: tuple[float, float]
    speed_mps: float


class RandomWaypointWalker:
    """One Random Waypoint target. ``state_at(t_s)`` -> (x_m, y_m, vx_mps, vy_mps); deterministic for a
    seed, for any sequence of non-decreasing query times (a decreasing time raises ParameterError).

    The walk starts at t = 0. At a leg boundary the state of the leg starting there is returned (intervals
    are half-open); while paused the velocity is 0.
    """

    def __init__(
        self,
        width_m: float,
        length_m: float,
        speed_mps: tuple[float, float],
        pause_s: tuple[float, float] = (0.0, 0.0),
        rng_or_seed: Seed = 0,
        start_m: tuple[float, float] | None = None,
    ) -> None:
        for name, v in (("width_m", width_m), ("length_m", length_m)):
            if not (math.isfinite(v) and v > 0):
                raise ParameterError(name, f"must be a finite number > 0, got {v!r}")
        self.width_m = float(width_m)
        self.length_m = float(length_m)
        self.speed_mps = _range("speed_mps", speed_mps, positive=True)
        self.pause_s = _range("pause_s", pause_s, positive=False)
        self._rng = _rng(rng_or_seed)
        if start_m is None:
            start = (float(self._rng.uniform(0, self.width_m)), float(self._rng.uniform(0, self.length_m)))
        else:
            sx, sy = (float(v) for v in start_m)
            if not (0.0 <= sx <= self.width_m and 0.0 <= sy <= self.length_m):
                raise ParameterError("start_m", f"must lie inside the map, got {start_m!r}")
            start = (sx, sy)
        self._leg = self._draw(0.0, start)
        self._t_last = 0.0

    def _draw(self, t0_s: float, start: tuple[float, float]) -> Leg:
        end = (float(self._rng.uniform(0, self.width_m)), float(self._rng.uniform(0, self.length_m)))
        speed = float(self._rng.uniform(*self.speed_mps))
        pause = float(self._rng.uniform(*self.pause_s))
        dist = math.hypot(end[0] - start[0], end[1] - start[1])
        t_arrive = t0_s + dist / speed
        return Leg(t0_s, t_arrive, t_arrive + pause, start, end, speed)

    @property
    def leg(self) -> Leg:
        """The leg in progress at the last queried time."""
        return self._leg

    def state_at(self, t_s: float) -> tuple[float, float, float, float]:
        """(x_m, y_m, vx_mps, vy_mps) at ``t_s`` >= 0 seconds (non-decreasing across calls)."""
        t = float(t_s)
        if not math.isfinite(t) or t < 0:
            raise ParameterError("t_s", f"must be finite and >= 0, got {t_s!r}")
        if t < self._t_last:
            raise ParameterError("t_s", f"times must not decrease ({t:g} s after {self._t_last:g} s)")
        self._t_last = t
        leg = self._leg
        while t >= leg.t_end_s:  # half-open legs: a boundary belongs to the next leg
            leg = self._draw(leg.t_end_s, leg.end_m)
        self._leg = leg
        return _state(leg, t)


def _state(leg: Leg, t: float) -> tuple[float, float, float, float]:
    if t >= leg.t_arrive_s:
        return leg.end_m[0], leg.end_m[1], 0.0, 0.0
    dx, dy = leg.end_m[0] - leg.start_m[0], leg.end_m[1] - leg.start_m[1]
    dur = leg.t_arrive_s - leg.t0_s
    f = (t - leg.t0_s) / dur
    return leg.start_m[0] + f * dx, leg.start_m[1] + f * dy, dx / dur, dy / dur


def random_waypoint_tracks(
    n: int,
    width_m: float,
    length_m: float,
    speed_mps: tuple[float, float],
    pause_s: tuple[float, float] = (0.0, 0.0),
    duration_s: float = 3600.0,
    step_s: float = 1.0,
    seed: int = 0,
    name_prefix: str = "target",
) -> Tracks:
    """``n`` Random Waypoint walkers sampled at ``0, step_s, ..., <= duration_s`` as Tracks.

    Names are ``f"{name_prefix}{i}"``. Walker i draws from ``SeedSequence(seed).spawn(n)[i]`` (see the
    module docstring), so the tracks equal the streaming walkers sample for sample.
    """
    if isinstance(n, bool) or int(n) != n or n < 1:
        raise ParameterError("n", f"must be an integer >= 1, got {n!r}")
    if not (math.isfinite(duration_s) and duration_s > 0):
        raise ParameterError("duration_s", f"must be > 0 s, got {duration_s!r}")
    if not (math.isfinite(step_s) and 0 < step_s <= duration_s):
        raise ParameterError("step_s", f"must be in (0, duration_s], got {step_s!r}")
    t: FloatArray = np.arange(math.floor(duration_s / step_s + 1e-9) + 1, dtype=np.float64) * float(step_s)
    children = np.random.SeedSequence(seed).spawn(int(n))
    pos = np.empty((int(n), t.size, 2))
    vel = np.empty((int(n), t.size, 2))
    for i, child in enumerate(children):
        walker = RandomWaypointWalker(width_m, length_m, speed_mps, pause_s, child)
        legs = _legs_until(walker, float(t[-1]))
        pos[i], vel[i] = _sample_legs(legs, t)
    return Tracks(t, tuple(f"{name_prefix}{i}" for i in range(int(n))), pos, vel)


def _legs_until(walker: RandomWaypointWalker, t_end_s: float) -> list[Leg]:
    legs = [walker.leg]
    while legs[-1].t_end_s <= t_end_s:
        walker.state_at(legs[-1].t_end_s)
        legs.append(walker.leg)
    return legs


def _sample_legs(legs: list[Leg], t: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Vectorised evaluation of a walker's legs at times ``t`` (same rule as :func:`_state`)."""
    t0 = np.array([lg.t0_s for lg in legs])
    ta = np.array([lg.t_arrive_s for lg in legs])
    s = np.array([lg.start_m for lg in legs])
    e = np.array([lg.end_m for lg in legs])
    k = np.clip(np.searchsorted(t0, t, side="right") - 1, 0, len(legs) - 1)
    dur = np.maximum(ta[k] - t0[k], 1e-300)
    moving = t < ta[k]
    f = np.where(moving, (t - t0[k]) / dur, 1.0)[:, None]
    pos = s[k] + f * (e[k] - s[k])
    vel = np.where(moving[:, None], (e[k] - s[k]) / dur[:, None], 0.0)
    return pos, vel
