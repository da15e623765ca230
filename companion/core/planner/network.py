"""Exact fast paths for the planner's multi-hop connection probability (4.38).

The general functions live in :mod:`companion.core.link` and :mod:`companion.core.relay_connectivity`; a
planning cycle calls them once per tree level, and most of the time every link is certain (probability
exactly 0 or 1: ``d + r_i + r_j <= R`` or ``d >= R + r_i + r_j``). These wrappers handle that case without
their general machinery, exactly:

* :func:`tracker_links` computes only the fractional tracker-tracker pairs with
  :func:`~companion.core.link.tracker_link_probability`, the certain ones by the same inequalities.
* :func:`network_probability`: when no tracker-tracker link is fractional the trackers' graph is fixed,
  and the network (trackers + relay) is connected iff the relay links into each component K of it:
  ``prod_K (1 - prod_{i in K} (1 - p_rt[:, i]))`` (the relay links are independent). Components are
  memoised by the graph's edge pattern. Otherwise it defers to
  :func:`~companion.core.relay_connectivity.relay_connectivity_probability`.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from numpy.typing import NDArray

from companion.core.link import tracker_link_probability
from companion.core.planner.base import FloatArray
from companion.core.relay_connectivity import relay_connectivity_probability


@lru_cache(maxsize=32)
def upper_pairs(n: int) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """Index arrays (i, j) of the N(N-1)/2 pairs i < j, in ``numpy.triu_indices`` order (cached)."""
    iu, ju = np.triu_indices(n, k=1)
    return iu, ju


_triu = upper_pairs


def tracker_links(pos_m: FloatArray, radius_m: FloatArray, range_m: float) -> FloatArray:
    """Symmetric (N, N) tracker-tracker link probabilities (4.35)-(4.37); diagonal 1."""
    out: FloatArray = tracker_links_many(pos_m[None], radius_m, range_m)[0]
    return out


def tracker_links_many(pos_m: FloatArray, radius_m: FloatArray, range_m: float) -> FloatArray:
    """(K, N, N) tracker-tracker link probabilities for K configurations ``pos_m (K, N, 2)`` at once.

    The fractional pairs of every configuration go to one call of the quadrature.
    """
    k, n = pos_m.shape[0], pos_m.shape[1]
    iu, ju = _triu(n)
    d = np.hypot(pos_m[:, iu, 0] - pos_m[:, ju, 0], pos_m[:, iu, 1] - pos_m[:, ju, 1])  # (K, pairs)
    rs = (radius_m[iu] + radius_m[ju])[None, :]
    one = d + rs <= range_m
    e = one.astype(np.float64)
    frac = ~one & (d < range_m + rs)
    if frac.any():
        ri = np.broadcast_to(radius_m[iu], d.shape)[frac]
        rj = np.broadcast_to(radius_m[ju], d.shape)[frac]
        e[frac] = tracker_link_probability(d[frac], range_m, ri, rj)
    out = np.broadcast_to(np.eye(n), (k, n, n)).copy()
    out[:, iu, ju] = e
    out[:, ju, iu] = e
    return out


@lru_cache(maxsize=4096)
def _components(n: int, edges: bytes) -> tuple[tuple[int, ...], ...]:
    """Components (by smallest member) of the graph on n vertices with upper-triangle edge flags."""
    iu, ju = _triu(n)
    parent = list(range(n))

    def find(a: int) -> int:
        while parent[a] != a:
            a = parent[a]
        return a

    for k, flag in enumerate(edges):
        if flag:
            a, b = find(int(iu[k])), find(int(ju[k]))
            if a != b:
                parent[max(a, b)] = min(a, b)
    groups: dict[int, list[int]] = {}
    for v in range(n):
        groups.setdefault(find(v), []).append(v)
    return tuple(tuple(g) for _, g in sorted(groups.items()))


@lru_cache(maxsize=8192)
def joined(n: int, edges: bytes, relay: bytes) -> bool:
    """Deterministic connectivity: trackers with pair links flagged in ``edges`` (upper-triangle order, one
    byte per pair) plus a relay linked to the trackers flagged in ``relay`` (one byte each) form one
    connected network iff the relay reaches every component of the trackers' graph."""
    return all(any(relay[i] for i in comp) for comp in _components(n, edges))


#: Largest number of fractional tracker-tracker links enumerated here (2^m deterministic graphs).
MAX_ENUMERATED = 4


def network_probability(p_tt: FloatArray, p_rt: FloatArray) -> FloatArray:
    """Probability (M,) that trackers + relay are connected, for M relay candidates (exact).

    With m <= :data:`MAX_ENUMERATED` fractional tracker-tracker links, sums over their 2^m states the
    state's probability times the relay's chance of linking into every component of that (deterministic)
    tracker graph; beyond, :func:`~companion.core.relay_connectivity.relay_connectivity_probability`.
    """
    n = p_tt.shape[0]
    m_cand = p_rt.shape[0]
    if n == 0:
        return np.ones(m_cand)
    iu, ju = _triu(n)
    e = p_tt[iu, ju]
    frac = np.flatnonzero((e > 0.0) & (e < 1.0))
    if frac.size > MAX_ENUMERATED:
        return relay_connectivity_probability(p_tt, p_rt)
    base = (e == 1.0).astype(np.uint8)
    if frac.size == 0 and m_cand == 1:
        row = p_rt[0]
        if np.all((row == 0.0) | (row == 1.0)):  # everything certain: a memoised graph test
            return np.array([1.0 if joined(n, base.tobytes(), (row == 1.0).tobytes()) else 0.0])
    hit: dict[tuple[int, ...], FloatArray] = {}

    def joins(comp: tuple[int, ...]) -> FloatArray:
        h = hit.get(comp)
        if h is None:
            if len(comp) == 1:
                h = p_rt[:, comp[0]]
            else:
                miss = 1.0 - p_rt[:, comp[0]]
                for i in comp[1:]:
                    miss = miss * (1.0 - p_rt[:, i])
                h = 1.0 - miss
            hit[comp] = h
        return h

    total: FloatArray | None = None
    for state in range(1 << frac.size):
        flags = base.copy()
        weight = 1.0
        for b, edge in enumerate(frac):
            if (state >> b) & 1:
                flags[edge] = 1
                weight *= float(e[edge])
            else:
                weight *= 1.0 - float(e[edge])
        prod: FloatArray | None = None
        for comp in _components(n, flags.tobytes()):
            h = joins(comp)
            prod = h * weight if prod is None else prod * h
        assert prod is not None
        total = prod if total is None else total + prod
    assert total is not None
    out: FloatArray = np.clip(total, 0.0, 1.0) if frac.size else total
    return out
