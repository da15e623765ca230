"""``companion bench relay --relays K --trackers N``: k relays and N trackers on the Chapter 5 experiment.

The set-up is the single-relay bench's (:mod:`companion.bench.relay`: 171 min at 2 s, noisy measurements,
estimates refreshed every 30 s, one set of estimator views per scenario shared by every run), with:

* trackers: :meth:`Chapter5Config.for_trackers` (N = 1..12; N = 3 is the thesis's), or ``--tracks FILE``
  with any number of trackers;
* k = 1: the single-relay planners through :class:`~companion.core.engine.RelayEngine`, scored against
  :func:`~companion.core.ideal.ideal_series`, exactly as the single-relay bench;
* ``--clairvoyant`` (k = 1): :mod:`companion.bench.clairvoyant`'s relay, the true future known, scored
  as a planner (its latencies are 0: it plans once, offline);
* k = 2, 3: the k-relay planners (:mod:`companion.core.multirelay.planner`), every relay starting at the
  trackers' true centroid at t0 (yaws spread evenly from east, the middle speed), scored with the
  k-relay network (:func:`~companion.core.multirelay.network.connected_series_k`) against the ideal
  k-relay bound (:func:`~companion.core.multirelay.ideal.ideal_k_series`) and the single-relay ideal.

Each run dict carries ``relays`` and ``trackers``. ``ideal_s`` is the k-relay ideal's upper side (for
k <= 2 exact; for k = 3 the instants not ruled out), so ``ratio = connected_s / ideal_s`` never flatters
a planner; ``ideal_lower_s`` is the certified side, which also counts every instant some run of the task
connected (a run's relays are a placement); ``ideal_one_s`` the single-relay ideal and ``ratio_one``
connected time over it.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import numpy as np

from companion.bench.clairvoyant import clairvoyant_paths
from companion.bench.executor import Execution, map_chunks
from companion.bench.relay import (
    BenchSettings,
    RunSpec,
    bench_measurements,
    engine_config,
    relay_start,
    simulate_views,
    tracker_views,
)
from companion.bench.stats import pooled_ci
from companion.core.engine import RelayEngine
from companion.core.ideal import ideal_series
from companion.core.multirelay import TARGET_MARGIN
from companion.core.multirelay.ideal import ideal_k_series
from companion.core.multirelay.network import connected_series_k
from companion.core.multirelay.planner import MultiPlannerConfig, apply_decision, make_multi_planner
from companion.core.planner import Mode, PlannerConfig, RelayState, TrackerView
from companion.core.planner.scoring import connected_series
from companion.core.scenario import Chapter5Config, chapter5_scenario
from companion.core.tracks import Tracks

#: The k-relay planners the bench runs by default (k >= 2).
DEFAULT_MULTI = ("joint", "independent", "kmeans")
#: The clairvoyant relay's name in runs and tables (``--clairvoyant``, :mod:`companion.bench.clairvoyant`).
CLAIRVOYANT = "clairvoyant"


@dataclass(frozen=True)
class KTask:
    """One (scenario, range, mode) of a k-relay, N-tracker bench and its runs (algorithm names)."""

    scenario: int
    range_km: float
    mode: Mode
    relays: int
    trackers: int
    runs: tuple[RunSpec, ...]
    settings: BenchSettings
    clairvoyant: bool = False  # k = 1: also fly the clairvoyant relay (true future known)
    joint_programme: bool = True  # the joint planner's per-relay programme (MultiPlannerConfig.programme)
    joint_pair_far: bool = True  # the pair's far programme in its pick (MultiPlannerConfig.pair_far)
    joint_target_margin: float = TARGET_MARGIN  # MultiPlannerConfig.target_margin


@lru_cache(maxsize=4)
def fleet_tracks(scenario: int, trackers: int, tracks_path: str | None, duration_s: float | None) -> Tracks:
    if tracks_path is not None:
        from companion.tracks_io import load_tracks_csv

        return load_tracks_csv(tracks_path)
    cfg = Chapter5Config.for_trackers(trackers)
    if duration_s is None:
        return chapter5_scenario(scenario, config=cfg)
    return chapter5_scenario(scenario, duration_s=duration_s, config=cfg)


@lru_cache(maxsize=2)
def fleet_views(scenario: int, trackers: int, settings: BenchSettings) -> list[TrackerView]:
    tracks = fleet_tracks(scenario, trackers, settings.tracks_path, settings.duration_s)
    pos, vel = bench_measurements(tracks, scenario, settings.tracks_path, settings.measurement_run,
                                  settings.gps_sigma_m, settings.vel_sigma_mps)
    return tracker_views(
        engine_config(RunSpec("center_of_mass", 0), 1.0, "multi", settings), tracks, pos, vel
    )


def relay_starts(tracks: Tracks, settings: BenchSettings, k: int) -> list[RelayState]:
    """k relays at the trackers' true centroid at t0, yaws 2 pi r / k, the middle speed."""
    one = relay_start(tracks, settings.control_set)
    return [
        RelayState(one.x_m, one.y_m, math.remainder(2.0 * math.pi * r / k, 2.0 * math.pi), one.speed_mps)
        for r in range(k)
    ]


def simulate_k(
    planner: Any, views: Sequence[TrackerView], relays: list[RelayState], dt_s: float
) -> tuple[np.ndarray, np.ndarray]:
    """Closed loop of a k-relay planner: relay positions (k, T, 2) and cycle latencies (T,) s."""
    k, n_t = len(relays), len(views)
    xy = np.empty((k, n_t, 2))
    lat = np.empty(n_t)
    for t, view in enumerate(views):
        for r, rel in enumerate(relays):
            xy[r, t] = rel.x_m, rel.y_m
        t0 = time.perf_counter()
        decisions = planner.plan(view, relays)
        lat[t] = time.perf_counter() - t0
        relays = [apply_decision(rel, d, dt_s) for rel, d in zip(relays, decisions, strict=True)]
    return xy, lat


def run_k_task(task: KTask) -> list[dict[str, Any]]:
    """Every run of one task as JSON-ready dicts (module docstring)."""
    s = task.settings
    tracks = fleet_tracks(task.scenario, task.trackers, s.tracks_path, s.duration_s)
    views = fleet_views(task.scenario, task.trackers, s)
    range_m = task.range_km * 1000.0
    dt = tracks.step_s
    scored = slice(0, max(tracks.n_samples - 1, 1))
    one = ideal_series(tracks.pos_m, range_m, task.mode)
    if task.relays == 1:
        lower = upper = one
    else:
        ik = ideal_k_series(tracks.pos_m, [range_m], task.mode, task.relays).ranges[0]
        lower, upper = ik.lower, ik.upper
    runs: list[tuple[RunSpec, np.ndarray, np.ndarray, float, float, int]] = []
    for spec in task.runs:
        t0, c0 = time.perf_counter(), time.process_time()
        if task.relays == 1:
            engine = RelayEngine(engine_config(spec, task.range_km, task.mode, s))
            xy1, lat = simulate_views(engine, tracks, views, relay_start(tracks, s.control_set))
            conn = connected_series(tracks.pos_m, xy1, range_m, task.mode)
            extra = int(getattr(engine.planner, "solves", 0))
        else:
            pc = PlannerConfig(
                range_m=range_m,
                mode=task.mode,
                horizon_steps=spec.horizon_steps,
                control_set=s.control_set,
                lookahead=s.lookahead,
            )
            planner = make_multi_planner(
                spec.algorithm,
                MultiPlannerConfig(pc, task.relays, programme=task.joint_programme,
                                   pair_far=task.joint_pair_far, target_margin=task.joint_target_margin))
            xy, lat = simulate_k(planner, views, relay_starts(tracks, s, task.relays), dt)
            conn = connected_series_k(tracks.pos_m, xy, range_m, task.mode)
            extra = int(getattr(getattr(planner, "fallbacks", None), "count", 0))
        runs.append((spec, conn, lat, time.perf_counter() - t0, time.process_time() - c0, extra))
    if task.clairvoyant:
        t0, c0 = time.perf_counter(), time.process_time()
        start = relay_start(tracks, s.control_set)
        (xy1,) = clairvoyant_paths(tracks.pos_m, dt, (start.x_m, start.y_m), [range_m], task.mode,
                                   max(s.control_set.speeds_mps))
        conn = connected_series(tracks.pos_m, xy1, range_m, task.mode)
        runs.append((RunSpec(CLAIRVOYANT, 0), conn, np.zeros(1), time.perf_counter() - t0,
                     time.process_time() - c0, 0))
    certified = lower.copy()
    for _, conn, *_ in runs:
        certified |= conn  # a run's relays are a placement that connects
    ideal_s = float(np.count_nonzero(upper[scored])) * dt
    lower_s = float(np.count_nonzero(certified[scored])) * dt
    one_s = float(np.count_nonzero(one[scored])) * dt
    out: list[dict[str, Any]] = []
    for spec, conn, lat, wall, cpu, extra in runs:
        connected_s = float(np.count_nonzero(conn[scored])) * dt
        out.append(
            {
                "scenario": task.scenario,
                "range_km": task.range_km,
                "mode": task.mode,
                "algorithm": spec.algorithm,
                "horizon_steps": spec.horizon_steps,
                "relays": task.relays,
                "trackers": int(tracks.pos_m.shape[0]),
                "connected_s": connected_s,
                "ideal_s": ideal_s,
                "ideal_lower_s": lower_s,
                "ideal_one_s": one_s,
                "ratio": connected_s / ideal_s if ideal_s > 0 else None,
                "ratio_one": connected_s / one_s if one_s > 0 else None,
                "connected_not_ideal_steps": int(np.count_nonzero(conn[scored] & ~upper[scored])),
                "runtime_s": wall,
                "cpu_s": cpu,
                "plan_p50_ms": float(np.median(lat)) * 1e3,
                "plan_p99_ms": float(np.percentile(lat, 99)) * 1e3,
                ("strategic_solves" if task.relays == 1 else "stage_fallbacks"): extra,
            }
        )
    return out


def aggregate_k(runs: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Pooled ratios per (relays, trackers, mode, algorithm, horizon, range): sum connected over the sums of
    the ideal's upper side (``ratio``), its certified side (``ratio_lower``) and the single-relay ideal;
    ``scenarios`` counts the runs (scenario x noise draw). ``ratio_ci`` / ``ratio_one_ci``: the 95 %
    bootstrap over the distinct scenarios (:func:`companion.bench.stats.pooled_ci`), a scenario's noise
    draws resampled together - they share its tracks, so they are not independent."""
    groups: dict[tuple[int, int, str, str, int, float], list[dict[str, Any]]] = {}
    for r in runs:
        key = (r["relays"], r["trackers"], r["mode"], r["algorithm"], r["horizon_steps"], r["range_km"])
        groups.setdefault(key, []).append(r)
    out = []
    for (k, n, mode, alg, h, rng), rs in sorted(groups.items()):
        conn = sum(r["connected_s"] for r in rs)
        ideal = sum(r["ideal_s"] for r in rs)
        lower = sum(r["ideal_lower_s"] for r in rs)
        one = sum(r["ideal_one_s"] for r in rs)
        per: dict[int, np.ndarray] = {}  # scenario -> its draws' connected, ideal, one-relay ideal
        for r in rs:
            row = per.setdefault(r["scenario"], np.zeros(3))
            row += (r["connected_s"], r["ideal_s"], r["ideal_one_s"])
        sums = np.array([per[s] for s in sorted(per)])
        out.append(
            {
                "relays": k,
                "trackers": n,
                "mode": mode,
                "algorithm": alg,
                "horizon_steps": h,
                "range_km": rng,
                "scenarios": len(rs),
                "distinct_scenarios": len(per),
                "connected_s": conn,
                "ideal_s": ideal,
                "ideal_lower_s": lower,
                "ideal_one_s": one,
                "ratio": conn / ideal if ideal > 0 else None,
                "ratio_ci": pooled_ci(sums[:, 0], sums[:, 1]),
                "ratio_lower": conn / lower if lower > 0 else None,
                "ratio_one": conn / one if one > 0 else None,
                "ratio_one_ci": pooled_ci(sums[:, 0], sums[:, 2]),
                "gap": (ideal - lower) / ideal if ideal > 0 else 0.0,
            }
        )
    return out


def run_k_tasks(
    tasks: Sequence[KTask],
    execution: Execution,
    on_done: Callable[[KTask, list[dict[str, Any]]], None] | None = None,
) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """Every task on the cluster ``execution`` describes (:func:`companion.bench.executor.map_chunks`; a
    chunk holds at most one scenario's tasks, tasks are scenario-major); runs in task order, the record."""
    per_scenario = max(1, sum(1 for t in tasks if t.scenario == tasks[0].scenario)) if tasks else 1

    def done(i: int, runs: list[dict[str, Any]]) -> None:
        if on_done is not None:
            on_done(tasks[i], runs)

    results, record = map_chunks(run_k_task, tasks, execution, done, max_chunk=per_scenario)
    return [run for res in results for run in res], record
