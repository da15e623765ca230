"""``lookahead``: a two-level planner that looks minutes ahead on the estimator's predictions.

Strategic level (:mod:`companion.core.planner.strategic`), refreshed when an estimate changes (the view's
``version``; at most every ``min_resolve_s``, at least every ``recompute_s``) and computed over the next
few planning cycles (``steps_per_cycle`` coarse steps each, the previous value serving meanwhile, so no
cycle pays for a whole solve): a backward dynamic programme
over a coarse space-time grid (30 s x 600 m, 10 minutes ahead by default) whose value ``V(t, x)`` is the
discounted expected connected time from being at x at time t, when the trackers fly on at their estimated
velocities with an uncertainty growing with lead time. It pre-positions the relay where the network will
need it minutes later (for instance on the last point a shrinking single-hop region will keep, or between
two groups of trackers before their own link breaks) instead of reacting once it is lost.

The programme is skipped (exactly equivalent, far cheaper) when its answer is known: *comfortable* - the
relay's own position keeps the predicted network connected with the full uncertainty margin at every
coarse step of the window (so the best plan is to stay, the reward is saturated about the relay); or
*hopeless* - no position at all can connect the predicted network at any step of the window even with
the margin: the range needed is at least half the trackers' longest MST edge (multi-hop: one relay bridges
each gap at best in two hops; single-hop: the SEC radius is at least half the diameter), and that exceeds
``R + u_j`` throughout. In both cases there is no value to propagate and the tactical tie-break below
steers to the most robust point. With the far programme (multi-hop; ``far_s``, on by default: 20 more
minutes on a 2-minute grid, :func:`~companion.core.planner.strategic.far_value`) its steps count too: a relay
comfortable in the window but not over the far steps runs the programme (window *far*), which is how it
learns, half an hour ahead, that the network will need it elsewhere.

Tactical level, every step: the F-step control tree (every sequence, as the thesis planners), maximising

    sum_k rho_k  +  (dt_coarse / step) * V(t + D step, leaf)  +  eps * shaping_margin(leaf)

with rho_k the mode's connection probability (4.32) / (4.38) at step k, V interpolated at the leaf (absent
when the programme was skipped; the leaf's own reward is computed exactly at its position and time, only
the value-to-go after it comes from the grid), and the tie-break
:func:`~companion.core.planner.strategic.shaping_margin`: the network's margin blended with its margin
should the trackers' weakest link fail (multi-hop), or where it is not connected the distance still to
cover to reach every component. It keeps a relay whose trackers are connected on their own near the
position that bridges their next break (the trackers' SEC centre when a star is possible) instead of
idling beside one tracker, and gives a relay far from any feasible region a direction.

The end game (``endgame``, on by default): once the whole network is predicted to become unconnectable
within ``risk_horizon_s`` (checked at each refresh), the strategic programme drops the weakest-link hedge
(its safe weight in the hedge's place): the hedge holds the relay on one side of a shrinking region,
where the network ends sooner than at its centre. Not in a *far* window: the relay is comfortable for the
next ten minutes there, and a programme without the hedge then drifts it off the bridge of a break that
does come (thesis scenario 15 at 150 km: 100 -> 75.9 %). The tactical tie-break keeps the hedge, so a relay
whose predicted end does not come is still near the position that bridges the next break (dropping it
on both levels lost 2,484 s of thesis scenario 15 at 150 km: README, "Honest under load").
``dt_coarse / step`` expresses V (counted in coarse steps) in planning steps, the unit of the rho sum.
"""

from __future__ import annotations

import math
from collections.abc import Generator
from dataclasses import replace
from typing import Literal

import numpy as np

from companion.core.planner.base import Decision, FloatArray, PlannerConfig, RelayState, TrackerView
from companion.core.planner.margin import (
    needed_range_from_distances,
    needed_ranges,
    network_runs_out,
    single_hop_possible,
    tracker_mst_edges,
)
from companion.core.planner.objectives import mode_stage
from companion.core.planner.strategic import (
    ValueGrid,
    reward_of,
    robust_weight_for,
    run_stages,
    shaping_margin,
    solve_steps,
)
from companion.core.planner.thesis import loiter_decision
from companion.core.planner.tree import Mayer, PlanningTree, TreeContext, decision, search

Window = Literal["solve", "comfortable", "hopeless", "far"]


class LookaheadPlanner:
    """Strategic value function + tactical control tree (see the module docstring)."""

    name = "lookahead"

    def __init__(self, config: PlannerConfig) -> None:
        self.config = config
        self.tree = PlanningTree(config.control_set, config.depth)
        self.grid: ValueGrid | None = None
        self.window: Window = "solve"
        self._checked_s = -math.inf
        self._version: int | None = None
        self._ids: tuple[object, ...] = ()
        self._job: Generator[None, None, ValueGrid] | None = None
        self.solves = 0
        self.endgame = False
        #: the strategic programme's settings in force: ``config.lookahead``, or in the end game its safe
        #: weight as the weakest link's (the tactical tie-break always uses ``config.lookahead``)
        self.strategic_settings = config.lookahead
        self.skips = 0
        #: shed load: while True, no strategic solve starts or advances (the last value grid stays in use);
        #: the tactical tree search goes on every cycle
        self.strategic_paused = False

    # --- strategic level ---------------------------------------------------------------------------------
    def _due(self, view: TrackerView) -> bool:
        s = self.config.lookahead
        age = view.t_s - self._checked_s
        if view.ids != self._ids:
            return True
        if view.version != self._version:
            return age >= s.min_resolve_s - 1e-9
        return age >= s.recompute_s - 1e-9

    def triage(self, view: TrackerView, relay: RelayState) -> Window:
        """Whether the programme's answer is known in advance (module docstring): "comfortable",
        "hopeless", "far" (comfortable in the window, not over the far programme's steps) or "solve"."""
        cfg = self.config
        s = cfg.lookahead
        dt = s.coarse_step_s
        n_near = s.n_window_steps + 1
        leads = dt * np.arange(n_near, dtype=np.float64)
        if s.far_s > 0 and cfg.mode == "multi":  # the far programme's steps count too
            n_far = s.n_far_steps
            leads = np.concatenate([leads, leads[-1] + s.far_step_s * np.arange(1, n_far + 1)])
        u = s.uncertainty_m(leads)
        pos = view.pos_m[None, :, :] + view.vel_mps[None, :, :] * leads[:, None, None]  # (J+1, N, 2)
        d_relay = np.hypot(pos[..., 0] - relay.x_m, pos[..., 1] - relay.y_m)  # (J+1, N)
        big = cfg.range_m

        def comfortable(steps: range) -> bool:
            if cfg.mode == "single":
                sl = slice(steps.start, steps.stop)
                return bool(np.all(big - d_relay[sl].max(axis=1) >= u[sl]))
            return all(  # stops at the first step that is not
                big - needed_range_from_distances(d_relay[j][:, None], tracker_mst_edges(pos[j]), "multi")[0]
                >= u[j] for j in steps)

        if comfortable(range(n_near)):
            return "comfortable" if comfortable(range(n_near, leads.size)) else "far"
        if view.n >= 2:
            if cfg.mode == "single":
                diff = pos[:, :, None, :] - pos[:, None, :, :]
                hopeless = bool(np.all(0.5 * np.hypot(diff[..., 0], diff[..., 1]).max(axis=(1, 2)) - big > u))
            else:
                hopeless = all(0.5 * tracker_mst_edges(pos[j])[-1][0] - big > u[j] for j in range(leads.size))
            if hopeless:
                return "hopeless"
        return "solve"

    def _refresh(self, view: TrackerView, relay: RelayState) -> None:
        cfg = self.config
        self.window = self.triage(view, relay)
        s = cfg.lookahead
        self.endgame = s.endgame and cfg.mode == "multi" and network_runs_out(
            view.pos_m, view.vel_mps, cfg.range_m, cfg.mode, s.risk_horizon_s)
        # the end game is the safe weight in the weakest link's place, in the programme only; not while the
        # window is comfortable (the programme runs for the far steps only: the relay holds its hedge)
        self.strategic_settings = (replace(s, robust_weight=s.safe_robust_weight)
                                   if self.endgame and self.window == "solve" else s)
        if self.window in ("solve", "far"):
            self._job = solve_steps(view, relay.xy, cfg.range_m, cfg.mode, cfg.control_set.max_speed_mps,
                                    self.strategic_settings)
            self.solves += 1
        else:
            self.grid = None
            self._job = None
            self.skips += 1
        self._checked_s = view.t_s
        self._version = view.version
        self._ids = tuple(view.ids)

    def _advance(self) -> None:
        """Run the pending solve for ``steps_per_cycle`` coarse steps (all when 0); swap it in when done."""
        job = self._job
        if job is None:
            return
        done = run_stages(job, self.config.lookahead.steps_per_cycle or -1)
        if done is not None:
            (self.grid,) = done
            self._job = None

    # --- tactical level ----------------------------------------------------------------------------------
    def _mayer(self, grid: ValueGrid | None) -> Mayer:
        cfg = self.config
        weight = cfg.lookahead.coarse_step_s / cfg.step_s
        settings = cfg.lookahead  # the tie-break keeps the hedge in the end game too (module docstring)

        def mayer(c: TreeContext) -> FloatArray:
            depth = c.depth
            p = c.trackers(depth)
            edges = tracker_mst_edges(p) if cfg.mode == "multi" else []
            star_ok = cfg.mode == "multi" and single_hop_possible(p, cfg.range_m)
            lam = (robust_weight_for(p, c.view.vel_mps, edges, cfg.range_m, settings)
                   if cfg.mode == "multi" else 0.0)
            need, robust, guide = needed_ranges(c.distances(depth, p), edges, cfg.mode, cfg.range_m,
                                                star_robust=star_ok)
            out: FloatArray = cfg.eps_per_m * shaping_margin(need, robust, guide, cfg.range_m, cfg.mode, lam)
            if grid is not None:
                # the leaf's own reward exactly (its time, its position), then the gridded value-to-go
                t_leaf = c.view.t_s + depth * c.step_s
                lx, ly = c.nodes_xy(depth)
                exact = reward_of(need, robust, guide, t_leaf - grid.t0_s, cfg.range_m, cfg.mode,
                                  cfg.lookahead, lam)
                out += weight * (exact + grid.lookup(t_leaf, lx, ly, continuation=True))
            return out

        return mayer

    def plan(self, view: TrackerView, relay: RelayState) -> Decision:
        if view.n == 0:
            return loiter_decision(self.tree, relay)
        cfg = self.config
        if not self.strategic_paused:
            if self._due(view):
                self._refresh(view, relay)
            self._advance()
        ctx = self.tree.context(relay, view)
        result = search(ctx, mode_stage(cfg.mode, cfg.range_m), self._mayer(self.grid))
        return decision(ctx, result, result.first_stage)
