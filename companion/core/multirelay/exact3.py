"""An exact test for three relays, single-hop, at one instant: can 3 relays serve every tracker directly and
link each other?

Three relays with a connected backbone have a middle one, b, linked to the other two, a and c. The trackers
split into S_b (within R of b), S_a and S_c (within R of a, of c). Writing ``D(S)`` for the points within
R of all of S (:mod:`.exact2`), such a placement exists iff some point b has

    every tracker within R of b, or in S_a, or in S_c, with SEC(S_a + {b}) <= R and SEC(S_c + {b}) <= R

(a = the centre of S_a + {b} is within R of S_a and of b). Given b, the trackers farther than R from b
must split into two such groups: a two-relay covering of them by disks that also reach b, decided
exactly by the candidates of :mod:`.cover` for the far trackers plus b (:func:`_far_split`).

Which b to try is finite. For a feasible split, the b that work form ``Q = D_R(S_b) & (D(S_a) + B_R) &
(D(S_c) + B_R)`` (``+ B_R``: grown by R), a non-empty compact convex set bounded by circle arcs: radius R
about the trackers of S_b and about the vertices of D(S_a), D(S_c) (their corners, rounded), radius 2R
about the trackers of S_a, S_c. Such a set holds one of those circles' centres (when it is one whole disk)
or a point where two of them meet (a boundary vertex, or a tangency). So the candidate b are the trackers,
the vertices (the meeting points of the trackers' radius-R circles, :func:`.cover.candidates`) and every
meeting point of two circles of radius R about trackers or vertices or 2R about trackers.

:func:`three_relays_single_placement` returns the relays (3, 2) of the first candidate b that works, or
None. Comparisons allow ``R (1 + 1e-9) + 1e-6`` m, so None is a proof; a witness is a real placement
whose needed range the caller checks.
"""

from __future__ import annotations

import numpy as np

from companion.core.geometry import smallest_enclosing_circle
from companion.core.multirelay.cover import candidates, covers, meet, reach_m, touch_masks
from companion.core.multirelay.network import FloatArray


def circle_meetings(centres: FloatArray, radii: FloatArray) -> FloatArray:
    """Every point where two of the circles (centres (M, 2), radii (M,)) meet, (P, 2) metres."""
    i, j = np.triu_indices(centres.shape[0], k=1)
    ok, left, right = meet(centres[i], centres[j], radii[i], radii[j])
    out: FloatArray = np.concatenate([left[ok], right[ok]])
    return out


def middle_candidates(points: FloatArray, range_m: float) -> FloatArray:
    """Where to try the middle relay b (module docstring): the trackers, the meeting points of their
    radius-R circles (the vertices) and every meeting point of two circles of radius R about trackers or
    vertices or 2R about trackers, (B, 2) metres."""
    p = np.asarray(points, dtype=np.float64)
    r = float(range_m)
    vertices = candidates(p, r)[p.shape[0] :]
    centres = np.concatenate([p, vertices, p])
    radii = np.concatenate([np.full(p.shape[0] + vertices.shape[0], r), np.full(p.shape[0], 2.0 * r)])
    out: FloatArray = np.concatenate([p, vertices, circle_meetings(centres, radii)])
    return out


def _far_split(far: FloatArray, b: FloatArray, reach: float, r: float) -> FloatArray | None:
    """Two points (2, 2), each within ``r`` of ``b``, together within ``r`` of every point of ``far``
    (F, 2) - each the centre of its group plus b - or None when no two such points exist."""
    if far.shape[0] == 0:
        return np.array([b, b])
    pts = np.concatenate([far, b[None]])
    c = candidates(pts, r)
    near = np.hypot(c[:, None, 0] - pts[None, :, 0], c[:, None, 1] - pts[None, :, 1]) <= reach
    c, near = c[near[:, -1]], near[near[:, -1], :-1]  # the candidates within reach of b, over far
    if c.shape[0] == 0:
        return None
    both = near[:, None, :] | near[None, :, :]  # (C, C, F): every pair's union
    hit = np.argwhere(both.all(axis=2))
    if hit.size == 0:
        return None
    i, j = hit[0]
    return np.array([c[i], c[j]])


def three_relays_single_placement(points: FloatArray, range_m: float) -> FloatArray | None:
    """Three relays (3, 2) that serve every tracker of ``points`` (N, 2) directly within ``range_m`` and
    link each other, or None when none can (exact, module docstring)."""
    p = np.asarray(points, dtype=np.float64)
    r = float(range_m)
    reach = reach_m(r)
    if p.shape[0] == 0:
        return np.zeros((3, 2))
    centre, radius = smallest_enclosing_circle(p)
    if radius <= reach:
        return np.array([centre, centre, centre])
    if radius > 2.0 * reach:
        return None  # every tracker is within 2 R of the middle relay
    bs = middle_candidates(p, r)
    dist = np.hypot(bs[:, None, 0] - p[None, :, 0], bs[:, None, 1] - p[None, :, 1])
    ok = np.all(dist <= 2.0 * reach, axis=1)  # the others are within R of b, their trackers within R
    coverable: dict[bytes, bool] = {}  # far sets two disks can cover at all, wherever b is
    for idx in np.flatnonzero(ok).tolist():
        far = p[dist[idx] > reach]
        key = (dist[idx] > reach).tobytes()
        if key not in coverable:
            coverable[key] = far.shape[0] <= 1 or covers(*touch_masks(far, r, "single"), 2)
        if not coverable[key]:
            continue
        pair = _far_split(far, bs[idx], reach, r)
        if pair is not None:
            return np.array([pair[0], bs[idx], pair[1]])
    return None
