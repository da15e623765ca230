"""The two relays planned jointly past the window: a coarse programme over both relays' cells (multi-hop).

The per-relay programmes (:mod:`.programme`) see the far steps with the other relay as a model (parked on
its last target), and the pick between placement and refined targets sees only the window. Where the
window ties (the pair connects all of it with the margin) nothing sees that the network will outgrow where
the pair ends up. This module values the pair's positions at the window's end by
the best the two relays can still do together over the far steps: a backward programme over the joint
state (relay a's cell, relay b's cell), far steps of ``far_step_s`` after the window, cells of
``V_max * far_step_s`` (a far step moves each relay at most one cell, along an axis: a pessimistic reach on
the diagonals), each relay on its own square grid about where it is now, wide enough for all it can reach.

The reward is the chance the network is connected, ``clip(1/2 + (R - R*) / (2 u), 0, 1)`` (the pick's, no
shaping), taken as the mean of the connected flags at three ranges ``R + u (2 q - 1)``, q = 1/6, 1/2, 5/6.
The flags need no spanning tree: with the trackers' own components at range r, relays a and b connect the
network iff together they touch every component and either link each other or touch a common one.
"""

from __future__ import annotations

import math
from collections.abc import Generator
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from companion.core.multirelay.cover import component_bits, touch
from companion.core.multirelay.network import FloatArray
from companion.core.planner.base import PlannerConfig, TrackerView
from companion.errors import ParameterError

F32 = NDArray[np.float32]
#: The components the pair test tells apart (one bit each); fleets of more trackers get no pair programme.
MAX_COMPONENTS = 64
_LEVELS = (1.0 / 6.0, 0.5, 5.0 / 6.0)


@dataclass(frozen=True)
class PairFar:
    """``cont[iya, ixa, iyb, ixb]``: the discounted value (coarse steps) of the far steps from relay a at
    cell (iya, ixa) of its grid and relay b at (iyb, ixb) of its own at the window's end."""

    origin_m: FloatArray  # (2, 2): relay r's cell (0, 0) at origin_m[r] (x, y)
    cell_m: float
    cont: F32

    def lookup(self, a_m: FloatArray, b_m: FloatArray) -> FloatArray:
        """``cont`` multilinearly interpolated at relay positions ``a_m``, ``b_m`` (C, 2): (C,)."""
        n = self.cont.shape[0]
        idx, frac = [], []
        for r, pos in enumerate((a_m, b_m)):
            for axis in (1, 0):  # y then x
                f = np.clip((pos[:, axis] - self.origin_m[r, axis]) / self.cell_m, 0.0, n - 1.000001)
                i = f.astype(np.intp)
                idx.append(i)
                frac.append(f - i)
        out = np.zeros(a_m.shape[0])
        for corner in range(16):
            w = np.ones(a_m.shape[0])
            at = []
            for d in range(4):
                up = (corner >> d) & 1
                w = w * (frac[d] if up else 1.0 - frac[d])
                at.append(idx[d] + up)
            out += w * self.cont[at[0], at[1], at[2], at[3]]
        return out


def pair_connected(a_cells_m: FloatArray, b_cells_m: FloatArray, d_ab_m: F32, points_m: FloatArray,
                   range_m: float) -> NDArray[np.bool_]:
    """(A, B): is the network of ``points_m`` (N, 2) plus relay a at ``a_cells_m[i]`` (A, 2) and relay b
    at ``b_cells_m[j]`` (B, 2) connected at ``range_m`` (``d_ab_m``: their distances, (A, B))?"""
    bits, full = component_bits(points_m, range_m)  # the covering proof's component masks, as its touch
    m = full.bit_length()
    if m > MAX_COMPONENTS:
        raise ParameterError("points_m", f"{m} components at {range_m:.0f} m: the pair test takes at most "
                                         f"{MAX_COMPONENTS}")
    kind = np.uint16 if m <= 16 else np.uint64  # a bit per component; the narrow type is the fast one

    def touched(cells: FloatArray) -> NDArray[np.unsignedinteger]:
        out: NDArray[np.unsignedinteger] = touch(points_m, cells, bits, range_m).view(np.uint64).astype(kind)
        return out

    ma, mb = touched(a_cells_m), touched(b_cells_m)
    every = (ma[:, None] | mb[None, :]) == kind(full)
    joined = ((ma[:, None] & mb[None, :]) != 0) | (d_ab_m <= range_m)
    out: NDArray[np.bool_] = every & joined
    return out


def _dilate(v: F32) -> F32:
    """Max over both relays' one-cell moves (each: stay, or one cell along an axis): relay a's, then b's."""
    for axes in ((0, 1), (2, 3)):
        out = v.copy()
        for axis in axes:
            lo = [slice(None)] * 4
            hi = [slice(None)] * 4
            lo[axis], hi[axis] = slice(0, -1), slice(1, None)
            np.maximum(out[tuple(lo)], v[tuple(hi)], out=out[tuple(lo)])
            np.maximum(out[tuple(hi)], v[tuple(lo)], out=out[tuple(hi)])
        v = out
    return v


def pair_far(view: TrackerView, relays_xy: FloatArray,
             pc: PlannerConfig) -> Generator[None, None, PairFar | None]:
    """The far programme of the pair at ``relays_xy`` (2, 2) (module docstring), one ``yield`` per far
    step; None unless two relays, multi-hop, ``far_s`` > 0 and 1..``MAX_COMPONENTS`` trackers."""
    s = pc.lookahead
    if relays_xy.shape[0] != 2 or pc.mode != "multi" or s.far_s <= 0 or not 0 < view.n <= MAX_COMPONENTS:
        return None
    v_max = pc.control_set.max_speed_mps
    window_s = s.n_window_steps * s.coarse_step_s
    step = s.far_step_s
    n_far = s.n_far_steps
    cell = v_max * step
    half = math.ceil((window_s + n_far * step) * v_max / cell) + 1
    axis = np.arange(-half, half + 1, dtype=np.float64) * cell
    n = axis.size
    grids = []
    for r in range(2):
        gy, gx = np.meshgrid(relays_xy[r, 1] + axis, relays_xy[r, 0] + axis, indexing="ij")
        grids.append(np.stack([gx.ravel(), gy.ravel()], axis=1))
    a, b = grids
    d_ab = np.hypot(a[:, None, 0] - b[None, :, 0], a[:, None, 1] - b[None, :, 1]).astype(np.float32)
    per = step / s.coarse_step_s
    gamma = np.float32(s.discount**per)
    value: F32 | None = None
    for m in range(n_far, 0, -1):
        lead = window_s + m * step
        p = view.at(lead)
        u = s.uncertainty_m(lead)
        reward = np.zeros((n * n, n * n), dtype=np.float32)
        for q in _LEVELS:
            reward += pair_connected(a, b, d_ab, p, pc.range_m + u * (2.0 * q - 1.0))
        reward *= np.float32(per / len(_LEVELS))
        r4 = reward.reshape(n, n, n, n)
        value = r4 if value is None else r4 + gamma * _dilate(value)
        yield
    assert value is not None
    origin = relays_xy - half * cell
    return PairFar(origin, cell, gamma * _dilate(value))
