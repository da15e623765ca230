"""The thesis's planners (section 4.2) and its centre-of-mass baseline.

Each plans by exhaustive search over every control sequence of ``max(1, F)`` steps
(:mod:`companion.core.planner.tree`), maximising (4.28) = sum over the levels of the stage probability
rho + the Mayer term at the horizon's end:

=================  ====================================  ================================================
planner            stage rho                             Mayer
=================  ====================================  ================================================
``single_hop``     prod of relay links (4.32)            ``-eps max_i d_i`` (4.33)       -> (4.34)
``nearest_point``  network connectivity (4.38)           ``-eps max(d_k, d_l)`` (4.39)   -> (4.40)
``mid_point``      network connectivity (4.38)           ``-eps max(d_k, d_mean)`` (4.43) -> (4.44)
``hybrid``         single-hop planner when a single-hop network is achievable, else ``mid_point``
``center_of_mass`` none: one step toward the predicted centroid of the trackers
=================  ====================================  ================================================

Hybrid's test ("if we can create a single-hop communication"): the trackers' *predicted* positions at the
horizon's end ``t + D * step`` have a common point within R of all of them, i.e. their smallest enclosing
circle has radius <= R (the ideal single-hop test of section 5.3.1 applied to the estimates).
"""

from __future__ import annotations

import numpy as np

from companion.core.planner.base import Decision, PlannerConfig, RelayState, TrackerView
from companion.core.planner.margin import single_hop_possible
from companion.core.planner.objectives import (
    first_step_probability,
    max_distance_mayer,
    mid_point_mayer,
    multi_hop_stage,
    nearest_point_mayer,
    point_mayer,
    single_hop_stage,
)
from companion.core.planner.tree import (
    Mayer,
    PlanningTree,
    SearchResult,
    Stage,
    TreeContext,
    decision,
    search,
)


def loiter_decision(tree: PlanningTree, relay: RelayState) -> Decision:
    """No tracker known: circle at the slowest speed, turning as hard as allowed (stays in place)."""
    speeds, turns = tree.speeds_mps, tree.yaw_changes_rad
    idx = int(np.lexsort((-turns, speeds))[0])  # slowest, then the largest left turn
    ctx = tree.context(relay, TrackerView(0.0, (), np.empty((0, 2)), np.empty((0, 2)), np.empty(0)))
    # the same control at every level: the node index at level k is idx * (b^(k-1) + ... + b + 1)
    path = tuple(sum(idx * tree.branching**j for j in range(k)) for k in range(1, tree.depth + 1))
    return decision(ctx, SearchResult(path[-1], 0.0, path), 0.0)


class TreePlanner:
    """A planner defined by a stage function and a Mayer function over the control tree.

    :meth:`objective` returns ``(stage, mayer, stage_is_rho)``; ``stage_is_rho`` says the stage is the
    mode's connection probability, so the reported first-step probability is read off the search.
    """

    name = "tree"

    def __init__(self, config: PlannerConfig) -> None:
        self.config = config
        self.tree = PlanningTree(config.control_set, config.depth)

    def objective(self, ctx: TreeContext) -> tuple[Stage | None, Mayer, bool]:
        raise NotImplementedError

    def plan(self, view: TrackerView, relay: RelayState) -> Decision:
        if view.n == 0:
            return loiter_decision(self.tree, relay)
        ctx = self.tree.context(relay, view)
        stage, mayer, stage_is_rho = self.objective(ctx)
        result = search(ctx, stage, mayer)
        cfg = self.config
        if stage_is_rho:
            rho = result.first_stage
        else:
            rho = first_step_probability(ctx, cfg.mode, cfg.range_m, result.path[0])
        return decision(ctx, result, rho)


class SingleHopPlanner(TreePlanner):
    """(4.34): maximise the single-hop connection probability, then stay close to the farthest tracker."""

    name = "single_hop"

    def objective(self, ctx: TreeContext) -> tuple[Stage | None, Mayer, bool]:
        cfg = self.config
        return single_hop_stage(cfg.range_m), max_distance_mayer(cfg.eps_per_m), cfg.mode == "single"


class NearestPointPlanner(TreePlanner):
    """(4.40): network connectivity, then the nearer of S1's tracker and S2's nearest tracker."""

    name = "nearest_point"

    def objective(self, ctx: TreeContext) -> tuple[Stage | None, Mayer, bool]:
        cfg = self.config
        return multi_hop_stage(cfg.range_m), nearest_point_mayer(cfg.eps_per_m), cfg.mode == "multi"


class MidPointPlanner(TreePlanner):
    """(4.44): network connectivity, then between S1's tracker and the mean of S2."""

    name = "mid_point"

    def objective(self, ctx: TreeContext) -> tuple[Stage | None, Mayer, bool]:
        cfg = self.config
        return multi_hop_stage(cfg.range_m), mid_point_mayer(cfg.eps_per_m), cfg.mode == "multi"


single_hop_achievable = single_hop_possible


class HybridPlanner(TreePlanner):
    """Single-hop objective (4.34) while a single-hop network is achievable, else mid point (4.44)."""

    name = "hybrid"

    def objective(self, ctx: TreeContext) -> tuple[Stage | None, Mayer, bool]:
        cfg = self.config
        if single_hop_achievable(ctx.trackers(ctx.depth), cfg.range_m):
            return single_hop_stage(cfg.range_m), max_distance_mayer(cfg.eps_per_m), cfg.mode == "single"
        return multi_hop_stage(cfg.range_m), mid_point_mayer(cfg.eps_per_m), cfg.mode == "multi"


class CenterOfMassPlanner(TreePlanner):
    """Baseline: the control whose end point is nearest the trackers' predicted centroid.

    The search runs over the tree's levels with no stage term, so with F > 1 it picks the sequence ending
    nearest the centroid predicted at the horizon's end; the bench runs it greedily (one step).
    """

    name = "center_of_mass"

    def objective(self, ctx: TreeContext) -> tuple[Stage | None, Mayer, bool]:
        centroid = ctx.trackers(ctx.depth).mean(axis=0)
        return None, point_mayer(centroid, 1.0), False


__all__ = [
    "CenterOfMassPlanner",
    "HybridPlanner",
    "MidPointPlanner",
    "NearestPointPlanner",
    "SingleHopPlanner",
    "TreePlanner",
    "loiter_decision",
    "single_hop_achievable",
]
