"""The connection probability of trackers + k relays under the thesis's link model, over a planning tree.

One relay's candidates (the nodes of its control tree) are scored with the other k - 1 relays held on
their planned paths. The other relays' positions are known (they are ours), so they enter as extra nodes
with zero uncertainty: a relay-tracker link then has the thesis's relay-link probability (4.31), a
relay-relay link is certain (1 within R, else 0).

* multi-hop (4.38) over N + k nodes: the planner's exact machinery
  (:func:`~companion.core.planner.objectives.multi_hop_stage`) on a view augmented with the other relays.
  Certain links (every relay-relay link, every link far from the range circle) are contracted or fixed
  before any exact method runs (:func:`~companion.core.connectivity.relay_connectivity_probability`), so
  the DP's 12-vertex limit is met nearly always with 12 trackers + 3 relays. When it is not (more than
  12 super-vertices AND more than 10 fractional tracker links at once), the stage falls back to the
  hard-range network (links of probability >= 1/2 present) and counts the fallback (``fallbacks``).
* single-hop: links are independent, so ``P = [backbone connected] * prod_i (1 - prod_r (1 - p_ir))``:
  each tracker must link to some relay, the relays' backbone (known positions) must be connected. Exact.
"""

from __future__ import annotations

import numpy as np

from companion.core.kinematics import ControlSet
from companion.core.link import relay_link_probability
from companion.core.multirelay.network import FloatArray
from companion.core.planner.base import RelayState, TrackerView
from companion.core.planner.objectives import multi_hop_stage
from companion.core.planner.tree import PlanningTree, Stage, TreeContext
from companion.errors import ParameterError


class JointContext(TreeContext):
    """A search for one relay with the other relays on known paths ``others_m`` (D, k - 1, 2), appended
    after the trackers as nodes of zero uncertainty (the view's ``radius_m`` carries zeros for them)."""

    def __init__(
        self, tree: PlanningTree, relay: RelayState, view: TrackerView, n_trackers: int, others_m: FloatArray
    ) -> None:
        super().__init__(tree, relay, view)
        self.n_trackers = n_trackers
        self.others_m = others_m

    def trackers_all(self) -> FloatArray:
        p = self._trackers
        if p is None:
            v = self.view
            n = self.n_trackers
            lead = self.step_s * np.arange(1, self.depth + 1, dtype=np.float64)
            p = np.empty((self.depth, v.pos_m.shape[0], 2))
            p[:, :n] = v.pos_m[None, :n] + v.vel_mps[None, :n] * lead[:, None, None]
            p[:, n:] = self.others_m
            self._trackers = p
        return p


def augmented_view(view: TrackerView, others_now_m: FloatArray) -> TrackerView:
    """``view`` plus the other relays (k - 1, 2) as extra nodes of zero radius (velocity unused)."""
    k1 = others_now_m.shape[0]
    ids = (*view.ids, *(("relay", j) for j in range(k1)))
    return TrackerView(
        view.t_s,
        ids,
        np.concatenate([view.pos_m, others_now_m]),
        np.concatenate([view.vel_mps, np.zeros((k1, 2))]),
        np.concatenate([view.radius_m, np.zeros(k1)]),
        view.version,
    )


class FallbackCounter:
    """How often the multi-hop stage left the exact methods (see the module docstring)."""

    def __init__(self) -> None:
        self.count = 0


def joint_multi_stage(range_m: float, counter: FallbackCounter) -> Stage:
    """The multi-hop stage over the augmented network (module docstring), with the counted fallback."""
    exact = multi_hop_stage(range_m)

    def stage(ctx: TreeContext, k: int) -> float | FloatArray:
        try:
            return exact(ctx, k)
        except ParameterError:
            counter.count += 1
            return _hard_multi(ctx, k, range_m)

    return stage


def _hard_multi(ctx: TreeContext, k: int, range_m: float) -> FloatArray:
    """Hard-range connectivity (0/1) of every node of level k with the predicted positions."""
    from companion.core.multirelay.network import mst_bottleneck

    p = ctx.trackers(k)
    x, y = ctx.nodes_xy(k)
    nodes = np.concatenate(
        [np.broadcast_to(p, (x.size, *p.shape)), np.stack([x, y], axis=1)[:, None]], axis=1
    )
    out: FloatArray = (mst_bottleneck(nodes) <= range_m).astype(np.float64)
    return out


def joint_single_stage(range_m: float) -> Stage:
    """The single-hop stage with k relays (module docstring); the context is a :class:`JointContext`.

    Exact shortcuts: a tracker surely covered by another relay, or whose link to every node of the level
    is certain (root distance +- the level's reach against ``R +- r``), contributes a constant factor;
    only the others are evaluated per node, and a level whose every factor is constant is one float."""

    def stage(ctx: TreeContext, k: int) -> float | FloatArray:
        assert isinstance(ctx, JointContext)
        n = ctx.n_trackers
        p_all = ctx.trackers(k)
        p, others = p_all[:n], p_all[n:]
        r = ctx.view.radius_m[:n]
        if others.shape[0]:
            do = np.hypot(p[:, None, 0] - others[None, :, 0], p[:, None, 1] - others[None, :, 1])
            miss_others = np.prod(1.0 - relay_link_probability(do, range_m, r[:, None]), axis=1)
        else:
            miss_others = np.ones(n)
        d0 = ctx.root_distances(p)
        reach = ctx.reach_m(k)
        sure = d0 + reach + r <= range_m
        never = d0 - reach >= range_m + r
        const = float(np.prod(np.where(never, 1.0 - miss_others, 1.0)))
        todo = np.flatnonzero(~sure & ~never & (miss_others > 0.0))
        bb = backbone(ctx, k, others, range_m)
        if todo.size == 0:
            return const * bb
        d = ctx.distances(k, p[todo])  # (|todo|, M)
        p_self = relay_link_probability(d, range_m, r[todo][:, None])
        covered = 1.0 - (1.0 - p_self) * miss_others[todo][:, None]
        out: FloatArray = const * np.prod(covered, axis=0) * bb
        return out

    return stage


def backbone(ctx: TreeContext, k: int, others: FloatArray, range_m: float) -> float | FloatArray:
    """1.0 where the candidate relay and the others (j, 2) form a connected relay graph, else 0.0 (one
    float when every candidate's relay links are certain from the root distance and the level's reach)."""
    j = others.shape[0]
    if j == 0:
        return 1.0
    if j > 2:
        raise ParameterError(
            "relays", f"the single-hop backbone is implemented for up to 3 relays, got {j + 1}"
        )
    ab = j == 1 or bool(np.hypot(*(others[0] - others[1])) <= range_m)
    d0 = np.hypot(others[:, 0] - ctx.relay.x_m, others[:, 1] - ctx.relay.y_m)
    reach = ctx.reach_m(k)
    if np.all((d0 + reach <= range_m) | (d0 - reach > range_m)):  # every candidate links alike
        a = (d0 + reach <= range_m).tolist()
        return 1.0 if _joined(a, ab) else 0.0
    x, y = ctx.nodes_xy(k)
    link = np.hypot(x[:, None] - others[None, :, 0], y[:, None] - others[None, :, 1]) <= range_m  # (M, j)
    if j == 1:
        return link[:, 0].astype(np.float64)
    ok = (link[:, 0] & link[:, 1]) | (ab & (link[:, 0] | link[:, 1]))
    return ok.astype(np.float64)


def _joined(links: list[bool], others_linked: bool) -> bool:
    """The candidate + 1 or 2 other relays connected: its links to them, and theirs to each other."""
    if len(links) == 1:
        return links[0]
    return (links[0] and links[1]) or (others_linked and (links[0] or links[1]))


def planning_tree(control_set: ControlSet, depth: int) -> PlanningTree:
    return PlanningTree(control_set, depth)
