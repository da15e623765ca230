"""An exact test for three relays, multi-hop, at one instant: can 3 relays connect the network?

Let K_1..K_m be the components of the trackers' own graph at R (m >= 2, else no relay is needed). A relay
*touches* a component when it is within R of one of its trackers; every component must be touched
(:mod:`.cover`). By the links among the three relays, a placement that connects is one of:

* (A) no relay links another: the three touched sets cover everything and, as a hypergraph over the
  components, are connected (two of the three pairs share a component);
* (B) one link, a - b: ``T(a) | T(b)`` and ``T(c)`` cover everything and share a component;
* (C) two or three links: some relay b is linked to both others, and ``T(a) | T(b) | T(c)`` is everything.

Which points to try is finite, as in :mod:`.cover` and :mod:`.exact3`. A relay linked to no other touches
no more than some *candidate* does (the trackers and their radius-R circles' meeting points). A linked
pair or chain is decided from its middle b (for (B) either end): its partners are points within R of b
and within R of one tracker of each component they touch, i.e. points of ``D(s + {b})`` for a selection s,
so candidates of the trackers plus b suffice for them; and the b that work for given selections form a
convex set bounded by circles of radius R about trackers and vertices and 2R about trackers, which holds
one of :func:`.exact3.middle_candidates`. Every case is then a finite search over bit masks of components
(:func:`three_relays_multi_placement`). Comparisons allow ``R (1 + 1e-9) + 1e-6`` m, so None is a proof;
a witness is a real placement whose needed range the caller checks.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from companion.core.multirelay.cover import candidates, component_bits, covers, meet, reach_m, touch
from companion.core.multirelay.exact3 import middle_candidates
from companion.core.multirelay.network import FloatArray

Masks = NDArray[np.int64]


def _distinct(masks: Masks, xs: FloatArray) -> tuple[Masks, FloatArray]:
    uniq, first = np.unique(masks, return_index=True)
    return uniq, xs[first]


def _case_a(masks: Masks, xs: FloatArray, full: int) -> FloatArray | None:
    """(A): three candidates whose touched sets cover and are connected."""
    u = masks
    i, j, k = (a.ravel() for a in np.meshgrid(*(np.arange(u.size),) * 3, indexing="ij"))
    cover = (u[i] | u[j] | u[k]) == full
    meets = ((u[i] & u[j]) != 0).astype(int) + ((u[j] & u[k]) != 0) + ((u[i] & u[k]) != 0)
    hit = np.flatnonzero(cover & (meets >= 2))
    if hit.size == 0:
        return None
    h = int(hit[0])
    return np.array([xs[i[h]], xs[j[h]], xs[k[h]]])


def _partners(points: FloatArray, base: FloatArray, base_masks: Masks, bits: Masks, bs: FloatArray,
              r: float, reach: float) -> tuple[Masks, FloatArray]:
    """For every b of ``bs`` (W, 2), the points a relay linked to it need try - the candidates within R
    of b, the meeting points of b's radius-R circle with the trackers' (the candidates of the trackers
    plus b), b itself - and what each touches: masks (W, P) and points (W, P, 2); where a row has no such
    point, b itself stands in (so every point is within R of b and touches what its mask says)."""
    w = bs.shape[0]
    keep = np.hypot(base[None, :, 0] - bs[:, None, 0], base[None, :, 1] - bs[:, None, 1]) <= reach
    met, left, right = meet(bs[:, None, :], points[None, :, :], r, r)  # (W, N)
    new = np.concatenate([left, right], axis=1)  # (W, 2N, 2)
    own = touch(points, bs, bits, reach)[:, None]
    valid = np.concatenate([keep, met, met, np.ones((w, 1), dtype=bool)], axis=1)
    masks = np.concatenate([np.broadcast_to(base_masks, keep.shape),
                            touch(points, new.reshape(-1, 2), bits, reach).reshape(w, -1), own], axis=1)
    xs = np.concatenate([np.broadcast_to(base, (w, *base.shape)), new, bs[:, None, :]], axis=1)
    masks = np.where(valid, masks, own)
    xs = np.where(valid[..., None], xs, bs[:, None, :])
    return masks, xs


def three_relays_multi_placement(points: FloatArray, range_m: float) -> FloatArray | None:
    """Three relays (3, 2) that connect trackers ``points`` (N, 2) multi-hop at ``range_m``, or None when
    none can (exact, module docstring)."""
    p = np.asarray(points, dtype=np.float64)
    r = float(range_m)
    reach = reach_m(r)
    if p.shape[0] == 0:
        return np.zeros((3, 2))
    bits, full = component_bits(p, reach)
    if full == 1:
        return np.array([p[0], p[0], p[0]])
    base = candidates(p, r)
    base_masks = touch(p, base, bits, reach)
    alone, alone_xs = _distinct(base_masks, base)
    if np.any(alone == full):
        x = alone_xs[int(np.argmax(alone == full))]
        return np.array([x, x, x])
    if not covers(alone, full, 3):
        return None  # the covering proof (:func:`.cover.cover_ruled_out`) on the masks at hand
    found = _case_a(alone, alone_xs, full)
    if found is not None:
        return found
    bs = middle_candidates(p, r)
    t_b = touch(p, bs, bits, reach)
    near2 = touch(p, bs, bits, 2.0 * reach)  # a partner of b touches only components within 2 R of b
    worth = np.flatnonzero(np.any((near2[:, None] | alone[None, :]) == full, axis=1))
    for s in range(0, worth.size, 64):
        ws = worth[s : s + 64]
        pm, px = _partners(p, base, base_masks, bits, bs[ws], r, reach)
        h1 = t_b[ws, None] | pm  # (B): the pair a - b, and c alone
        ok = ((h1[..., None] | alone) == full) & ((h1[..., None] & alone) != 0)
        if np.any(ok):
            i, j, m = np.argwhere(ok)[0]
            return np.array([px[i, j], bs[ws[i]], alone_xs[m]])
        chain = np.flatnonzero(near2[ws] == full)  # (C) needs every component within 2 R of b
        for i in chain.tolist():
            two = (t_b[ws[i]] | pm[i][:, None] | pm[i][None, :]) == full  # (C): the chain a - b - c
            if np.any(two):
                j, m = np.argwhere(two)[0]
                return np.array([px[i, j], bs[ws[i]], px[i, m]])
    return None
