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
from companion.core.link import relay_link_probability, tracker_link_probability
from companion.core.multirelay.network import FloatArray
from companion.core.planner.base import RelayState, TrackerView
from companion.core.planner.network import tracker_links_many
from companion.core.planner.objectives import multi_hop_stage
from companion.core.planner.tree import PlanningTree, Stage, TreeContext
from companion.errors import ParameterError


class CycleShare:
    """What the k searches of one planning cycle have in common: the trackers' predicted positions at the
    tree's levels 1..D, (D, N, 2), and per range their link matrix (D, N, N)
    (:func:`~companion.core.planner.network.tracker_links_many`, computed on first use, once a cycle
    instead of once a relay). The searches differ only in the other relays' rows."""

    def __init__(self, view: TrackerView, depth: int, step_s: float) -> None:
        lead = step_s * np.arange(1, depth + 1, dtype=np.float64)
        self.trackers_m: FloatArray = view.pos_m[None] + view.vel_mps[None] * lead[:, None, None]
        self.radius_m = view.radius_m
        self._links: dict[float, FloatArray] = {}

    def links(self, range_m: float) -> FloatArray:
        got = self._links.get(range_m)
        if got is None:
            got = tracker_links_many(self.trackers_m, self.radius_m, range_m)
            self._links[range_m] = got
        return got


class _JointCache(dict[object, object]):
    """A search's cache whose ``("P_tt", R)`` entry (the link matrix over trackers + the other relays that
    :func:`~companion.core.planner.objectives.multi_hop_stage` reads) is assembled on first read from
    the cycle's shared trackers' block (:meth:`JointContext.joint_links`), so it is still only computed
    when a level needs it."""

    def __init__(self, ctx: JointContext) -> None:
        super().__init__()
        self._ctx = ctx

    def get(self, key: object, default: object = None) -> object:
        if key not in self and isinstance(key, tuple) and len(key) == 2 and key[0] == "P_tt":
            self[key] = self._ctx.joint_links(float(key[1]))
        return super().get(key, default)


class JointContext(TreeContext):
    """A search for one relay with the other relays on known paths ``others_m`` (D, k - 1, 2), appended
    after the trackers as nodes of zero uncertainty (the view's ``radius_m`` carries zeros for them).
    With ``share`` (the cycle's :class:`CycleShare`) the trackers' predictions and link block come from
    it, the same values bit for bit."""

    def __init__(
        self,
        tree: PlanningTree,
        relay: RelayState,
        view: TrackerView,
        n_trackers: int,
        others_m: FloatArray,
        share: CycleShare | None = None,
    ) -> None:
        super().__init__(tree, relay, view)
        self.n_trackers = n_trackers
        self.others_m = others_m
        self.share = share
        if share is not None:
            self.cache = _JointCache(self)

    def trackers_all(self) -> FloatArray:
        p = self._trackers
        if p is None:
            v = self.view
            n = self.n_trackers
            p = np.empty((self.depth, v.pos_m.shape[0], 2))
            if self.share is not None:
                p[:, :n] = self.share.trackers_m
            else:
                lead = self.step_s * np.arange(1, self.depth + 1, dtype=np.float64)
                p[:, :n] = v.pos_m[None, :n] + v.vel_mps[None, :n] * lead[:, None, None]
            p[:, n:] = self.others_m
            self._trackers = p
        return p

    def joint_links(self, range_m: float) -> FloatArray:
        """Link probabilities (D, N + j, N + j) over trackers + the j other relays: what
        :func:`~companion.core.planner.network.tracker_links_many` gives for :meth:`trackers_all`, with
        the trackers' block from the cycle's share and only the relays' pairs computed here (by the same
        formulas, so the same values: a relay's radius is 0, ``r_i + 0 = r_i``)."""
        assert self.share is not None
        n = self.n_trackers
        p = self.trackers_all()
        depth, j = p.shape[0], p.shape[1] - n
        out = np.empty((depth, n + j, n + j))
        out[:, :n, :n] = self.share.links(range_m)
        if j == 0:
            return out
        t, q = p[:, :n], p[:, n:]
        d = np.hypot(t[:, :, None, 0] - q[:, None, :, 0], t[:, :, None, 1] - q[:, None, :, 1])  # (D, N, j)
        r = np.broadcast_to(self.view.radius_m[:n][None, :, None], d.shape)
        one = d + r <= range_m
        e = one.astype(np.float64)
        frac = ~one & (d < range_m + r)
        if frac.any():
            e[frac] = tracker_link_probability(d[frac], range_m, r[frac], np.zeros(int(frac.sum())))
        out[:, :n, n:] = e
        out[:, n:, :n] = e.transpose(0, 2, 1)
        ia, ib = np.triu_indices(j, k=1)
        dq = np.hypot(q[:, ia, 0] - q[:, ib, 0], q[:, ia, 1] - q[:, ib, 1])  # (D, pairs)
        rr = np.zeros((depth, j, j))
        rr[:, ia, ib] = (dq <= range_m).astype(np.float64)
        rr[:, ib, ia] = rr[:, ia, ib]
        rr[:, np.arange(j), np.arange(j)] = 1.0
        out[:, n:, n:] = rr
        return out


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
