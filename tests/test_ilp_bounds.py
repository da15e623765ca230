"""The exact preprocessing of the lexicographic solve: exclusions with a hop limit, the Wiener-index
diameter bound, and the greedy placement that seeds stage 1."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from ilp_support import problem, random_instances

from companion.ilp.bounds import _wiener_lower_bound, coverage_conflicts, max_diameter
from companion.ilp.enumerate import enumerate_optimum
from companion.ilp.grid import UNREACHABLE, hop_distances
from companion.ilp.heuristic import greedy_placement
from companion.ilp.problem import CoverageProblem
from companion.ilp.solve import SolveOutcome, SolverOptions


def test_conflicts_with_a_hop_limit_never_cut_a_placement_within_it() -> None:
    rng = np.random.default_rng(8)
    checked = 0
    for p in random_instances(41, 12, max_cells=12):
        if p.n_drones < 2:
            continue
        limit = int(rng.integers(1, p.n_drones))
        best = enumerate_optimum(CoverageProblem(p.geometry, p.n_drones, limit, p.weights, 0.0))
        if not best.best_cells:
            continue
        threshold = best.best_weighted_coverage - float(rng.integers(0, 3))
        near = p.geometry.hop_dist <= limit
        conf = coverage_conflicts(p.geometry.cover, p.w, p.n_drones, threshold, near)
        pairs, triples = set(conf.pairs), set(conf.triples)
        for cells in itertools.combinations(range(p.geometry.n_sites), p.n_drones):
            score = CoverageProblem(p.geometry, p.n_drones, limit, p.weights).evaluate(cells)
            if not score.feasible or score.weighted_coverage < threshold:
                continue
            checked += 1
            assert conf.alive[list(cells)].all()
            assert not pairs & set(itertools.combinations(cells, 2))
            assert not triples & set(itertools.combinations(cells, 3))
    assert checked > 0


def test_a_hop_limit_sharpens_the_exclusions() -> None:
    # the strip of Table 3.3's ranges: with diameter <= 1 far more pairs are ruled out than without
    p = problem(2, 5, 4, 3, 15.0, 25.0)
    best = enumerate_optimum(CoverageProblem(p.geometry, 4, 3, p.weights, 0.0)).best_weighted_coverage
    loose = coverage_conflicts(p.geometry.cover, p.w, 4, best)
    tight = coverage_conflicts(p.geometry.cover, p.w, 4, best, p.geometry.hop_dist <= 1)
    assert set(loose.pairs) <= set(tight.pairs) | {c for c in itertools.combinations(range(10), 2)
                                                   if not (tight.alive[c[0]] and tight.alive[c[1]])}
    assert len(tight.pairs) > len(loose.pairs)


@st.composite
def connected_graphs(draw: st.DrawFn) -> np.ndarray:
    n = draw(st.integers(2, 7))
    adj = np.zeros((n, n), dtype=bool)
    for j in range(1, n):  # a random spanning tree keeps it connected ...
        i = draw(st.integers(0, j - 1))
        adj[i, j] = adj[j, i] = True
    for i, j in itertools.combinations(range(n), 2):  # ... plus any extra links
        if draw(st.booleans()):
            adj[i, j] = adj[j, i] = True
    return adj


@settings(max_examples=300, deadline=None)
@given(connected_graphs())
def test_wiener_bound_holds_for_every_connected_graph(adj: np.ndarray) -> None:
    n = adj.shape[0]
    dist = hop_distances(adj)
    assert (dist < UNREACHABLE).all()
    diameter = int(dist.max())
    total_hops = int(dist.sum())  # ordered pairs, as H
    assert total_hops >= 2 * _wiener_lower_bound(n, diameter)
    assert max_diameter(n, total_hops) >= diameter  # never rules out the network that has these hops


def test_wiener_bound_is_tight_for_four_drones() -> None:
    # the minimum Wiener index on 4 nodes: K4 (6), the diamond (7, diameter 2), the path (10)
    assert [_wiener_lower_bound(4, d) for d in (1, 2, 3)] == [6, 7, 10]
    assert [max_diameter(4, h) for h in (10, 12, 13, 14, 18, 19, 20)] == [0, 1, 1, 2, 2, 2, 3]
    assert max_diameter(1, 0) == 0


def test_greedy_placement_is_feasible_and_never_beats_the_optimum() -> None:
    found = 0
    for p in random_instances(43, 12, max_cells=16):
        truth = enumerate_optimum(CoverageProblem(p.geometry, p.n_drones, p.hops, p.weights, 0.0))
        got = greedy_placement(p)
        if got is None:
            continue
        found += 1
        cells, value = got
        score = p.evaluate(cells)
        assert score.feasible
        assert value == score.weighted_coverage <= truth.best_weighted_coverage
    assert found > 0


def test_greedy_placement_without_any_link_finds_nothing() -> None:
    p = problem(3, 3, 2, 1, 5.0, 5.0)  # cells 10 km apart, R_com 5 km: no two drones can talk
    assert greedy_placement(p) is None


def test_a_stage_1_stopped_without_an_incumbent_returns_the_greedy_placement(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from companion.ilp import coverage

    def stopped(prob: object, opts: object, *, proof: bool = False) -> SolveOutcome:
        return SolveOutcome("no_solution", False, False, 0.01, None)

    monkeypatch.setattr(coverage, "solve_model", stopped)
    p = problem(2, 5, 4, 3, 15.0, 25.0)
    sol = coverage.solve_coverage(p, "compact", SolverOptions("cbc", time_limit_s=1.0))
    greedy = greedy_placement(p)
    assert greedy is not None
    assert sol.status == "feasible" and not sol.optimal
    assert sol.cells == greedy[0] and sol.weighted_coverage == greedy[1]
