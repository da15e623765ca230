"""The joint planner's strategic level: target placements of the k relays along the lookahead.

:func:`solve_targets` is a generator (one stage per ``next``, so a planner spreads a solve over cycles;
a stage is one start or refinement of the placement search, one lead, or the backward pass) that returns
:class:`Targets`:

* Forward: for the trackers predicted at every coarse step of ``lookahead_s``, the k-relay placement that
  needs the least range (:func:`~companion.core.multirelay.placement.search_placement` at lead 0,
  warm-started local searches along the leads).
* Backward, from the last lead (anchored on the relays' positions now) to lead 0: each lead's target is
  the configuration on the segment from that lead's best placement to the next lead's target that is
  nearest the latter while still needing at most ``R - u_j - m R`` (u_j the lookahead's uncertainty,
  growing with lead time; m the ``target_margin``; :func:`pull_toward`). With two relays, a lead whose
  searched placement misses ``R - u_j`` takes the exact test's witness when there is one
  (:func:`~companion.core.multirelay.exact2.two_relays_placement`). So the relays are pre-positioned
  where later leads need them, as long as every lead keeps its margin, and do not chase the least-range
  placement when the network does not need it.
* Roles: each lead's placement points are assigned to the relays by the permutation with the least total
  squared distance to the next target (to the relays themselves at the last lead,
  :func:`best_assignment`), so each relay follows one target trajectory.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Generator
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numpy.typing import NDArray

from companion.core.multirelay import MAX_RELAYS
from companion.core.multirelay.exact2 import two_relays_placement
from companion.core.multirelay.network import FloatArray
from companion.core.multirelay.placement import feasible, local_steps, placement_steps
from companion.core.planner.base import PlannerConfig, TrackerView


@lru_cache(maxsize=MAX_RELAYS)
def _permutations(k: int) -> NDArray[np.intp]:
    return np.array(list(itertools.permutations(range(k))), dtype=np.intp)


def best_assignment(points: FloatArray, anchors: FloatArray) -> tuple[int, ...]:
    """The permutation ``perm`` (point perm[r] to anchor r) with the least total squared distance (the
    first, in ``itertools.permutations`` order, of those within 1e-9 m^2 of the least)."""
    perms = _permutations(anchors.shape[0])
    costs = np.sum((points[perms] - anchors[None]) ** 2, axis=(1, 2)).tolist()  # every permutation at once
    best, best_cost = 0, math.inf
    for i, cost in enumerate(costs):
        if cost < best_cost - 1e-9:
            best, best_cost = i, cost
    return tuple(int(v) for v in perms[best])


@dataclass(frozen=True)
class Targets:
    """Target placements ``points_m[j, r]`` for relay r at ``t0_s + j * step_s``."""

    t0_s: float
    step_s: float
    points_m: FloatArray

    def at(self, t_s: float) -> FloatArray:
        """Targets (k, 2) at ``t_s``, linearly interpolated between leads (clamped to the span)."""
        f = min(max((t_s - self.t0_s) / self.step_s, 0.0), self.points_m.shape[0] - 1.0)
        j = min(int(f), self.points_m.shape[0] - 2) if self.points_m.shape[0] > 1 else 0
        if self.points_m.shape[0] == 1:
            only: FloatArray = self.points_m[0]
            return only
        a = f - j
        out: FloatArray = (1.0 - a) * self.points_m[j] + a * self.points_m[j + 1]
        return out

    def intercept(self, r: int, xy: FloatArray, t_s: float, speed_mps: float) -> FloatArray:
        """The point of relay r's target trajectory it can reach soonest from ``xy`` at ``speed_mps``."""
        n = self.points_m.shape[0]
        for j in range(n):
            lead = self.t0_s + j * self.step_s - t_s
            p: FloatArray = self.points_m[j, r]
            if lead >= 0 and math.hypot(p[0] - xy[0], p[1] - xy[1]) <= speed_mps * lead:
                return p
        out: FloatArray = self.points_m[-1, r]
        return out


def solve_targets(
    view: TrackerView,
    relays_xy: FloatArray,
    pc: PlannerConfig,
    target_margin: float,
    previous: Targets | None,
) -> Generator[None, None, Targets]:
    """The strategic programme for the k relays at ``relays_xy`` (k, 2) (module docstring); ``previous``
    targets warm-start the lead-0 search."""
    s = pc.lookahead
    k = relays_xy.shape[0]
    n_steps = s.n_window_steps

    def goal(lead_s: float) -> float:  # the range a lead's target may need: R less the uncertainty
        return pc.range_m - s.uncertainty_m(lead_s)

    def exact_two(pts: FloatArray, x: FloatArray, need_m: float, goal_m: float) -> FloatArray:
        # two relays whose searched placement misses goal_m: the exact test's witness, if any
        if k != 2 or need_m <= goal_m or goal_m <= 0:
            return x
        witness = two_relays_placement(pts, goal_m, pc.mode)
        return x if witness is None else witness

    warm = () if previous is None else (previous.at(view.t_s),)
    x, v = yield from placement_steps(view.at(0.0), pc.mode, k, warm)
    best = [exact_two(view.at(0.0), x, v, goal(0.0))]
    speed = float(np.max(np.hypot(view.vel_mps[:, 0], view.vel_mps[:, 1]))) if view.n else 0.0
    for j in range(1, n_steps + 1):  # forward: the least-range placement at every lead
        yield
        lead = j * s.coarse_step_s
        pts = view.at(lead)
        y, w = yield from local_steps(pts, best[-1], pc.mode, speed * s.coarse_step_s + 100.0, 150.0, 24)
        best.append(exact_two(pts, y, w, goal(lead)))
    yield
    anchor = relays_xy
    out: list[FloatArray] = []
    for j in range(n_steps, -1, -1):  # backward: as close to what later leads need as lead j allows
        lead = j * s.coarse_step_s
        xj = best[j][list(best_assignment(best[j], anchor))]
        anchor = pull_toward(view.at(lead), xj, anchor, goal(lead) - target_margin * pc.range_m, pc.mode)
        out.append(anchor)
    return Targets(view.t_s, s.coarse_step_s, np.array(out[::-1]))


def pull_toward(
    points: FloatArray, best: FloatArray, anchor: FloatArray, goal_m: float, mode: str, steps: int = 16
) -> FloatArray:
    """The configuration on the segment from ``best`` (k, 2) to ``anchor`` (k, 2) nearest the anchor that
    still needs at most ``goal_m`` (``best`` itself when even it does not)."""
    lam = np.linspace(0.0, 1.0, steps + 1)
    cand = best[None] + lam[:, None, None] * (anchor - best)[None]
    ok = np.flatnonzero(feasible(points, cand, mode, goal_m))
    out: FloatArray = cand[int(ok[-1])] if ok.size else best
    return out
