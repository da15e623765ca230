"""``companion bench relay``: the Chapter 5 experiment, scenarios x ranges x modes x algorithms x horizons.

Setting (thesis section 5.2): 171 minutes at 2 s steps; the trackers' measurements are the truth plus
Gaussian noise (3 m per position axis, 0.3 m/s per velocity axis), fed every step to a
:class:`~companion.core.engine.RelayEngine` which refreshes its estimates every 30 s (decimation) and
plans every step; the relay flies the first control of each plan with the thesis kinematics.

* Relay start (every algorithm alike): at the centroid of the trackers' true positions at t = 0, yaw 0
  (east), speed = the middle of the control set's speeds (30 m/s).
* Scoring on TRUE positions with a hard range R: each step counts as connected when the network is
  connected at its start (single-hop: every tracker within R of the relay; multi-hop: trackers + relay
  graph connected). ``ideal_s`` counts the steps where SOME relay position connects the network
  (:func:`companion.core.ideal.ideal_series`), so ``connected_s <= ideal_s``.
* Determinism: a run depends only on the scenario seed (the tracks), the measurement seed (the noise:
  ``measurement_rng(scenario, run)``), and its settings. Every algorithm of a scenario sees the same noise.

Work is grouped in tasks of one (scenario, range, mode) so the tracks, noise and ideal series are made
once for all the algorithms that share them; tasks run on a Dask cluster (local worker processes or
``--scheduler``, :mod:`companion.bench.executor`). The estimator's views are made
once per scenario (:func:`tracker_views`; range, mode and algorithm do not change them) and every run
plans from them with :meth:`RelayEngine.plan_view`, so ``runtime_s`` is the planning loop alone.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any

import numpy as np

from companion.bench.executor import Execution, map_chunks
from companion.core.engine import EngineConfig, RelayEngine
from companion.core.ideal import ideal_series
from companion.core.kinematics import ControlSet
from companion.core.planner import (
    HORIZON_PLANNERS,
    LookaheadSettings,
    Mode,
    PlannerConfig,
    RelayState,
    TrackerView,
)
from companion.core.planner.scoring import connected_series
from companion.core.scenario import (
    chapter5_samples,
    chapter5_scenario,
    measurement_rng,
    scenario_measurements,
)
from companion.core.tracks import Tracks

#: Samples kept per trajectory for the plots (every n-th step).
TRAJECTORY_DECIMATION = 15


@dataclass(frozen=True)
class BenchSettings:
    """Everything but the scenario, range, mode and algorithm of a run."""

    control_set: ControlSet = field(default_factory=ControlSet)
    update_period_s: float = 30.0
    uncertainty_k_s: float = 30.0
    gps_sigma_m: float = 3.0
    vel_sigma_mps: float = 0.3
    lookahead: LookaheadSettings = field(default_factory=LookaheadSettings)
    lookahead_horizon: int = 4
    measurement_run: int = 0
    tracks_path: str | None = None
    duration_s: float | None = None


@dataclass(frozen=True)
class RunSpec:
    algorithm: str
    horizon_steps: int


@dataclass(frozen=True)
class Task:
    """One (scenario, range, mode) and the runs sharing its tracks, noise and ideal series."""

    scenario: int
    range_km: float
    mode: Mode
    runs: tuple[RunSpec, ...]
    settings: BenchSettings
    keep_trajectory: bool = False


def run_specs(algorithms: Iterable[str], horizons: Sequence[int],
              lookahead_horizon: int) -> tuple[RunSpec, ...]:
    """Expand algorithms x horizons: the thesis planners at every horizon, the baseline greedy (F = 0),
    the lookahead at its own tactical horizon."""
    out: list[RunSpec] = []
    for a in algorithms:
        if a in HORIZON_PLANNERS:
            out.extend(RunSpec(a, h) for h in horizons)
        elif a == "lookahead":
            out.append(RunSpec(a, lookahead_horizon))
        else:
            out.append(RunSpec(a, 0))
    return tuple(dict.fromkeys(out))


@lru_cache(maxsize=4)
def _tracks(scenario: int, tracks_path: str | None, duration_s: float | None) -> Tracks:
    if tracks_path is not None:
        from companion.tracks_io import load_tracks_csv

        return load_tracks_csv(tracks_path)
    if duration_s is None:
        return chapter5_scenario(scenario)
    return chapter5_scenario(scenario, duration_s=duration_s)


def bench_measurements(tracks: Tracks, scenario: int, tracks_path: str | None, run: int, gps_sigma_m: float,
                       vel_sigma_mps: float) -> tuple[list[list[tuple[float, float]]], ...]:
    """Noise run ``run`` of scenario ``scenario``'s ``tracks`` as per step, per tracker tuples (the simulation
    loop is pure Python and tuples index fastest). Generated tracks draw their noise as for the full run, so
    a --duration run sees its full run's first samples; a tracks file is drawn for its own length."""
    meas = scenario_measurements(tracks, measurement_rng(scenario, run), gps_sigma_m, vel_sigma_mps,
                                 draw_samples=None if tracks_path else chapter5_samples())
    pos = np.transpose(meas.pos_m, (1, 0, 2)).tolist()
    vel = np.transpose(meas.vel_mps, (1, 0, 2)).tolist()
    return pos, vel


@lru_cache(maxsize=4)
def _measurements(scenario: int, tracks_path: str | None, duration_s: float | None, run: int,
                  gps_sigma_m: float, vel_sigma_mps: float) -> tuple[list[list[tuple[float, float]]], ...]:
    tracks = _tracks(scenario, tracks_path, duration_s)
    return bench_measurements(tracks, scenario, tracks_path, run, gps_sigma_m, vel_sigma_mps)


def relay_start(tracks: Tracks, control_set: ControlSet) -> RelayState:
    """The bench's initial relay state: trackers' true centroid at t0, yaw 0 (east), the middle speed."""
    c = tracks.pos_m[:, 0, :].mean(axis=0)
    speeds = sorted(control_set.speeds_mps)
    return RelayState(float(c[0]), float(c[1]), 0.0, float(speeds[len(speeds) // 2]))


def simulate(engine: RelayEngine, tracks: Tracks, meas_pos: list[list[Any]], meas_vel: list[list[Any]],
             relay: RelayState) -> tuple[np.ndarray, np.ndarray]:
    """Closed loop: observe every measurement, plan, fly the first control. Returns the relay's positions
    (T, 2) at the sample times and the planning latencies (T,) in seconds."""
    t_s = tracks.t_s.tolist()
    names = tracks.names
    n_t = len(t_s)
    xy = np.empty((n_t, 2))
    lat = np.empty(n_t)
    dt = tracks.step_s
    observe = engine.observe
    for k, t in enumerate(t_s):
        mp, mv = meas_pos[k], meas_vel[k]
        for i, name in enumerate(names):
            observe(name, t, mp[i], mv[i])
        xy[k, 0] = relay.x_m
        xy[k, 1] = relay.y_m
        plan = engine.plan(t, relay)
        lat[k] = plan.latency_s
        relay = plan.apply(relay, dt)
    return xy, lat


def simulate_views(engine: RelayEngine, tracks: Tracks, views: Sequence[TrackerView],
                   relay: RelayState) -> tuple[np.ndarray, np.ndarray]:
    """:func:`simulate` from views made once by :func:`tracker_views` (the same estimates every algorithm
    of a scenario sees: the measurements and the estimator are deterministic and do not depend on the
    relay). Latencies count the planner alone."""
    n_t = len(views)
    xy = np.empty((n_t, 2))
    lat = np.empty(n_t)
    dt = tracks.step_s
    plan_view = engine.plan_view
    for k, view in enumerate(views):
        xy[k, 0] = relay.x_m
        xy[k, 1] = relay.y_m
        plan = plan_view(view, relay)
        lat[k] = plan.latency_s
        relay = plan.apply(relay, dt)
    return xy, lat


def tracker_views(config: EngineConfig, tracks: Tracks, meas_pos: list[list[Any]],
                  meas_vel: list[list[Any]]) -> list[TrackerView]:
    """The planner's view of the trackers at every sample: a :class:`RelayEngine` observes each step's
    measurements, then predicts to the sample time (what :meth:`RelayEngine.plan` does first)."""
    engine = RelayEngine(config)
    names = tracks.names
    observe = engine.observe
    out: list[TrackerView] = []
    for k, t in enumerate(tracks.t_s.tolist()):
        mp, mv = meas_pos[k], meas_vel[k]
        for i, name in enumerate(names):
            observe(name, t, mp[i], mv[i])
        out.append(engine.view(t))
    return out


@lru_cache(maxsize=2)
def _views(scenario: int, settings: BenchSettings) -> list[TrackerView]:
    """Views per (scenario, settings): range, mode and algorithm do not change the estimates."""
    tracks = _tracks(scenario, settings.tracks_path, settings.duration_s)
    pos, vel = _measurements(scenario, settings.tracks_path, settings.duration_s, settings.measurement_run,
                             settings.gps_sigma_m, settings.vel_sigma_mps)
    config = engine_config(RunSpec("center_of_mass", 0), 1.0, "multi", settings)
    return tracker_views(config, tracks, pos, vel)


def engine_config(spec: RunSpec, range_km: float, mode: Mode, settings: BenchSettings) -> EngineConfig:
    planner = PlannerConfig(
        range_m=range_km * 1000.0,
        mode=mode,
        horizon_steps=spec.horizon_steps,
        control_set=settings.control_set,
        lookahead=settings.lookahead,
    )
    return EngineConfig(planner=planner, algorithm=spec.algorithm, update_period_s=settings.update_period_s,
                        uncertainty_k_s=settings.uncertainty_k_s)


def run_task(task: Task) -> list[dict[str, Any]]:
    """Every run of one task, as JSON-ready dicts (``trajectory_m`` only when ``keep_trajectory``)."""
    s = task.settings
    tracks = _tracks(task.scenario, s.tracks_path, s.duration_s)
    views = _views(task.scenario, s)
    range_m = task.range_km * 1000.0
    dt = tracks.step_s
    scored = slice(0, max(tracks.n_samples - 1, 1))  # each step counts by the state at its start
    ideal = np.asarray(ideal_series(tracks.pos_m, range_m, task.mode), dtype=bool)
    ideal_s = float(np.count_nonzero(ideal[scored])) * dt
    out: list[dict[str, Any]] = []
    for spec in task.runs:
        engine = RelayEngine(engine_config(spec, task.range_km, task.mode, s))
        t0, c0 = time.perf_counter(), time.process_time()
        xy, lat = simulate_views(engine, tracks, views, relay_start(tracks, s.control_set))
        runtime, cpu = time.perf_counter() - t0, time.process_time() - c0
        conn = connected_series(tracks.pos_m, xy, range_m, task.mode)
        connected_s = float(np.count_nonzero(conn[scored])) * dt
        run: dict[str, Any] = {
            "scenario": task.scenario,
            "range_km": task.range_km,
            "mode": task.mode,
            "algorithm": spec.algorithm,
            "horizon_steps": spec.horizon_steps,
            "relays": 1,
            "trackers": int(tracks.pos_m.shape[0]),
            "connected_s": connected_s,
            "ideal_s": ideal_s,
            "ratio": connected_s / ideal_s if ideal_s > 0 else None,
            "connected_not_ideal_steps": int(np.count_nonzero(conn[scored] & ~ideal[scored])),
            "runtime_s": runtime,
            "cpu_s": cpu,
            "plan_p50_ms": float(np.median(lat)) * 1e3,
            "plan_p99_ms": float(np.percentile(lat, 99)) * 1e3,
            "strategic_solves": int(getattr(engine.planner, "solves", 0)),
        }
        if task.keep_trajectory:
            run["trajectory_m"] = xy[::TRAJECTORY_DECIMATION].round(1).tolist()
        out.append(run)
    return out


def tracker_trajectories(scenario: int, settings: BenchSettings) -> dict[str, list[list[float]]]:
    """True tracker positions (decimated like the relay's) for the trajectory plot."""
    tracks = _tracks(scenario, settings.tracks_path, settings.duration_s)
    return {name: tracks.pos_m[i, ::TRAJECTORY_DECIMATION].round(1).tolist()
            for i, name in enumerate(tracks.names)}


TAIL_SCENARIOS_PER_WORKER = 2
REMOTE_WORKERS_GUESS = 8  # a remote cluster's size is known only once connected: split a few more


def work_units(tasks: Sequence[Task], workers: int) -> list[list[Task]]:
    """Consecutive tasks of one scenario as one unit, except the last ``TAIL_SCENARIOS_PER_WORKER *
    workers`` scenarios: one unit per task (see :func:`run_tasks`). Order is kept."""
    groups: list[list[Task]] = []
    for t in tasks:
        if groups and groups[-1][0].scenario == t.scenario:
            groups[-1].append(t)
        else:
            groups.append([t])
    if workers <= 1:
        return groups
    cut = max(0, len(groups) - TAIL_SCENARIOS_PER_WORKER * workers)
    return groups[:cut] + [[t] for g in groups[cut:] for t in g]


def run_group(tasks: Sequence[Task]) -> list[list[dict[str, Any]]]:
    """:func:`run_task` of each task of one scenario, in one process (its estimator views made once)."""
    return [run_task(t) for t in tasks]


def run_tasks(tasks: Sequence[Task], execution: Execution,
              on_done: Callable[[Task, list[dict[str, Any]]], None] | None = None,
              ) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """Every run of every task on the cluster ``execution`` describes (:mod:`companion.bench.executor`),
    in task order whatever the cluster; and the execution record. The unit of work is one scenario's
    tasks (consecutive tasks of the same scenario), so its estimator views are made once, on one worker;
    the last :data:`TAIL_SCENARIOS_PER_WORKER` scenarios per worker go out task by task, so the sweep ends
    in short chunks instead of one worker finishing a whole scenario while the others idle (a worker's
    caches still make a scenario's views once for the tasks it gets)."""
    workers = execution.workers if execution.scheduler is None else REMOTE_WORKERS_GUESS
    groups = work_units(tasks, workers)
    n_scenarios = len({t.scenario for t in tasks})

    def done(i: int, results: list[list[dict[str, Any]]]) -> None:
        if on_done is not None:
            for task, runs in zip(groups[i], results, strict=True):
                on_done(task, runs)

    results, record = map_chunks(run_group, groups, execution, done, max_chunk=1)
    record["tasks"] = len(tasks)
    record["scenario_groups"] = n_scenarios
    record["units"] = len(groups)  # scenario groups + the tail's single tasks
    return [run for group in results for res in group for run in res], record


def aggregate(runs: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Ratios per (mode, algorithm, horizon, range): sum connected / sum ideal (thesis Figs 5.26-5.27),
    plus the mean, min and median of the per-scenario ratios."""
    groups: dict[tuple[str, str, int, float], list[dict[str, Any]]] = {}
    for r in runs:
        groups.setdefault((r["mode"], r["algorithm"], r["horizon_steps"], r["range_km"]), []).append(r)
    out = []
    for (mode, alg, h, rng), rs in sorted(groups.items()):
        conn = sum(r["connected_s"] for r in rs)
        ideal = sum(r["ideal_s"] for r in rs)
        per = [r["ratio"] for r in rs if r["ratio"] is not None]
        out.append({
            "mode": mode, "algorithm": alg, "horizon_steps": h, "range_km": rng, "scenarios": len(rs),
            "connected_s": conn, "ideal_s": ideal, "ratio": conn / ideal if ideal > 0 else None,
            "ratio_mean": float(np.mean(per)) if per else None,
            "ratio_min": float(np.min(per)) if per else None,
            "ratio_median": float(np.median(per)) if per else None,
        })
    return out


def parse_scenarios(text: str) -> list[int]:
    """``"0-19"``, ``"0-4,7"`` -> sorted unique ints >= 0; ValueError with the offending part otherwise."""
    out: set[int] = set()
    for raw in text.split(","):
        part = raw.strip()
        if not part:
            raise ValueError(f"empty item in {text!r}")
        if "-" in part[1:]:
            a, b = part.split("-", 1) if not part.startswith("-") else ("", "")
            if not (a.strip().isdigit() and b.strip().isdigit()):
                raise ValueError(f"bad range {part!r} (expected A-B with integers A <= B)")
            lo, hi = int(a), int(b)
            if lo > hi:
                raise ValueError(f"bad range {part!r} (start > end)")
            out.update(range(lo, hi + 1))
        else:
            if not part.isdigit():
                raise ValueError(f"bad scenario {part!r} (expected an integer >= 0)")
            out.add(int(part))
    return sorted(out)


def parse_numbers(values: Sequence[str], *, integer: bool = False) -> list[float]:
    """Comma lists, possibly repeated (``["50,100", "150"]``) -> numbers; ValueError naming the item."""
    out: list[float] = []
    for v in values:
        for raw in str(v).split(","):
            part = raw.strip()
            if not part:
                raise ValueError(f"empty item in {v!r}")
            try:
                x = int(part) if integer else float(part)
            except ValueError:
                raise ValueError(f"not a{'n integer' if integer else ' number'}: {part!r}") from None
            if not math.isfinite(x):
                raise ValueError(f"not finite: {part!r}")
            out.append(x)
    return out
