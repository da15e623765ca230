"""A thin tasker over ``companion.ilp`` until its own ``TargetTasker`` lands (the service's seam, not an ILP).

:class:`CoverageTasker` has the tasking API the service expects (``assign(t_s, target_positions_m (T, 2),
tracker_positions_m (N, 2))`` -> an object with ``waypoints_m`` (N, 2)): each update it builds the thesis's
target-coverage instance (3.12) with :meth:`companion.ilp.problem.CoverageProblem.build` - the profile's
map, grids, ranges and hop limit, coverage weights = targets per coverage cell - and solves the compact
formulation with a :class:`~companion.ilp.compact.TrackerLayer` that labels the N placements with the N
trackers (cost = distance to the cell / map diagonal, total weight below one target, so coverage always
wins and, among equal coverages, the trackers move least). Waypoints are the chosen cells' centres.
Map coordinates are the profile's local ENU metres (the map's (0, 0) corner at the profile origin).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from companion.ilp.compact import TrackerLayer
from companion.ilp.coverage import solve_coverage
from companion.ilp.grid import DroneFit
from companion.ilp.problem import CoverageProblem
from companion.ilp.solve import SolverOptions


@dataclass(frozen=True)
class Assignment:
    """``waypoints_m`` (N, 2) per tracker in the given order; ``covered_targets`` within R_cov of one."""

    waypoints_m: np.ndarray
    covered_targets: int
    status: str
    solve_s: float


class CoverageTasker:
    """Target-coverage tasking from a profile's ``ilp`` section (module docstring)."""

    def __init__(self, ilp: Any) -> None:
        self.ilp = ilp
        w, length = ilp.width_km * 1000.0, ilp.length_km * 1000.0
        g = ilp.drone_grid_km * 1000.0
        exact = all(abs(side / g - round(side / g)) < 1e-9 for side in (w, length))  # the grid tiles the map
        self.fit: DroneFit = "exact" if exact else "centred"

    @classmethod
    def from_profile(cls, profile: Any) -> CoverageTasker:
        return cls(profile.ilp)

    def assign(
        self, t_s: float, target_positions_m: np.ndarray, tracker_positions_m: np.ndarray
    ) -> Assignment:
        ilp = self.ilp
        trk = np.asarray(tracker_positions_m, dtype=float).reshape(-1, 2)
        tgt = np.asarray(target_positions_m, dtype=float).reshape(-1, 2)
        n = trk.shape[0]
        base = CoverageProblem.build(
            width_m=ilp.width_km * 1000.0, length_m=ilp.length_km * 1000.0,
            drone_grid_m=ilp.drone_grid_km * 1000.0, cover_grid_m=ilp.cover_grid_km * 1000.0, n_drones=n,
            r_cov_m=ilp.r_cov_km * 1000.0, r_com_m=ilp.r_com_km * 1000.0, hops=ilp.hops, drone_fit=self.fit,
        )  # fmt: skip
        grid = base.grid
        weights = np.bincount(grid.nearest_cover_cell(tgt), minlength=grid.n_cover_cells).astype(float)
        problem = CoverageProblem(base.geometry, n, ilp.hops, weights)
        cells = grid.drone_centres_m()
        dist = np.hypot(trk[:, None, 0] - cells[None, :, 0], trk[:, None, 1] - cells[None, :, 1])
        diag = math.hypot(ilp.width_km * 1000.0, ilp.length_km * 1000.0)
        layer = TrackerLayer(np.ones_like(dist, dtype=bool), np.clip(dist / diag, 0.0, 1.0), 0.9 / max(n, 1))
        opts = SolverOptions(name=ilp.solver, time_limit_s=ilp.time_limit_s)
        sol = solve_coverage(problem, "compact", opts, trackers=layer)
        if not sol.has_solution:
            return Assignment(trk.copy(), 0, sol.status, sol.solve_s)
        wp = cells[np.asarray(sol.tracker_cells, dtype=int)]
        r = ilp.r_cov_km * 1000.0
        near = np.hypot(tgt[:, None, 0] - wp[None, :, 0], tgt[:, None, 1] - wp[None, :, 1]) <= r
        return Assignment(wp, int(near.any(axis=1).sum()), sol.status, sol.build_s + sol.solve_s)
