"""Stage (Lagrange) and Mayer terms of the thesis objectives, evaluated over a planning tree.

Stage values rho (probabilities, in [0, 1]) at level k compare the level's nodes with the trackers'
predicted positions at ``t + k * step``:

* single-hop (4.32): ``rho = prod_i p_i`` with ``p_i`` the relay-tracker link probability (4.31);
* multi-hop (4.38): the probability that trackers + relay form a connected graph, with tracker-tracker
  links (4.35)-(4.37) and relay-tracker links (4.31).

Certainty shortcut (exact): a link probability is exactly 1 when ``d + r <= R`` and exactly 0 when
``d >= R + r``. Every node of level k lies within ``reach_k`` of the root, so a tracker whose root distance
``d0`` has ``d0 + reach_k + r <= R`` (or ``d0 - reach_k >= R + r``) has the same link, 1 (or 0), for the
whole level; when all trackers are so, the stage is one float for the level.

Mayer terms (the leaves, at ``t + D * step``), all ``-eps * distance`` with ``eps`` per metre:

* single-hop (4.33): ``-eps * max_i d_i``;
* nearest point (4.39): ``-eps * max(d_k, min_{l in S2} d_l)``;
* mid point (4.43): ``-eps * max(d_k, |p - mean(S2)|)``.

S1/S2 split (the thesis: "the drone which is the furthest away from the other drones"): S1 = {k} with k
the tracker whose *nearest* other tracker is farthest (largest nearest-neighbour distance), i.e. the most
isolated one; ties go to the larger sum of distances to the others, then to the lower index. For three
trackers with d12 <= d13 <= d23 this is tracker 3 under either reading (nearest-neighbour or sum of
distances). S2 is every other tracker. ``pos_mean`` is the true mean of S2 (the thesis's (4.41) divides by
N - 1 with N counting the relay, which is the size of S2 plus one; we read that as a typo).
"""

from __future__ import annotations

import math

import numpy as np

from companion.core.link import relay_link_probability
from companion.core.planner.base import FloatArray, Mode
from companion.core.planner.network import (
    joined,
    network_probability,
    tracker_links,
    tracker_links_many,
    upper_pairs,
)
from companion.core.planner.scoring import BoolArray
from companion.core.planner.tree import Mayer, Stage, TreeContext


def _certain(ctx: TreeContext, k: int, range_m: float) -> tuple[BoolArray, BoolArray, FloatArray]:
    """(sure_one (N,), sure_zero (N,), trackers (N, 2)) at level k: links certain for the whole level.

    Computed for every level at once on first use (one batch of numpy calls per search).
    """
    key = ("certain", range_m)
    got = ctx.cache.get(key)
    if got is None:
        p = ctx.trackers_all()  # (D, N, 2)
        r = ctx.view.radius_m[None, :]
        d0 = np.hypot(p[..., 0] - ctx.relay.x_m, p[..., 1] - ctx.relay.y_m)
        reach = np.asarray(ctx.tree.reach_m)[:, None]
        got = (d0 + reach + r <= range_m, d0 - reach >= range_m + r)
        ctx.cache[key] = got
    assert isinstance(got, tuple)
    one: BoolArray = got[0]
    zero: BoolArray = got[1]
    return one[k - 1], zero[k - 1], ctx.trackers(k)


def _certain_levels(ctx: TreeContext, range_m: float, mode: Mode) -> list[float | None]:
    """Per level, the stage value when every link it depends on is certain (else None): one batch of
    numpy calls and a Python list per search, instead of a handful of small-array calls per level."""
    key = ("levels", range_m, mode)
    got = ctx.cache.get(key)
    if got is None:
        _certain(ctx, 1, range_m)
        pair = ctx.cache[("certain", range_m)]
        assert isinstance(pair, tuple)
        one_all: BoolArray = pair[0]
        zero_all: BoolArray = pair[1]
        out: list[float | None] = []
        if mode == "single":
            for z, o in zip(np.any(zero_all, axis=1).tolist(), np.all(one_all, axis=1).tolist(), strict=True):
                out.append(0.0 if z else 1.0 if o else None)
        else:
            pair_one, pair_frac = _pairs(ctx, range_m)
            sure = np.all(one_all | zero_all, axis=1).tolist()
            frac = np.any(pair_frac, axis=1).tolist()
            n = one_all.shape[1]
            edges = pair_one.astype(np.uint8)
            for k, (s_k, f_k) in enumerate(zip(sure, frac, strict=True)):
                if s_k and not f_k:  # every link certain: a memoised deterministic connectivity test
                    out.append(1.0 if joined(n, edges[k].tobytes(), one_all[k].tobytes()) else 0.0)
                else:
                    out.append(None)
        got = out
        ctx.cache[key] = got
    assert isinstance(got, list)
    return got


def single_hop_stage(range_m: float) -> Stage:
    """Stage rho of (4.32) for every node of a level (a float when the level is certain)."""

    def stage(ctx: TreeContext, k: int) -> float | FloatArray:
        known = _certain_levels(ctx, range_m, "single")[k - 1]
        if known is not None:
            return known
        one, _, p = _certain(ctx, k, range_m)
        u = np.flatnonzero(~one)
        d = ctx.distances(k, p[u])  # (|u|, M)
        probs = relay_link_probability(d, range_m, ctx.view.radius_m[u][:, None])
        out: FloatArray = probs[0] if u.size == 1 else np.multiply.reduce(probs, axis=0)
        return out

    return stage


def _pairs(ctx: TreeContext, range_m: float) -> tuple[BoolArray, BoolArray]:
    """Tracker-tracker links certain to exist (D, P) and fractional (D, P) per level, P = N(N-1)/2 pairs
    in upper-triangle order; every level at once, on first use."""
    key = ("pairs", range_m)
    got = ctx.cache.get(key)
    if got is None:
        p = ctx.trackers_all()
        iu, ju = upper_pairs(p.shape[1])
        d = np.hypot(p[:, iu, 0] - p[:, ju, 0], p[:, iu, 1] - p[:, ju, 1])
        rs = (ctx.view.radius_m[iu] + ctx.view.radius_m[ju])[None, :]
        one = d + rs <= range_m
        got = (one, ~one & (d < range_m + rs))
        ctx.cache[key] = got
    assert isinstance(got, tuple)
    return got[0], got[1]


def _tracker_matrix(ctx: TreeContext, k: int, range_m: float) -> FloatArray:
    """Tracker-tracker link matrix at level k; every level's at once on first use (one quadrature call
    for all the fractional pairs of the search)."""
    key = ("P_tt", range_m)
    m = ctx.cache.get(key)
    if m is None:
        m = tracker_links_many(ctx.trackers_all(), ctx.view.radius_m, range_m)
        ctx.cache[key] = m
    assert isinstance(m, np.ndarray)
    out: FloatArray = m[k - 1]
    return out


def multi_hop_stage(range_m: float) -> Stage:
    """Stage rho of (4.38) for every node of a level (a float when every relay link of it is certain)."""

    def stage(ctx: TreeContext, k: int) -> float | FloatArray:
        known = _certain_levels(ctx, range_m, "multi")[k - 1]
        if known is not None:
            return known
        one, zero, p = _certain(ctx, k, range_m)
        certain = one | zero
        ptt = _tracker_matrix(ctx, k, range_m)
        if certain.all():
            return float(network_probability(ptt, one.astype(np.float64)[None, :])[0])
        n_nodes = ctx.tree.off_x[k - 1].shape[0]
        prt = np.empty((p.shape[0], n_nodes))  # (N, M): contiguous per tracker
        prt[certain] = one[certain].astype(np.float64)[:, None]
        u = np.flatnonzero(~certain)
        d = ctx.distances(k, p[u])
        prt[u] = relay_link_probability(d, range_m, ctx.view.radius_m[u][:, None])
        out: FloatArray = network_probability(ptt, prt.T)
        return out

    return stage


def mode_stage(mode: Mode, range_m: float) -> Stage:
    return single_hop_stage(range_m) if mode == "single" else multi_hop_stage(range_m)


def relay_links(relay_xy: FloatArray, trackers: FloatArray, radius_m: FloatArray,
                range_m: float) -> FloatArray:
    """Relay-tracker link probabilities (N,) for one relay position (2,) (4.31), certain links inline."""
    x, y = float(relay_xy[0]), float(relay_xy[1])
    out = np.empty(trackers.shape[0])
    frac: list[int] = []
    for i, ((px, py), r) in enumerate(zip(trackers.tolist(), radius_m.tolist(), strict=True)):
        d = math.hypot(px - x, py - y)
        if d + r <= range_m:
            out[i] = 1.0
        elif d >= range_m + r:
            out[i] = 0.0
        else:
            frac.append(i)
    if frac:
        idx = np.array(frac)
        d = np.hypot(trackers[idx, 0] - x, trackers[idx, 1] - y)
        out[idx] = relay_link_probability(d, range_m, radius_m[idx])
    return out


def probability_at(mode: Mode, range_m: float, relay_xy: FloatArray, trackers: FloatArray,
                   radius_m: FloatArray, p_tt: FloatArray | None = None) -> float:
    """The mode's connection probability rho for one relay position (2,) against trackers (N, 2).

    ``p_tt``: the trackers' link matrix if already known (multi-hop)."""
    if trackers.shape[0] == 0:
        return 0.0
    prt = relay_links(relay_xy, trackers, radius_m, range_m)
    if mode == "single":
        return float(np.prod(prt))
    if p_tt is None:
        known = _certain_network(prt, trackers, radius_m, range_m)
        if known is not None:
            return known
    ptt = tracker_links(trackers, radius_m, range_m) if p_tt is None else p_tt
    return float(network_probability(ptt, prt[None, :])[0])


def _certain_network(prt: FloatArray, trackers: FloatArray, radius_m: FloatArray,
                     range_m: float) -> float | None:
    """1.0 / 0.0 when every link (relay links ``prt`` and the tracker pairs) is certain, else None.

    Plain Python over the handful of pairs (numpy's per-call overhead would dominate); the same
    inequalities as :func:`~companion.core.planner.network.tracker_links_many`, then the memoised
    deterministic connectivity test."""
    links = prt.tolist()
    if any(0.0 < v < 1.0 for v in links):
        return None
    pts = trackers.tolist()
    rad = radius_m.tolist()
    n = len(pts)
    edges = bytearray()
    for i in range(n):
        xi, yi = pts[i]
        for j in range(i + 1, n):
            d = math.hypot(pts[j][0] - xi, pts[j][1] - yi)
            rs = rad[i] + rad[j]
            if d + rs <= range_m:
                edges.append(1)
            elif d >= range_m + rs:
                edges.append(0)
            else:
                return None
    return 1.0 if joined(n, bytes(edges), bytes(1 if v == 1.0 else 0 for v in links)) else 0.0


def first_step_probability(ctx: TreeContext, mode: Mode, range_m: float, index: int) -> float:
    """rho (the mode's) at node ``index`` of level 1, reusing the level's link matrix when cached."""
    ptt = None
    if mode == "multi":
        cached = ctx.cache.get(("P_tt", range_m))  # when the search already needed it
        if isinstance(cached, np.ndarray):
            ptt = cached[0]
    return probability_at(mode, range_m, ctx.node(1, index), ctx.trackers(1), ctx.view.radius_m, ptt)


# --- Mayer terms -------------------------------------------------------------------------------------------


def max_distance_mayer(eps_per_m: float) -> Mayer:
    """(4.33): ``-eps * max_i d_i`` at the leaves. Trackers that cannot be the farthest are skipped."""

    def mayer(ctx: TreeContext) -> FloatArray:
        depth = ctx.depth
        p = ctx.trackers(depth)
        d0 = ctx.root_distances(p)
        reach = ctx.reach_m(depth)
        keep = d0 + reach >= np.max(d0) - reach  # the others are nearer than the farthest for every leaf
        d2 = ctx.sq_distances(depth, p[keep])
        far = d2[0] if d2.shape[0] == 1 else np.maximum.reduce(d2, axis=0)
        out: FloatArray = -eps_per_m * np.sqrt(far)
        return out

    return mayer


def isolated_index(points: FloatArray) -> int:
    """Index of the S1 tracker: the largest nearest-neighbour distance (ties: larger sum, lower index)."""
    n = points.shape[0]
    if n <= 1:
        return 0
    pts = points.tolist()  # a handful of points: plain Python beats numpy's per-call overhead
    best = (-1.0, -1.0, 0)
    for i, (xi, yi) in enumerate(pts):
        nearest = math.inf
        total = 0.0
        for j, (xj, yj) in enumerate(pts):
            if j != i:
                d = math.hypot(xi - xj, yi - yj)
                total += d
                nearest = min(nearest, d)
        if (nearest, total) > best[:2]:
            best = (nearest, total, i)
    return best[2]


def nearest_point_mayer(eps_per_m: float) -> Mayer:
    """(4.39): ``-eps * max(d_k, min_{l in S2} d_l)`` with the S1/S2 split at the horizon's end."""

    def mayer(ctx: TreeContext) -> FloatArray:
        depth = ctx.depth
        p = ctx.trackers(depth)
        k = isolated_index(p)
        d2 = ctx.sq_distances(depth, p)
        dk = d2[k]
        if p.shape[0] > 1:
            others = [d2[i] for i in range(p.shape[0]) if i != k]
            dl = others[0] if len(others) == 1 else np.minimum.reduce(others)
            dk = np.maximum(dk, dl)
        out: FloatArray = -eps_per_m * np.sqrt(dk)
        return out

    return mayer


def mid_point_mayer(eps_per_m: float) -> Mayer:
    """(4.43): ``-eps * max(d_k, |p - mean(S2)|)`` with the S1/S2 split at the horizon's end."""

    def mayer(ctx: TreeContext) -> FloatArray:
        depth = ctx.depth
        p = ctx.trackers(depth)
        k = isolated_index(p)
        if p.shape[0] > 1:
            mean = (p.sum(axis=0) - p[k]) / (p.shape[0] - 1)
            targets = np.stack([p[k], mean])
        else:
            targets = p[k:k + 1]
        d2 = ctx.sq_distances(depth, targets)
        far = d2[0] if d2.shape[0] == 1 else np.maximum(d2[0], d2[1])
        out: FloatArray = -eps_per_m * np.sqrt(far)
        return out

    return mayer


def point_mayer(target_m: FloatArray, weight_per_m: float) -> Mayer:
    """``-weight * |p - target|`` at the leaves (the centre-of-mass baseline)."""

    def mayer(ctx: TreeContext) -> FloatArray:
        d2 = ctx.sq_distances(ctx.depth, target_m[None, :])
        out: FloatArray = -weight_per_m * np.sqrt(d2[0])
        return out

    return mayer
