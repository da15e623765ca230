"""A clairvoyant relay: the best path a relay that knows the trackers' true future could fly.

The bench's ratio is connected time over the *ideal* (a relay that may stand anywhere at every instant,
:func:`~companion.core.ideal.ideal_series`). A real relay flies at most ``V_max``; when the only
connecting region jumps tens of kilometres, no planner can follow it, however well it predicts. This
module measures how much of the ideal such a speed limit leaves: a backward dynamic programme over a
space-time grid on the **true** tracks (every tracker's future known exactly), whose path is then flown
and scored like any planner's.

Grid: cells of ``V_max * block_s / 2`` (so one block's move is at most two cells, which a relay at
``V_max`` covers; the 13 offsets with ``dx^2 + dy^2 <= 4``), one square grid through the relay's start
covering every tracker position of the run plus ``pad_m``. Reward of a cell in block b: how many of the
block's sampled instants (its start and its middle) a relay standing there connects the network at
(``R*(x) <= R``, :func:`~companion.core.planner.margin.needed_range_from_distances`).
Backwards, ``V_b(z) = r_b(z) + max over the offsets V_{b+1}(z + o)``; forwards from the start cell, the
argmax path, flown in straight lines between cell centres at <= ``V_max`` (a fixed wing's 76 m turn
radius at 20 m/s is ignored, as is the bench's minimum speed: the relay may loiter).

The score is achievable (a path at <= ``V_max``), so it is a *lower* bound of what clairvoyance reaches
on this grid, not an upper bound of every planner: a finer grid may do better (at 50 km, where connecting
regions are a few kilometres wide, ``lookahead`` does). What it shows is how much of the ideal's lead a
relay flying at ``V_max`` can take even knowing the future; it does not prove a target out of reach.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from companion.core.planner import Mode
from companion.core.planner.base import FloatArray
from companion.core.planner.margin import needed_range_from_distances, tracker_mst_edges
from companion.errors import ParameterError

#: The one-block moves (cells), at most two cells: dx^2 + dy^2 <= 4.
OFFSETS: tuple[tuple[int, int], ...] = tuple(
    (dy, dx) for dy in range(-2, 3) for dx in range(-2, 3) if dx * dx + dy * dy <= 4
)


def clairvoyant_paths(
    pos_m: FloatArray,
    step_s: float,
    start_xy_m: tuple[float, float],
    ranges_m: Sequence[float],
    mode: Mode,
    max_speed_mps: float,
    *,
    block_s: float = 60.0,
    pad_m: float = 30_000.0,
) -> list[FloatArray]:
    """The clairvoyant relay's positions (T, 2) at the sample times of the true tracks ``pos_m`` (N, T, 2)
    (sampled every ``step_s``), one per range in ``ranges_m`` (metres), starting at ``start_xy_m``."""
    n, t_n = int(pos_m.shape[0]), int(pos_m.shape[1])
    per_block = round(block_s / step_s)
    if n < 1 or t_n < 2:
        raise ParameterError("tracks", f"needs >= 1 tracker and >= 2 samples, got {n} and {t_n}")
    if per_block < 2 or not math.isclose(per_block * step_s, block_s):
        raise ParameterError("block_s", f"must be >= 2 track steps of {step_s:g} s, got {block_s:g}")
    if not max_speed_mps > 0:
        raise ParameterError("max_speed_mps", f"must be > 0, got {max_speed_mps!r}")
    cell = max_speed_mps * block_s / 2.0
    x0, y0 = start_xy_m
    lo = pos_m.reshape(-1, 2).min(axis=0) - pad_m
    hi = pos_m.reshape(-1, 2).max(axis=0) + pad_m
    # cell centres x0 + i * cell, i from ilo..ihi, covering [lo, hi] and the start
    ix_lo, ix_hi = math.floor(min(lo[0] - x0, 0.0) / cell), math.ceil(max(hi[0] - x0, 0.0) / cell)
    iy_lo, iy_hi = math.floor(min(lo[1] - y0, 0.0) / cell), math.ceil(max(hi[1] - y0, 0.0) / cell)
    xs = x0 + cell * np.arange(ix_lo, ix_hi + 1, dtype=np.float64)
    ys = y0 + cell * np.arange(iy_lo, iy_hi + 1, dtype=np.float64)
    ny, nx = ys.size, xs.size
    n_blocks = (t_n - 1) // per_block + 1
    ranges = np.asarray(ranges_m, dtype=np.float64)
    half = per_block // 2
    rewards = np.zeros((len(ranges), n_blocks, ny, nx), dtype=np.uint8)  # sampled instants connected
    dist = np.empty((n, ny, nx))
    for b in range(n_blocks):
        samples = [k for k in (b * per_block, b * per_block + half) if k < t_n]
        for k in samples:
            p = pos_m[:, k, :]
            for i in range(n):
                dx = xs - p[i, 0]
                dy = ys - p[i, 1]
                np.sqrt(dy[:, None] ** 2 + dx[None, :] ** 2, out=dist[i])
            edges = tracker_mst_edges(p) if mode == "multi" else []
            need = needed_range_from_distances(dist, edges, mode)
            for r, rng in enumerate(ranges):
                rewards[r, b] += need <= rng
    start = (-iy_lo, -ix_lo)
    return [_flown_path(rewards[r], start, xs, ys, per_block, t_n) for r in range(len(ranges))]


def _flown_path(reward: np.ndarray, start: tuple[int, int], xs: FloatArray, ys: FloatArray,
                per_block: int, t_n: int) -> FloatArray:
    """Backward programme over ``reward`` (B, ny, nx), then the argmax path from ``start`` interpolated
    to the T samples."""
    n_blocks, ny, nx = reward.shape
    choice = np.zeros((n_blocks, ny, nx), dtype=np.uint8)
    value = reward[-1].astype(np.float64)
    pad = 2
    for b in range(n_blocks - 2, -1, -1):
        padded = np.full((ny + 2 * pad, nx + 2 * pad), -np.inf)
        padded[pad:pad + ny, pad:pad + nx] = value
        best = np.full((ny, nx), -np.inf)
        arg = choice[b]
        for o, (dy, dx) in enumerate(OFFSETS):
            shifted = padded[pad + dy:pad + dy + ny, pad + dx:pad + dx + nx]
            better = shifted > best
            best[better] = shifted[better]
            arg[better] = o
        value = reward[b] + best
    cells = [start]
    for b in range(n_blocks - 1):
        iy, ix = cells[-1]
        dy, dx = OFFSETS[int(choice[b, iy, ix])]
        cells.append((iy + dy, ix + dx))
    centres = np.array([(xs[ix], ys[iy]) for iy, ix in cells])
    k = np.arange(t_n, dtype=np.float64) / per_block
    b0 = np.minimum(k.astype(np.intp), n_blocks - 1)
    b1 = np.minimum(b0 + 1, n_blocks - 1)
    frac = (k - b0)[:, None]
    out: FloatArray = centres[b0] + (centres[b1] - centres[b0]) * frac
    return out
