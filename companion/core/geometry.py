"""Plane geometry of radio disks: lens areas, chords and smallest enclosing circles (metres).

Everything is numpy-vectorised and exact up to floating-point rounding in every degenerate case.

* :func:`circle_intersection_area` is thesis eq. (4.30), computed as the sum of two circular segments with
  half-angles from the tangent half-angle formula (not ``arccos``) and a series for ``x - sin x`` at
  small angles, so a 1 m disk against a 200 km disk keeps full precision (the textbook arccos form of
  (4.30) loses ~6 digits there, and far more when d << r1 ~ r2).
* Smallest enclosing circles use the support-set property: the smallest enclosing circle (SEC) of a set is
  the SEC of at most three of its points, and the SEC radius is monotone under inclusion, hence
  ``radius(P) = max over triples T of P of radius(T)`` and the circle of a maximising triple is the SEC of
  P. With a closed form for three points this gives an exact, batched SEC for the small sets the planner
  and the ideal bound use. (No well-kept SEC library ships wheels: ``cyminiball`` is source-only, the
  pure-Python ``miniball`` is not vectorised, so the closed form lives here.)
"""

from __future__ import annotations

import math
from itertools import combinations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from companion.errors import ParameterError

FloatArray = NDArray[np.float64]

_SERIES_BELOW = 0.25  # below this angle x - sin(x) comes from its Taylor series (relative error < 1e-16)


def broadcast_flat(*args: ArrayLike) -> tuple[tuple[int, ...], list[FloatArray]]:
    """Broadcast float arguments together; return the common shape and flat 1-D copies of each."""
    arrays = np.broadcast_arrays(*(np.asarray(a, dtype=np.float64) for a in args))
    shape = arrays[0].shape if arrays else ()
    return shape, [np.ravel(a) for a in arrays]


def _series_x_minus_sin(s: FloatArray) -> FloatArray:
    s2 = s * s
    out: FloatArray = s * s2 * (1 / 6 - s2 * (1 / 120 - s2 * (1 / 5040 - s2 * (1 / 362880 - s2 / 39916800))))
    return out


def _x_minus_sin(x: FloatArray) -> FloatArray:
    """``x - sin(x)`` for x in [0, 2 pi] without cancellation at small x."""
    small = x < _SERIES_BELOW
    if np.all(small):  # e.g. the range disk's segment against a small uncertainty disk
        return _series_x_minus_sin(x)
    out: FloatArray = x - np.sin(x)
    if np.any(small):
        out[small] = _series_x_minus_sin(x[small])
    return out


def lens_partial(d: FloatArray, r1: FloatArray, r2: FloatArray) -> FloatArray:
    """Lens area (m^2) of two disks without the case analysis of :func:`circle_intersection_area`.

    Exact for partial overlap ``|r1 - r2| < d < r1 + r2``. The factors below are clipped at 0, so for any
    d > 0 it is also the continuous extension: 0 when disjoint, ``pi min(r1, r2)^2`` when one disk holds
    the other (up to one rounding). Only ``d = 0`` with equal radii is out of its domain. For callers that
    have already selected their pairs (the planner's hot path, quadrature nodes).

    The triangle (centre a, centre b, a chord end) has sides d, ra, rb; its angle at a is the half-angle
    theta_a of a's circular segment. The tangent half-angle formula with the factors
    ``p1 = ra + rb - d``, ``p2 = d - (ra - rb)``, ``p3 = d + (ra - rb)``, ``p4 = d + ra + rb`` (each
    computed without cancellation, as in Kahan's Heron formula) gives
    ``tan(theta_a / 2) = sqrt(p1 p2 / (p4 p3))`` and ``tan(theta_b / 2) = sqrt(p1 p3 / (p4 p2))``.
    """
    ra, rb = np.maximum(r1, r2), np.minimum(r1, r2)  # fixed order: bitwise symmetric in (r1, r2)
    diff = ra - rb  # exact when the radii are close, so a small d survives in p2 and p3
    s1 = np.sqrt(np.maximum(ra + rb - d, 0.0))
    s2 = np.sqrt(np.maximum(d - diff, 0.0))
    s3 = np.sqrt(d + diff)
    s4 = np.sqrt(d + ra + rb)
    theta_a = 2.0 * np.arctan2(s1 * s2, s4 * s3)
    theta_b = 2.0 * np.arctan2(s1 * s3, s4 * s2)
    area: FloatArray = 0.5 * (ra * ra * _x_minus_sin(2.0 * theta_a) + rb * rb * _x_minus_sin(2.0 * theta_b))
    return area


def chord_partial(d: FloatArray, r1: FloatArray, r2: FloatArray) -> FloatArray:
    """Common-chord length (m) without case analysis; 0 when the circles do not cross. Needs d > 0."""
    diff = np.abs(r1 - r2)
    k = np.sqrt(np.maximum(r1 + r2 - d, 0.0) * (d + r1 + r2)) * np.sqrt(
        np.maximum(d - diff, 0.0) * (d + diff)
    )
    out: FloatArray = k / d
    return out


def circle_intersection_area(d_m: ArrayLike, r1_m: ArrayLike, r2_m: ArrayLike) -> FloatArray:
    """Area (m^2) of the intersection of two disks of radii ``r1_m``, ``r2_m`` with centres ``d_m`` apart.

    Thesis (4.30), broadcast over the arguments. Exact cases: ``d >= r1 + r2`` (disjoint or externally
    tangent) gives 0; ``d <= |r1 - r2|`` (one disk inside the other, d = 0, a zero radius) gives
    ``pi * min(r1, r2)^2``. Inputs must be >= 0 (distances and radii); the result is a float array
    (0-d for scalar inputs), never NaN for finite non-negative inputs.
    """
    shape, (d, r1, r2) = broadcast_flat(d_m, r1_m, r2_m)
    small = np.minimum(r1, r2)
    out = np.where(d <= np.abs(r1 - r2), math.pi * small * small, 0.0)
    part = (d > np.abs(r1 - r2)) & (d < r1 + r2)
    if np.any(part):
        out[part] = np.minimum(lens_partial(d[part], r1[part], r2[part]), math.pi * small[part] ** 2)
    return out.reshape(shape)


def circle_chord_length(d_m: ArrayLike, r1_m: ArrayLike, r2_m: ArrayLike) -> FloatArray:
    """Length (m) of the common chord of two circles, 0 unless they cross (``|r1 - r2| < d < r1 + r2``).

    It is minus the derivative of :func:`circle_intersection_area` with respect to ``d``.
    """
    shape, (d, r1, r2) = broadcast_flat(d_m, r1_m, r2_m)
    out = np.zeros(d.shape)
    part = (d > np.abs(r1 - r2)) & (d < r1 + r2)
    if np.any(part):
        out[part] = chord_partial(d[part], r1[part], r2[part])
    return out.reshape(shape)


def sec_3(p: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Smallest enclosing circles of batches of three points: ``p`` shaped (..., 3, 2) in metres.

    Returns ``(centre (..., 2), radius (...))``. Closed form: if the triangle is right, obtuse or
    degenerate (coincident or collinear points) the circle has its longest side as diameter, otherwise it
    is the circumcircle. Exact up to rounding; no NaN for finite input.
    """
    pts = np.asarray(p, dtype=np.float64)
    if pts.shape[-2:] != (3, 2):
        raise ParameterError("p", f"expected shape (..., 3, 2), got {pts.shape}")
    batch = pts.shape[:-2]
    pts = pts.reshape(-1, 3, 2)
    a, b, c = pts[..., 0, :], pts[..., 1, :], pts[..., 2, :]
    # Side opposite each vertex, squared: s0 = |b - c|^2, s1 = |c - a|^2, s2 = |a - b|^2.
    s = np.stack([((b - c) ** 2).sum(-1), ((c - a) ** 2).sum(-1), ((a - b) ** 2).sum(-1)], axis=-1)
    longest = np.argmax(s, axis=-1)
    s_max = np.take_along_axis(s, longest[..., None], axis=-1)[..., 0]
    # Endpoints of the longest side are the two vertices other than `longest`.
    ends = np.array([[1, 2], [2, 0], [0, 1]])[longest]
    e0 = np.take_along_axis(pts, ends[..., 0, None, None].repeat(2, -1), axis=-2)[..., 0, :]
    e1 = np.take_along_axis(pts, ends[..., 1, None, None].repeat(2, -1), axis=-2)[..., 0, :]
    centre = 0.5 * (e0 + e1)
    radius = 0.5 * np.sqrt(s_max)
    acute = s.sum(-1) - s_max > s_max  # the two shorter sides squared exceed the longest squared
    if np.any(acute):
        # Circumcentre relative to a: solves 2 [u; v] x = [|u|^2; |v|^2] with u = b - a, v = c - a.
        u, v = (b - a)[acute], (c - a)[acute]
        den = 2.0 * (u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0])
        uu, vv = (u * u).sum(-1), (v * v).sum(-1)
        ox = (v[:, 1] * uu - u[:, 1] * vv) / den
        oy = (u[:, 0] * vv - v[:, 0] * uu) / den
        centre[acute] = a[acute] + np.stack([ox, oy], axis=-1)
        radius[acute] = np.hypot(ox, oy)
    return centre.reshape(*batch, 2), radius.reshape(batch)


def sec_radius_3(p: ArrayLike) -> FloatArray:
    """Smallest-enclosing-circle radius (m) of batches of three points ``p`` shaped (..., 3, 2)."""
    return sec_3(p)[1]


def _triples(k: int) -> NDArray[np.intp]:
    return np.array(list(combinations(range(k), 3)), dtype=np.intp).reshape(-1, 3)


def sec_batch(p: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Exact smallest enclosing circles of batches of k points, ``p`` shaped (..., k, 2), k >= 1.

    Returns ``(centre (..., 2), radius (...))``. k = 1: the point; k = 2: the midpoint; k >= 3: the circle
    of the triple with the largest SEC radius (support-set property, see the module docstring), near-ties
    broken by the farthest point, with a radius that encloses every point. Cost is C(k, 3) closed-form
    evaluations per set, meant for small k (<= ~30).
    """
    pts = np.asarray(p, dtype=np.float64)
    if pts.ndim < 2 or pts.shape[-1] != 2 or pts.shape[-2] < 1:
        raise ParameterError("p", f"expected shape (..., k, 2) with k >= 1, got {pts.shape}")
    k = pts.shape[-2]
    if k == 1:
        return pts[..., 0, :].copy(), np.zeros(pts.shape[:-2])
    if k == 2:
        diff = pts[..., 0, :] - pts[..., 1, :]
        return 0.5 * (pts[..., 0, :] + pts[..., 1, :]), 0.5 * np.hypot(diff[..., 0], diff[..., 1])
    batch = pts.shape[:-2]
    flat = pts.reshape(-1, k, 2)
    centres, radii = sec_3(flat[:, _triples(k), :])  # (B, C, 2), (B, C)
    rows = np.arange(flat.shape[0])
    j = np.argmax(radii, axis=-1)
    # The support triple has the largest SEC radius, but on a nearly right triangle two triples tie to
    # rounding with centres up to ~1e-8 R apart: of the tied ones, the centre whose farthest point is
    # nearest is the SEC's (the first such), and the radius returned encloses every point. Tied triples
    # mostly share the argmax's centre bitwise (k - 2 of them when two points are a diameter, all when
    # the points coincide), so only the others measure their own farthest point.
    centre = centres[rows, j]
    d = flat - centre[:, None, :]
    far = np.sqrt((d * d).sum(-1)).max(-1)  # (B,)
    near = radii >= (radii[rows, j] * (1.0 - 1e-9))[:, None]  # all False for a NaN set: keeps argmax
    j = np.where(near.any(-1), np.argmax(near, axis=-1), j)  # the first tied one (same centre)
    other = near & ((centres[..., 0] != centre[:, None, 0]) | (centres[..., 1] != centre[:, None, 1]))
    multi = np.flatnonzero(other.any(-1))
    if multi.size:
        far_c = np.where(near[multi], far[multi, None], np.inf)  # (M, C)
        si, ci = np.nonzero(other[multi])
        d = flat[multi[si]] - centres[multi[si], ci][:, None, :]
        far_c[si, ci] = np.sqrt((d * d).sum(-1)).max(-1)
        j[multi] = np.argmin(far_c, axis=-1)
        far[multi] = far_c[np.arange(multi.size), j[multi]]
        centre[multi] = centres[multi, j[multi]]
    radius = np.maximum(radii[rows, j], far)
    return centre.reshape(*batch, 2), radius.reshape(batch)


def _circle_two(p: FloatArray, q: FloatArray) -> tuple[FloatArray, float]:
    return 0.5 * (p + q), 0.5 * float(np.hypot(*(p - q)))


def _inside(c: FloatArray, r: float, q: FloatArray) -> bool:
    return float(np.hypot(*(q - c))) <= r * (1.0 + 1e-12) + 1e-9


def _circumcircle(a: FloatArray, b: FloatArray, c: FloatArray) -> tuple[FloatArray, float]:
    """Circle through three points; for (near-)collinear points the SEC of the three instead."""
    u, v = b - a, c - a
    den = 2.0 * (u[0] * v[1] - u[1] * v[0])
    uu, vv = float(u @ u), float(v @ v)
    if abs(den) <= 1e-14 * (uu + vv):
        centre, radius = sec_3(np.stack([a, b, c]))
        return centre, float(radius)
    o = np.array([(v[1] * uu - u[1] * vv) / den, (u[0] * vv - v[0] * uu) / den])
    return a + o, float(np.hypot(*o))


def _circle_with_two(pts: FloatArray, p: FloatArray, q: FloatArray) -> tuple[FloatArray, float]:
    """SEC of ``pts`` with p and q on its boundary (Welzl's innermost step)."""
    c, r = _circle_two(p, q)
    for s in pts:
        if not _inside(c, r, s):
            c, r = _circumcircle(p, q, s)
    return c, r


def smallest_enclosing_circle(points: ArrayLike) -> tuple[FloatArray, float]:
    """Exact smallest enclosing circle of ``points`` (N, 2) in metres: returns ``(centre (2,), radius_m)``.

    N <= 30 uses the vectorised support-triple search (:func:`sec_batch`); larger sets use Welzl's
    move-to-front algorithm (expected O(N)) in a fixed, seeded order so the result is deterministic.
    """
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 2 or pts.shape[0] < 1:
        raise ParameterError("points", f"expected shape (N, 2) with N >= 1, got {pts.shape}")
    if not np.all(np.isfinite(pts)):
        raise ParameterError("points", "must be finite")
    if pts.shape[0] <= 2:
        centre, radius = sec_batch(pts)
        return centre, float(radius)
    if pts.shape[0] <= 30:
        # The support triple has the largest SEC radius, but on a nearly right triangle two triples tie
        # to rounding with centres up to ~1e-8 R apart: of the tied ones, the centre whose farthest point
        # is nearest is the SEC's (the radius returned encloses every point).
        centres, radii = sec_3(pts[_triples(pts.shape[0])])
        near = np.flatnonzero(radii >= radii.max() * (1.0 - 1e-9))
        d = pts[None, :, :] - centres[near][:, None, :]
        far = np.sqrt((d * d).sum(-1)).max(-1)
        j = int(np.argmin(far))
        return centres[near[j]].copy(), float(max(radii[near[j]], far[j]))
    pts = pts[np.random.default_rng(0).permutation(pts.shape[0])]
    c: FloatArray = pts[0].copy()
    r = 0.0
    for i in range(1, pts.shape[0]):
        if _inside(c, r, pts[i]):
            continue
        c, r = pts[i].copy(), 0.0  # pts[i] is on the boundary of the SEC of pts[: i + 1]
        for j in range(i):
            if not _inside(c, r, pts[j]):
                c, r = _circle_with_two(pts[:j], pts[i], pts[j])
    return c, r
