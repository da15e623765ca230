"""Coverage upper bounds that rule placement cells, pairs and triples out of a coverage threshold.

Used by the lexicographic solve (:mod:`companion.ilp.coverage`): once the best weighted coverage C* is
proven, the second stage only looks at placements covering >= C*, and any cell set that cannot be part of
such a placement may be forbidden. Everything here is exact (valid inequalities, no optimum is cut off).

Coverage f(S) = sum of the weights of the cells some drone of S covers is *submodular*: the gain of adding
a drone l to a set S, f_S(l) = f(S + l) - f(S), never grows when S grows. Hence for any placement P of N
drones containing a set K (|K| = k):

    f(P) <= f(K) + sum over the N - k drones l of P \\ K of f_K(l)
         <= f(K) + (sum of the N - k largest f_K(l) over the cells l not in K that may still hold a drone).

With ``M[i, j, l] = f_{i,j}(l)`` (the gain of l over the pair; one (N_G, N_G, N_G) tensor made by matrix
products) and f_{i,j,k}(l) <= min(M[i,j,l], M[i,k,l], M[j,k,l]):

* a cell i whose bound (K = {i}) is below the threshold holds no drone (``x_i = 0``);
* a pair (only with at most :data:`MAX_TENSOR_CELLS` live cells) whose bound is below it gets
  ``x_i + x_j <= 1``;
* a triple (N >= 3) gets ``x_i + x_j + x_k <= 2``.

A hop limit t sharpens all three (``near``): two drones of a placement whose network has diameter <= t sit
at most t hops apart on the full site graph (a path through drones is a path of sites), so cells further
apart conflict outright and only cells near every member of K count as the drones l that complete it.
How small the diameter must be follows from the total hops: :func:`max_diameter` (a Wiener-index bound).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from companion.ilp.grid import BoolArray, FloatArray, IntArray

#: Pair and triple conflicts are looked for only up to this many live placement cells (the gain tensor
#: has N_G^3 entries and costs N_G^3 N_g to fill); above it only single cells are ruled out.
MAX_TENSOR_CELLS = 120
#: Integer-weight thresholds are lowered by this much (coverage values are integers; float noise).
TOL = 1e-6


@dataclass(frozen=True, slots=True)
class Conflicts:
    """Cells, pairs and triples (global placement-cell indices) that cannot reach the threshold."""

    threshold: float
    alive: BoolArray  #: (N_G,) cells that may hold a drone
    pairs: tuple[tuple[int, int], ...]
    triples: tuple[tuple[int, int, int], ...]


@dataclass(frozen=True, eq=False)
class Restriction:
    """Second stage of the lexicographic solve: weighted coverage >= ``min_coverage``, and the cells,
    pairs and triples of ``conflicts`` (which cannot reach it, :mod:`companion.ilp.bounds`) excluded."""

    min_coverage: float
    conflicts: Conflicts


def _top_sum(gains: FloatArray, count: int) -> FloatArray:
    """Sum of the ``count`` largest values along the last axis (-inf entries mean 'not allowed')."""
    if count <= 0:
        return np.zeros(gains.shape[:-1])
    count = min(count, gains.shape[-1])
    part = -np.partition(-gains, count - 1, axis=-1)[..., :count]
    return np.asarray(np.where(np.isfinite(part), part, 0.0).sum(axis=-1), dtype=float)


def coverage_conflicts(
    cover: BoolArray,
    weights: FloatArray,
    n_drones: int,
    threshold: float,
    near: BoolArray | None = None,
) -> Conflicts:
    """Cells/pairs/triples that no placement of ``n_drones`` with coverage >= ``threshold`` contains.

    ``cover`` is A (N_G, N_g), ``weights`` the N_g cell weights (>= 0). ``near`` (N_G, N_G) bool, optional:
    which cells may hold drones of one placement together (e.g. site-graph hop distance <= t); pairs not
    near conflict, and completions are drawn from cells near every member.
    """
    a = cover.astype(float)
    aw = a * weights
    single = aw.sum(axis=1)
    b = 1.0 - a
    # gain[i, l] = f_{i}(l); pair_gain[i, j, l] = f_{i,j}(l)
    gain = aw @ b.T  # gain[l, i]: weight of l's cells outside i's disc
    gain = gain.T.copy()
    np.fill_diagonal(gain, -np.inf)
    if near is not None:
        gain = np.where(near, gain, -np.inf)
    thr = threshold - TOL
    alive = single + _top_sum(gain, n_drones - 1) >= thr
    idx = np.flatnonzero(alive)
    if n_drones < 2 or idx.size < 2:
        return Conflicts(threshold, alive, (), ())
    sub_b = b[idx]
    sub_aw = aw[idx]
    k = idx.size
    if k > MAX_TENSOR_CELLS:
        return Conflicts(threshold, alive, (), ())
    # pair_gain[i, j, l] = f_{i,j}(l): l's weight outside the discs of i and j
    pair_gain = np.stack([(sub_b[i] * sub_b) @ sub_aw.T for i in range(k)])
    apart = np.zeros((k, k), dtype=bool)
    if near is not None:
        close = near[np.ix_(idx, idx)]
        apart = ~close
        pair_gain = np.where(close[:, None, :] & close[None, :, :], pair_gain, -np.inf)
    for i in range(k):  # l must differ from i and j, and i from j
        pair_gain[i, :, i] = -np.inf
        pair_gain[:, i, i] = -np.inf
        pair_gain[i, i, :] = -np.inf
    eye = np.eye(k, dtype=bool)
    pair_value = single[idx][:, None] + gain[np.ix_(idx, idx)]  # f({i, j}) = f(i) + f_i(j)
    conflict = (pair_value + _top_sum(pair_gain, n_drones - 2) < thr) | apart
    conflict &= ~eye
    # a cell in conflict with i (or j) cannot join them: drop it from the pair's candidates, then re-test
    masked = np.where(conflict[:, None, :] | conflict[None, :, :], -np.inf, pair_gain)
    conflict |= (pair_value + _top_sum(masked, n_drones - 2) < thr) & ~eye
    iu, ju = np.nonzero(np.triu(conflict, 1))
    pairs = tuple((int(idx[i]), int(idx[j])) for i, j in zip(iu, ju, strict=True))
    triples: list[tuple[int, int, int]] = []
    if n_drones >= 3:
        for i in range(k):
            for j in range(i + 1, k):
                if conflict[i, j]:
                    continue
                ks = np.arange(j + 1, k)
                ks = ks[~conflict[i, ks] & ~conflict[j, ks]]
                if ks.size == 0:
                    continue
                value = pair_value[i, j] + pair_gain[i, j, ks]  # f({i, j, k}) = f({i, j}) + f_{i,j}(k)
                rest = np.minimum(np.minimum(pair_gain[i, j][None, :], pair_gain[i, ks]), pair_gain[j, ks])
                rest[np.arange(ks.size), ks] = -np.inf
                bad = conflict[i] | conflict[j]
                rest = np.where(bad[None, :] | conflict[ks], -np.inf, rest)
                hit = ks[value + _top_sum(rest, n_drones - 3) < thr]
                triples.extend((int(idx[i]), int(idx[j]), int(idx[kk])) for kk in hit)
    return Conflicts(threshold, alive, pairs, tuple(triples))


def _image(points_m: FloatArray, axis: int, mirror_m: float) -> IntArray | None:
    """Permutation mapping each point to its mirror image across ``axis = mirror_m / 2`` (None if some
    image is not a point of the set)."""
    key = {tuple(np.round(p, 3)): i for i, p in enumerate(points_m)}
    img = points_m.copy()
    img[:, axis] = mirror_m - img[:, axis]
    out = [key.get(tuple(np.round(p, 3))) for p in img]
    if any(i is None for i in out):
        return None
    return np.array(out, dtype=np.int64)


def mirror_halves(
    sites_m: FloatArray, cover_m: FloatArray, weights: FloatArray, extent_m: tuple[float, float]
) -> list[tuple[IntArray, IntArray]]:
    """Symmetry breaking for the map's mirror symmetries: (low half, high half) site indices per axis.

    A mirror across the map's centre line (x = w/2 or y = l/2) is a symmetry of the instance when it maps
    the placement sites and the coverage cells onto themselves and keeps every weight (distances, hence
    A and E, are preserved). For each such axis, ``sum_{low} x >= sum_{high} x`` is valid: a placement or
    its mirror image satisfies it, the two mirrors commute and each leaves the other's counts unchanged,
    so some optimal placement satisfies all of these rows at once.
    """
    out: list[tuple[IntArray, IntArray]] = []
    for axis in (0, 1):
        mirror = extent_m[axis]
        site_img = _image(sites_m, axis, mirror)
        cover_img = _image(cover_m, axis, mirror)
        if site_img is None or cover_img is None or not np.array_equal(weights[cover_img], weights):
            continue
        c = sites_m[:, axis]
        low = np.flatnonzero(c < 0.5 * mirror - 1e-6)
        high = np.flatnonzero(c > 0.5 * mirror + 1e-6)
        if low.size:
            out.append((low, high))
    return out


def _wiener_lower_bound(n: int, diameter: int) -> int:
    """A lower bound on the Wiener index (sum of hop distances over unordered pairs) of a connected graph
    with ``n`` nodes and diameter ``diameter`` (1 <= diameter <= n - 1).

    Take a shortest path p_0..p_D between two nodes D apart: its pairs sum to D (D + 1) (D + 2) / 6. Any
    other node v has d(v, p_i) >= 1 and, by the triangle inequality, d(v, p_i) + d(v, p_{D-i}) >= D - 2i,
    so its distances to the path sum to at least sum_{i < D/2} max(2, D - 2i) (+1 for the middle node
    when D is even). Pairs of off-path nodes are >= 1 apart.
    """
    d = diameter
    path = d * (d + 1) * (d + 2) // 6
    off = sum(max(2, d - 2 * i) for i in range((d + 1) // 2)) + (1 if d % 2 == 0 else 0)
    rest = n - d - 1
    return path + rest * off + rest * (rest - 1) // 2


def max_diameter(n_drones: int, total_hops: float) -> int:
    """The largest network diameter (in hops) a connected placement of ``n_drones`` can have when its total
    hops H (ordered pairs, = 2 x the Wiener index) is at most ``total_hops``; 0 when none can.

    >>> max_diameter(4, 20), max_diameter(4, 18), max_diameter(4, 12), max_diameter(4, 11)
    (3, 2, 1, 0)
    """
    if n_drones < 2:
        return 0
    ok = [d for d in range(1, n_drones) if 2 * _wiener_lower_bound(n_drones, d) <= total_hops + 1e-9]
    return max(ok, default=0)
