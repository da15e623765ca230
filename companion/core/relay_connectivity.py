"""Probability that N trackers plus one relay form a connected network, for M relay candidates at once:
the planner's hot path (thesis 4.38 with a relay vertex). Exact, like :mod:`companion.core.connectivity`,
whose subset DP and component labels it builds on; see :func:`relay_connectivity_probability` for the two
methods and how one is picked.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from numpy.typing import ArrayLike

from companion.core.connectivity import (
    MAX_DP_N,
    FloatArray,
    IntArray,
    component_labels,
    partition_groups,
    prob_matrix,
    subset_dp,
)
from companion.errors import ParameterError

_ENUM_MAX_FRACTIONAL_EDGES = 10  # method "enumerate" lists 2^m tracker-edge states: m <= 10
_CHUNK_ELEMENTS = 1 << 18  # inclusion-exclusion evaluates candidates in blocks of ~2 MB
_AUTO_ENUM_MAX_FRACTIONAL_EDGES = 6  # "auto" considers enumerating only up to 2^6 states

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
    _, s, q = subset_dp(a, want_signed=True)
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
    a = prob_matrix("p_tt", p_tt)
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
