"""Probability that a random graph with independent edges is connected (thesis 4.38), exactly.

Edge probabilities come as a symmetric (N, N) matrix; only the strict upper triangle is read (the diagonal
is ignored). Every method is exact up to floating-point rounding, and probabilities 0 and 1 are handled
exactly (products of ``1 - p``, no logarithms).

* :func:`connectivity_probability_enumeration` - the thesis's reference: every one of the 2^C(N,2) edge
  states (its state matrix S), summing the probabilities of the connected ones. N <= 7.
* :func:`connectivity_probability` - a dynamic programme over vertex subsets, O(3^N), vectorised by
  subset-size layers: ``conn(X) = 1 - sum_{T ⊊ X, min X in T} conn(T) Q(T, X \\ T)`` where Q(T, U) is the
  probability of no edge between T and U. N <= 12.
* :func:`relay_connectivity_probability` - the planner's hot path: trackers plus one relay, for M
  candidate relay positions at once; see its docstring for the two exact methods and how one is picked.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from companion.errors import ParameterError

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

MAX_ENUMERATION_N = 7
MAX_DP_N = 12  # 3^12 = 531441 subset pairs (~40 MB of index arrays, built once per N)
_ENUM_MAX_FRACTIONAL_EDGES = 10  # method "enumerate" lists 2^m tracker-edge states: m <= 10
_CHUNK_ELEMENTS = 1 << 18  # inclusion-exclusion evaluates candidates in blocks of ~2 MB
_AUTO_ENUM_MAX_FRACTIONAL_EDGES = 6  # "auto" considers enumerating only up to 2^6 states


def _prob_matrix(name: str, p: ArrayLike) -> FloatArray:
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
    a = _prob_matrix("p", p)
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


def _subset_dp(a: FloatArray, want_signed: bool) -> tuple[FloatArray, FloatArray | None, FloatArray]:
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
    a = _prob_matrix("p", p)
    n = a.shape[0]
    if n > MAX_DP_N:
        raise ParameterError("p", f"the subset DP is limited to N <= {MAX_DP_N}, got N = {n}")
    if n <= 1:
        return 1.0
    conn, _, _ = _subset_dp(a, want_signed=False)
    return float(np.clip(conn[-1], 0.0, 1.0))


Method = Literal["auto", "enumerate", "inclusion_exclusion"]


def _partitions(a: FloatArray) -> tuple[IntArray, FloatArray]:
    """Distinct component partitions of the random tracker graph with their probabilities.

    Enumerates the 2^m states of the m fractional edges (edges with p = 1 are always present, p = 0
    never). Returns (labels (P, N) as in :func:`component_labels`, probabilities (P,)).
    """
    n = a.shape[0]
    iu, ju = np.triu_indices(n, k=1)
    pe = a[iu, ju]
    frac = (pe > 0.0) & (pe < 1.0)
    fi, fj = iu[frac], ju[frac]
    weights = np.ones(1)
    for p in pe[frac]:
        weights = np.concatenate([weights * (1.0 - p), weights * p])
    states = np.arange(weights.size, dtype=np.int64)
    adj = np.zeros((weights.size, n, n), dtype=bool)
    adj[:, iu[pe == 1.0], ju[pe == 1.0]] = True
    adj[:, fi, fj] = ((states[:, None] >> np.arange(fi.size)) & 1).astype(bool)
    labels = component_labels(adj)
    if weights.size == 1:
        return labels, weights
    first, inverse = partition_groups(labels)
    probs: FloatArray = np.bincount(inverse, weights=weights, minlength=first.size).astype(np.float64)
    return labels[first], probs


def _blocks_of(labels: IntArray) -> list[list[int]]:
    """Per partition (row of labels), its blocks as vertex bitmasks."""
    n = labels.shape[1]
    same = labels[:, :, None] == labels[:, None, :]  # (P, N, N)
    masks = same @ (np.int64(1) << np.arange(n, dtype=np.int64))  # (P, N): mask of each vertex's block
    roots = labels == np.arange(n)
    return [masks[k, roots[k]].tolist() for k in range(labels.shape[0])]


def _relay_by_partitions(xt: FloatArray, blocks: list[list[int]], w: FloatArray) -> FloatArray:
    """Given the tracker graph, the network is connected iff the relay links into every component.

    ``xt`` is p_rt transposed, (N, M), so each tracker's column is contiguous; blocks are bitmasks.
    """
    hit: dict[int, FloatArray] = {}
    miss: dict[int, FloatArray] = {}
    total = np.zeros(xt.shape[1])
    for part, weight in zip(blocks, w, strict=True):
        prod = None
        for block in part:
            if block not in hit:
                members = [i for i in range(xt.shape[0]) if block >> i & 1]
                if len(members) == 1:
                    hit[block] = xt[members[0]]
                else:
                    for i in members:
                        if i not in miss:
                            miss[i] = 1.0 - xt[i]
                    none = miss[members[0]] * miss[members[1]]
                    for i in members[2:]:
                        none *= miss[i]
                    hit[block] = 1.0 - none
            prod = hit[block] * weight if prod is None else prod * hit[block]
        if prod is not None:
            total += prod
    return total


def _relay_coefficients(a: FloatArray) -> FloatArray:
    """c[A] = P(network connected | the relay links to exactly the tracker set A), for all bitmasks A.

    Inclusion-exclusion over the components lying outside A: with B = V \\ A,
    ``c[A] = sum over X ⊆ B of Q(X, V \\ X) * s(X)``, s(X) = E[(-1)^(components of G[X])] from the subset
    DP, then a subset-sum (zeta) transform over B. Exact; O(3^N).
    """
    n = a.shape[0]
    _, s, q = _subset_dp(a, want_signed=True)
    assert s is not None
    full = (1 << n) - 1
    subsets = np.arange(1 << n)
    outside = ((subsets[None, :] >> np.arange(n)[:, None]) & 1) == 0  # (n, 2^n): v not in X
    cut = np.prod(np.where(outside, q[:, subsets], 1.0), axis=0)  # Q(X, V \ X)
    z = cut * s
    for b in range(n):
        view = z.reshape(-1, 2, 1 << b)
        view[:, 1, :] += view[:, 0, :]
    out: FloatArray = np.clip(z[full ^ subsets], 0.0, 1.0)
    return out


def _relay_by_coefficients(x: FloatArray, c: FloatArray) -> FloatArray:
    """Evaluate the multilinear form sum_A c[A] prod_{i in A} x_i prod_{i not in A} (1 - x_i).

    Relay links at exactly 0 or 1 select a slice of c; only the f fractional ones branch. Per group of
    candidates with the same f: gather the 2^f coefficients, then contract one fractional axis at a
    time, ~3 * 2^f operations per candidate.
    """
    m, n = x.shape
    bits = np.int64(1) << np.arange(n, dtype=np.int64)
    base = (x == 1.0) @ bits
    fmask = ((x > 0.0) & (x < 1.0)) @ bits
    nfrac = np.bitwise_count(fmask)
    out = np.empty(m)
    for f in np.flatnonzero(np.bincount(nfrac, minlength=n + 1)):
        rows_f = np.flatnonzero(nfrac == f)
        if f == 0:
            out[rows_f] = c[base[rows_f]]
            continue
        step = max(1, _CHUNK_ELEMENTS >> int(f))  # keep the (rows, 2^f) work arrays in cache
        for start in range(0, rows_f.size, step):
            rows = rows_f[start : start + step]
            rest = fmask[rows]
            masks = base[rows, None]
            xf = np.empty((rows.size, f))
            for k in range(f):  # index bit k of the 2^f axis <=> the k-th lowest fractional column linked
                low = rest & -rest
                rest = rest ^ low
                xf[:, k] = x[rows, np.bitwise_count(low - 1)]
                masks = np.concatenate([masks, masks | low[:, None]], axis=1)
            vals = c[masks]
            for k in range(f - 1, -1, -1):
                half = 1 << k
                xk = xf[:, k, None]
                vals = vals[:, :half] + xk * (vals[:, half:] - vals[:, :half])
            out[rows] = vals[:, 0]
    return out


def _contract_certain_edges(a: FloatArray, x: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Merge trackers joined by p = 1 paths into super-vertices (an exact reduction).

    A super-edge exists iff one of its member pairs' edges does, ``1 - prod (1 - p_ij)``; the relay
    reaches a super-vertex iff it reaches one member, ``1 - prod (1 - x_i)``. Edges stay independent.
    """
    labels = component_labels(a == 1.0)
    is_root = labels == np.arange(labels.size)
    if np.all(is_root):
        return a, x
    order = np.argsort(labels, kind="stable")
    starts = np.flatnonzero(np.r_[True, np.diff(labels[order]) != 0])
    miss_rows = np.multiply.reduceat((1.0 - a)[order], starts, axis=0)  # (k, N)
    miss = np.multiply.reduceat(miss_rows[:, order], starts, axis=1)  # (k, k)
    a2: FloatArray = 1.0 - miss
    np.fill_diagonal(a2, 0.0)
    x2: FloatArray = 1.0 - np.multiply.reduceat((1.0 - x)[:, order], starts, axis=1)
    sizes = np.diff(np.r_[starts, labels.size])
    single = np.flatnonzero(sizes == 1)
    x2[:, single] = x[:, order[starts[single]]]  # keep lone trackers' probabilities bit for bit
    return a2, x2


def relay_connectivity_probability(p_tt: ArrayLike, p_rt: ArrayLike, method: Method = "auto") -> FloatArray:
    """Probability that N trackers plus the relay form a connected network, for M relay candidates.

    ``p_tt`` (N, N): tracker-tracker link probabilities (upper triangle read), shared by all candidates.
    ``p_rt`` (M, N): relay-tracker link probabilities of each candidate. Returns (M,) in [0, 1].

    First, trackers joined by certain (p = 1) tracker links are contracted into super-vertices, an exact
    reduction (:func:`_contract_certain_edges`). Geometrically this bounds the branching below: trackers
    that all lie near the relay's range circle include pairs less than ~58 degrees apart, whose link is
    certain when the uncertainty radii are small against R, so at most ~6 super-vertices keep uncertain
    relay links. Then one of two exact methods:

    * ``"enumerate"``: list the 2^m states of the m fractional tracker edges (m <= 10); each gives a
      deterministic tracker graph, and the network is connected iff the relay links into every one of its
      components, ``prod_K (1 - prod_{i in K} (1 - p_rt[:, i]))``. States with the same component
      partition are merged. Cost ~ M * (number of distinct blocks and partitions): O(M N) when the
      tracker graph is deterministic.
    * ``"inclusion_exclusion"``: P is multilinear in the relay edges, ``sum_A c[A] prod...``, with the
      2^N coefficients c[A] from one O(3^N) subset DP on p_tt (N <= 12); each candidate then costs 2^f
      terms, f = its number of fractional relay links (relay links at exactly 0 or 1 do not branch).
      Worst case (every link fractional, not realisable in the plane, N = 10, M = 7380) ~ M * 3 * 2^N
      operations (~0.2 s).

    ``"auto"`` enumerates when m <= 6 unless its estimated cost exceeds inclusion-exclusion's; otherwise
    (and whenever N > 12 rules the DP out) the other method.
    """
    a = _prob_matrix("p_tt", p_tt)
    x = np.asarray(p_rt, dtype=np.float64)
    n = a.shape[0]
    if x.ndim != 2 or x.shape[1] != n:
        raise ParameterError("p_rt", f"expected shape (M, {n}), got {x.shape}")
    if x.size and not (x.min() >= 0.0 and x.max() <= 1.0):  # NaN fails both comparisons
        raise ParameterError("p_rt", "link probabilities must lie in [0, 1] (NaN is not allowed)")
    if method not in ("auto", "enumerate", "inclusion_exclusion"):
        raise ParameterError("method", f"expected auto, enumerate or inclusion_exclusion, got {method!r}")
    if n == 0 or x.shape[0] == 0:
        return np.ones(x.shape[0])
    a, x = _contract_certain_edges(a, x)
    n = a.shape[0]
    upper = a[np.triu_indices(n, k=1)]
    m_frac = int(np.count_nonzero((upper > 0.0) & (upper < 1.0)))
    can_enumerate = m_frac <= _ENUM_MAX_FRACTIONAL_EDGES
    can_ie = n <= MAX_DP_N
    if method == "enumerate" and not can_enumerate:
        raise ParameterError("method", f"enumerate needs <= {_ENUM_MAX_FRACTIONAL_EDGES} fractional edges")
    if method == "inclusion_exclusion" and not can_ie:
        raise ParameterError("method", f"inclusion_exclusion needs N <= {MAX_DP_N}")
    if not (can_enumerate or can_ie):
        raise ParameterError("p_tt", f"N = {n} > {MAX_DP_N} with {m_frac} fractional edges is not supported")
    auto = method == "auto"
    if auto:
        cheap_enum = m_frac <= _AUTO_ENUM_MAX_FRACTIONAL_EDGES or not can_ie
        method = "enumerate" if cheap_enum and can_enumerate else "inclusion_exclusion"
    if method == "enumerate":
        labels, w = _partitions(a)
        blocks = _blocks_of(labels)
        if auto and can_ie and len(blocks) > 1:
            # Rough cost model in microseconds (both methods are exact; this only picks the faster):
            # enumerate pays Python per block and ~4 ns per candidate and block member; inclusion-
            # exclusion pays the 3^N DP once, then ~12 ns per candidate and coefficient touched.
            distinct = {b for part in blocks for b in part}
            members = sum(int(b).bit_count() for b in distinct) + sum(len(p) for p in blocks)
            t_enum = 20.0 * (len(blocks) + len(distinct)) + 0.004 * x.shape[0] * members
            bits = np.int64(1) << np.arange(n, dtype=np.int64)
            nfrac = np.bitwise_count(((x > 0.0) & (x < 1.0)) @ bits).astype(np.int64)
            groups = np.count_nonzero(np.bincount(nfrac))
            t_ie = 150.0 + 0.02 * 3**n + 60.0 * groups + 0.012 * float(np.sum((nfrac + 3) << nfrac))
            if t_ie < t_enum:
                method = "inclusion_exclusion"
    if method == "enumerate":
        out = _relay_by_partitions(np.ascontiguousarray(x.T), blocks, w)
    else:
        out = _relay_by_coefficients(x, _relay_coefficients(a))
    result: FloatArray = np.clip(out, 0.0, 1.0)
    return result
