"""A quick feasible placement for a coverage instance: greedy growth, then best-improvement swaps.

Only a primal bound for the exact solve (:mod:`companion.ilp.coverage`): its coverage L lets the first
stage forbid cells, pairs and triples that cannot reach L (:mod:`companion.ilp.bounds`) before the MILP
is built. Nothing here is claimed optimal; the MILP proves (or improves on) it.

Growth keeps the network connected (each new drone linked to one already placed); a swap moves one drone
to another cell and is taken when it keeps the hop limit and covers strictly more weight, so the search
ends. Several starts (the best single cells) guard against one poor greedy path. Deterministic.
"""

from __future__ import annotations

import numpy as np

from companion.ilp.grid import FloatArray, IntArray, group_cover_columns, placement_hops
from companion.ilp.problem import CoverageProblem

#: Greedy starts tried (the cells with the largest own coverage).
STARTS = 6
#: Swap rounds per start (each strictly improves, so this only bounds pathological cases).
MAX_ROUNDS = 200


def _coverage(cols: np.ndarray, wg: FloatArray, cells: IntArray) -> FloatArray:
    """Weighted coverage of each row of ``cells`` (M, N)."""
    return np.asarray(cols[cells].any(axis=1).astype(float) @ wg, dtype=float)


def _feasible(problem: CoverageProblem, cells: IntArray) -> np.ndarray:
    """Rows of ``cells`` whose drones are all within the hop limit of each other."""
    n = cells.shape[1]
    if n < 2:
        return np.ones(cells.shape[0], dtype=bool)
    hop = placement_hops(problem.geometry.comm, cells)
    off = ~np.eye(n, dtype=bool)
    return np.asarray(hop[:, off].max(axis=1) <= problem.hops)


def _grow(problem: CoverageProblem, cols: np.ndarray, wg: FloatArray, first: int) -> IntArray | None:
    """Add, one at a time, the cell linked to the placed drones that gains most; None if stuck."""
    comm = problem.geometry.comm
    cells = [first]
    while len(cells) < problem.n_drones:
        linked = np.array(comm[cells].any(axis=0), dtype=bool)
        linked[cells] = False
        cand = np.flatnonzero(linked)
        if cand.size == 0:
            return None
        rows = np.column_stack([np.tile(cells, (cand.size, 1)), cand])
        ok = _feasible(problem, rows)
        if not ok.any():
            return None
        rows = rows[ok]
        cells = [int(c) for c in rows[int(np.argmax(_coverage(cols, wg, rows)))]]
    return np.array(cells, dtype=np.int64)


def _improve(problem: CoverageProblem, cols: np.ndarray, wg: FloatArray, cells: IntArray) -> IntArray:
    """Best-improvement single-drone moves until none covers more."""
    n_sites = problem.geometry.n_sites
    best = float(_coverage(cols, wg, cells[None, :])[0])
    for _ in range(MAX_ROUNDS):
        free = np.setdiff1d(np.arange(n_sites), cells)
        rows = np.repeat(cells[None, :], cells.size * free.size, axis=0)
        slot = np.repeat(np.arange(cells.size), free.size)  # which drone moves, to which free cell
        rows[np.arange(rows.shape[0]), slot] = np.tile(free, cells.size)
        value = _coverage(cols, wg, rows)
        better = value > best + 1e-9
        if not better.any():
            break
        rows, value = rows[better], value[better]
        order = np.argsort(-value, kind="stable")
        ok = _feasible(problem, rows[order])
        if not ok.any():
            break
        pick = order[int(np.argmax(ok))]
        cells, best = rows[pick], float(value[pick])
    return np.sort(cells)


def greedy_placement(problem: CoverageProblem) -> tuple[tuple[int, ...], float] | None:
    """A feasible placement (sorted cells) and its weighted coverage, or None if the search found none."""
    cols, wg = group_cover_columns(problem.geometry.cover, problem.w)
    own = cols.astype(float) @ wg
    found: tuple[tuple[int, ...], float] | None = None
    for first in np.argsort(-own, kind="stable")[:STARTS]:
        grown = _grow(problem, cols, wg, int(first))
        if grown is None:
            continue
        cells = _improve(problem, cols, wg, grown)
        value = float(_coverage(cols, wg, cells[None, :])[0])
        if found is None or value > found[1] + 1e-9:
            found = (tuple(int(c) for c in cells), value)
    return found
