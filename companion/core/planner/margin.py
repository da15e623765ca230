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

from functools import lru_cache

import numpy as np
from numpy.typing import NDArray

from companion.core.planner.base import FloatArray, Mode


@lru_cache(maxsize=32)
def _triu(n: int) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    iu, ju = np.triu_indices(n, k=1)
    return iu, ju


def tracker_mst_edges(points: FloatArray) -> list[tuple[float, int, int]]:
    """Kruskal's MST edges ``(length_m, i, j)`` of the complete graph on ``points`` (N, 2), ascending."""
    n = points.shape[0]
    if n < 2:
        return []
    iu, ju = _triu(n)
    w = np.hypot(points[iu, 0] - points[ju, 0], points[iu, 1] - points[ju, 1])
    parent = list(range(n))

    def find(a: int) -> int:
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    edges: list[tuple[float, int, int]] = []
    for e in np.argsort(w, kind="stable"):
        a, b = find(int(iu[e])), find(int(ju[e]))
        if a != b:
            parent[b] = a
            edges.append((float(w[e]), int(iu[e]), int(ju[e])))
            if len(edges) == n - 1:
                break
    return edges


def needed_range_from_distances(dist: FloatArray, edges: list[tuple[float, int, int]],
                                mode: Mode) -> FloatArray:
    """:func:`needed_range_m` from the distances ``dist (N, ...)`` of each tracker to the candidates.

    ``edges`` are :func:`tracker_mst_edges` of the trackers (unused in single-hop mode). The tracker axis
    comes first so every per-tracker row is contiguous.
    """
    n = dist.shape[0]
    best: FloatArray = dist[0].copy() if n == 1 else np.maximum.reduce(dist, axis=0)
    if mode == "single" or n < 2:
        return best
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
    return best


def needed_range_m(trackers: FloatArray, candidates: FloatArray, mode: Mode) -> FloatArray:
    """Smallest radio range (m) connecting trackers (N, 2) with a relay at each candidate (M, 2): (M,)."""
    dist = np.hypot(candidates[None, :, 0] - trackers[:, None, 0],
                    candidates[None, :, 1] - trackers[:, None, 1])
    edges = tracker_mst_edges(trackers) if mode == "multi" else []
    return needed_range_from_distances(dist, edges, mode)
