"""The ideal k-relay bound: at each instant, could SOME placement of k relays connect the network?

Let ``R*_k(t)`` be the least range that k relays placed anywhere need at time t (:mod:`.network`,
:mod:`.placement`); the ideal is feasible at range R iff ``R*_k(t) <= R``. For a set of ranges,
:func:`ideal_k_series` returns two series per range, ``lower <= truth <= upper``:

* k = 1: exact, both series equal :func:`companion.core.ideal.ideal_series` (proved there).
* k = 2: exact. The bracket below is settled at every instant it leaves open by the exact two-relay test
  (:func:`.exact2.two_relays_feasible`), so ``lower == upper``.
* k = 3: exact. The bracket below leaves instants open; at each, the covering proof
  (:func:`.cover.cover_ruled_out`: no 3 relays touch every tracker, single-hop, or every component,
  multi-hop; :mod:`.exact3m` runs it on its own candidate masks) rules it out cheaply, or the exact
  three-relay test settles it (:mod:`.exact3` single-hop, :mod:`.exact3m` multi-hop), so ``lower == upper``.

The bracket: ``lower`` counts the instants with a certificate: the one-relay ideal holds (an extra relay
can sit anywhere), or the placement search (:func:`.placement.search_placement`, warm-started from the
previous instant) found relays needing ``<= R``. ``upper`` drops only the instants a proven lower bound
``L_k(t) > R`` rules out (:func:`needed_lower_bound`).

The lower bounds (each a short proof):

* multi-hop, with ``w_1 >= w_2 >= ...`` the trackers' own MST edges: removing the j longest leaves j + 1
  groups pairwise at least ``w_j`` apart (cut property). (a) ``w_1 <= (k + 1) R``: between the last tracker
  on one side of the longest edge's cut and the first on the other, a path has at most k relays. (b)
  ``w_k <= 2 R``: otherwise no relay is within R of two of the k + 1 groups and no group links another,
  so k relays cannot reach k + 1 groups. (c) k = 3: ``w_2 <= 3 R``: if ``w_2 > 2 R``, three relays touch
  one group each and reach each other by relay links only, so two groups are within ``3 R``.
* single-hop: (a) the relays' backbone is a tree with edges ``<= R``; some point is within
  ``(k - 1) R / 2`` of every relay, so within ``(k + 1) R / 2`` of every tracker: the trackers' smallest
  enclosing circle has radius ``<= (k + 1) R / 2``. (b) any k + 1 trackers pairwise more than ``2 R``
  apart would need k + 1 relays: ``R >= max over (k+1)-subsets of their closest pair / 2``.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from companion.core.geometry import sec_batch
from companion.core.ideal import Mode, ideal_series
from companion.core.multirelay import MAX_RELAYS
from companion.core.multirelay.cover import cover_ruled_out
from companion.core.multirelay.exact2 import two_relays_feasible
from companion.core.multirelay.exact3 import three_relays_single_placement
from companion.core.multirelay.exact3m import three_relays_multi_placement
from companion.core.multirelay.network import FloatArray, needed_range_k
from companion.core.multirelay.placement import evaluate, local_search, search_placement
from companion.errors import ParameterError

BoolArray = NDArray[np.bool_]


def _mst_sorted(p: FloatArray) -> FloatArray:
    """Trackers' MST edge lengths (T, N - 1), longest first, for positions (T, N, 2)."""
    t, n = p.shape[0], p.shape[1]
    diff = p[:, :, None, :] - p[:, None, :, :]
    d = np.sqrt(diff[..., 0] ** 2 + diff[..., 1] ** 2)
    best = d[:, 0, :].copy()
    done = np.zeros((t, n), dtype=bool)
    done[:, 0] = True
    rows = np.arange(t)
    out = np.empty((t, n - 1))
    for e in range(n - 1):
        cand = np.where(done, np.inf, best)
        j = np.argmin(cand, axis=1)
        out[:, e] = cand[rows, j]
        done[rows, j] = True
        np.minimum(best, d[rows, j, :], out=best)
    out = -np.sort(-out, axis=1)
    return out


def needed_lower_bound(pos: FloatArray, mode: str, k: int) -> FloatArray:
    """A proven lower bound (T,) on ``R*_k(t)`` for trackers (N, T, 2) (module docstring)."""
    p = np.ascontiguousarray(np.asarray(pos, dtype=np.float64).transpose(1, 0, 2))  # (T, N, 2)
    t, n = p.shape[0], p.shape[1]
    if n <= 1:
        return np.zeros(t)
    if mode == "multi":
        w = _mst_sorted(p)
        lb = w[:, 0] / (k + 1)
        if k <= n - 1:
            lb = np.maximum(lb, w[:, k - 1] / 2.0)
        if k == 3 and n >= 3:
            lb = np.maximum(lb, w[:, 1] / 3.0)
        return lb
    lb = np.zeros(t)
    for s in range(0, t, 1024):  # the SEC of every instant, in blocks
        lb[s : s + 1024] = sec_batch(p[s : s + 1024][:, None])[1][:, 0] * (2.0 / (k + 1))
    if n >= k + 1:
        diff = p[:, :, None, :] - p[:, None, :, :]
        d = np.sqrt(diff[..., 0] ** 2 + diff[..., 1] ** 2)
        subsets = np.array(list(itertools.combinations(range(n), k + 1)))  # (S, k+1)
        pairs = np.array(list(itertools.combinations(range(k + 1), 2)))
        a, b = subsets[:, pairs[:, 0]], subsets[:, pairs[:, 1]]  # (S, P)
        for s in range(0, t, 256):
            block = d[s : s + 256][:, a, b]  # (B, S, P)
            lb[s : s + 256] = np.maximum(lb[s : s + 256], 0.5 * block.min(axis=2).max(axis=1))
    return lb


@dataclass(frozen=True)
class IdealK:
    """The ideal k-relay bound for one range: ``lower`` (certified) and ``upper`` (not ruled out), (T,)."""

    range_m: float
    lower: BoolArray
    upper: BoolArray

    @property
    def exact(self) -> bool:
        return bool(np.array_equal(self.lower, self.upper))


@dataclass(frozen=True)
class IdealKSeries:
    """:func:`ideal_k_series`'s result: per range an :class:`IdealK`; the lower bound ``bound_m`` (T,),
    the best range found ``found_m`` (T,) (nan where no search was needed) and its placements (T, k, 2)."""

    k: int
    mode: str
    ranges: tuple[IdealK, ...]
    bound_m: FloatArray
    found_m: FloatArray
    placements_m: FloatArray
    searches: int


def ideal_k_series(
    pos: FloatArray, ranges_m: Sequence[float], mode: Mode, k: int, *, refine_every: int = 15
) -> IdealKSeries:
    """The ideal k-relay bound for trackers (N, T, 2) at each range of ``ranges_m`` (module docstring).

    Instants are visited in order, each warm-started from the last placement found; the search runs only
    where some range is still undecided (not one-relay feasible, not ruled out by the lower bound): first
    a local search from the warm start, then (if a range is still undecided, or every ``refine_every``
    searched instants) the full multi-start search.
    """
    a = np.asarray(pos, dtype=np.float64)
    if a.ndim != 3 or a.shape[2] != 2 or a.shape[0] < 1:
        raise ParameterError("pos", f"expected shape (N, T, 2) ENU metres with N >= 1, got {a.shape}")
    if not (isinstance(k, int) and 1 <= k <= MAX_RELAYS):
        raise ParameterError("relays", f"need 1..{MAX_RELAYS} relays, got {k!r}")
    rs = [float(r) for r in ranges_m]
    if not rs or any(not (math.isfinite(r) and r > 0) for r in rs):
        raise ParameterError("range_m", f"ranges must be finite and > 0, got {ranges_m!r}")
    n_t = a.shape[1]
    one: dict[float, BoolArray] = {r: ideal_series(a, r, mode) for r in rs}  # validates mode too
    found = np.full(n_t, np.nan)
    place = np.full((n_t, k, 2), np.nan)
    if k == 1:
        res = tuple(IdealK(r, one[r], one[r].copy()) for r in rs)
        return IdealKSeries(1, mode, res, np.zeros(n_t), found, place, 0)
    lb = needed_lower_bound(a, mode, k)
    rs_arr = np.array(sorted(rs))
    todo = np.zeros((n_t, rs_arr.size), dtype=bool)
    for c, r in enumerate(rs_arr):
        todo[:, c] = ~one[float(r)] & (lb <= r)
    warm: FloatArray | None = None
    searches = 0
    for t in np.flatnonzero(todo.any(axis=1)).tolist():
        pts = np.ascontiguousarray(a[:, t, :])
        open_r = rs_arr[todo[t]]
        x: FloatArray | None = None
        v = math.inf
        if warm is not None:
            v0 = float(evaluate(pts, warm[None], mode)[0])
            x, v = warm, v0
            if v0 > open_r.min():
                x, v = local_search(pts, warm, mode, max(100.0, 0.02 * v0), 25.0)
        searches += 1
        if k == 2 and x is not None:
            pass  # what stays open is settled by the exact test below
        elif x is None or (v > open_r.min() and (v > lb[t] + 1.0)) or searches % refine_every == 0:
            x2, v2 = search_placement(pts, mode, k, () if x is None else (x,))
            if v2 < v:
                x, v = x2, v2
        assert x is not None
        warm = x
        found[t] = v
        place[t] = x
    res_list = []
    for r in rs:
        lower = one[r] | (found <= r)
        upper = lower | (lb <= r)
        if k == 2:  # settle the gap exactly (:mod:`.exact2`)
            for t in np.flatnonzero(upper & ~lower).tolist():
                ok = two_relays_feasible(a[:, t, :], r, mode)
                lower[t] = ok
                upper[t] = ok
        else:  # k = 3: the covering proof first (cheap), then the exact test settles what it leaves
            exact3 = three_relays_single_placement if mode == "single" else three_relays_multi_placement
            for t in np.flatnonzero(upper & ~lower).tolist():
                pts = a[:, t, :]
                ruled_out = mode == "single" and cover_ruled_out(pts, r, mode, k)  # exact3m tests it itself
                w = None if ruled_out else exact3(pts, r)
                upper[t] = w is not None
                lower[t] = w is not None and needed_range_k(pts, w, mode)[0] <= r * (1 + 1e-9)
        res_list.append(IdealK(r, lower, upper))
    return IdealKSeries(k, mode, tuple(res_list), lb, found, place, searches)
