"""Probability that a random graph with independent edges is connected (thesis 4.38), exactly.

Edge probabilities come as a symmetric (N, N) matrix; only the strict upper triangle is read (the diagonal
is ignored). Every method is exact up to floating-point rounding, and probabilities 0 and 1 are handled
exactly (products of ``1 - p``, no logarithms).

* :func:`connectivity_probability_enumeration` - the thesis's reference: every one of the 2^C(N,2) edge
  states (its state matrix S), summing the probabilities of the connected ones. N <= 7.
* :func:`connectivity_probability` - a dynamic programme over vertex subsets, O(3^N), vectorised by
  subset-size layers: ``conn(X) = 1 - sum_{T ⊊ X, min X in T} conn(T) Q(T, X \\ T)`` where Q(T, U) is the
  probability of no edge between T and U. N <= 12 (:func:`subset_dp`).
* Connected components of deterministic graphs (:func:`component_labels`, vectorised over a batch).

The planner's hot path, trackers plus one relay for M candidate relay positions at once, builds on these
in :mod:`companion.core.relay_connectivity`.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numpy.typing import ArrayLike, NDArray

from companion.errors import ParameterError

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

MAX_ENUMERATION_N = 7
MAX_DP_N = 12  # 3^12 = 531441 subset pairs (~40 MB of index arrays, built once per N)


def prob_matrix(name: str, p: ArrayLike) -> FloatArray:
    """Edge probabilities ``p`` (N, N) checked (square, in [0, 1]) and made symmetric from the upper
    triangle, zero diagonal; a ParameterError naming ``name`` otherwise."""
    a = np.asarray(p, dtype=np.float64)
    if a.ndim != 2 or a.shape[0] != a.shape[1]:
        raise ParameterError(name, f"expected a square (N, N) matrix, got shape {a.shape}")
    upper = np.triu(a, 1)
    if not (upper.min(initial=0.0) >= 0.0 and upper.max(initial=0.0) <= 1.0):  # NaN fails both
        raise ParameterError(name, "edge probabilities must lie in [0, 1] (NaN is not allowed)")
    out: FloatArray = upper + upper.T  # symmetric from the upper triangle, zero diagonal
    return out


def component_labels(adjacency: ArrayLike) -> IntArray:
    """Connected-component labels of graphs ``adjacency`` (..., N, N) bool: each vertex gets the smallest
    vertex index of its component (so equal label rows mean equal partitions). Vectorised over the batch."""
    adj = np.asarray(adjacency, dtype=bool)
    n = adj.shape[-1]
    adj = adj | adj.swapaxes(-1, -2) | np.eye(n, dtype=bool)
    labels = np.broadcast_to(np.arange(n, dtype=np.int64), adj.shape[:-1]).copy()
    for _ in range(n):
        new = np.where(adj, labels[..., None, :], n).min(axis=-1)
        if np.array_equal(new, labels):
            break
        labels = new
    return labels


def partition_groups(labels: IntArray) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """Group the rows of ``labels`` (B, N) (from :func:`component_labels`) by partition.

    Returns ``(first, inverse)``: the index of one row of each distinct partition, and for each row the
    number of its partition. Rows are packed into one integer when N^N fits in int64 (N <= 15).
    """
    n = labels.shape[1]
    if n <= 15:
        code = labels @ (np.int64(n) ** np.arange(n, dtype=np.int64))
        _, first, inverse = np.unique(code, return_index=True, return_inverse=True)
    else:
        _, first, inverse = np.unique(labels, axis=0, return_index=True, return_inverse=True)
    return first, inverse.ravel()


def components(adjacency: ArrayLike) -> list[NDArray[np.intp]]:
    """Vertex index arrays of the connected components of one graph (N, N) bool, by smallest member."""
    labels = component_labels(adjacency)
    if labels.ndim != 1:
        raise ParameterError("adjacency", f"expected one (N, N) matrix, got shape {np.shape(adjacency)}")
    return [np.flatnonzero(labels == lab) for lab in np.unique(labels)]


def is_connected(adjacency: ArrayLike) -> bool:
    """Whether one graph (N, N) bool is connected (the empty graph and a single vertex are)."""
    labels = component_labels(adjacency)
    return bool(np.all(labels == 0))


def connectivity_probability_enumeration(p: ArrayLike) -> float:
    """Thesis (4.38): sum over all 2^C(N,2) edge states of the connected ones' probabilities. N <= 7."""
    a = prob_matrix("p", p)
    n = a.shape[0]
    if n > MAX_ENUMERATION_N:
        raise ParameterError("p", f"enumeration is limited to N <= {MAX_ENUMERATION_N}, got N = {n}")
    if n <= 1:
        return 1.0
    iu, ju = np.triu_indices(n, k=1)
    weights = np.ones(1)
    for pe in a[iu, ju]:  # state bit k <=> edge k present
        weights = np.concatenate([weights * (1.0 - pe), weights * pe])
    states = np.arange(weights.size, dtype=np.int64)
    nbr = np.zeros((n, weights.size), dtype=np.uint8)  # neighbour bitmask of each vertex in each state
    for k, (i, j) in enumerate(zip(iu, ju, strict=True)):
        bit = ((states >> k) & 1).astype(np.uint8)
        nbr[i] |= bit << np.uint8(j)
        nbr[j] |= bit << np.uint8(i)
    reach = np.ones(weights.size, dtype=np.uint8)  # vertices reached from vertex 0
    for _ in range(n - 1):
        for v in range(n):
            reach |= np.where((reach >> np.uint8(v)) & 1, nbr[v], 0).astype(np.uint8)
    return float(weights[reach == (1 << n) - 1].sum())


@dataclass(frozen=True)
class _Plan:
    """Index arrays of the subset DP for N vertices, built once per N.

    Pairs (T, U): disjoint, U non-empty, and the smallest vertex of X = T | U lies in T.
    """

    n: int
    t_mask: IntArray
    u_mask: IntArray
    q_layers: tuple[tuple[IntArray, IntArray, IntArray], ...]  # per |U|: pair ids, parent slot, low vertex
    x_layers: tuple[tuple[IntArray, IntArray, IntArray], ...]  # per |X|: X masks, pair ids, X slot of pair


@lru_cache(maxsize=16)
def _plan(n: int) -> _Plan:
    codes = np.arange(3**n, dtype=np.int64)
    t_all = np.zeros(codes.size, dtype=np.int64)
    u_all = np.zeros(codes.size, dtype=np.int64)
    rest = codes.copy()
    for v in range(n):  # base-3 digit v of the code: 0 outside X, 1 in U, 2 in T
        digit = rest % 3
        rest //= 3
        t_all |= (digit == 2).astype(np.int64) << v
        u_all |= (digit == 1).astype(np.int64) << v
    x_all = t_all | u_all
    low_x = x_all & -x_all
    keep = (u_all != 0) & ((low_x & t_all) != 0)
    pair_of_code = np.full(3**n, -1, dtype=np.int64)
    pair_of_code[keep] = np.arange(int(keep.sum()))
    t_mask, u_mask, code = t_all[keep], u_all[keep], codes[keep]
    low_u = u_mask & -u_mask
    low_vertex = np.bitwise_count(low_u - 1).astype(np.int64)  # bitwise_count gives uint8
    parent = pair_of_code[code - 3**low_vertex]  # U minus its lowest vertex; -1 when that leaves U empty
    size_u, size_x = (
        np.bitwise_count(u_mask).astype(np.int64),
        np.bitwise_count(t_mask | u_mask).astype(np.int64),
    )
    q_layers = []
    for k in range(1, n):
        ids = np.flatnonzero(size_u == k)
        q_layers.append((ids, parent[ids] + 1, low_vertex[ids]))  # slot 0 of the Q buffer holds 1.0
    x_layers = []
    all_x = np.arange(1 << n, dtype=np.int64)
    pop_x = np.bitwise_count(all_x).astype(np.int64)
    for k in range(1, n + 1):
        xs = all_x[pop_x == k]
        ids = np.flatnonzero(size_x == k)
        slot = np.searchsorted(xs, t_mask[ids] | u_mask[ids])
        x_layers.append((xs, ids, slot))
    return _Plan(n, t_mask, u_mask, tuple(q_layers), tuple(x_layers))


def _no_edge_tables(a: FloatArray) -> FloatArray:
    """q[v, S] = probability that vertex v has no edge into vertex set S (bitmask), for all S."""
    n = a.shape[0]
    miss = 1.0 - a
    np.fill_diagonal(miss, 1.0)
    q = np.ones((n, 1 << n))
    for b in range(n):
        q[:, 1 << b : 2 << b] = q[:, : 1 << b] * miss[:, b, None]
    return q


def subset_dp(a: FloatArray, want_signed: bool) -> tuple[FloatArray, FloatArray | None, FloatArray]:
    """conn(X) for every vertex subset X; optionally s(X) = E[(-1)^(number of components of G[X])].

    Returns (conn, s, q) with conn and s indexed by bitmask and q from :func:`_no_edge_tables`.
    """
    n = a.shape[0]
    plan = _plan(n)
    q = _no_edge_tables(a)
    qbuf = np.ones(plan.t_mask.size + 1)  # Q(T, U) per pair, at slot pair + 1
    for ids, parent_slot, low in plan.q_layers:
        qbuf[ids + 1] = q[low, plan.t_mask[ids]] * qbuf[parent_slot]
    qp = qbuf[1:]
    conn = np.zeros(1 << n)
    s = np.zeros(1 << n) if want_signed else None
    if s is not None:
        s[0] = 1.0
    for xs, ids, slot in plan.x_layers:
        lost = conn[plan.t_mask[ids]] * qp[ids]  # P(component of min X is exactly T)
        conn[xs] = 1.0 - np.bincount(slot, weights=lost, minlength=xs.size)
        if s is not None:
            signed = np.bincount(slot, weights=lost * s[plan.u_mask[ids]], minlength=xs.size)
            s[xs] = -(conn[xs] + signed)
    return conn, s, q


def connectivity_probability(p: ArrayLike) -> float:
    """Exact probability that the graph with independent edge probabilities ``p`` (N, N) is connected.

    Subset dynamic programme, O(3^N) work in numpy layers; N <= 12 (N = 11: ~90k subset pairs).
    """
    a = prob_matrix("p", p)
    n = a.shape[0]
    if n > MAX_DP_N:
        raise ParameterError("p", f"the subset DP is limited to N <= {MAX_DP_N}, got N = {n}")
    if n <= 1:
        return 1.0
    conn, _, _ = subset_dp(a, want_signed=False)
    return float(np.clip(conn[-1], 0.0, 1.0))
