"""An exact test for two relays at one instant: is there a placement of 2 relays connecting the network?

Notation: ``D(S) = intersection of the disks of radius R about the points S`` (where one relay serves all of
S directly); it is non-empty iff the smallest circle enclosing S has radius <= R.

* single-hop: the trackers split into A (served by relay x) and B (by y), ``|x - y| <= R``. So two relays
  suffice iff one does, or some split has ``D(A), D(B)`` non-empty and ``dist(D(A), D(B)) <= R``.
* multi-hop, with K_1..K_m the components of the trackers' own graph at range R: the relays either link
  each other, and every component links to x or y - some split (A, B) of the components and one member
  of each (selections s_A, s_B) with ``dist(D(s_A), D(s_B)) <= R`` - or they do not, and then (components
  do not link each other) some component C links both: x reaches the components A, y reaches B,
  ``A | B`` = all, C in both; smaller sets are easier, so B = (all - A) + {C}, C in A, and each side is a
  one-relay problem (one member per component within R of one point: some selection's SEC <= R).

:func:`convex_distance`: the distance between two non-empty intersections of equal disks, exactly. For
disjoint compact convex sets the closest pair (x, y) has each point at a vertex (two boundary circles
meet) or inside an arc of one circle, where ``y - x`` is along the arc's outward normal: arc-arc pairs lie
on the line of the two centres (``x = p_i + R u``, ``y = q_j - R u``), vertex-arc pairs on the line from
the vertex to the arc's centre. Every such candidate pair is generated; those with both points inside
their sets are real pairs, so the smallest of their distances is the distance.
"""

from __future__ import annotations

import itertools

import numpy as np

from companion.core.connectivity import component_labels
from companion.core.geometry import sec_batch, smallest_enclosing_circle
from companion.core.multirelay.cover import meet
from companion.core.multirelay.network import FloatArray

_TOL = 1e-9


def _vertices(p: FloatArray, r: float) -> FloatArray:
    """Pairwise intersection points (V, 2) of the circles of radius r about p (n, 2) lying in D(p)."""
    i, j = np.triu_indices(p.shape[0], k=1)
    ok, left, right = meet(p[i], p[j], r, r)
    v = np.concatenate([left[ok], right[ok]])
    out: FloatArray = v[_inside(v, p, r)]
    return out


def _inside(x: FloatArray, p: FloatArray, r: float) -> np.ndarray:
    dd = np.hypot(x[:, None, 0] - p[None, :, 0], x[:, None, 1] - p[None, :, 1])
    out: np.ndarray = np.all(dd <= r * (1.0 + _TOL) + _TOL, axis=1)
    return out


def _toward(c: FloatArray, t: FloatArray, r: float) -> FloatArray:
    """Points (|c| * |t|, 2): for every centre c and target t, the point of circle (c, r) nearest t."""
    diff = t[None, :, :] - c[:, None, :]
    d = np.hypot(diff[..., 0], diff[..., 1])
    d = np.where(d > 0, d, 1.0)
    out: FloatArray = (c[:, None, :] + r * diff / d[..., None]).reshape(-1, 2)
    return out


def convex_distance(p: FloatArray, q: FloatArray, r: float) -> float:
    """Distance between D(p) and D(q) (both must be non-empty); 0 when they meet (module docstring)."""
    return closest_pair(p, q, r)[0]


def closest_pair(p: FloatArray, q: FloatArray, r: float) -> tuple[float, FloatArray, FloatArray]:
    """(distance, x in D(p), y in D(q)) for the closest points of the two sets (inf and nan points when no
    candidate pair is valid, i.e. a set is empty); x = y when the sets meet."""
    both = np.concatenate([p, q])
    centre, radius = smallest_enclosing_circle(both)
    if radius <= r:
        return 0.0, centre, centre
    vp, vq = _vertices(p, r), _vertices(q, r)
    pairs: list[tuple[FloatArray, FloatArray]] = []
    # arc - arc on the line of centres
    u = q[None, :, :] - p[:, None, :]
    du = np.hypot(u[..., 0], u[..., 1])
    far = du >= 2.0 * r
    if np.any(far):
        un = u[far] / du[far][:, None]
        pi = np.broadcast_to(p[:, None, :], u.shape)[far]
        qj = np.broadcast_to(q[None, :, :], u.shape)[far]
        pairs.append((pi + r * un, qj - r * un))
    if vp.size:
        pairs.append(
            (
                np.repeat(vp, q.shape[0], axis=0),
                _toward(q, vp, r).reshape(q.shape[0], -1, 2).transpose(1, 0, 2).reshape(-1, 2),
            )
        )
    if vq.size:
        pairs.append(
            (
                _toward(p, vq, r).reshape(p.shape[0], -1, 2).transpose(1, 0, 2).reshape(-1, 2),
                np.repeat(vq, p.shape[0], axis=0),
            )
        )
    if vp.size and vq.size:
        pairs.append((np.repeat(vp, vq.shape[0], axis=0), np.tile(vq, (vp.shape[0], 1))))
    best = np.inf
    bx = by = np.full(2, np.nan)
    for x, y in pairs:
        ok = np.flatnonzero(_inside(x, p, r) & _inside(y, q, r))
        if ok.size:
            d = np.hypot(*(x[ok] - y[ok]).T)
            i = int(np.argmin(d))
            if d[i] < best:
                best, bx, by = float(d[i]), x[ok[i]], y[ok[i]]
    return best, bx, by


def _one_relay(p: FloatArray, groups: list[list[int]], r: float) -> FloatArray | None:
    """A point within r of a member of every group (the best selection's SEC centre), or None."""
    sel = np.array(list(itertools.product(*groups)), dtype=np.intp).reshape(-1, len(groups))
    centres, radii = sec_batch(p[sel])
    i = int(np.argmin(radii))
    return centres[i] if radii[i] <= r * (1.0 + _TOL) else None


def _sec_ok(p: FloatArray, r: float) -> bool:
    return bool(smallest_enclosing_circle(p)[1] <= r * (1.0 + _TOL))


def two_relays_feasible(points: FloatArray, range_m: float, mode: str) -> bool:
    """Exactly whether two relays can connect trackers ``points`` (N, 2) at ``range_m`` (module docstring)."""
    return two_relays_placement(points, range_m, mode) is not None


def _pair(x: FloatArray, y: FloatArray) -> FloatArray:
    return np.array([x, y], dtype=np.float64)


def two_relays_placement(points: FloatArray, range_m: float, mode: str) -> FloatArray | None:
    """Two relay positions (2, 2) that connect trackers ``points`` (N, 2) at ``range_m``, or None when no
    placement does (exact, module docstring). The witness comes from the case that proved feasibility."""
    p = np.asarray(points, dtype=np.float64)
    r = float(range_m)
    n = p.shape[0]
    if n == 0:
        return np.zeros((2, 2))
    if mode == "single":
        centre, radius = smallest_enclosing_circle(p)
        if radius <= r * (1.0 + _TOL):
            return _pair(centre, centre)
        if radius > 1.5 * r * (1.0 + _TOL):
            return None  # every tracker is within 1.5 R of the relays' midpoint
        for mask in range(1, 1 << (n - 1)):  # tracker n-1 always in B: each split once
            a = [i for i in range(n) if mask >> i & 1]
            b = [i for i in range(n) if not mask >> i & 1]
            if _sec_ok(p[a], r) and _sec_ok(p[b], r):
                dist, x, y = closest_pair(p[a], p[b], r)
                if dist <= r * (1 + _TOL):
                    return _pair(x, y)
        return None
    d = np.hypot(p[:, None, 0] - p[None, :, 0], p[:, None, 1] - p[None, :, 1])
    labels = component_labels(d <= r)
    comps = [np.flatnonzero(labels == lab).tolist() for lab in np.unique(labels)]
    m = len(comps)
    if m == 1:
        return _pair(p[0], p[0])
    one = _one_relay(p, comps, r)
    if one is not None:
        return _pair(one, one)
    for mask in range(1, (1 << m) - 1):
        ca = [comps[i] for i in range(m) if mask >> i & 1]
        cb = [comps[i] for i in range(m) if not mask >> i & 1]
        # (ii) a shared component C in A: y reaches B + {C}
        xa = _one_relay(p, ca, r)
        if xa is not None:
            for c in ca:
                yb = _one_relay(p, [*cb, c], r)
                if yb is not None:
                    return _pair(xa, yb)
        if not mask & 1:
            continue  # (i) is symmetric in A, B: component 0 in A
        for sa in itertools.product(*ca):
            pa = p[list(sa)]
            if not _sec_ok(pa, r):
                continue
            for sb in itertools.product(*cb):
                pb = p[list(sb)]
                if _sec_ok(pb, r):
                    dist, x, y = closest_pair(pa, pb, r)
                    if dist <= r * (1.0 + _TOL):
                        return _pair(x, y)
    return None
