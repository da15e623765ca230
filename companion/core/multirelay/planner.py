"""Planning k relays: the joint planner and two honest baselines, ``plan(view, relays) -> k decisions``.

Every planner here takes the trackers' :class:`~companion.core.planner.TrackerView` and the k relays'
:class:`~companion.core.planner.RelayState` (in a fixed order, one per relay vehicle) and returns one
:class:`~companion.core.planner.Decision` per relay, in the same order. Keep one planner object per
mission: they carry state between cycles (targets, clusters, the single-relay planners' value functions).

``joint`` (:class:`JointPlanner`), decomposed so a cycle stays within a few tree searches:

* Strategic level (the long-horizon programme over the joint problem, :mod:`.strategic`, then in
  multi-hop each relay's own programme with the others on their targets, :mod:`.programme`, and with
  two relays their joint programme past the window, :mod:`.pairfar`, in choosing among them): target
  trajectories for the k relays over ``lookahead_s``, refreshed like the single-relay lookahead (estimate
  ``version`` changed, at most every ``min_resolve_s``, at least every ``recompute_s``) and computed over
  the next cycles (``steps_per_cycle`` stages per cycle, 1 when 0; the previous targets serve meanwhile).
* Tactical level, every cycle, relay after relay (Gauss-Seidel): relay r's F-step control tree
  maximises the sum over its levels of the JOINT connection probability of trackers + all k relays
  (:mod:`~companion.core.multirelay.probability`; the relays already planned this cycle on their new
  paths, the others on last cycle's), plus ``eps`` times minus the distance from the leaf to its target:
  the point of its target trajectory it can reach soonest at full speed (an intercept, so it leads a
  moving target). Probabilities dominate; the target breaks the ties (mostly: every link certain).

Baselines: ``independent`` - k single-relay ``lookahead`` planners, relay r serving the r-th cluster of a
k-means clustering of the trackers and ignoring the other relays; ``kmeans`` - relay r flies to the
(predicted) centre of its cluster (the centre-of-mass baseline per cluster). Clusters are re-made every
``recompute_s`` from the previous centres and assigned to the relays by least total distance.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Generator, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from companion.core.multirelay import MAX_RELAYS, TARGET_MARGIN, check_target_margin
from companion.core.multirelay.network import FloatArray
from companion.core.multirelay.placement import kmeans_centres
from companion.core.multirelay.probability import (
    CycleShare,
    FallbackCounter,
    JointContext,
    augmented_view,
    joint_multi_stage,
    joint_single_stage,
)
from companion.core.multirelay.programme import refine_targets
from companion.core.multirelay.strategic import Targets, best_assignment, solve_targets
from companion.core.planner.base import Decision, PlannerConfig, RelayState, TrackerView
from companion.core.planner.lookahead import LookaheadPlanner
from companion.core.planner.strategic import run_stages
from companion.core.planner.thesis import CenterOfMassPlanner, loiter_decision
from companion.core.planner.tree import PlanningTree, TreeContext, decision, search
from companion.errors import ParameterError


@dataclass(frozen=True)
class MultiPlannerConfig:
    """A k-relay planner's settings: the single-relay :class:`PlannerConfig` (range, mode, horizon,
    control set, lookahead settings) shared by every relay, the number of relays, and the joint
    planner's ``target_margin``: the fraction of R its targets keep in hand beyond the lookahead's
    uncertainty (0.25, chosen among 0, 0.1, 0.25 and 0.5 on one development scenario; the published
    runs use other seeds); ``programme``: multi-hop, refine its targets by each relay's own programme
    (:mod:`.programme`; on by default, chosen on development seeds 0-9); ``pair_far``: two relays, count
    the pair's joint programme past the window in choosing among the refined and placement targets
    (:mod:`.pairfar`; on by default, judged over six noise draws of the development seeds and confirmed on
    the held-out seeds 20-39)."""

    planner: PlannerConfig
    relays: int
    target_margin: float = TARGET_MARGIN
    programme: bool = True
    pair_far: bool = True

    def __post_init__(self) -> None:
        if not (isinstance(self.relays, int) and 1 <= self.relays <= MAX_RELAYS):
            raise ParameterError("relays", f"need 1..{MAX_RELAYS} relays, got {self.relays!r}")
        check_target_margin(self.target_margin)


class MultiPlanner(Protocol):
    """A k-relay planner: ``plan(view, relays) -> one Decision per relay``, in the relays' order."""

    name: str
    config: MultiPlannerConfig

    def plan(self, view: TrackerView, relays: Sequence[RelayState]) -> tuple[Decision, ...]: ...


def _check(config: MultiPlannerConfig, relays: Sequence[RelayState]) -> None:
    if len(relays) != config.relays:
        raise ParameterError("relays", f"the planner is set up for {config.relays} relays, got {len(relays)}")


class JointPlanner:
    """Strategic joint placement + Gauss-Seidel tactical trees (module docstring)."""

    name = "joint"

    def __init__(self, config: MultiPlannerConfig) -> None:
        self.config = config
        pc = config.planner
        self.tree = PlanningTree(pc.control_set, tactical_depth(pc.depth, config.relays))
        self.targets: Targets | None = None
        self.fallbacks = FallbackCounter()
        self.solves = 0
        self._job: Generator[None, None, Targets] | None = None
        self._checked_s = -math.inf
        self._version: int | None = None
        self._ids: tuple[object, ...] = ()
        self._paths: list[FloatArray] | None = None

    # --- strategic ------------------------------------------------------------------------------------
    def _due(self, view: TrackerView) -> bool:
        s = self.config.planner.lookahead
        age = view.t_s - self._checked_s
        if view.ids != self._ids:
            return True
        if view.version != self._version:
            return age >= s.min_resolve_s - 1e-9
        return age >= s.recompute_s - 1e-9

    def _solve(self, view: TrackerView, xy: FloatArray) -> Generator[None, None, Targets]:
        cfg = self.config
        t = yield from solve_targets(view, xy, cfg.planner, cfg.target_margin, self.targets)
        if cfg.programme and cfg.planner.mode == "multi":
            t = yield from refine_targets(view, xy, cfg.planner, t, pair=cfg.pair_far)
        return t

    def _advance(self) -> None:
        job = self._job
        if job is None:
            return
        done = run_stages(job, self.config.planner.lookahead.steps_per_cycle or 1)
        if done is not None:
            (self.targets,) = done
            self._job = None

    # --- tactical -------------------------------------------------------------------------------------
    def _guess_paths(self, relays: Sequence[RelayState]) -> list[FloatArray]:
        """Each relay's positions at levels 1..D: last cycle's plan shifted one step, else straight on."""
        d = self.tree.depth
        step = self.config.planner.step_s
        out = []
        for r, rel in enumerate(relays):
            prev = None if self._paths is None else self._paths[r]
            if (
                prev is not None
                and prev.shape[0] >= 2
                and math.hypot(*(prev[0] - rel.xy)) < 1e-6 + 60.0 * step
            ):
                tail = prev[1:]
                extra = tail[-1] + (tail[-1] - (tail[-2] if tail.shape[0] > 1 else prev[0]))
                out.append(np.vstack([tail, extra[None]])[:d])
            else:
                lead = step * np.arange(1, d + 1)[:, None]
                out.append(
                    rel.xy + lead * rel.speed_mps * np.array([math.cos(rel.yaw_rad), math.sin(rel.yaw_rad)])
                )
        return out

    def plan(self, view: TrackerView, relays: Sequence[RelayState]) -> tuple[Decision, ...]:
        cfg = self.config
        _check(cfg, relays)
        if view.n == 0:
            return tuple(loiter_decision(self.tree, r) for r in relays)
        pc = cfg.planner
        xy = np.array([r.xy for r in relays])
        if self._job is None and self._due(view):  # a solve under way finishes first
            self._job = self._solve(view, xy)
            self.solves += 1
            self._checked_s, self._version, self._ids = view.t_s, view.version, tuple(view.ids)
        self._advance()
        if self.targets is None:  # first cycle: finish the first solve now
            while self._job is not None:
                self._advance()
        assert self.targets is not None
        paths = self._guess_paths(relays)
        stage = (
            joint_single_stage(pc.range_m)
            if pc.mode == "single"
            else joint_multi_stage(pc.range_m, self.fallbacks)
        )
        v_max = pc.control_set.max_speed_mps
        share = CycleShare(view, self.tree.depth, pc.step_s)
        out: list[Decision] = []
        for r, rel in enumerate(relays):
            others_idx = [j for j in range(cfg.relays) if j != r]
            others = (
                np.stack([paths[j] for j in others_idx], axis=1)
                if others_idx
                else np.empty((self.tree.depth, 0, 2))
            )
            aug = augmented_view(view, xy[others_idx])
            ctx = JointContext(self.tree, rel, aug, view.n, others, share)
            goal = self.targets.intercept(r, rel.xy, view.t_s, v_max)
            result = search(ctx, stage, _pull(goal, pc.eps_per_m))
            dec = decision(ctx, result, result.first_stage)
            paths[r] = dec.positions_m
            out.append(dec)
        self._paths = paths
        return tuple(out)


def tactical_depth(depth: int, relays: int) -> int:
    """The joint planner's tree depth: the configured one, but at most 3 for 3 relays (3 trees of 9^3
    leaves a cycle cost less than one of 9^4; the strategic targets carry the long horizon)."""
    return min(depth, 3) if relays >= 3 else depth


def _pull(goal: FloatArray, eps_per_m: float) -> Callable[[TreeContext], FloatArray]:
    gx, gy = float(goal[0]), float(goal[1])

    def mayer(ctx: TreeContext) -> FloatArray:
        x, y = ctx.nodes_xy(ctx.depth)
        out: FloatArray = -eps_per_m * np.hypot(x - gx, y - gy)
        return out

    return mayer


class _Clustered:
    """k single-relay planners, relay r on the trackers of its k-means cluster (module docstring)."""

    name = "clustered"

    def __init__(self, config: MultiPlannerConfig, factory: Callable[[PlannerConfig], object]) -> None:
        self.config = config
        self.planners = [factory(config.planner) for _ in range(config.relays)]
        self.tree = PlanningTree(config.planner.control_set, config.planner.depth)
        self.centres: FloatArray | None = None
        self._made_s = -math.inf
        self.labels: np.ndarray | None = None

    def _cluster(self, view: TrackerView, xy: FloatArray) -> np.ndarray:
        k = self.config.relays
        stale = self.labels is None or self.labels.size != view.n
        if stale or view.t_s - self._made_s >= self.config.planner.lookahead.recompute_s - 1e-9:
            c = kmeans_centres(view.pos_m, k) if self.centres is None else _lloyd(view.pos_m, self.centres)
            c = c[list(best_assignment(c, xy))] if self.centres is None else c
            self.centres = c
            d = np.hypot(view.pos_m[:, None, 0] - c[None, :, 0], view.pos_m[:, None, 1] - c[None, :, 1])
            self.labels = np.argmin(d, axis=1)
            self._made_s = view.t_s
        assert self.labels is not None
        return self.labels

    def plan(self, view: TrackerView, relays: Sequence[RelayState]) -> tuple[Decision, ...]:
        _check(self.config, relays)
        if view.n == 0:
            return tuple(loiter_decision(self.tree, r) for r in relays)
        labels = self._cluster(view, np.array([r.xy for r in relays]))
        out = []
        for r, rel in enumerate(relays):
            idx = np.flatnonzero(labels == r)
            if idx.size == 0:
                out.append(loiter_decision(self.tree, rel))
                continue
            sub = TrackerView(
                view.t_s,
                tuple(view.ids[i] for i in idx),
                view.pos_m[idx],
                view.vel_mps[idx],
                view.radius_m[idx],
                view.version,
            )
            out.append(self.planners[r].plan(sub, rel))  # type: ignore[attr-defined]
        return tuple(out)


def _lloyd(points: FloatArray, centres: FloatArray, iters: int = 10) -> FloatArray:
    c = centres.copy()
    for _ in range(iters):
        lab = np.argmin(
            np.hypot(points[:, None, 0] - c[None, :, 0], points[:, None, 1] - c[None, :, 1]), axis=1
        )
        new = np.array(
            [points[lab == j].mean(axis=0) if np.any(lab == j) else c[j] for j in range(c.shape[0])]
        )
        if np.allclose(new, c):
            break
        c = new
    return c


class IndependentPlanner(_Clustered):
    name = "independent"

    def __init__(self, config: MultiPlannerConfig) -> None:
        super().__init__(config, LookaheadPlanner)


class KMeansPlanner(_Clustered):
    name = "kmeans"

    def __init__(self, config: MultiPlannerConfig) -> None:
        super().__init__(config, CenterOfMassPlanner)


MULTI_PLANNERS: dict[str, Callable[[MultiPlannerConfig], MultiPlanner]] = {
    "joint": JointPlanner,
    "independent": IndependentPlanner,
    "kmeans": KMeansPlanner,
}


def make_multi_planner(name: str, config: MultiPlannerConfig) -> MultiPlanner:
    """The k-relay planner called ``name``; :class:`ParameterError` naming ``algorithm`` if unknown."""
    try:
        factory = MULTI_PLANNERS[name]
    except KeyError:
        raise ParameterError(
            "algorithm", f"unknown k-relay algorithm {name!r}; expected one of {', '.join(MULTI_PLANNERS)}"
        ) from None
    return factory(config)


def apply_decision(relay: RelayState, d: Decision, dt_s: float) -> RelayState:
    """The relay after flying the decision's first control for ``dt_s`` (thesis kinematics (4.22)-(4.25))."""
    yaw = relay.yaw_rad + d.yaw_change_rad
    dist = d.speed_mps * dt_s
    return RelayState(
        relay.x_m + dist * math.cos(yaw),
        relay.y_m + dist * math.sin(yaw),
        math.remainder(yaw, 2.0 * math.pi),
        d.speed_mps,
    )
