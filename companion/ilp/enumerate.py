"""Exhaustive enumeration of every placement: the ground truth the ILPs are tested against.

Every set of N distinct placement cells is scored directly from A and E (hop distances by Floyd-Warshall
on the N drones, coverage by OR of the drones' coverage rows), with the objective of
:mod:`companion.ilp.problem`. Vectorised in chunks; C(50, 4) = 230,300 placements take about a second.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np

from companion.errors import ParameterError
from companion.ilp.grid import group_cover_columns, placement_hops
from companion.ilp.problem import CoverageProblem

#: Objective values within this of the best count as ties.
TIE_TOL = 1e-9


@dataclass(frozen=True, slots=True)
class EnumerationResult:
    n_placements: int  #: C(N_G, N) placements examined
    n_feasible: int  #: placements within the hop limit
    best_objective: float  #: -inf if none is feasible
    best_weighted_coverage: float
    best_total_hops: int
    best_cells: tuple[tuple[int, ...], ...]  #: every optimal placement (ties included), sorted cells


def enumerate_optimum(
    problem: CoverageProblem, max_placements: int = 3_000_000, chunk: int = 50_000
) -> EnumerationResult:
    """Best placement(s) by checking all C(N_G, N); ParameterError if that exceeds ``max_placements``."""
    n_cells, n = problem.geometry.n_sites, problem.n_drones
    total = math.comb(n_cells, n)
    if total > max_placements:
        raise ParameterError(
            "n_drones", f"{total:,} placements exceed the enumeration limit {max_placements:,}"
        )
    cols, wg = group_cover_columns(problem.geometry.cover, problem.w)
    comm = problem.geometry.comm
    eps = problem.eps
    off = ~np.eye(n, dtype=bool)
    it = itertools.combinations(range(n_cells), n)
    best = -math.inf
    best_cov, best_hops = 0.0, 0
    best_cells: list[tuple[int, ...]] = []
    n_feasible = 0
    while True:
        flat = np.fromiter(itertools.chain.from_iterable(itertools.islice(it, chunk)), dtype=np.int64)
        if flat.size == 0:
            break
        cells = flat.reshape(-1, n)
        hop = placement_hops(comm, cells)
        ok = hop[:, off].max(axis=1) <= problem.hops if n > 1 else np.ones(cells.shape[0], dtype=bool)
        if not ok.any():
            continue
        cells, hop = cells[ok], hop[ok]
        n_feasible += int(ok.sum())
        h_total = hop[:, off].sum(axis=1) if n > 1 else np.zeros(cells.shape[0], dtype=np.int64)
        covered = cols[cells].any(axis=1)  # (M, groups)
        cov = covered.astype(float) @ wg
        obj = cov - eps * h_total
        top = float(obj.max())
        if top > best + TIE_TOL:
            best, best_cells = top, []
        if top >= best - TIE_TOL:
            idx = np.flatnonzero(obj >= best - TIE_TOL)
            best_cells.extend(tuple(int(c) for c in cells[i]) for i in idx)
            best_cov, best_hops = float(cov[idx[0]]), int(h_total[idx[0]])
    return EnumerationResult(total, n_feasible, best, best_cov, best_hops, tuple(sorted(best_cells)))
