"""Probabilistic radio links between the relay and trackers whose positions are uncertain (thesis 4.29-4.37).

A tracker's true position is modelled, as in the thesis, as uniformly distributed in a disk of radius
``r_i = k * |v_i|`` about its estimate (:func:`uncertainty_radius_m`). A link exists when the true distance
is at most the radio range ``R`` (metres). Every function broadcasts over numpy arrays and is exact in the
degenerate cases (zero radius, disks far apart or deep inside the range).

* relay - tracker (4.31): the relay's own position is known, so ``P = I(d, R, r) / (pi r^2)``.
* tracker - tracker (4.35-4.37): both ends are uncertain. The thesis averages the intersection area over
  the distance pdf. Integrating that by parts turns it into an integral against a semicircle-like weight::

      P = F_a(max(d + r_b, |R - r_a|)) + integral over x of w_a(x) G_b(x) dx

  with ``r_a >= r_b`` the two radii, ``F_a(x) = I(x, R, r_a) / (pi r_a^2)`` (4.31), ``w_a = -F_a'`` = the
  common chord of the circles (x, R, r_a) over ``pi r_a^2``, supported on ``[|R - r_a|, R + r_a]``, and
  ``G_b(x) = I(d, x, r_b) / (pi r_b^2)`` the CDF of the distance from a's centre to b's true position.
  The integrand is split where either factor is non-analytic, and each piece is integrated by
  Gauss-Legendre after ``x = x0 + (x1 - x0)(1 - cos t) / 2``, which turns the square-root and
  3/2-power end-point behaviour into smooth functions of t (40 nodes per piece, at most two pieces).
  Against 30-digit mpmath quadrature the error is ~1e-15 in general and <= ~5e-11 in adversarial cases
  where two breakpoints nearly coincide (e.g. d + r_b within 1e-8 R of R + r_a, leaving a square-root
  branch point just outside a piece); tests check 1e-8 against scipy quad of the thesis's own form. The
  result is symmetric in (i, j) bit for bit (the radii are sorted first).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.distance import cdist

from companion.core.geometry import broadcast_flat, chord_partial, lens_partial
from companion.errors import ParameterError

FloatArray = NDArray[np.float64]

DEFAULT_UNCERTAINTY_K_S = 30.0
"""Default k of r = k |v| in seconds: the estimate-refresh interval of the thesis's scenarios (30 s)."""

_NODES = 40
_T, _W = np.polynomial.legendre.leggauss(_NODES)
_T = 0.5 * math.pi * (_T + 1.0)  # nodes on [0, pi]
_W = 0.5 * math.pi * _W
_HALF_ONE_MINUS_COS = 0.5 * (1.0 - np.cos(_T))  # x fraction along a piece at each node
_HALF_SIN_W = 0.5 * np.sin(_T) * _W  # dx / dt weight per unit piece length


def _check_nonneg(name: str, a: FloatArray) -> None:
    if a.size and not (np.all(a >= 0.0) and np.all(np.isfinite(a))):
        raise ParameterError(name, "must be finite and >= 0")


def uncertainty_radius_m(speed_mps: ArrayLike, k_s: float = DEFAULT_UNCERTAINTY_K_S) -> FloatArray:
    """Radius (m) of a tracker's position-uncertainty disk, ``r = k * |v|`` (thesis 4.31's r_i).

    The thesis leaves k open. The relay refreshes its tracker estimates every ``T`` seconds (30 s in the
    thesis's scenarios); in between it dead-reckons. A tracker flying at |v| that turns right after its
    last fix ends up to about ``|v| * (time since the fix)`` away from the extrapolation, so k is of the
    order of the refresh interval: the default is 30 s (the profile's ``estimator.uncertainty_k_s``).
    ``k_s = 0`` or a zero speed gives r = 0, where every link function below is exactly the deterministic
    ``[d <= R]``.
    """
    if not (math.isfinite(k_s) and k_s >= 0.0):
        raise ParameterError("k_s", f"must be finite and >= 0, got {k_s!r}")
    v = np.abs(np.asarray(speed_mps, dtype=np.float64))
    if not np.all(np.isfinite(v)):
        raise ParameterError("speed_mps", "must be finite")
    out: FloatArray = k_s * v
    return out


def relay_link_probability(d_m: ArrayLike, range_m: ArrayLike, r_m: ArrayLike) -> FloatArray:
    """Probability that a relay at distance ``d_m`` from a tracker's estimate is within ``range_m`` of it.

    Thesis (4.31): ``I(d, R, r) / (pi r^2)`` for a tracker uniform in a disk of radius ``r_m``. Exactly 1
    when ``d + r <= R``, exactly 0 when ``d >= R + r``, and exactly ``[d <= R]`` when ``r = 0``.
    Broadcasts; ``d_m`` must be >= 0, ``range_m`` and ``r_m`` finite and >= 0.
    """
    d = np.asarray(d_m, dtype=np.float64)
    big = np.asarray(range_m, dtype=np.float64)
    r = np.asarray(r_m, dtype=np.float64)
    _check_nonneg("range_m", big)  # validated before broadcasting: the hot path passes (M, N) distances
    _check_nonneg("r_m", r)
    return _relay_link(d, big, r)


def _relay_link(d: FloatArray, big: FloatArray, r: FloatArray) -> FloatArray:
    """:func:`relay_link_probability` without input validation."""
    shape = np.broadcast_shapes(d.shape, big.shape, r.shape)
    out = np.asarray(d + r <= big, dtype=np.float64).reshape(shape)
    frac = (d + r > big) & (d < big + r) & (r > 0.0)
    if np.any(frac):
        frac = np.broadcast_to(frac, shape)
        df, bf, rf = (np.broadcast_to(a, shape)[frac] for a in (d, big, r))
        # d + r > R > 0 here, and the clipped kernel also covers the range disk inside the uncertainty
        # disk (r > R), so no further case analysis is needed.
        out[frac] = np.clip(lens_partial(df, bf, rf) / (math.pi * rf * rf), 0.0, 1.0)
    return out


def _integrate_pieces(
    x0: FloatArray,
    x1: FloatArray,
    big: FloatArray,
    ra: FloatArray,
    d: FloatArray,
    rb: FloatArray,
    inner: bool,
) -> FloatArray:
    """Sum over the pieces [x0, x1] (1-D arrays) of integral of w_a(x) G_b(x) dx.

    ``inner`` selects G_b = x^2 / r_b^2 (circle of radius x inside disk b, when d < r_b) instead of the
    partial-overlap lens form.
    """
    length = np.maximum(x1 - x0, 0.0)
    x = x0[:, None] + length[:, None] * _HALF_ONE_MINUS_COS  # (K, n) nodes inside the piece, x > 0
    # Clipped kernels: a node rounded onto (or just past) a piece end gets the exact limiting value.
    w = chord_partial(x, big[:, None], ra[:, None]) / (math.pi * ra * ra)[:, None]
    if inner:
        g = (x / rb[:, None]) ** 2
    else:  # here d > 0: this piece is empty when d = 0 (then |d - r_b| = d + r_b)
        g = lens_partial(d[:, None], x, rb[:, None]) / (math.pi * rb * rb)[:, None]
    out: FloatArray = length * ((w * g) @ _HALF_SIN_W)
    return out


def _tracker_fractional(d: FloatArray, big: FloatArray, ra: FloatArray, rb: FloatArray) -> FloatArray:
    """Tracker-tracker probability for 1-D arrays with ra >= rb > 0 and a fractional outcome."""
    s0, s1 = np.abs(big - ra), big + ra  # support of w_a
    g0, g1 = np.abs(d - rb), d + rb  # G_b = 0 (or x^2/rb^2) below g0, 1 above g1
    p = _relay_link(np.maximum(g1, s0), big, ra)  # the part where G_b = 1
    lo, hi = np.maximum(s0, g0), np.minimum(s1, g1)
    sel = hi > lo
    if np.any(sel):
        p[sel] += _integrate_pieces(lo[sel], hi[sel], big[sel], ra[sel], d[sel], rb[sel], inner=False)
    hi_in = np.minimum(s1, g0)
    sel = (d < rb) & (hi_in > s0)
    if np.any(sel):
        p[sel] += _integrate_pieces(s0[sel], hi_in[sel], big[sel], ra[sel], d[sel], rb[sel], inner=True)
    out: FloatArray = np.clip(p, 0.0, 1.0)
    return out


def tracker_link_probability(
    d_m: ArrayLike, range_m: ArrayLike, r_i_m: ArrayLike, r_j_m: ArrayLike
) -> FloatArray:
    """Probability that two trackers are within ``range_m`` when each is uniform in its uncertainty disk.

    Thesis (4.35)-(4.37), computed as explained in the module docstring. ``d_m`` is the distance between
    the two estimates, ``r_i_m`` and ``r_j_m`` the uncertainty radii. Exact limits: both radii 0 gives
    ``[d <= R]``; one radius 0 gives :func:`relay_link_probability` with the other; ``d + r_i + r_j <= R``
    gives 1 and ``d >= R + r_i + r_j`` gives 0. Symmetric in (i, j) bit for bit. Broadcasts.
    """
    shape, (d, big, ri, rj) = broadcast_flat(d_m, range_m, r_i_m, r_j_m)
    _check_nonneg("range_m", big)
    _check_nonneg("r_i_m", ri)
    _check_nonneg("r_j_m", rj)
    ra, rb = np.maximum(ri, rj), np.minimum(ri, rj)
    out = (d + ra + rb <= big).astype(np.float64)
    one_sided = (rb == 0.0) & (ra > 0.0)
    if np.any(one_sided):
        out[one_sided] = _relay_link(d[one_sided], big[one_sided], ra[one_sided])
    frac = (rb > 0.0) & (d + ra + rb > big) & (d < big + ra + rb)
    if np.any(frac):
        out[frac] = _tracker_fractional(d[frac], big[frac], ra[frac], rb[frac])
    return out.reshape(shape)


def _pairwise_distance(a: FloatArray, b: FloatArray) -> FloatArray:
    out: FloatArray = cdist(a, b)
    return out


def _positions(name: str, pos: ArrayLike) -> FloatArray:
    p = np.asarray(pos, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 2:
        raise ParameterError(name, f"expected shape (N, 2) ENU metres, got {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ParameterError(name, "must be finite")
    return p


def tracker_link_matrix(pos_m: ArrayLike, r_m: ArrayLike, range_m: float) -> FloatArray:
    """Symmetric (N, N) matrix of tracker-tracker link probabilities for estimates ``pos_m`` (N, 2).

    ``r_m`` (N,) are the uncertainty radii. The diagonal is 1 by convention (a node reaches itself); the
    connectivity functions never read it. Only the upper triangle is computed, then mirrored, so the matrix
    is exactly symmetric.
    """
    p = _positions("pos_m", pos_m)
    r = np.broadcast_to(np.asarray(r_m, dtype=np.float64), (p.shape[0],))
    iu, ju = np.triu_indices(p.shape[0], k=1)
    d = np.hypot(*(p[iu] - p[ju]).T)
    out = np.eye(p.shape[0])
    prob = tracker_link_probability(d, range_m, r[iu], r[ju])
    out[iu, ju] = prob
    out[ju, iu] = prob
    return out


def relay_link_vector(
    relay_pos_m: ArrayLike, tracker_pos_m: ArrayLike, r_m: ArrayLike, range_m: float
) -> FloatArray:
    """(M, N) relay-tracker link probabilities for M candidate relay positions (M, 2) and N trackers.

    ``r_m`` (N,) are the trackers' uncertainty radii; the relay's own position is taken as known (4.31).
    """
    q = _positions("relay_pos_m", relay_pos_m)
    p = _positions("tracker_pos_m", tracker_pos_m)
    r = np.broadcast_to(np.asarray(r_m, dtype=np.float64), (p.shape[0],))
    return relay_link_probability(_pairwise_distance(q, p), range_m, r[None, :])
