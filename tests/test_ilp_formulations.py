"""Both ILP formulations against exhaustive enumeration of every placement, and against each other."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from ilp_support import KM, check_against, problem, random_instances

from companion.errors import ParameterError
from companion.ilp.bounds import Restriction, coverage_conflicts, mirror_halves
from companion.ilp.compact import build_compact
from companion.ilp.coverage import _solve_lexicographic, lexicographic_is_exact, solve_coverage
from companion.ilp.enumerate import enumerate_optimum
from companion.ilp.literal import build_literal, literal_size
from companion.ilp.model import ModelTooLargeError
from companion.ilp.problem import CoverageProblem
from companion.ilp.solve import SolverOptions, solve_model


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_compact_matches_exhaustive_enumeration(seed: int) -> None:
    for p in random_instances(seed, 8, max_cells=16):
        check_against(solve_coverage(p, "compact"), enumerate_optimum(p))


def test_literal_matches_exhaustive_enumeration_and_compact() -> None:
    for p in random_instances(7, 6, max_cells=8):
        truth = enumerate_optimum(p)
        lit = solve_coverage(p, "literal")
        check_against(lit, truth)
        com = solve_coverage(p, "compact")
        assert com.objective == pytest.approx(lit.objective, abs=1e-6)


def test_highs_gives_the_same_optima() -> None:
    for p in random_instances(11, 4, max_cells=12):
        check_against(solve_coverage(p, "compact", SolverOptions("highs")), enumerate_optimum(p))
    p = random_instances(12, 1, max_cells=6)[0]
    check_against(solve_coverage(p, "literal", SolverOptions("highs")), enumerate_optimum(p))


def test_hop_limit_binds_where_it_should() -> None:
    # 2 x 4 cells, links only to the 8 neighbours (14.2 km > 10 sqrt 2): 4 drones pairwise linked must
    # bunch up; allowing 2 and then 3 hops lets them spread. Each limit is met, and the looser limit's
    # optimum breaks the tighter one.
    covered = {}
    for t in (1, 2, 3):
        p = problem(2, 4, 4, t, 7.5, 14.2)
        sol = solve_coverage(p, "compact")
        truth = enumerate_optimum(p)
        check_against(sol, truth)
        assert sol.max_hops <= t
        covered[t] = sol.covered_cells
        if t > 1:
            assert not problem(2, 4, 4, t - 1, 7.5, 14.2).evaluate(sol.cells).feasible
    assert covered[1] < covered[2] < covered[3]
    lit = solve_coverage(problem(2, 4, 4, 1, 7.5, 14.2), "literal")
    assert lit.covered_cells == covered[1]


def test_infeasible_instance_is_reported_by_both() -> None:
    # 3 drones on a 1 x 3 strip whose links reach the next cell only: no triangle exists, so t = 1 fails.
    p = CoverageProblem.build(width_m=30 * KM, length_m=10 * KM, drone_grid_m=10 * KM, cover_grid_m=10 * KM,
                              n_drones=3, r_cov_m=5 * KM, r_com_m=10 * KM, hops=1)
    assert enumerate_optimum(p).best_objective == -math.inf
    for form in ("compact", "literal"):
        sol = solve_coverage(p, form)
        assert sol.status == "infeasible" and not sol.has_solution and not sol.optimal
    assert solve_coverage(CoverageProblem(p.geometry, 3, 2), "compact").optimal


def test_weights_move_the_chosen_cells() -> None:
    base = problem(4, 4, 2, 1, 7.5, 15.0)
    n_cover = base.grid.n_cover_cells
    centres = base.geometry.cover_xy_m
    sw = np.where((centres[:, 0] < 10 * KM) & (centres[:, 1] < 10 * KM), 10.0, 0.0)
    ne = np.where((centres[:, 0] > 30 * KM) & (centres[:, 1] > 30 * KM), 10.0, 0.0)
    assert sw.size == n_cover
    cells = {}
    for name, w in (("sw", sw), ("ne", ne)):
        p = CoverageProblem(base.geometry, 2, 1, w)
        sol = solve_coverage(p, "compact")
        check_against(sol, enumerate_optimum(p))
        cells[name] = sol.cells
        assert sol.weighted_coverage == pytest.approx(w.sum())  # the weighted corner is fully watched
    assert 0 in cells["sw"] and 15 in cells["ne"]
    assert not set(cells["sw"]) & set(cells["ne"])


def test_epsilon_is_a_strict_tie_breaker() -> None:
    p = problem(3, 3, 3, 2, 5.0, 15.0)
    assert p.eps == pytest.approx(1.0 / (3 * 2 * 2 + 1))
    assert p.eps * p.max_total_hops < 1.0
    sol = solve_coverage(p, "compact")
    best_cov = max(p.evaluate(c).weighted_coverage for c in enumerate_optimum(p).best_cells)
    assert sol.weighted_coverage == best_cov
    # among placements with the best coverage, the solution has the fewest total hops
    ex = enumerate_optimum(CoverageProblem(p.geometry, 3, 2, None, 0.0))
    assert sol.total_hops == min(p.evaluate(c).total_hops for c in ex.best_cells)


def test_literal_refuses_models_above_the_cap() -> None:
    p = problem(5, 10, 4, 3, 7.5, 25.0)
    assert literal_size(p) > 1_000_000
    with pytest.raises(ModelTooLargeError, match="flow variables"):
        build_literal(p, max_flow_vars=400_000)


def test_one_drone_needs_no_network() -> None:
    p = problem(3, 2, 1, 1, 7.5, 10.0)
    for form in ("compact", "literal"):
        sol = solve_coverage(p, form)
        check_against(sol, enumerate_optimum(p))
        assert sol.total_hops == 0


@pytest.mark.parametrize("solver", ["cbc", "highs"])
def test_lexicographic_and_single_solves_match_exhaustive_enumeration(solver: str) -> None:
    opts = SolverOptions(solver)  # type: ignore[arg-type]
    for p in random_instances(21, 6, max_cells=16):
        truth = enumerate_optimum(p)
        lex = solve_coverage(p, "compact", opts, method="auto")
        check_against(lex, truth)
        if p.n_drones >= 2 and lexicographic_is_exact(p):
            assert lex.method == "lexicographic"
        single = solve_coverage(p, "compact", opts, method="single")
        check_against(single, truth)
        assert single.method == "single"


def test_lexicographic_solve_on_a_thesis_like_strip() -> None:
    # 2 x 5 cells of 10 km (C(10, 4) = 210 placements), thesis ranges: stage 2 has conflicts to use
    for r_cov in (7.5, 15.0):
        p = problem(2, 5, 4, 3, r_cov, 25.0)
        sol = solve_coverage(p, "compact", method="lexicographic")
        truth = enumerate_optimum(p)
        check_against(sol, truth)
        for solver in ("cbc", "highs"):  # both stage-2 models (reach layers / pair products) on both solvers
            for pair_hops in (False, True):
                lex = _solve_lexicographic(p, SolverOptions(solver), pair_hops=pair_hops)  # type: ignore[arg-type]
                check_against(lex, truth)


def test_coverage_conflicts_never_cut_a_placement_that_reaches_the_threshold() -> None:
    rng = np.random.default_rng(5)
    for p in random_instances(31, 10, max_cells=12):
        if p.n_drones < 2:
            continue
        best = enumerate_optimum(CoverageProblem(p.geometry, p.n_drones, p.n_drones - 1, p.weights, 0.0))
        threshold = best.best_weighted_coverage - float(rng.integers(0, 3))
        conf = coverage_conflicts(p.geometry.cover, p.w, p.n_drones, threshold)
        pairs, triples = set(conf.pairs), set(conf.triples)
        for cells in itertools.combinations(range(p.geometry.n_sites), p.n_drones):
            if p.evaluate(cells).weighted_coverage < threshold:
                continue
            assert conf.alive[list(cells)].all()
            assert not pairs & set(itertools.combinations(cells, 2))
            assert not triples & set(itertools.combinations(cells, 3))


def test_mirror_rows_only_for_symmetric_instances() -> None:
    p = problem(4, 3, 2, 1, 7.5, 15.0)
    geo, grid = p.geometry, p.grid
    extent = (grid.width_m, grid.length_m)
    assert len(mirror_halves(geo.drone_xy_m, geo.cover_xy_m, p.w, extent)) == 2
    w = np.zeros(grid.n_cover_cells)
    w[0] = 1.0  # one weighted corner: no mirror keeps the weights
    assert mirror_halves(geo.drone_xy_m, geo.cover_xy_m, w, extent) == []


def test_non_integer_weights_keep_the_single_eps_model() -> None:
    base = problem(3, 2, 2, 1, 7.5, 15.0)
    w = np.linspace(0.1, 1.3, base.grid.n_cover_cells)
    p = CoverageProblem(base.geometry, 2, 1, w)
    assert not lexicographic_is_exact(p)
    sol = solve_coverage(p, "compact")
    assert sol.method == "single"
    check_against(sol, enumerate_optimum(p))
    with pytest.raises(ParameterError, match="lexicographic"):
        solve_coverage(p, "compact", method="lexicographic")


@pytest.mark.parametrize(("nx", "ny", "n", "hops"), [(3, 3, 4, 3), (3, 3, 4, 2), (2, 4, 3, 2), (2, 3, 2, 1)])
def test_pair_hop_stage_is_exact_on_every_placement(nx: int, ny: int, n: int, hops: int) -> None:
    # stage 2 with pair products, x fixed to each placement in turn: feasible exactly when the placement
    # reaches the threshold and keeps the hop limit, and then its objective is exactly -H (no valid
    # placement cut off by the pair, link-count or pairwise-coverage rows)
    p = problem(nx, ny, n, hops, 8.0, 15.0)
    best = enumerate_optimum(CoverageProblem(p.geometry, n, n - 1, p.weights, 0.0))
    threshold = best.best_weighted_coverage - 40.0
    conf = coverage_conflicts(p.geometry.cover, p.w, n, threshold)
    built = build_compact(p, objective="hops", restriction=Restriction(threshold - 0.5, conf), pair_hops=True)
    local = {c: i for i, c in enumerate(built.cells or ())}
    opts = SolverOptions("highs")
    hits = 0
    for cells in itertools.combinations(range(p.geometry.n_sites), n):
        score = p.evaluate(cells)
        for c, i in local.items():
            built.x[i].lowBound = built.x[i].upBound = float(c in cells)
        usable = set(cells) <= set(local)
        out = solve_model(built.prob, opts) if usable else None
        if score.feasible and score.weighted_coverage >= threshold:
            hits += 1
            assert out is not None and out.optimal, cells
            assert -(out.model_objective or 0.0) == pytest.approx(score.total_hops, abs=1e-6), cells
        elif out is not None:
            assert out.status == "infeasible", cells
    assert hits > 0
