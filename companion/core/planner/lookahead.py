"""``lookahead``: a two-level planner that looks minutes ahead on the estimator's predictions.

Strategic level (:mod:`companion.core.planner.strategic`), re-solved whenever an estimate changes (the
view's ``version``) or every ``recompute_s``: a backward dynamic programme over a coarse space-time grid
(30 s x 600 m, 10 minutes ahead by default) whose value ``V(t, x)`` is the discounted expected connected
time from being at x at time t, when the trackers fly on at their estimated velocities with an
uncertainty growing with lead time. It pre-positions the relay where the network will need it minutes
later (for instance between two groups of trackers that are drifting apart, before their own link
breaks) instead of reacting once it is broken.

Tactical level, every step: the F-step control tree (every sequence, as the thesis planners), maximising

    sum_k rho_k  +  (dt_coarse / step) * V(t + D step, leaf)  -  eps * R*(leaf)

with rho_k the mode's connection probability (4.32) / (4.38) at step k, V interpolated at the leaf, and
``R*`` the range the network needs with the relay at the leaf (:mod:`companion.core.planner.margin`; a
tie-break toward the most robust point). The factor ``dt_coarse / step`` expresses V (counted in coarse
steps) in planning steps, the unit of the rho sum.
"""

from __future__ import annotations

import numpy as np

from companion.core.planner.base import Decision, PlannerConfig, RelayState, TrackerView
from companion.core.planner.margin import needed_range_from_distances, tracker_mst_edges
from companion.core.planner.objectives import first_step_probability, mode_stage
from companion.core.planner.strategic import ValueGrid, solve
from companion.core.planner.thesis import loiter_decision
from companion.core.planner.tree import Mayer, PlanningTree, TreeContext, decision, search


class LookaheadPlanner:
    """Strategic value function + tactical control tree (see the module docstring)."""

    name = "lookahead"

    def __init__(self, config: PlannerConfig) -> None:
        self.config = config
        self.tree = PlanningTree(config.control_set, config.depth)
        self.grid: ValueGrid | None = None
        self._version: int | None = None
        self._ids: tuple[object, ...] = ()
        self.solves = 0

    def _needs_solve(self, view: TrackerView) -> bool:
        if self.grid is None or view.version != self._version or view.ids != self._ids:
            return True
        return view.t_s - self.grid.t0_s >= self.config.lookahead.recompute_s - 1e-9

    def _mayer(self, ctx: TreeContext, grid: ValueGrid) -> Mayer:
        cfg = self.config
        weight = grid.step_s / cfg.step_s

        def mayer(c: TreeContext) -> np.ndarray:
            depth = c.depth
            lx, ly = c.nodes_xy(depth)
            t_leaf = c.view.t_s + depth * c.step_s
            p = c.trackers(depth)
            edges = tracker_mst_edges(p) if cfg.mode == "multi" else []
            needed = needed_range_from_distances(c.distances(depth, p), edges, cfg.mode)
            out: np.ndarray = weight * grid.lookup(t_leaf, lx, ly) - cfg.eps_per_m * needed
            return out

        return mayer

    def plan(self, view: TrackerView, relay: RelayState) -> Decision:
        if view.n == 0:
            return loiter_decision(self.tree, relay)
        cfg = self.config
        if self._needs_solve(view):
            self.grid = solve(view, relay.xy, cfg.range_m, cfg.mode, cfg.control_set.max_speed_mps,
                              cfg.lookahead)
            self._version = view.version
            self._ids = tuple(view.ids)
            self.solves += 1
        assert self.grid is not None
        ctx = self.tree.context(relay, view)
        result = search(ctx, mode_stage(cfg.mode, cfg.range_m), self._mayer(ctx, self.grid))
        rho = first_step_probability(ctx, cfg.mode, cfg.range_m, result.path[0])
        return decision(ctx, result, rho)
