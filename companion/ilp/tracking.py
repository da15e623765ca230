"""Target tracking (thesis 3.2, model (3.12)) as a tasking API the live service calls every update period.

Frame: the map is [0, width_m] x [0, length_m] in local ENU metres, x east, y north, origin at the
south-west corner (see :mod:`companion.ilp.grid`); every position in and out is in that frame. Waypoints
are the centres of the assigned placement cells.

Each :meth:`TargetTasker.assign` call solves the compact formulation with weights w_m = number of (or
priority of) targets whose position falls in coverage cell m, and labelled trackers:

* **Reach rule (trackers cannot teleport).** Tracker d may only be tasked with a placement cell within
  ``max_cell_step`` cells (Chebyshev distance on the placement grid) of the cell it is in now; default 1:
  its own cell or one of the 8 around it. At 50-70 km/h a tracker needs 1-1.4 h to cross a 70 km cell, so
  no other cell centre is reachable within one 10-minute period; the rule bounds every waypoint to about
  one cell of flight, the tasker re-plans every period from where the tracker actually is, and the
  network drifts one cell at a time. ``max_cell_step=None`` lifts the rule (the thesis's instantaneous
  placement, used as the comparison baseline).
* If no placement within reach keeps the trackers connected within the hop limit (e.g. scattered at
  start-up), the tasker re-solves without the reach rule and sets ``reach_relaxed=True``: trackers then fly
  to a feasible formation over several periods. If even that is infeasible, SolverError.
* Ties are broken by the thesis's epsilon * total-hops term, then (reach rule on) by a travel term: the sum
  over trackers of (distance to the assigned centre / map diagonal) times epsilon / (N + 1), so that it
  never outweighs one hop. Without the reach rule the unlabelled model places the cells and trackers are
  matched to them by least total distance (Hungarian), which minimises travel for that cell set.

Odd input: targets with a non-finite coordinate are ignored (listed in ``Assignment.ignored_targets``);
targets off the map are binned into the nearest edge cell; an empty target list is valid (trackers hold a
compact formation). Tracker positions must all be finite (ParameterError naming the row otherwise): the
service must not task a tracker it cannot locate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray

from companion.errors import ParameterError, SolverError
from companion.ilp.compact import TrackerLayer
from companion.ilp.coverage import CoverageSolution, solve_coverage
from companion.ilp.grid import DroneFit, Geometry, GridSpec
from companion.ilp.problem import CoverageProblem
from companion.ilp.solve import SolverOptions

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class TaskerConfig:
    """Defaults are the thesis's section 3.3.2 instance (Table 3.4), SI units."""

    width_m: float = 500e3
    length_m: float = 500e3
    drone_grid_m: float = 70e3
    cover_grid_m: float = 10e3
    drone_fit: DroneFit = "centred"
    n_trackers: int = 4
    r_cov_m: float = 100e3
    r_com_m: float = 150e3
    hops: int = 3
    max_cell_step: int | None = 1
    epsilon: float | None = None
    solver: SolverOptions = field(default_factory=SolverOptions)

    def __post_init__(self) -> None:
        if self.max_cell_step is not None and (
            isinstance(self.max_cell_step, bool)
            or int(self.max_cell_step) != self.max_cell_step
            or self.max_cell_step < 0
        ):
            raise ParameterError(
                "max_cell_step", f"must be None or an integer >= 0, got {self.max_cell_step!r}"
            )


@dataclass(frozen=True, slots=True)
class Assignment:
    """The tasking of one update. Per-tracker tuples are in tracker order."""

    t_s: float
    cells: tuple[int, ...]  #: placement cell of each tracker
    waypoints_m: tuple[tuple[float, float], ...]  #: centre of that cell, map frame metres
    watched: tuple[tuple[int, ...], ...]  #: indices of the targets each tracker watches (grid terms)
    targets_watched: int  #: distinct targets watched (grid terms: target cell centre <= R_cov)
    weighted_watched: float  #: sum of the weights of the watched targets
    ignored_targets: tuple[int, ...]  #: targets skipped because a coordinate was not finite
    total_hops: int
    max_hops: int
    solve_s: float  #: solver wall time (both solves if the reach rule was relaxed)
    build_s: float
    optimal: bool  #: proven optimal (zero gap)
    status: str
    reach_relaxed: bool  #: the reach rule had to be lifted to find a connected placement


class TargetTasker:
    """Assigns trackers to placement cells so that the most targets are watched (see module docstring)."""

    def __init__(self, config: TaskerConfig | None = None) -> None:
        self.config = cfg = config or TaskerConfig()
        grid = GridSpec(cfg.width_m, cfg.length_m, cfg.drone_grid_m, cfg.cover_grid_m, cfg.drone_fit)
        self.geometry = Geometry(grid, cfg.r_cov_m, cfg.r_com_m)
        # Validates n_trackers / hops / epsilon once, with weights of zero.
        self._base = CoverageProblem(self.geometry, cfg.n_trackers, cfg.hops, None, cfg.epsilon)
        self.grid = grid
        nx, _ = grid.drone_shape
        idx = np.arange(grid.n_drone_cells)
        self._col, self._row = idx % nx, idx // nx

    # --- helpers -----------------------------------------------------------------------------------------
    def _targets(
        self, target_positions_m: ArrayLike, target_weights: ArrayLike | None
    ) -> tuple[FloatArray, FloatArray, tuple[int, ...], NDArray[np.int64]]:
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

    def _trackers(self, tracker_positions_m: ArrayLike) -> FloatArray:
        pos = np.asarray(tracker_positions_m, dtype=float)
        n = self.config.n_trackers
        if pos.shape != (n, 2):
            raise ParameterError("tracker_positions_m", f"expected shape ({n}, 2), got {pos.shape}")
        bad = ~np.all(np.isfinite(pos), axis=1)
        if bad.any():
            raise ParameterError("tracker_positions_m", f"row {int(np.flatnonzero(bad)[0])} is not finite")
        return pos

    def layer(self, tracker_positions_m: FloatArray) -> TrackerLayer:
        """Allowed cells and travel costs of each tracker (the reach rule)."""
        here = self.grid.nearest_drone_cell(tracker_positions_m)
        n_cells = self.grid.n_drone_cells
        step = self.config.max_cell_step
        if step is None:
            allowed = np.ones((len(here), n_cells), dtype=bool)
        else:
            dc = np.abs(self._col[None, :] - self._col[here][:, None])
            dr = np.abs(self._row[None, :] - self._row[here][:, None])
            allowed = np.maximum(dc, dr) <= step
        d = np.linalg.norm(self.geometry.drone_xy_m[None, :, :] - tracker_positions_m[:, None, :], axis=2)
        cost = d / math.hypot(self.grid.width_m, self.grid.length_m)
        weight = self._base.eps / (self.config.n_trackers + 1)
        return TrackerLayer(allowed, np.clip(cost, 0.0, 1.0), weight)

    def _free(
        self, problem: CoverageProblem, trackers: FloatArray
    ) -> tuple[CoverageSolution, tuple[int, ...]]:
        """Placement without the reach rule (unlabelled model), then trackers matched to the chosen cells by
        least total distance (Hungarian algorithm)."""
        from scipy.optimize import linear_sum_assignment

        sol = solve_coverage(problem, "compact", self.config.solver)
        if not sol.has_solution:
            return sol, ()
        xy = self.geometry.drone_xy_m[list(sol.cells)]
        d = np.linalg.norm(trackers[:, None, :] - xy[None, :, :], axis=2)
        rows, cols = linear_sum_assignment(d)
        out = [0] * len(rows)
        for r, c in zip(rows, cols, strict=True):
            out[int(r)] = sol.cells[int(c)]
        return sol, tuple(out)

    # --- the API -----------------------------------------------------------------------------------------
    def assign(
        self,
        t_s: float,
        target_positions_m: ArrayLike,
        tracker_positions_m: ArrayLike,
        target_weights: ArrayLike | None = None,
    ) -> Assignment:
        """Task every tracker for the period starting at ``t_s`` (seconds, recorded only)."""
        if not math.isfinite(t_s):
            raise ParameterError("t_s", f"must be finite, got {t_s!r}")
        trackers = self._trackers(tracker_positions_m)
        w, wts, ignored, target_cells = self._targets(target_positions_m, target_weights)
        problem = CoverageProblem(self.geometry, self.config.n_trackers, self.config.hops, w, self._base.eps)
        relaxed = False
        if self.config.max_cell_step is None:
            sol, cells = self._free(problem, trackers)
        else:
            sol = solve_coverage(problem, "compact", self.config.solver, trackers=self.layer(trackers))
            cells = sol.tracker_cells
            if not sol.has_solution:
                relaxed = True
                first = sol
                sol, cells = self._free(problem, trackers)
                sol = replace(sol, solve_s=sol.solve_s + first.solve_s, build_s=sol.build_s + first.build_s)
        if not sol.has_solution:
            raise SolverError(
                f"no placement of {self.config.n_trackers} trackers keeps them within "
                f"{self.config.hops} hops "
                f"({sol.status})"
            )
        solve_s, build_s = sol.solve_s, sol.build_s
        sol = replace(sol, tracker_cells=cells)
        return self._result(t_s, sol, target_cells, wts, ignored, solve_s, build_s, relaxed)

    def _result(
        self,
        t_s: float,
        sol: CoverageSolution,
        target_cells: NDArray[np.int64],
        wts: FloatArray,
        ignored: tuple[int, ...],
        solve_s: float,
        build_s: float,
        relaxed: bool,
    ) -> Assignment:
        cover = self.geometry.cover
        watched: list[tuple[int, ...]] = []
        seen = np.zeros(target_cells.size, dtype=bool)
        valid = target_cells >= 0
        for c in sol.tracker_cells:
            mask = valid & cover[c, np.where(valid, target_cells, 0)]
            seen |= mask
            watched.append(tuple(int(i) for i in np.flatnonzero(mask)))
        xy = self.geometry.drone_xy_m
        return Assignment(
            t_s=float(t_s),
            cells=sol.tracker_cells,
            waypoints_m=tuple((float(xy[c, 0]), float(xy[c, 1])) for c in sol.tracker_cells),
            watched=tuple(watched),
            targets_watched=int(seen.sum()),
            weighted_watched=float(wts[seen].sum()),
            ignored_targets=ignored,
            total_hops=sol.total_hops,
            max_hops=sol.max_hops,
            solve_s=solve_s,
            build_s=build_s,
            optimal=sol.optimal,
            status=sol.status,
            reach_relaxed=relaxed,
        )
