"""``companion bench planner``: per-cycle planning latency of every planner for 3, 6 and 10 trackers.

Realistic configurations, not a static toy: N trackers fly the Chapter 5 motion model (bounded +-40 degree
turns every ~5 minutes, 25-35 m/s) from a 1 km cluster on evenly spread initial headings, and the relay
flies the planner's own plans in a closed loop through :class:`~companion.core.engine.RelayEngine` (noisy
measurements every 2 s, estimates refreshed every 30 s, so the lookahead's strategic programme is re-solved
as in the bench and its cost is in the percentiles). Measured over a window starting ``start_s`` into the
flight, with the radio range set to the median, over that window, of the range the network needs
(single-hop: the trackers' smallest-enclosing-circle radius; multi-hop: their own MST's longest edge), so
links sit near the range boundary a realistic share of the time; that share is reported (``near_boundary``:
cycles where some relay-tracker or tracker-tracker link of the current view is fractional, i.e. within
``r_i + r_j`` of R).

Latency is the wall time of ``RelayEngine.plan`` (prediction + planner), on one core, in milliseconds.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from companion.core.engine import EngineConfig, RelayEngine
from companion.core.geometry import smallest_enclosing_circle
from companion.core.planner import Mode, PlannerConfig, RelayState
from companion.core.planner.margin import tracker_mst_edges
from companion.core.scenario import Chapter5Config, chapter5_scenario, measurement_rng, scenario_measurements
from companion.core.tracks import Tracks


@dataclass(frozen=True)
class LatencyCase:
    n_trackers: int
    mode: Mode
    algorithm: str
    horizon_steps: int
    relays: int = 1


def multi_cases(sizes: tuple[int, ...], relays: int) -> list[LatencyCase]:
    """Every size x mode x k-relay planner (``joint`` and ``independent`` at F = 4, ``kmeans``)."""
    out = []
    for n in sizes:
        for mode in ("single", "multi"):
            for alg, h in (("joint", 4), ("independent", 4), ("kmeans", 0)):
                out.append(LatencyCase(n, mode, alg, h, relays))
    return out


def default_cases(sizes: tuple[int, ...] = (3, 6, 10)) -> list[LatencyCase]:
    """Every size x mode x planner: the thesis planners at F = 0 and 4, the baseline, the lookahead."""
    out = []
    for n in sizes:
        thesis_by_mode = (("single", ("single_hop",)), ("multi", ("nearest_point", "mid_point", "hybrid")))
        for mode, thesis in thesis_by_mode:
            out.append(LatencyCase(n, mode, "center_of_mass", 0))  # type: ignore[arg-type]
            for alg in thesis:
                out.extend(LatencyCase(n, mode, alg, f) for f in (0, 4))  # type: ignore[arg-type]
            out.append(LatencyCase(n, mode, "lookahead", 4))  # type: ignore[arg-type]
    return out


def fleet(n: int, seed: int, duration_s: float) -> Tracks:
    """N trackers of the Chapter 5 motion model from a 1 km cluster, initial headings evenly spread."""
    angles = [2.0 * math.pi * i / n for i in range(n)]
    cfg = Chapter5Config(
        starts_m=tuple((500.0 * math.cos(a), 500.0 * math.sin(a)) for a in angles),
        initial_yaw_rad=tuple(angles),
        initial_speed_mps=tuple((25.0, 30.0, 35.0)[i % 3] for i in range(n)),
    )
    return chapter5_scenario(seed, duration_s=duration_s, config=cfg)


def realistic_range_m(tracks: Tracks, mode: Mode, start: int, stop: int) -> float:
    """Median over samples start:stop of the range the trackers' network needs (module docstring)."""
    need = []
    for k in range(start, stop, 15):
        p = tracks.pos_m[:, k, :]
        if mode == "single":
            need.append(float(smallest_enclosing_circle(p)[1]))
        else:
            edges = tracker_mst_edges(p)
            need.append(max(w for w, _, _ in edges) if edges else 1000.0)
    return float(np.median(need))


def _near_boundary(view_pos: np.ndarray, r: np.ndarray, relay: RelayState, range_m: float) -> bool:
    d = np.hypot(view_pos[:, 0] - relay.x_m, view_pos[:, 1] - relay.y_m)
    if np.any(np.abs(d - range_m) < r):
        return True
    diff = view_pos[:, None, :] - view_pos[None, :, :]
    dd = np.hypot(diff[..., 0], diff[..., 1])
    rr = r[:, None] + r[None, :]
    iu = np.triu_indices(len(r), k=1)
    return bool(np.any(np.abs(dd - range_m)[iu] < rr[iu]))


def measure(case: LatencyCase, cycles: int = 600, start_s: float = 2400.0, seed: int = 0) -> dict[str, Any]:
    """Closed-loop latency of one case (see the module docstring)."""
    if case.relays > 1:
        return measure_k(case, cycles, start_s, seed)
    step = 2.0
    warm = 30  # cycles flown before timing (the estimator's first refreshes)
    tracks = fleet(case.n_trackers, seed, start_s + (cycles + warm) * step + step)
    meas = scenario_measurements(tracks, measurement_rng(seed, 0))
    k0 = round(start_s / step)
    range_m = realistic_range_m(tracks, case.mode, k0, k0 + cycles + warm)
    planner = PlannerConfig(range_m=range_m, mode=case.mode, horizon_steps=case.horizon_steps)
    cfg = EngineConfig(planner=planner, algorithm=case.algorithm)
    engine = RelayEngine(cfg)
    c = tracks.pos_m[:, k0, :].mean(axis=0)
    relay = RelayState(float(c[0]), float(c[1]), 0.0, 30.0)
    lat: list[float] = []
    near = 0
    for k in range(k0 - warm, k0 + cycles):
        t = float(tracks.t_s[k])
        for i, name in enumerate(tracks.names):
            engine.observe(name, t, meas.pos_m[i, k], meas.vel_mps[i, k])
        if k < k0 - warm + 2:
            continue  # let every tracker be seen once
        plan = engine.plan(t, relay)
        if k >= k0:
            lat.append(plan.latency_s)
            view = engine.view(t)
            near += _near_boundary(view.pos_m, view.radius_m, relay, range_m)
        relay = plan.apply(relay, step)
    a = np.asarray(lat) * 1e3
    return {
        "n_trackers": case.n_trackers, "mode": case.mode, "algorithm": case.algorithm,
        "horizon_steps": case.horizon_steps, "cycles": len(lat), "range_km": range_m / 1000.0,
        "near_boundary": near / max(1, len(lat)),
        "p50_ms": float(np.median(a)), "p99_ms": float(np.percentile(a, 99)), "max_ms": float(a.max()),
        "mean_ms": float(a.mean()),
        "strategic_solves": int(getattr(engine.planner, "solves", 0)),
    }


def run_cases(cases: list[LatencyCase], cycles: int, start_s: float, seed: int,
              on_done: Any = None) -> list[dict[str, Any]]:
    out = []
    for case in cases:
        t0 = time.perf_counter()
        res = measure(case, cycles, start_s, seed)
        res["wall_s"] = time.perf_counter() - t0
        out.append(res)
        if on_done is not None:
            on_done(case, res)
    return out


def realistic_range_k_m(tracks: Tracks, mode: Mode, k: int, start: int, stop: int) -> float:
    """Median over samples start:stop (every 30th) of the range k relays placed at best need
    (:func:`~companion.core.multirelay.placement.search_placement`)."""
    from companion.core.multirelay.placement import search_placement

    need = []
    warm: tuple[np.ndarray, ...] = ()
    for j in range(start, stop, 30):
        x, v = search_placement(tracks.pos_m[:, j, :], mode, k, warm)
        warm = (x,)
        need.append(v)
    return float(np.median(need))


def measure_k(case: LatencyCase, cycles: int, start_s: float, seed: int) -> dict[str, Any]:
    """:func:`measure` for k relays: a :class:`~companion.core.multirelay.engine.MultiRelayEngine` plans
    all k each cycle (latency = prediction + the k-relay planner), the relays fly their plans; the range
    is the median of what k relays placed at best need over the window (links near the boundary)."""
    from companion.core.multirelay.engine import MultiRelayEngine

    step = 2.0
    warm = 30
    tracks = fleet(case.n_trackers, seed, start_s + (cycles + warm) * step + step)
    meas = scenario_measurements(tracks, measurement_rng(seed, 0))
    k0 = round(start_s / step)
    range_m = realistic_range_k_m(tracks, case.mode, case.relays, k0, k0 + cycles + warm)
    planner = PlannerConfig(range_m=range_m, mode=case.mode, horizon_steps=case.horizon_steps)
    engine = MultiRelayEngine(EngineConfig(planner=planner), case.relays, case.algorithm)
    c = tracks.pos_m[:, k0, :].mean(axis=0)
    relays = [RelayState(float(c[0]), float(c[1]), 2.0 * math.pi * r / case.relays, 30.0)
              for r in range(case.relays)]
    lat: list[float] = []
    cpu: list[float] = []
    for k in range(k0 - warm, k0 + cycles):
        t = float(tracks.t_s[k])
        for i, name in enumerate(tracks.names):
            engine.observe(name, t, meas.pos_m[i, k], meas.vel_mps[i, k])
        if k < k0 - warm + 2:
            continue
        c0 = time.process_time()
        plans = engine.plan(t, relays)
        if k >= k0:
            lat.append(plans[0].latency_s)
            cpu.append(time.process_time() - c0)
        relays = [p.apply(r, step) for p, r in zip(plans, relays, strict=True)]
    a = np.asarray(lat) * 1e3
    return {
        "n_trackers": case.n_trackers, "relays": case.relays, "mode": case.mode, "algorithm": case.algorithm,
        "horizon_steps": case.horizon_steps, "cycles": len(lat), "range_km": range_m / 1000.0,
        "p50_ms": float(np.median(a)), "p99_ms": float(np.percentile(a, 99)), "max_ms": float(a.max()),
        "mean_ms": float(a.mean()),
        "cpu_p50_ms": float(np.median(cpu)) * 1e3, "cpu_p99_ms": float(np.percentile(cpu, 99)) * 1e3,
        "strategic_solves": int(getattr(engine.planner, "solves", 0)),
        "stage_fallbacks": int(getattr(getattr(engine.planner, "fallbacks", None), "count", 0)),
    }
