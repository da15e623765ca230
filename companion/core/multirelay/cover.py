"""A proof that k relays cannot connect the network at one instant: no k relays touch everything.

Every relay must be within R of the trackers it serves (single-hop: every tracker), or of some tracker of
every component it links (multi-hop: when the trackers' own graph at R has m >= 2 components, a component
no relay touches stays apart, so every component is touched by some relay). So k relays connect the
network only if k relays *touch* everything: single-hop, k disks of radius R cover the trackers; multi-hop,
k points each within R of a member of every component in its share, the shares covering all m.

Which sets one relay can touch is finite: a relay at x touches ``S = {trackers within R of x}``, and
``D(S)`` (the points within R of all of S) is a non-empty intersection of equal disks, so it holds a
tracker of S (|S| = 1, or every disk the same) or a point where two of their circles meet (a vertex of
its boundary, or the single point of a tangency). That point touches all of S and maybe more. So the
*candidates* - the trackers and the pairwise intersections of their radius-R circles - touch a superset
of whatever any relay touches, and k relays touch everything only if k candidates do
(:func:`touch_masks`, :func:`cover_ruled_out`). Only the covering is tested, not the relays' own links,
so this rules out fewer instants than the truth (an upper side of the ideal, never a lower one).

Rounding: a tracker counts as touched, and two trackers as linked, within ``R (1 + 1e-9) + 1e-6`` m (the
needed range of a placement is its longest link, computed in another order), so rounding can only make
the test rule out less.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from companion.core.connectivity import component_labels
from companion.core.multirelay.network import FloatArray

_REL, _ABS = 1e-9, 1e-6


def meet(c1: FloatArray, c2: FloatArray, r1: FloatArray | float, r2: FloatArray | float
         ) -> tuple[NDArray[np.bool_], FloatArray, FloatArray]:  # fmt: skip
    """Where the circles (c1, r1) and (c2, r2) meet, elementwise over broadcast shapes (..., 2) and (...):
    whether they do (tangents within ``1e-9`` relative, coincident centres never) and the two points, on
    the left and the right of c1 -> c2 (..., 2) metres (equal at a tangency; meaningless where they do
    not meet). The one circle-meeting of these proofs (candidates, vertices, partners)."""
    delta = np.asarray(c2, dtype=np.float64) - np.asarray(c1, dtype=np.float64)
    r1a, r2a = np.asarray(r1, dtype=np.float64), np.asarray(r2, dtype=np.float64)
    d = np.hypot(delta[..., 0], delta[..., 1])
    ok = (d > 0) & (d <= (r1a + r2a) * (1.0 + _REL)) & (d >= np.abs(r1a - r2a) * (1.0 - _REL))
    safe = np.where(d > 0, d, 1.0)
    along = (r1a * r1a - r2a * r2a + d * d) / (2.0 * safe)
    h = np.sqrt(np.maximum(r1a * r1a - along * along, 0.0))[..., None]
    u = delta / safe[..., None]
    perp = np.stack([-u[..., 1], u[..., 0]], axis=-1)
    base = c1 + along[..., None] * u
    return ok, base + h * perp, base - h * perp


def candidates(points: FloatArray, range_m: float) -> FloatArray:
    """The trackers ``points`` (N, 2) and every pairwise intersection of their circles of radius
    ``range_m`` (tangent pairs once per side; coincident trackers none): (N + 2 P, 2) metres."""
    p = np.asarray(points, dtype=np.float64)
    i, j = np.triu_indices(p.shape[0], k=1)
    ok, left, right = meet(p[i], p[j], range_m, range_m)
    out: FloatArray = np.concatenate([p, left[ok], right[ok]])
    return out


def reach_m(range_m: float) -> float:
    """What counts as within ``range_m`` in these proofs: ``R (1 + 1e-9) + 1e-6`` m (module docstring)."""
    return range_m * (1.0 + _REL) + _ABS


def component_bits(points: FloatArray, reach: float) -> tuple[NDArray[np.int64], int]:
    """Per tracker of ``points`` (N, 2), the bit of its component in the trackers' graph at ``reach``
    (components numbered 0..m-1), and the mask of all m."""
    p = np.asarray(points, dtype=np.float64)
    dtt = np.hypot(p[:, None, 0] - p[None, :, 0], p[:, None, 1] - p[None, :, 1])
    _, label = np.unique(component_labels(dtt <= reach), return_inverse=True)
    return np.left_shift(np.int64(1), label.astype(np.int64)), (1 << (int(label.max()) + 1)) - 1


def touch(points: FloatArray, xs: FloatArray, bits: NDArray[np.int64], reach: float) -> NDArray[np.int64]:
    """The bits (OR of ``bits`` of the trackers ``points`` within ``reach``) each of ``xs`` (X, 2) touches."""
    near = np.hypot(xs[:, None, 0] - points[None, :, 0], xs[:, None, 1] - points[None, :, 1]) <= reach
    out: NDArray[np.int64] = np.bitwise_or.reduce(np.where(near, bits[None, :], np.int64(0)), axis=1)
    return out


def touch_masks(points: FloatArray, range_m: float, mode: str) -> tuple[NDArray[np.int64], int]:
    """What each candidate (:func:`candidates`) touches, as bit masks - single-hop over the trackers,
    multi-hop over the components of the trackers' graph at ``range_m`` - the distinct ones, and the mask
    of everything."""
    p = np.asarray(points, dtype=np.float64)
    reach = reach_m(range_m)
    if mode == "multi":
        bits, full = component_bits(p, reach)
    else:
        bits, full = np.left_shift(np.int64(1), np.arange(p.shape[0], dtype=np.int64)), (1 << p.shape[0]) - 1
    return np.unique(touch(p, candidates(p, range_m), bits, reach)), full


def covers(masks: NDArray[np.int64], full: int, k: int) -> bool:
    """Whether some k of ``masks`` (repeats allowed) have union ``full``."""
    if k == 1:
        return bool(np.any(masks == full))
    unions = masks
    for _ in range(k - 2):
        unions = np.unique(np.bitwise_or.outer(unions, masks))
    need = np.int64(full) & ~unions  # what the last one must bring, per union of k - 1
    return bool(np.any((need[:, None] & ~masks[None, :]) == 0))


def cover_ruled_out(points: FloatArray, range_m: float, mode: str, k: int) -> bool:
    """True when k relays provably cannot connect trackers ``points`` (N, 2) at ``range_m``: no k
    candidates touch every tracker (single-hop) or every component (multi-hop) (module docstring). False
    proves nothing."""
    p = np.asarray(points, dtype=np.float64)
    if p.shape[0] <= 1:
        return False
    masks, full = touch_masks(p, float(range_m), mode)
    if mode == "multi" and full == 1:
        return False  # one component: connected with no relay at all
    return not covers(masks, full, k)
