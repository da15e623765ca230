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
"""

from __future__ import annotations

import math

import numpy as np

from companion.core.planner.base import FloatArray, Mode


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


def needed_range_from_distances(dist: FloatArray, edges: list[tuple[float, int, int]],
                                mode: Mode) -> FloatArray:
    """:func:`needed_range_m` from the distances ``dist (N, ...)`` of each tracker to the candidates.

    ``edges`` are :func:`tracker_mst_edges` of the trackers (unused in single-hop mode). The tracker axis
    comes first so every per-tracker row is contiguous.
    """
    return needed_ranges(dist, edges, mode)[0]


def needed_ranges(dist: FloatArray, edges: list[tuple[float, int, int]],
                  mode: Mode) -> tuple[FloatArray, FloatArray]:
    """``(R*, R*_star)``: the range the mode's network needs (see the module docstring), and the range a
    star through the relay needs (``max_i d_i``, equal to R* in single-hop mode)."""
    n = dist.shape[0]
    star: FloatArray = dist[0].copy() if n == 1 else np.maximum.reduce(dist, axis=0)
    if mode == "single" or n < 2:
        return star, star
    best = star.copy()
    rows = [dist[i] for i in range(n)]  # min distance to each component, by root
    parent = list(range(n))

    def find(a: int) -> int:
        while parent[a] != a:
            a = parent[a]
        return a

    alive = set(range(n))
    for w, i, j in edges:
        a, b = find(i), find(j)
        parent[b] = a
        rows[a] = np.minimum(rows[a], rows[b])
        alive.discard(b)
        f = rows[a] if len(alive) == 1 else np.maximum.reduce([rows[c] for c in alive])
        np.minimum(best, np.maximum(f, w), out=best)
    return best, star


def needed_range_m(trackers: FloatArray, candidates: FloatArray, mode: Mode) -> FloatArray:
    """Smallest radio range (m) connecting trackers (N, 2) with a relay at each candidate (M, 2): (M,)."""
    dist = np.hypot(candidates[None, :, 0] - trackers[:, None, 0],
                    candidates[None, :, 1] - trackers[:, None, 1])
    edges = tracker_mst_edges(trackers) if mode == "multi" else []
    return needed_range_from_distances(dist, edges, mode)
