"""Target tracking (thesis 3.2, model (3.12)) as a tasking API the live service calls every update period.

Frame: the map is [0, width_m] x [0, length_m] in local ENU metres, x east, y north, origin at the
south-west corner (see :mod:`companion.ilp.grid`); every position in and out is in that frame.

Each :meth:`TargetTasker.assign` call weights every coverage cell by the targets (or priorities) binned
into it (the thesis's w_m) and solves in two steps, both the compact formulation through PuLP:

1. **Goal** - the thesis's placement: the optimum of (3.12) on the placement grid (N connected trackers on
   cell centres, at most t hops), trackers matched to the chosen cells by least total distance (Hungarian).
   This is where the fleet wants to be; with ``tracker_speed_mps=None`` it is also the answer (the thesis's
   instantaneous placement, waypoints = cell centres).
2. **Reach** (trackers cannot teleport; the rule chosen here models travel). Tracker d at p_d flying at
   v_d covers at most ``r_d = v_d * period_s`` before the next update (11.7 km at 70 km/h in 10 min, a
   sixth of the 70 km placement cell, so no other cell centre is ever reachable and a rule over cells
   would freeze the fleet). Its candidate sites are: hold at p_d, ``headings`` points at r_d around it
   (clipped to the map, so never farther than r_d), and the point at min(r_d, |g_d - p_d|) towards its
   goal cell centre g_d. The labelled compact model over these sites chooses one per tracker maximising

       targets watched from the chosen sites (target cell centre <= R_cov, as (3.12))
       - 0.5/N * sum_d |site_d - g_d| / map diagonal      (progress towards the goal, total < 0.5)
       - epsilon * total hops                             (epsilon = 1e-3 / (N (N-1) t' + 1), total < 1e-3)

   subject to the chosen sites being connected within t hops (link when <= R_com apart). The waypoint
   is the chosen site, so **every waypoint is within one period's flight of the tracker** (the rule the
   tests pin). With integer target weights coverage dominates both tie-breakers strictly.
   If no choice of reachable sites is connected within t hops (trackers scattered at start-up), every
   tracker is sent towards its goal by r_d and ``reach_relaxed=True``: the reach rule always holds, the
   connectivity is regained over the next periods.

Odd input: targets with a non-finite coordinate are ignored (``Assignment.ignored_targets``); targets off
the map are binned into the nearest edge cell; an empty target list is valid. Tracker positions must all
be finite (ParameterError naming the row otherwise): the service must not task a tracker it cannot locate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from companion.errors import ParameterError, SolverError
from companion.ilp.compact_labels import TrackerLayer
from companion.ilp.coverage import solve_coverage
from companion.ilp.grid import DroneFit, Geometry, GridSpec
from companion.ilp.problem import CoverageProblem
from companion.ilp.solve import SolverOptions

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
KMH = 1000.0 / 3600.0


def _positive(name: str, v: float) -> None:
    if not (math.isfinite(v) and v > 0):
        raise ParameterError(name, f"must be a finite number > 0, got {v!r}")


@dataclass(frozen=True, slots=True)
class TaskerConfig:
    """Defaults are the thesis's section 3.3.2 instance (Table 3.4), SI units.

    ``tracker_speed_mps`` is the speed assumed for the reach rule when :meth:`TargetTasker.assign` is not
    given per-tracker speeds; ``None`` turns the rule off (instantaneous placement, the thesis's baseline).
    """

    width_m: float = 500e3
    length_m: float = 500e3
    drone_grid_m: float = 70e3
    cover_grid_m: float = 10e3
    drone_fit: DroneFit = "centred"
    r_cov_m: float = 100e3
    r_com_m: float = 150e3
    hops: int = 3
    period_s: float = 600.0
    tracker_speed_mps: float | None = 70.0 * KMH
    headings: int = 8
    solver: SolverOptions = field(default_factory=SolverOptions)

    def __post_init__(self) -> None:
        _positive("period_s", self.period_s)
        if self.tracker_speed_mps is not None:
            _positive("tracker_speed_mps", self.tracker_speed_mps)
        if isinstance(self.headings, bool) or int(self.headings) != self.headings or self.headings < 1:
            raise ParameterError("headings", f"must be an integer >= 1, got {self.headings!r}")
        if isinstance(self.hops, bool) or int(self.hops) != self.hops or self.hops < 1:
            raise ParameterError("hops", f"the hop limit must be an integer >= 1, got {self.hops!r}")


@dataclass(frozen=True, slots=True)
class Assignment:
    """The tasking of one update. Per-tracker tuples are in tracker order."""

    t_s: float
    cells: tuple[int, ...]  #: placement cell holding each tracker's waypoint
    waypoints_m: tuple[tuple[float, float], ...]  #: where each tracker is sent, map frame metres
    goal_cells: tuple[int, ...]  #: each tracker's cell in the thesis's (unrestricted) placement
    watched: tuple[tuple[int, ...], ...]  #: indices of the targets each tracker watches from its waypoint
    targets_watched: int  #: distinct targets watched from the waypoints (target cell centre <= R_cov)
    weighted_watched: float  #: sum of the weights of the watched targets
    goal_targets_watched: int  #: distinct targets the goal placement watches (the thesis's count)
    ignored_targets: tuple[int, ...]  #: targets skipped because a coordinate was not finite
    total_hops: int  #: H over the waypoints (ordered pairs; UNREACHABLE-free only when connected)
    max_hops: int
    connected: bool  #: the waypoints are connected within the hop limit
    solve_s: float  #: solver wall time of both steps
    build_s: float
    optimal: bool  #: both steps proven optimal (zero gap)
    status: str  #: status of the reach step ('goal' without the reach rule)
    reach_relaxed: bool  #: no connected reachable choice existed; trackers head to their goals

    @property
    def covered_targets(self) -> int:
        """Alias of :attr:`targets_watched` (the service publishes it)."""
        return self.targets_watched


class TargetTasker:
    """Assigns trackers to waypoints so that the most targets are watched (see the module docstring)."""

    def __init__(self, config: TaskerConfig | None = None) -> None:
        self.config = cfg = config or TaskerConfig()
        self.grid = GridSpec(cfg.width_m, cfg.length_m, cfg.drone_grid_m, cfg.cover_grid_m, cfg.drone_fit)
        self.geometry = Geometry(self.grid, cfg.r_cov_m, cfg.r_com_m)
        self._diag_m = math.hypot(self.grid.width_m, self.grid.length_m)

    # --- input ------------------------------------------------------------------------------------------
    def _targets(
        self, target_positions_m: ArrayLike, target_weights: ArrayLike | None
    ) -> tuple[FloatArray, FloatArray, tuple[int, ...], IntArray]:
        pts = np.asarray(target_positions_m, dtype=float)
        if pts.size == 0:
            pts = pts.reshape(0, 2)
        if pts.ndim != 2 or pts.shape[1] != 2:
            raise ParameterError("target_positions_m", f"expected shape (T, 2), got {pts.shape}")
        if target_weights is None:
            wts = np.ones(pts.shape[0])
        else:
            wts = np.asarray(target_weights, dtype=float).ravel()
            if wts.size != pts.shape[0]:
                raise ParameterError("target_weights", f"need {pts.shape[0]} weights, got {wts.size}")
            if not np.all(np.isfinite(wts)) or np.any(wts < 0):
                raise ParameterError("target_weights", "weights must be finite and >= 0")
        ok = np.all(np.isfinite(pts), axis=1)
        ignored = tuple(int(i) for i in np.flatnonzero(~ok))
        cells = np.full(pts.shape[0], -1, dtype=np.int64)
        cells[ok] = self.grid.nearest_cover_cell(pts[ok])
        w = np.zeros(self.grid.n_cover_cells)
        np.add.at(w, cells[ok], wts[ok])
        return w, wts, ignored, cells

    def _trackers(
        self, tracker_positions_m: ArrayLike, speeds_mps: ArrayLike | None
    ) -> tuple[FloatArray, FloatArray]:
        pos = np.asarray(tracker_positions_m, dtype=float)
        if pos.ndim != 2 or pos.shape[1] != 2 or pos.shape[0] < 1:
            raise ParameterError("tracker_positions_m", f"expected shape (N >= 1, 2), got {pos.shape}")
        bad = ~np.all(np.isfinite(pos), axis=1)
        if bad.any():
            raise ParameterError("tracker_positions_m", f"row {int(np.flatnonzero(bad)[0])} is not finite")
        n = pos.shape[0]
        if speeds_mps is None:
            v = np.full(n, self.config.tracker_speed_mps or 0.0)
        else:
            v = np.asarray(speeds_mps, dtype=float).ravel()
            if v.size != n or not np.all(np.isfinite(v)) or np.any(v <= 0):
                raise ParameterError("tracker_speeds_mps", f"need {n} finite speeds > 0, got {v.tolist()}")
        return pos, v

    # --- the two steps ----------------------------------------------------------------------------------
    def goal(self, weights: FloatArray, trackers_m: FloatArray) -> tuple[tuple[int, ...], Any]:
        """Step 1: the thesis's placement and the tracker -> cell matching (least total distance)."""
        from scipy.optimize import linear_sum_assignment

        # Coverage term only (epsilon = 0): the hop term makes this model 10-50x slower, and hops are the
        # reach step's tie-breaker anyway.
        problem = CoverageProblem(self.geometry, trackers_m.shape[0], self.config.hops, weights, 0.0)
        sol = solve_coverage(problem, "compact", self.config.solver)
        if not sol.has_solution:
            raise SolverError(
                f"no placement of {trackers_m.shape[0]} trackers keeps them within {self.config.hops} hops "
                f"({sol.status})"
            )
        xy = self.geometry.drone_xy_m[list(sol.cells)]
        rows, cols = linear_sum_assignment(np.linalg.norm(trackers_m[:, None, :] - xy[None, :, :], axis=2))
        out = [0] * len(rows)
        for r, c in zip(rows, cols, strict=True):
            out[int(r)] = sol.cells[int(c)]
        return tuple(out), sol

    def sites(self, trackers_m: FloatArray, reach_m: FloatArray, goals: tuple[int, ...]) -> list[FloatArray]:
        """Step 2's candidate sites of each tracker (hold, headings, towards the goal), all within reach."""
        k = self.config.headings
        ang = 2.0 * math.pi * np.arange(k) / k
        ring = np.column_stack([np.cos(ang), np.sin(ang)])
        hi = np.array([self.grid.width_m, self.grid.length_m])
        out = []
        for d, p in enumerate(trackers_m):
            pts = [p, *(np.clip(p + reach_m[d] * ring, 0.0, hi)), self._towards(p, goals[d], reach_m[d])]
            uniq: list[FloatArray] = []
            for q in pts:
                if all(np.hypot(*(q - u)) > 1.0 for u in uniq):  # drop duplicates (closer than 1 m)
                    uniq.append(q)
            out.append(np.array(uniq))
        return out

    def _towards(self, p: FloatArray, cell: int, reach_m: float) -> FloatArray:
        g: FloatArray = self.geometry.drone_xy_m[cell]
        d = float(np.hypot(*(g - p)))
        out: FloatArray = g.copy() if d <= reach_m else p + (g - p) * (reach_m / d)
        return out

    # --- the API -----------------------------------------------------------------------------------------
    def assign(
        self,
        t_s: float,
        target_positions_m: ArrayLike,
        tracker_positions_m: ArrayLike,
        target_weights: ArrayLike | None = None,
        tracker_speeds_mps: ArrayLike | None = None,
    ) -> Assignment:
        """Task every tracker for the period starting at ``t_s`` (seconds, recorded only)."""
        if not math.isfinite(t_s):
            raise ParameterError("t_s", f"must be finite, got {t_s!r}")
        trackers, speeds = self._trackers(tracker_positions_m, tracker_speeds_mps)
        w, wts, ignored, target_cells = self._targets(target_positions_m, target_weights)
        goals, gsol = self.goal(w, trackers)
        goal_watch = _watch(self.geometry, goals, target_cells)
        base = dict(t_s=float(t_s), goal_cells=goals, ignored_targets=ignored)
        base["goal_targets_watched"] = int(goal_watch.any(axis=0).sum())
        if self.config.tracker_speed_mps is None and tracker_speeds_mps is None:
            xy = self.geometry.drone_xy_m[list(goals)]
            return self._result(base, xy, self.geometry, goals, target_cells, wts, gsol, gsol, "goal", False)
        reach = speeds * self.config.period_s
        per = self.sites(trackers, reach, goals)
        owner = np.concatenate([np.full(len(s), d) for d, s in enumerate(per)])
        geo = Geometry(self.grid, self.config.r_cov_m, self.config.r_com_m, np.concatenate(per))
        n = trackers.shape[0]
        hop_eps = 1e-3 / (n * (n - 1) * max(1, min(self.config.hops, n - 1)) + 1)
        problem = CoverageProblem(geo, n, self.config.hops, w, hop_eps)
        goal_xy = self.geometry.drone_xy_m[list(goals)]
        to_goal_m = np.linalg.norm(geo.drone_xy_m[None, :, :] - goal_xy[:, None, :], axis=2)
        cost = np.clip(to_goal_m / self._diag_m, 0.0, 1.0)
        allowed = owner[None, :] == np.arange(n)[:, None]
        layer = TrackerLayer(allowed, cost, 0.5 / n)
        sol = solve_coverage(problem, "compact", self.config.solver, trackers=layer)
        if sol.has_solution:
            idx = sol.tracker_cells
            return self._result(base, geo.drone_xy_m[list(idx)], geo, idx, target_cells, wts, gsol, sol,
                                sol.status, False)  # fmt: skip
        xy = np.array([self._towards(p, goals[d], reach[d]) for d, p in enumerate(trackers)])
        rgeo = Geometry(self.grid, self.config.r_cov_m, self.config.r_com_m, xy)
        return self._result(base, xy, rgeo, tuple(range(n)), target_cells, wts, gsol, sol, sol.status, True)

    def _result(
        self,
        base: dict[str, Any],
        xy: FloatArray,
        geo: Geometry,
        site_idx: tuple[int, ...],
        target_cells: IntArray,
        wts: FloatArray,
        goal_sol: Any,
        sol: Any,
        status: str,
        relaxed: bool,
    ) -> Assignment:
        watch = _watch(geo, site_idx, target_cells)
        seen = watch.any(axis=0)
        hops = self.config.hops
        score = CoverageProblem(geo, len(site_idx), hops).evaluate(site_idx)
        same = sol is goal_sol
        return Assignment(
            cells=tuple(int(c) for c in self.grid.nearest_drone_cell(xy)),
            waypoints_m=tuple((float(x), float(y)) for x, y in xy),
            watched=tuple(tuple(int(i) for i in np.flatnonzero(row)) for row in watch),
            targets_watched=int(seen.sum()),
            weighted_watched=float(wts[seen].sum()),
            total_hops=score.total_hops if score.feasible else 0,
            max_hops=score.max_hops,
            connected=score.feasible,
            solve_s=goal_sol.solve_s + (0.0 if same else sol.solve_s),
            build_s=goal_sol.build_s + (0.0 if same else sol.build_s),
            optimal=bool(goal_sol.optimal and (same or sol.optimal)),
            status=status,
            reach_relaxed=relaxed,
            **base,
        )


def _watch(geo: Geometry, sites: tuple[int, ...], target_cells: IntArray) -> NDArray[np.bool_]:
    """(N, T): tracker d at site ``sites[d]`` watches target j (its cell centre within R_cov)."""
    valid = target_cells >= 0
    rows = geo.cover[np.asarray(sites, dtype=np.int64)][:, np.where(valid, target_cells, 0)]
    return np.asarray(rows & valid[None, :])
