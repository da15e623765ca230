"""The ideal-relay bound (thesis 5.3.1, generalised to any number of trackers): for one instant, is there
ANY relay position that makes the network connected with a hard radio range R (metres)?

* single-hop: the relay must be within R of every tracker, i.e. the N range disks have a common point,
  i.e. the smallest enclosing circle (SEC) of the trackers has radius <= R.
* multi-hop: let K_1..K_k be the components of the trackers' own graph (edge iff distance <= R). If k = 1
  the trackers are already connected (the relay joins them anywhere within R of one). Otherwise the relay
  must be within R of at least one member of every component. Claim: such a point exists iff
  ``min over selections (one member per component) of SEC radius(selection) <= R``. Proof: if x works,
  pick for each component a member within R of x; the circle of radius R about x encloses the selection,
  so its SEC radius is <= R. Conversely the SEC centre of a selection with radius <= R is within R of one
  member of each component. The same argument shows that the SEC centre of the best selection minimises
  ``g(x) = max_K min_{i in K} |x - p_i|``, the range the relay needs, which gives
  :func:`best_relay_point`. There are prod |K_j| selections (<= 81 for N <= 12), each an exact closed
  form (:func:`companion.core.geometry.sec_batch`), so the test is exact for any N, not only the
  thesis's N = 3 case analysis.

:func:`ideal_series` vectorises over time: the component pattern is computed for every step at once,
then steps are grouped by pattern and each group's selections are evaluated as one numpy batch.
"""

from __future__ import annotations

import itertools
import math
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from companion.core.connectivity import component_labels, partition_groups
from companion.core.geometry import sec_batch, smallest_enclosing_circle
from companion.errors import ParameterError

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]
Mode = Literal["single", "multi"]


def _check_range(range_m: float) -> float:
    r = float(range_m)
    if not (math.isfinite(r) and r > 0.0):
        raise ParameterError("range_m", f"the radio range must be finite and > 0, got {range_m!r}")
    return r


def _check_mode(mode: str) -> None:
    if mode not in ("single", "multi"):
        raise ParameterError("mode", f"expected 'single' or 'multi', got {mode!r}")


def _points(points: ArrayLike) -> FloatArray:
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 2 or p.shape[0] < 1:
        raise ParameterError("points", f"expected shape (N, 2) ENU metres with N >= 1, got {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ParameterError("points", "tracker positions must be finite")
    return p


def _adjacency(p: FloatArray, range_m: float) -> BoolArray:
    """Tracker graph(s) for positions (..., N, 2): edge iff distance <= R."""
    diff = p[..., :, None, :] - p[..., None, :, :]
    out: BoolArray = np.hypot(diff[..., 0], diff[..., 1]) <= range_m
    return out


def _selections(labels: NDArray[np.int64]) -> NDArray[np.intp]:
    """All ways (S, k) to pick one member of each of the k components of a label row."""
    groups = [np.flatnonzero(labels == lab).tolist() for lab in np.unique(labels)]
    return np.array(list(itertools.product(*groups)), dtype=np.intp).reshape(-1, len(groups))


def _best_selection(p: FloatArray, labels: NDArray[np.int64]) -> tuple[FloatArray, float]:
    """SEC (centre, radius) of the selection with the smallest SEC radius."""
    sel = _selections(labels)
    centres, radii = sec_batch(p[sel])  # (S, 2), (S,)
    best = int(np.argmin(radii))
    return centres[best], float(radii[best])


def _some_sec_within(pts: FloatArray, range_m: float) -> BoolArray:
    """For point sets ``pts`` (B, S, k, 2): whether some of the S sets of each batch row has SEC radius
    <= R. Exact; Jung's theorem (diameter D: D / 2 <= SEC radius <= D / sqrt 3 in the plane) settles
    most rows without the closed-form triple search."""
    diff = pts[..., :, None, :] - pts[..., None, :, :]
    diam = np.hypot(diff[..., 0], diff[..., 1]).max(axis=(-1, -2))  # (B, S)
    surely = diam <= math.sqrt(3.0) * range_m
    maybe = diam <= 2.0 * range_m
    out: BoolArray = np.any(surely, axis=1)
    todo = np.flatnonzero(~out & np.any(maybe, axis=1))
    if todo.size:
        radii = sec_batch(pts[todo])[1]
        out[todo] = np.any(radii <= range_m, axis=1)
    return out


def ideal_feasible(points: ArrayLike, range_m: float, mode: Mode) -> bool:
    """Whether some relay position connects trackers at ``points`` (N, 2) with hard range ``range_m``."""
    p = _points(points)
    big = _check_range(range_m)
    _check_mode(mode)
    if mode == "single":
        return smallest_enclosing_circle(p)[1] <= big
    labels = component_labels(_adjacency(p, big))
    if np.all(labels == 0):
        return True
    return _best_selection(p, labels)[1] <= big


def ideal_series(pos: ArrayLike, range_m: float, mode: Mode) -> BoolArray:
    """:func:`ideal_feasible` for every step of a time series ``pos`` (N, T, 2): returns (T,) bool.

    Vectorised: single-hop is one batched SEC test over the T steps; multi-hop computes every step's
    component pattern at once and tests each distinct pattern's selections as one batch.
    """
    a = np.asarray(pos, dtype=np.float64)
    if a.ndim != 3 or a.shape[2] != 2 or a.shape[0] < 1:
        raise ParameterError("pos", f"expected shape (N, T, 2) ENU metres with N >= 1, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ParameterError("pos", "tracker positions must be finite")
    big = _check_range(range_m)
    _check_mode(mode)
    p = np.ascontiguousarray(a.transpose(1, 0, 2))  # (T, N, 2)
    if mode == "single":
        return _some_sec_within(p[:, None], big)
    labels = component_labels(_adjacency(p, big))  # (T, N)
    feasible = np.ones(p.shape[0], dtype=bool)
    first, inverse = partition_groups(labels)
    for g in range(first.size):
        row = labels[first[g]]
        if np.all(row == 0):
            continue  # the trackers are connected on their own
        steps = np.flatnonzero(inverse == g)
        sel = _selections(row)  # (S, k)
        feasible[steps] = _some_sec_within(p[steps][:, sel, :], big)
    return feasible


def best_relay_point(points: ArrayLike, range_m: float, mode: Mode) -> tuple[FloatArray, float]:
    """The relay position that needs the least range, and its margin ``range_m - needed`` in metres.

    * single-hop: the trackers' SEC centre; margin = R - SEC radius (< 0 when single-hop is infeasible).
    * multi-hop, trackers not connected on their own: the minimiser of
      ``g(x) = max over components K of min_{i in K} |x - p_i|`` (the SEC centre of the best selection,
      see the module docstring); margin = R - g(x), >= 0 iff :func:`ideal_feasible`.
    * multi-hop, trackers already connected: g's minimum (0) is attained at every tracker, so a more
      useful point is returned: the trackers' SEC centre (central, ready for the group to split) when it
      is within R of some tracker, margin = R - (distance to the nearest tracker); otherwise (a long chain)
      the tracker nearest that centre, margin = R. In all cases margin = R - g(point) for the point
      returned, so planners may compare margins across instants.
    """
    p = _points(points)
    big = _check_range(range_m)
    _check_mode(mode)
    if mode == "single":
        centre, radius = smallest_enclosing_circle(p)
        return centre, big - radius
    labels = component_labels(_adjacency(p, big))
    if not np.all(labels == 0):
        centre, radius = _best_selection(p, labels)
        return centre, big - radius
    centre, _ = smallest_enclosing_circle(p)
    dist = np.hypot(*(p - centre).T)
    nearest = int(np.argmin(dist))
    if dist[nearest] <= big:
        return centre, big - float(dist[nearest])
    return p[nearest].copy(), big
