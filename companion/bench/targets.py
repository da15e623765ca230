"""Target-tracking bench (thesis 3.3.2, Table 3.4): Random Waypoint targets, trackers tasked every period.

Two modes, both through :class:`~companion.ilp.tracking.TargetTasker`:

* ``fly`` (the product): the tasker's reach rule (every waypoint within one period's flight at the
  tracker's speed, see :mod:`companion.ilp.tracking`) and trackers that really fly to their waypoints at
  a per-tracker cruise speed drawn once from [50, 70] km/h, straight line, holding at the waypoint.
  ``targets_tracked`` of an update is the number of targets within R_cov (exact distance) of the trackers'
  *actual* positions at the update instant, i.e. what the trackers see
  when the tasker is called; the time average over 1-minute samples and the fraction of samples at which
  the actual network meets the hop limit are reported too.
* ``teleport`` (the thesis's assumption): no reach rule, trackers are at their assigned cells at once;
  ``targets_tracked`` is the optimum of (3.12) on the grid's terms (target cell centre within R_cov of a
  drone cell centre); the tasker's goal step alone (coverage term only, epsilon = 0).

Start (both modes, as Figure 3.9): trackers sit at the teleport optimum for the targets at t = 0.
Seeds: targets use ``random_waypoint_tracks(seed=seed)``; tracker speeds
``default_rng(SeedSequence([seed, 1]))``. Results are plain dicts (JSON-ready).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from companion.core.mobility import random_waypoint_tracks
from companion.core.tracks import Tracks
from companion.errors import ParameterError
from companion.ilp.grid import placement_hops
from companion.ilp.solve import SolverOptions
from companion.ilp.tracking import Assignment, TargetTasker, TaskerConfig

KM, KMH = 1000.0, 1000.0 / 3600.0
FloatArray = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class TargetsBench:
    """Table 3.4 by default (km, km/h, s)."""

    width_km: float = 500.0
    length_km: float = 500.0
    drone_grid_km: float = 70.0
    cover_grid_km: float = 10.0
    trackers: int = 4
    targets: int = 10
    r_cov_km: float = 100.0
    r_com_km: float = 150.0
    hops: int = 3
    period_s: float = 600.0
    hours: float = 8.0
    target_speed_kmh: tuple[float, float] = (5.0, 60.0)
    target_pause_s: tuple[float, float] = (0.0, 0.0)
    tracker_speed_kmh: tuple[float, float] = (50.0, 70.0)
    sample_s: float = 60.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.hours) and self.hours > 0):
            raise ParameterError("--hours", f"must be > 0, got {self.hours!r}")
        if self.targets < 1:
            raise ParameterError("--targets", f"must be >= 1, got {self.targets}")
        if not (
            self.period_s > 0
            and self.sample_s > 0
            and round(self.period_s / self.sample_s) * self.sample_s == self.period_s
        ):
            raise ParameterError("period_s", "the update period must be a whole number of samples")
        lo, hi = self.tracker_speed_kmh
        if not (0 < lo <= hi):
            raise ParameterError("tracker_speed_kmh", f"need 0 < low <= high, got {self.tracker_speed_kmh}")

    @property
    def n_updates(self) -> int:
        return max(1, round(self.hours * 3600.0 / self.period_s))

    def tasker_config(self, solver: SolverOptions, *, teleport: bool) -> TaskerConfig:
        return TaskerConfig(
            width_m=self.width_km * KM,
            length_m=self.length_km * KM,
            drone_grid_m=self.drone_grid_km * KM,
            cover_grid_m=self.cover_grid_km * KM,
            drone_fit="centred",
            r_cov_m=self.r_cov_km * KM,
            r_com_m=self.r_com_km * KM,
            hops=self.hops,
            period_s=self.period_s,
            tracker_speed_mps=None if teleport else self.tracker_speed_kmh[0] * KMH,
            solver=solver,
        )

    def target_tracks(self, seed: int) -> Tracks:
        return random_waypoint_tracks(
            self.targets,
            self.width_km * KM,
            self.length_km * KM,
            speed_mps=(self.target_speed_kmh[0] * KMH, self.target_speed_kmh[1] * KMH),
            pause_s=self.target_pause_s,
            duration_s=self.n_updates * self.period_s,
            step_s=self.sample_s,
            seed=seed,
        )


def _seen(trackers_m: FloatArray, targets_m: FloatArray, r_cov_m: float) -> int:
    d = np.linalg.norm(trackers_m[:, None, :] - targets_m[None, :, :], axis=2)
    return int((d <= r_cov_m).any(axis=0).sum())


def _within_hops(trackers_m: FloatArray, r_com_m: float, hops: int) -> bool:
    d = np.linalg.norm(trackers_m[:, None, :] - trackers_m[None, :, :], axis=2)
    comm = d <= r_com_m
    np.fill_diagonal(comm, False)
    h = placement_hops(comm, np.arange(len(trackers_m)))[0]
    return bool(h.max() <= hops)


def _update_row(k: int, a: Assignment, tracked: int, extra: dict[str, Any]) -> dict[str, Any]:
    return {
        "k": k,
        "t_s": a.t_s,
        "targets_tracked": tracked,
        "planned_targets": a.targets_watched,
        "goal_targets": a.goal_targets_watched,
        "solve_s": a.solve_s,
        "build_s": a.build_s,
        "optimal": a.optimal,
        "status": a.status,
        "cells": list(a.cells),
        "waypoints_km": [[x / KM, y / KM] for x, y in a.waypoints_m],
        "total_hops": a.total_hops,
        "reach_relaxed": a.reach_relaxed,
        **extra,
    }


def run_seed(bench: TargetsBench, seed: int, mode: str, solver: SolverOptions) -> dict[str, Any]:
    """One 8-hour (``bench.hours``) run; ``mode`` is 'fly' or 'teleport'."""
    if mode not in ("fly", "teleport"):
        raise ParameterError("mode", f"must be 'fly' or 'teleport', got {mode!r}")
    tracks = bench.target_tracks(seed)
    per = round(bench.period_s / bench.sample_s)
    teleporter = TargetTasker(bench.tasker_config(solver, teleport=True))
    tasker = teleporter if mode == "teleport" else TargetTasker(bench.tasker_config(solver, teleport=False))
    rng = np.random.default_rng(np.random.SeedSequence([seed, 1]))
    speeds = rng.uniform(*bench.tracker_speed_kmh, size=bench.trackers) * KMH
    start = teleporter.assign(0.0, tracks.pos_m[:, 0], np.zeros((bench.trackers, 2)))
    pos = np.array(start.waypoints_m, dtype=float)
    r_cov, r_com = bench.r_cov_km * KM, bench.r_com_km * KM
    updates: list[dict[str, Any]] = []
    samples_seen: list[int] = []
    samples_ok: list[bool] = []
    positions = [pos.copy()]
    for k in range(bench.n_updates):
        i0 = k * per
        targets = tracks.pos_m[:, i0]
        if mode == "teleport":
            a = start if k == 0 else tasker.assign(float(tracks.t_s[i0]), targets, pos)
            pos = np.array(a.waypoints_m)
            updates.append(_update_row(k, a, a.targets_watched, {"seen_exact": _seen(pos, targets, r_cov)}))
            positions.append(pos.copy())
            continue
        seen_now = _seen(pos, targets, r_cov)
        a = tasker.assign(float(tracks.t_s[i0]), targets, pos, tracker_speeds_mps=speeds)
        goal = np.array(a.waypoints_m)
        for j in range(per):
            step = goal - pos
            dist = np.linalg.norm(step, axis=1)
            move = np.minimum(dist, speeds * bench.sample_s)
            pos = (
                pos + np.where(dist[:, None] > 0, step / np.maximum(dist, 1e-9)[:, None], 0.0) * move[:, None]
            )
            t_idx = i0 + j + 1
            if t_idx < tracks.n_samples:
                samples_seen.append(_seen(pos, tracks.pos_m[:, t_idx], r_cov))
                samples_ok.append(_within_hops(pos, r_com, bench.hops))
        positions.append(pos.copy())
        updates.append(
            _update_row(k, a, seen_now, {"connected_now": _within_hops(positions[-2], r_com, bench.hops)})
        )
    solve = [u["solve_s"] for u in updates if not (mode == "teleport" and u["k"] == 0)] or [start.solve_s]
    out: dict[str, Any] = {
        "seed": seed,
        "mode": mode,
        "avg_targets_tracked": float(np.mean([u["targets_tracked"] for u in updates])),
        "median_solve_s": float(np.median(solve)),
        "max_solve_s": float(np.max(solve)),
        "all_optimal": all(u["optimal"] for u in updates),
        "n_reach_relaxed": sum(1 for u in updates if u["reach_relaxed"]),
        "updates": updates,
        "tracker_speeds_kmh": (speeds / KMH).tolist(),
        "tracker_positions_km": (np.array(positions) / KM).tolist(),
    }
    if mode == "fly":
        out["time_avg_targets_tracked"] = float(np.mean(samples_seen)) if samples_seen else None
        out["connected_fraction"] = float(np.mean(samples_ok)) if samples_ok else None
        out["avg_planned_targets"] = float(np.mean([u["planned_targets"] for u in updates]))
        out["avg_goal_targets"] = float(np.mean([u["goal_targets"] for u in updates]))
    return out


def run_item(bench: TargetsBench, solver: SolverOptions, item: tuple[str, int]) -> dict[str, Any]:
    """:func:`run_seed` of one ``(mode, seed)``: the task the bench maps over its cluster."""
    mode, seed = item
    return run_seed(bench, seed, mode, solver)


def with_overrides(bench: TargetsBench, **kw: Any) -> TargetsBench:
    return replace(bench, **{k: v for k, v in kw.items() if v is not None})
