"""Scoring a relay trajectory on TRUE positions with a hard radio range (the thesis's connected time).

``connected_series`` says, at every sample, whether the network is connected: single-hop, every tracker
within R of the relay; multi-hop, the graph of trackers + relay with an edge for every pair within R is
connected. Vectorised over time; exact (comparisons of squared distances, ``<=`` as in section 5.3.1).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from companion.core.planner.base import FloatArray, Mode
from companion.errors import ParameterError

BoolArray = NDArray[np.bool_]


def connected_series(tracker_pos_m: FloatArray, relay_pos_m: FloatArray, range_m: float,
                     mode: Mode) -> BoolArray:
    """(T,) connected flags for trackers ``(N, T, 2)`` and relay ``(T, 2)`` positions (metres)."""
    p = np.asarray(tracker_pos_m, dtype=np.float64)
    q = np.asarray(relay_pos_m, dtype=np.float64)
    if p.ndim != 3 or p.shape[2] != 2 or q.shape != (p.shape[1], 2):
        raise ParameterError("relay_pos_m",
                             f"expected (T, 2) with trackers (N, T, 2), got {q.shape}, {p.shape}")
    if not range_m > 0:
        raise ParameterError("range_m", f"must be > 0, got {range_m!r}")
    r2 = range_m * range_m
    rel = p - q[None, :, :]
    relay_ok = (rel[..., 0] ** 2 + rel[..., 1] ** 2) <= r2  # (N, T)
    if mode == "single":
        out: BoolArray = np.all(relay_ok, axis=0)
        return out
    n, t = p.shape[0], p.shape[1]
    nodes = np.concatenate([p, q[None]], axis=0).transpose(1, 0, 2)  # (T, N+1, 2)
    diff = nodes[:, :, None, :] - nodes[:, None, :, :]
    adj = ((diff[..., 0] ** 2 + diff[..., 1] ** 2) <= r2).astype(np.float64)  # (T, N+1, N+1)
    reach = np.zeros((t, n + 1))
    reach[:, n] = 1.0  # start from the relay
    for _ in range(n):
        reach = np.minimum(1.0, reach + np.einsum("tij,tj->ti", adj, reach))
    connected: BoolArray = reach.min(axis=1) > 0.5
    return connected
