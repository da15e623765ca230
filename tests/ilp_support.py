"""Small coverage instances for the ILP tests: builders, a seeded battery, and the check against
exhaustive enumeration."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.ilp.problem import CoverageProblem

KM = 1000.0


def problem(nx: int, ny: int, n: int, hops: int, r_cov_km: float, r_com_km: float, *, g_km: float = 2.0,
            weights: np.ndarray | None = None, epsilon: float | None = None) -> CoverageProblem:
    return CoverageProblem.build(
        width_m=nx * 10 * KM, length_m=ny * 10 * KM, drone_grid_m=10 * KM, cover_grid_m=g_km * KM,
        n_drones=n, r_cov_m=r_cov_km * KM, r_com_m=r_com_km * KM, hops=hops, weights=weights, epsilon=epsilon,
    )


def random_instances(seed: int, count: int, max_cells: int) -> list[CoverageProblem]:
    rng = np.random.default_rng(seed)
    out: list[CoverageProblem] = []
    while len(out) < count:
        nx, ny = int(rng.integers(2, 5)), int(rng.integers(2, 5))
        if nx * ny > max_cells:
            continue
        g = float(rng.choice([2.0, 5.0, 10.0]))
        n = int(rng.integers(1, min(4, nx * ny) + 1))
        w = None
        if rng.random() < 0.5:
            n_cover = round(nx * 10 / g) * round(ny * 10 / g)
            w = rng.integers(0, 4, n_cover).astype(float)
        out.append(problem(nx, ny, n, int(rng.integers(1, 4)), float(rng.uniform(3, 20)),
                           float(rng.uniform(10, 25)), g_km=g, weights=w))
    return out


def check_against(sol: object, truth: object) -> None:
    from companion.ilp.coverage import CoverageSolution
    from companion.ilp.enumerate import EnumerationResult

    assert isinstance(sol, CoverageSolution) and isinstance(truth, EnumerationResult)
    if truth.best_objective == -math.inf:
        assert sol.status == "infeasible" and not sol.cells
        return
    assert sol.optimal and sol.status == "optimal"
    assert sol.objective == pytest.approx(truth.best_objective, abs=1e-6)
    assert sol.model_objective == pytest.approx(sol.objective, abs=1e-6)  # the model means what we say
    assert sol.cells in truth.best_cells
