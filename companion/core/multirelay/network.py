"""The k-relay network on a hard radio range R (metres) and the range it needs.

Connectivity with k relays (relays' positions known, links within R):

* multi-hop: the graph over the N trackers and the k relays, an edge for every pair within R, is connected;
* single-hop: every tracker links directly to some relay (within R of it) and the relays form a connected
  backbone (the graph over the relays alone, relay-relay links within R, is connected). Tracker-tracker
  links do not count. For k = 1 this is the thesis's star.

The range a configuration needs, ``R*`` (connected iff ``R* <= R``, so ``R - R*`` is a margin in metres):

* multi-hop: the longest edge of the minimum spanning tree over trackers + relays (the bottleneck);
* single-hop: ``max(max_i min_r |p_i - x_r|, bottleneck of the relays' own MST)``.

Both are vectorised over M candidate configurations (Prim's algorithm on (M, n) arrays, n = N + k <= 15).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from companion.core.multirelay import MAX_RELAYS
from companion.errors import ParameterError

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


def mst_bottleneck(points: FloatArray) -> FloatArray:
    """Longest MST edge (M,) of point sets ``points`` (M, n, 2); 0 for n <= 1."""
    m, n = points.shape[0], points.shape[1]
    if n <= 1:
        return np.zeros(m)
    diff = points[:, :, None, :] - points[:, None, :, :]
    d = np.sqrt(diff[..., 0] ** 2 + diff[..., 1] ** 2)  # (M, n, n)
    best = d[:, 0, :].copy()
    done = np.zeros((m, n), dtype=bool)
    done[:, 0] = True
    out = np.zeros(m)
    rows = np.arange(m)
    for _ in range(n - 1):
        cand = np.where(done, np.inf, best)
        k = np.argmin(cand, axis=1)
        w = cand[rows, k]
        np.maximum(out, w, out=out)
        done[rows, k] = True
        np.minimum(best, d[rows, k, :], out=best)
    return out


def check_relays(relays: ArrayLike, name: str = "relays") -> FloatArray:
    """Relay configurations as (M, k, 2) float, 1 <= k <= MAX_RELAYS, finite."""
    x = np.asarray(relays, dtype=np.float64)
    if x.ndim == 2:
        x = x[None]
    if x.ndim != 3 or x.shape[2] != 2:
        raise ParameterError(name, f"expected shape (M, k, 2) or (k, 2) ENU metres, got {x.shape}")
    if not 1 <= x.shape[1] <= MAX_RELAYS:
        raise ParameterError(name, f"need 1..{MAX_RELAYS} relays, got k = {x.shape[1]}")
    if not np.all(np.isfinite(x)):
        raise ParameterError(name, "relay positions must be finite")
    return x


def needed_range_k(trackers: ArrayLike, relays: ArrayLike, mode: str) -> FloatArray:
    """``R*`` (M,) for trackers (N, 2) and M relay configurations (M, k, 2) (module docstring)."""
    p = np.asarray(trackers, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 2:
        raise ParameterError("trackers", f"expected shape (N, 2) ENU metres, got {p.shape}")
    x = check_relays(relays)
    m = x.shape[0]
    if mode == "multi":
        nodes = np.concatenate([np.broadcast_to(p, (m, *p.shape)), x], axis=1)
        return mst_bottleneck(nodes)
    if mode != "single":
        raise ParameterError("mode", f"expected 'single' or 'multi', got {mode!r}")
    if p.shape[0] == 0:
        return mst_bottleneck(x)
    diff = p[None, :, None, :] - x[:, None, :, :]  # (M, N, k, 2)
    cover = np.sqrt(diff[..., 0] ** 2 + diff[..., 1] ** 2).min(axis=2).max(axis=1)
    out: FloatArray = np.maximum(cover, mst_bottleneck(x))
    return out


def connected_series_k(
    tracker_pos_m: ArrayLike, relay_pos_m: ArrayLike, range_m: float, mode: str
) -> BoolArray:
    """(T,) connected flags for trackers (N, T, 2) and k relays (k, T, 2) on the hard range ``range_m``.

    Exact up to the comparison ``R* <= R`` (for k = 1 it agrees with
    :func:`companion.core.planner.scoring.connected_series`; tests check it)."""
    p = np.asarray(tracker_pos_m, dtype=np.float64)
    q = np.asarray(relay_pos_m, dtype=np.float64)
    if p.ndim != 3 or p.shape[2] != 2 or q.ndim != 3 or q.shape[1:] != (p.shape[1], 2):
        raise ParameterError(
            "relay_pos_m", f"expected (k, T, 2) with trackers (N, T, 2), got {q.shape}, {p.shape}"
        )
    if not range_m > 0:
        raise ParameterError("range_m", f"must be > 0, got {range_m!r}")
    out = np.empty(p.shape[1], dtype=bool)
    chunk = 512
    for s in range(0, p.shape[1], chunk):
        e = min(p.shape[1], s + chunk)
        out[s:e] = needed_series(p[:, s:e], q[:, s:e], mode) <= range_m
    return out


def needed_series(tracker_pos_m: FloatArray, relay_pos_m: FloatArray, mode: str) -> FloatArray:
    """``R*`` (T,) along time: trackers (N, T, 2), relays (k, T, 2)."""
    p = tracker_pos_m.transpose(1, 0, 2)  # (T, N, 2)
    x = relay_pos_m.transpose(1, 0, 2)  # (T, k, 2)
    if mode == "multi":
        return mst_bottleneck(np.concatenate([p, x], axis=1))
    if mode != "single":
        raise ParameterError("mode", f"expected 'single' or 'multi', got {mode!r}")
    diff = p[:, :, None, :] - x[:, None, :, :]
    cover = np.sqrt(diff[..., 0] ** 2 + diff[..., 1] ** 2).min(axis=2).max(axis=1)
    out: FloatArray = np.maximum(cover, mst_bottleneck(x))
    return out
