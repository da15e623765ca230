"""The radio range a network needs: the exact bottleneck of trackers + a relay placed at each candidate point.

For a relay at x and trackers p_1..p_N, ``needed_range_m`` is the smallest range R* for which the network
is connected (``R* <= R`` iff the hard-range network is connected, so ``R - R*`` is a margin in metres):

* single-hop (a star through the relay): ``R*(x) = max_i |x - p_i|``;
* multi-hop: the bottleneck (longest edge) of the minimum spanning tree of {x, p_1..p_N}.

Multi-hop, exactly and vectorised over the M candidate points: let w_1 <= ... <= w_{N-1} be the trackers'
own MST edges (Kruskal order) and C^k the components after merging the first k of them (C^0 = singletons).
At a threshold tau in [w_k, w_{k+1}) the trackers' graph has components C^k, and the relay joins them all
iff it is within tau of a member of each: ``f_k(x) = max_{C in C^k} min_{i in C} |x - p_i|``. Hence

    R*(x) = min over k = 0..N-1 of max(w_k, f_k(x)),  w_0 = 0,

computed by merging the per-component minimum-distance rows along Kruskal's order (O(N^2 M) work).

:func:`needed_ranges` also returns the star's range and a *guide* that equals R* where the network is
connected and, where it is not, the distance still to cover to reach every component of the trackers'
graph at the actual range (R* is flat there; the guide is not).
"""

from __future__ import annotations

import math

import numpy as np

from companion.core.geometry import smallest_enclosing_circle
from companion.core.ideal import ideal_series
from companion.core.planner.base import FloatArray, Mode


def single_hop_possible(points: FloatArray, range_m: float) -> bool:
    """True when some point is within ``range_m`` of every one of ``points`` (N, 2): SEC radius <= R.

    Exact. Jung's bounds settle most calls without the SEC: with D the largest pairwise distance,
    D / 2 <= SEC radius <= D / sqrt(3).
    """
    pts = points.tolist()
    n = len(pts)
    if n <= 1:
        return True
    diam = max(math.hypot(pts[i][0] - pts[j][0], pts[i][1] - pts[j][1])
               for i in range(n) for j in range(i + 1, n))
    if diam > 2.0 * range_m:
        return False
    if diam <= math.sqrt(3.0) * range_m * (1.0 - 1e-12):
        return True
    _, radius = smallest_enclosing_circle(points)
    return float(radius) <= range_m


def tracker_mst_edges(points: FloatArray) -> list[tuple[float, int, int]]:
    """The MST edges ``(length_m, i, j)`` of the complete graph on ``points`` (N, 2), in ascending order
    (Kruskal's merge order). Prim's algorithm in plain Python: N is a handful, numpy's per-call overhead
    would dominate."""
    pts = points.tolist()
    n = len(pts)
    if n < 2:
        return []
    inf = math.inf
    best = [inf] * n
    link = [0] * n
    done = [False] * n
    done[0] = True
    x0, y0 = pts[0]
    for j in range(1, n):
        best[j] = math.hypot(pts[j][0] - x0, pts[j][1] - y0)
    edges: list[tuple[float, int, int]] = []
    for _ in range(n - 1):
        k = -1
        w = inf
        for j in range(n):
            if not done[j] and best[j] < w:
                w, k = best[j], j
        done[k] = True
        a, b = link[k], k
        edges.append((w, min(a, b), max(a, b)))
        xk, yk = pts[k]
        for j in range(n):
            if not done[j]:
                d = math.hypot(pts[j][0] - xk, pts[j][1] - yk)
                if d < best[j]:
                    best[j], link[j] = d, k
    edges.sort()
    return edges


def weakest_link_at_risk(points: FloatArray, vel_mps: FloatArray, edges: list[tuple[float, int, int]],
                         range_m: float, horizon_s: float, slack_m: float) -> bool:
    """Whether the trackers' weakest link (the longest MST edge within ``range_m``, the one
    :func:`needed_ranges`'s robust margin protects) may break within ``horizon_s``: its length now or
    after ``horizon_s`` of constant-velocity flight, plus ``slack_m`` of prediction uncertainty, exceeds
    the range. The length of a pair on straight lines is convex in time, so the two ends bound it over
    the interval. False when the trackers have no link within range (the robust margin is the star's then
    and equals the network's)."""
    links = [e for e in edges if e[0] <= range_m]
    if not links:
        return False
    w, i, j = links[-1]
    if w + slack_m > range_m:
        return True
    dx = float(points[i, 0] - points[j, 0] + (vel_mps[i, 0] - vel_mps[j, 0]) * horizon_s)
    dy = float(points[i, 1] - points[j, 1] + (vel_mps[i, 1] - vel_mps[j, 1]) * horizon_s)
    return math.hypot(dx, dy) + slack_m > range_m


def needed_range_from_distances(dist: FloatArray, edges: list[tuple[float, int, int]],
                                mode: Mode) -> FloatArray:
    """:func:`needed_range_m` from the distances ``dist (N, ...)`` of each tracker to the candidates.

    ``edges`` are :func:`tracker_mst_edges` of the trackers (unused in single-hop mode). The tracker axis
    comes first so every per-tracker row is contiguous.
    """
    return needed_ranges(dist, edges, mode)[0]


def needed_ranges(dist: FloatArray, edges: list[tuple[float, int, int]], mode: Mode,
                  range_m: float | None = None, *,
                  star_robust: bool = False) -> tuple[FloatArray, FloatArray, FloatArray]:
    """``(R*, R*_robust, R*_guide)`` for candidates with tracker distances ``dist (N, ...)``.

    * ``R*``: the range the mode's network needs (module docstring).
    * ``R*_robust``: the range it would need if the trackers' weakest link failed: with ``k*`` the last
      MST edge that is a link (``w <= range_m``; the last MST edge without ``range_m``), ``min over
      k < k* of max(w_k, f_k)`` - the relay must then join the components that edge merged, the
      longer MST edges being no links anyway (conservative: a non-MST link across the split is
      ignored). A relay that keeps it within R survives the next tracker-tracker link to break; with no
      tracker link, and in single-hop mode, it is the star's ``max_i d_i``. With ``star_robust`` (for
      when a single-hop star is achievable at all) it is the star's range: a relay within R of every
      tracker survives any tracker links failing.
    * ``R*_guide = max(R*, g)`` with ``g = max over the components K of the trackers' own graph at range
      ``range_m`` of min_{i in K} d_i``. Where the network is connected (R* <= R) it equals R*; where it is
      not, it equals g, the distance still to cover to reach every component. R* alone is flat there (a
      tracker-tracker gap the relay is too far to bridge sets it), g is not: it points at the bridge.
      Without ``range_m``, ``R*_guide = R*``.
    """
    n = dist.shape[0]
    star: FloatArray = dist[0].copy() if n == 1 else np.maximum.reduce(dist, axis=0)
    if mode == "single" or n < 2:
        return star, star, star
    best = star.copy()
    robust = star
    bridge = star
    rows = [dist[i] for i in range(n)]  # min distance to each component, by root
    parent = list(range(n))

    def find(a: int) -> int:
        while parent[a] != a:
            a = parent[a]
        return a

    alive = set(range(n))
    links = [e for e, (w, _, _) in enumerate(edges) if range_m is None or w <= range_m]
    weakest = links[-1] if links else -1
    for e, (w, i, j) in enumerate(edges):
        if e == weakest:
            robust = best.copy()  # the levels before the weakest link merges: that link removed
        a, b = find(i), find(j)
        parent[b] = a
        rows[a] = np.minimum(rows[a], rows[b])
        alive.discard(b)
        f = rows[a] if len(alive) == 1 else np.maximum.reduce([rows[c] for c in alive])
        np.minimum(best, np.maximum(f, w), out=best)
        if range_m is not None and w <= range_m:
            bridge = f
    guide = best if range_m is None else np.maximum(best, bridge)
    return best, star if star_robust else robust, guide


def needed_range_m(trackers: FloatArray, candidates: FloatArray, mode: Mode) -> FloatArray:
    """Smallest radio range (m) connecting trackers (N, 2) with a relay at each candidate (M, 2): (M,)."""
    dist = np.hypot(candidates[None, :, 0] - trackers[:, None, 0],
                    candidates[None, :, 1] - trackers[:, None, 1])
    edges = tracker_mst_edges(trackers) if mode == "multi" else []
    return needed_range_from_distances(dist, edges, mode)


def network_runs_out(pos_m: FloatArray, vel_mps: FloatArray, range_m: float, mode: Mode,
                     horizon_s: float, step_s: float = 150.0) -> bool:
    """Whether the whole network runs out of slack within ``horizon_s``: some relay position connects the
    trackers at ``pos_m`` (N, 2) now (:func:`~companion.core.ideal.ideal_series`), but on their
    constant-velocity predictions (``vel_mps`` (N, 2)), checked every ``step_s``, none does at some lead
    (the lookahead's opt-in end game: what is left to gain then is mostly the network's own margin)."""
    if pos_m.shape[0] < 2 or horizon_s <= 0:
        return False
    n = max(1, math.ceil(horizon_s / step_s - 1e-9))
    leads = np.linspace(0.0, horizon_s, n + 1)
    feasible = ideal_series(pos_m[:, None, :] + vel_mps[:, None, :] * leads[None, :, None], range_m, mode)
    return bool(feasible[0] and not feasible[1:].all())
