"""The Chapter 5 scenario generator: three trackers flying 171 minutes from seeded random manoeuvres.

Thesis set-up (section 5.1, eq. 5.1): trackers start at (0, 0), (500, 500) and (1000, 0) m flying
25 m/s at yaw pi/4, 30 m/s at yaw 0 and 35 m/s at yaw -pi/2 (ENU yaw: 0 = east, counter-clockwise), and
change speed and heading "approximately every 5 minutes"; speeds come from {25, 30, 35} m/s.

Motion model (a persistent, correlated random walk; the thesis does not spell its model out)
---------------------------------------------------------------------------------------------------------
Each tracker, independently:

* holds its commanded speed and heading for a leg of ``U(change_period_s +- change_jitter_s)`` seconds
  (default 300 +- 60 s);
* at the end of each leg commands a new heading ``current command + U(-max_turn, +max_turn)`` (default
  +-40 degrees, *relative to the current heading*, so headings persist) and a new speed drawn uniformly
  from ``speeds_mps`` (it may repeat);
* flies the change like a fixed-wing aircraft: it turns at ``turn_rate_rps`` (default 3 deg/s, a
  standard-rate turn, so a 40 degree change takes ~13 s) and changes speed at ``accel_mps2``
  (default 0.5 m/s^2).

Why bounded turns: a uniformly random new heading every 5 minutes is a random walk, the trackers never
spread beyond ~90 km and every planner trivially scores 100 % at 100 km and above. With a +-40 degree bound
the heading decorrelates over ~1 h (E[cos turn] = 0.92 per leg), so the trackers disperse almost linearly
for the first half hour and then more slowly, as in the thesis's Figure 5.1.

Magnitudes: ideal single-hop connectable minutes (smallest circle enclosing the trackers has radius <= R),
mean / median over seeds, at 50 / 100 / 150 / 200 km (Table 5.1's ratios imply ideal means of about
32 / 76 / 117 / 161 min):

* seeds 0-19 (tuned on): mean 37.5 / 76.6 / 126.6 / 156.0, median 32.4 / 68.0 / 119.1 / 159.4;
  45 % of the seeds connectable all 171 min at 200 km, 20 % at 150 km;
* seeds 20-99 (check): mean 37.5 / 88.5 / 133.4 / 160.8, median 32.8 / 76.2 / 126.6 / 171.0;
  59 % all 171 min at 200 km, 29 % at 150 km.

The 50 km mean sits above the median because ~1 seed in 10 has two trackers turn back towards each other
(up to ~115 min); the thesis's 20 seeds show one such case (52 min). ``tests/test_scenario.py`` checks
broad bounds on seeds 0-19 and 20-59.

Integration: each output step (``step_s``, default 2 s) is split into ``substeps`` sub-steps integrated
with the midpoint rule in heading and speed; output velocities are the true instantaneous velocities.

Seed -> scenario mapping (stable)
---------------------------------
``np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(SCENARIO_STREAM,)))`` spawns one child
generator per tracker (in tracker order). A tracker's generator draws only ``Generator.random()`` doubles
(a bit-generator guarantee of NumPy, unlike the distribution methods): for every leg, in order, three
doubles ``(u_leg, u_turn, u_speed)``; the first leg's end is ``change_period_s + change_jitter_s *
(2 u_leg - 1)``. Longer durations extend a scenario without changing its beginning. Changing any field of
:class:`Chapter5Config` changes the scenarios, so the defaults are part of the mapping.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from companion.core.tracks import Tracks
from companion.errors import ParameterError

FloatArray = NDArray[np.float64]

#: Spawn key separating the scenario streams from any other use of the same integer seed.
SCENARIO_STREAM = 0xC5
#: Spawn key of the measurement-noise streams (:func:`measurement_rng`).
NOISE_STREAM = 0x5E
#: Largest fleet :meth:`Chapter5Config.for_trackers` makes (the exact connectivity DP's limit).
MAX_TRACKERS = 12
#: The thesis's scenario length, 171 minutes, s.
CHAPTER5_DURATION_S = 10260.0
#: 180 * (3 - sqrt 5) degrees, in radians: successive trackers' start bearings and headings.
GOLDEN_ANGLE_RAD = math.pi * (3.0 - math.sqrt(5.0))


@dataclass(frozen=True)
class Chapter5Config:
    """Parameters of the Chapter 5 motion model (SI units; angles in radians, ENU yaw)."""

    starts_m: tuple[tuple[float, float], ...] = ((0.0, 0.0), (500.0, 500.0), (1000.0, 0.0))
    initial_yaw_rad: tuple[float, ...] = (math.pi / 4, 0.0, -math.pi / 2)
    initial_speed_mps: tuple[float, ...] = (25.0, 30.0, 35.0)
    speeds_mps: tuple[float, ...] = (25.0, 30.0, 35.0)
    change_period_s: float = 300.0
    change_jitter_s: float = 60.0
    max_turn_rad: float = math.radians(40.0)
    turn_rate_rps: float = math.radians(3.0)
    accel_mps2: float = 0.5
    substeps: int = 4

    def __post_init__(self) -> None:
        n = len(self.starts_m)
        if n < 1:
            raise ParameterError("starts_m", "need at least one tracker")
        if len(self.initial_yaw_rad) != n or len(self.initial_speed_mps) != n:
            raise ParameterError(
                "initial_yaw_rad", "starts_m, initial_yaw_rad and initial_speed_mps must have equal lengths"
            )
        if not self.speeds_mps or any(not (math.isfinite(v) and v > 0) for v in self.speeds_mps):
            raise ParameterError("speeds_mps", f"need finite speeds > 0 m/s, got {self.speeds_mps}")
        if not (self.change_period_s > 0 and 0 <= self.change_jitter_s < self.change_period_s):
            raise ParameterError("change_jitter_s", "need change_period_s > 0 and 0 <= jitter < period")
        for name in ("max_turn_rad", "turn_rate_rps", "accel_mps2"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ParameterError(name, f"must be finite and >= 0, got {value!r}")
        if self.turn_rate_rps == 0 or self.accel_mps2 == 0:
            raise ParameterError("turn_rate_rps", "turn rate and acceleration must be > 0")
        if self.substeps < 1:
            raise ParameterError("substeps", f"must be >= 1, got {self.substeps}")

    @property
    def n(self) -> int:
        return len(self.starts_m)

    @classmethod
    def for_trackers(cls, n: int) -> Chapter5Config:
        """The Chapter 5 set-up for ``n`` trackers (1..:data:`MAX_TRACKERS`); ``n = 3`` is the thesis's.

        The thesis's three trackers start on the 500 m circle about (500, 0) m (at bearings 180, 90 and
        0 degrees). Trackers 4..n start on the same circle, tracker i (0-based) at bearing
        ``180 deg - i * 137.508 deg`` (the golden angle, so any number of them spreads evenly and the
        first ones never move when n grows) with initial yaw ``45 deg - i * 137.508 deg`` and initial speed
        25, 30, 35 m/s by ``i mod 3``; the motion model is unchanged. Tracker i's manoeuvres come from its
        own generator (:func:`scenario_rngs`), so the first three trackers of an n-tracker scenario fly
        exactly the thesis scenario of the same seed.
        """
        if not (isinstance(n, int) and 1 <= n <= MAX_TRACKERS):
            raise ParameterError("trackers",
                                 f"the scenario generator makes 1..{MAX_TRACKERS} trackers, got {n!r}")
        base = cls()
        starts = list(base.starts_m[:n])
        yaws = list(base.initial_yaw_rad[:n])
        speeds = list(base.initial_speed_mps[:n])
        for i in range(3, n):
            bearing = math.pi - i * GOLDEN_ANGLE_RAD
            starts.append((500.0 + 500.0 * math.cos(bearing), 500.0 * math.sin(bearing)))
            yaws.append(math.remainder(math.pi / 4 - i * GOLDEN_ANGLE_RAD, 2.0 * math.pi))
            speeds.append(base.speeds_mps[i % 3])
        return cls(starts_m=tuple(starts), initial_yaw_rad=tuple(yaws), initial_speed_mps=tuple(speeds))


def scenario_rngs(seed: int, n: int) -> list[np.random.Generator]:
    """The per-tracker generators of scenario ``seed`` (see the module docstring)."""
    if seed < 0:
        raise ParameterError("seed", f"must be >= 0, got {seed}")
    ss = np.random.SeedSequence(seed, spawn_key=(SCENARIO_STREAM,))
    return [np.random.default_rng(child) for child in ss.spawn(n)]


def _fly_one(
    cfg: Chapter5Config, i: int, rng: np.random.Generator, n_out: int, step_s: float
) -> tuple[FloatArray, FloatArray]:
    """Integrate tracker ``i``: positions and velocities (n_out, 2) at t = k * step_s."""
    pos = np.empty((n_out, 2))
    vel = np.empty((n_out, 2))
    x, y = cfg.starts_m[i]
    yaw = cfg.initial_yaw_rad[i]
    v = cfg.initial_speed_mps[i]
    cmd_yaw, cmd_v = yaw, v
    speeds = cfg.speeds_mps
    h = step_s / cfg.substeps
    max_dyaw = cfg.turn_rate_rps * h
    max_dv = cfg.accel_mps2 * h

    def draw_leg() -> tuple[float, float, float]:
        u_leg, u_turn, u_speed = rng.random(3)
        leg = cfg.change_period_s + cfg.change_jitter_s * (2.0 * u_leg - 1.0)
        turn = cfg.max_turn_rad * (2.0 * u_turn - 1.0)
        return leg, turn, speeds[min(int(u_speed * len(speeds)), len(speeds) - 1)]

    leg, next_turn, next_v = draw_leg()
    t_change = leg
    t = 0.0
    pos[0] = x, y
    vel[0] = v * math.cos(yaw), v * math.sin(yaw)
    for k in range(1, n_out):
        for _ in range(cfg.substeps):
            if t >= t_change - 1e-9:
                cmd_yaw += next_turn
                cmd_v = next_v
                leg, next_turn, next_v = draw_leg()
                t_change += leg
            dyaw = max(-max_dyaw, min(max_dyaw, cmd_yaw - yaw))
            dv = max(-max_dv, min(max_dv, cmd_v - v))
            ym, vm = yaw + 0.5 * dyaw, v + 0.5 * dv
            x += vm * h * math.cos(ym)
            y += vm * h * math.sin(ym)
            yaw += dyaw
            v += dv
            t += h
        pos[k] = x, y
        vel[k] = v * math.cos(yaw), v * math.sin(yaw)
    return pos, vel


def chapter5_scenario(
    seed: int,
    *,
    duration_s: float = CHAPTER5_DURATION_S,
    step_s: float = 2.0,
    config: Chapter5Config | None = None,
) -> Tracks:
    """True tracks of Chapter 5 scenario ``seed`` on the grid ``0, step_s, ..., duration_s``.

    The default 10260 s is the thesis's 171 minutes (5131 samples at 2 s). Deterministic in ``seed``
    (integer >= 0) and ``config``; names are ``tracker1``, ``tracker2``, ...
    """
    cfg = config or Chapter5Config()
    if not (math.isfinite(step_s) and step_s > 0):
        raise ParameterError("step_s", f"must be finite and > 0 s, got {step_s!r}")
    if not (math.isfinite(duration_s) and duration_s >= step_s):
        raise ParameterError("duration_s", f"must be finite and >= step_s ({step_s} s), got {duration_s!r}")
    n_out = chapter5_samples(duration_s, step_s)
    t = np.arange(n_out, dtype=np.float64) * step_s
    pos = np.empty((cfg.n, n_out, 2))
    vel = np.empty((cfg.n, n_out, 2))
    for i, rng in enumerate(scenario_rngs(int(seed), cfg.n)):
        pos[i], vel[i] = _fly_one(cfg, i, rng, n_out, step_s)
    return Tracks(t, tuple(f"tracker{i + 1}" for i in range(cfg.n)), pos, vel)


@dataclass(frozen=True)
class Measurements:
    """Noisy GPS measurements of :class:`Tracks`: same grid and shapes (N, T, 2), metres and m/s."""

    t_s: FloatArray
    pos_m: FloatArray
    vel_mps: FloatArray


def measurement_rng(seed: int, run: int) -> np.random.Generator:
    """The generator of measurement-noise run ``run`` of scenario ``seed`` (independent of the tracks)."""
    if seed < 0 or run < 0:
        raise ParameterError("seed", f"seed and run must be >= 0, got {seed}, {run}")
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(NOISE_STREAM, run)))


def scenario_measurements(
    tracks: Tracks,
    rng: np.random.Generator,
    gps_sigma_m: float = 3.0,
    vel_sigma_mps: float = 0.3,
    *,
    draw_samples: int | None = None,
) -> Measurements:
    """Truth plus independent zero-mean Gaussian noise, ``gps_sigma_m`` per position axis and
    ``vel_sigma_mps`` per velocity axis (the thesis's 3 m and 0.3 m/s). ``tracks`` is not modified.

    ``draw_samples``: draw the noise as for tracks of that many samples and keep the first T (when it is
    more than T), so a shortened run of a scenario sees the noise of the first T samples of its full run
    (the draw is per tracker, all its samples in turn: without this, a shorter run draws other noise)."""
    for name, s in (("gps_sigma_m", gps_sigma_m), ("vel_sigma_mps", vel_sigma_mps)):
        if not (math.isfinite(s) and s >= 0):
            raise ParameterError(name, f"must be finite and >= 0, got {s!r}")
    n, t, _ = tracks.pos_m.shape
    shape = (n, max(t, draw_samples or 0), 2)
    pos = tracks.pos_m + gps_sigma_m * rng.standard_normal(shape)[:, :t]
    vel = tracks.vel_mps + vel_sigma_mps * rng.standard_normal(shape)[:, :t]
    return Measurements(np.array(tracks.t_s), pos, vel)


def chapter5_samples(duration_s: float = CHAPTER5_DURATION_S, step_s: float = 2.0) -> int:
    """The samples of :func:`chapter5_scenario` tracks of ``duration_s`` on the grid of ``step_s``."""
    return math.floor(duration_s / step_s + 1e-9) + 1
