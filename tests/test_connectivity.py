"""Connectivity probability (4.38): DP against the thesis's enumeration, relay hot path against the DP."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.core.connectivity import (
    component_labels,
    components,
    connectivity_probability,
    connectivity_probability_enumeration,
    is_connected,
)
from companion.core.relay_connectivity import Method, relay_connectivity_probability
from companion.errors import ParameterError


def sym(upper: np.ndarray) -> np.ndarray:
    a = np.triu(upper, 1)
    out: np.ndarray = a + a.T + np.eye(a.shape[0])
    return out


def random_matrix(rng: np.random.Generator, n: int, kind: str) -> np.ndarray:
    """'uniform' fractional entries, or a 'mixed' of exact 0 / 1 and fractional ones."""
    if kind == "uniform":
        return sym(rng.uniform(0, 1, (n, n)))
    return sym(rng.choice([0.0, 1.0, 0.5, rng.uniform(), rng.uniform()], size=(n, n)))


def with_relay(p_tt: np.ndarray, p_rt_row: np.ndarray) -> np.ndarray:
    n = p_tt.shape[0]
    full = np.eye(n + 1)
    full[:n, :n] = p_tt
    full[n, :n] = full[:n, n] = p_rt_row
    return full


def test_small_known_values() -> None:
    assert connectivity_probability(np.eye(1)) == 1.0
    assert connectivity_probability(sym(np.array([[0, 0.3], [0, 0]]))) == pytest.approx(0.3, abs=1e-16)
    a, b, c = 0.2, 0.7, 0.9
    tri = sym(np.array([[0, a, b], [0, 0, c], [0, 0, 0]]))
    expected = a * b + a * c + b * c - 2 * a * b * c
    assert connectivity_probability(tri) == pytest.approx(expected, abs=1e-15)
    assert connectivity_probability_enumeration(tri) == pytest.approx(expected, abs=1e-15)


def test_exact_zero_and_one() -> None:
    assert connectivity_probability(np.ones((9, 9))) == 1.0
    a = np.ones((8, 8))
    a[:4, 4:] = a[4:, :4] = 0.0  # no edge across the cut
    assert connectivity_probability(a) == 0.0
    path = sym(np.diag(np.ones(6), 1))  # a deterministic path: connected
    assert connectivity_probability(path) == 1.0
    assert connectivity_probability_enumeration(path) == 1.0


@pytest.mark.parametrize("n", [2, 3, 4, 5, 6])
@pytest.mark.parametrize("kind", ["uniform", "mixed"])
def test_dp_matches_enumeration(n: int, kind: str) -> None:
    rng = np.random.default_rng(100 + n)
    for _ in range(25):
        p = random_matrix(rng, n, kind)
        assert abs(connectivity_probability(p) - connectivity_probability_enumeration(p)) < 1e-9


@given(st.integers(2, 6), st.lists(st.floats(0.0, 1.0), min_size=15, max_size=15))
@settings(max_examples=80, deadline=None)
def test_dp_matches_enumeration_property(n: int, values: list[float]) -> None:
    p = np.eye(n)
    iu, ju = np.triu_indices(n, 1)
    p[iu, ju] = p[ju, iu] = values[: iu.size]
    dp = connectivity_probability(p)
    assert 0.0 <= dp <= 1.0
    assert abs(dp - connectivity_probability_enumeration(p)) < 1e-9


def test_dp_monotone_in_an_edge() -> None:
    rng = np.random.default_rng(5)
    p = random_matrix(rng, 8, "uniform")
    values = []
    for q in np.linspace(0, 1, 11):
        p[2, 5] = p[5, 2] = q
        values.append(connectivity_probability(p))
    assert np.all(np.diff(values) >= -1e-15)


def test_only_upper_triangle_is_read() -> None:
    rng = np.random.default_rng(9)
    p = random_matrix(rng, 6, "uniform")
    q = np.triu(p, 1) + np.tril(rng.uniform(size=(6, 6)))
    assert connectivity_probability(q) == connectivity_probability(p)


@pytest.mark.parametrize("method", ["auto", "enumerate", "inclusion_exclusion"])
@pytest.mark.parametrize("n", [1, 2, 3, 4, 5, 7])
@pytest.mark.parametrize("kind", ["uniform", "mixed", "deterministic"])
def test_relay_matches_dp_on_full_graph(method: str, n: int, kind: str) -> None:
    rng = np.random.default_rng(1000 * n + len(kind))
    for _ in range(6):
        if kind == "deterministic":
            p_tt = sym((rng.uniform(size=(n, n)) < 0.4).astype(float))
        else:
            p_tt = random_matrix(rng, n, kind)
        m_frac = np.count_nonzero((np.triu(p_tt, 1) > 0) & (np.triu(p_tt, 1) < 1))
        if method == "enumerate" and m_frac > 10:
            continue
        p_rt = rng.uniform(size=(11, n))
        p_rt[rng.uniform(size=p_rt.shape) < 0.4] = 0.0
        p_rt[rng.uniform(size=p_rt.shape) < 0.3] = 1.0
        got = relay_connectivity_probability(p_tt, p_rt, method=method)  # type: ignore[arg-type]
        expected = [connectivity_probability(with_relay(p_tt, row)) for row in p_rt]
        assert got.shape == (11,)
        assert np.max(np.abs(got - expected)) < 1e-12


def test_relay_deterministic_tracker_graph_product_form() -> None:
    # Components {0, 1}, {2}, {3, 4}: connected iff the relay hits each one.
    p_tt = np.eye(5)
    p_tt[0, 1] = p_tt[1, 0] = p_tt[3, 4] = p_tt[4, 3] = 1.0
    rng = np.random.default_rng(2)
    x = rng.uniform(size=(50, 5))
    expected = (1 - (1 - x[:, 0]) * (1 - x[:, 1])) * x[:, 2] * (1 - (1 - x[:, 3]) * (1 - x[:, 4]))
    methods: tuple[Method, ...] = ("auto", "enumerate", "inclusion_exclusion")
    for method in methods:
        got = relay_connectivity_probability(p_tt, x, method=method)
        assert np.allclose(got, expected, rtol=0, atol=1e-15)
    exact = relay_connectivity_probability(p_tt, np.array([[1.0, 0, 1, 0, 1], [1.0, 1, 0, 1, 1]]))
    assert exact.tolist() == [1.0, 0.0]


def test_relay_many_fractional_edges_uses_inclusion_exclusion() -> None:
    rng = np.random.default_rng(77)
    p_tt = random_matrix(rng, 8, "uniform")  # 28 fractional edges: enumeration is not possible
    p_rt = rng.uniform(size=(5, 8))
    p_rt[:, ::2] = 0.0
    got = relay_connectivity_probability(p_tt, p_rt)
    expected = [connectivity_probability(with_relay(p_tt, row)) for row in p_rt]
    assert np.max(np.abs(got - expected)) < 1e-12
    with pytest.raises(ParameterError, match="method"):
        relay_connectivity_probability(p_tt, p_rt, method="enumerate")


def test_relay_edge_cases_and_validation() -> None:
    assert relay_connectivity_probability(np.zeros((0, 0)), np.zeros((4, 0))).tolist() == [1.0] * 4
    assert relay_connectivity_probability(np.eye(1), np.array([[0.25]])).tolist() == [0.25]
    assert relay_connectivity_probability(np.eye(3), np.zeros((0, 3))).shape == (0,)
    with pytest.raises(ParameterError, match="p_rt"):
        relay_connectivity_probability(np.eye(3), np.zeros((4, 2)))
    with pytest.raises(ParameterError, match="p_rt"):
        relay_connectivity_probability(np.eye(2), np.array([[0.5, math.nan]]))
    with pytest.raises(ParameterError, match="p_tt"):
        relay_connectivity_probability(np.full((2, 2), 1.5), np.zeros((1, 2)))
    with pytest.raises(ParameterError, match="method"):
        relay_connectivity_probability(np.eye(2), np.zeros((1, 2)), method="magic")  # type: ignore[arg-type]
    with pytest.raises(ParameterError, match="p"):
        connectivity_probability_enumeration(np.eye(8))
    with pytest.raises(ParameterError, match="p"):
        connectivity_probability(np.zeros((3, 4)))
    with pytest.raises(ParameterError, match="p"):
        connectivity_probability(sym(np.full((3, 3), -0.1)))


def test_components_and_is_connected() -> None:
    adj = np.zeros((6, 6), dtype=bool)
    for i, j in [(0, 3), (3, 5), (1, 2)]:
        adj[i, j] = True  # one direction only: the graph is read as undirected
    comps = components(adj)
    assert [c.tolist() for c in comps] == [[0, 3, 5], [1, 2], [4]]
    assert not is_connected(adj)
    adj[5, 4] = adj[2, 4] = True
    assert is_connected(adj)
    assert is_connected(np.zeros((1, 1), dtype=bool))
    batch = np.stack([adj, np.zeros((6, 6), dtype=bool)])
    labels = component_labels(batch)
    assert labels.tolist() == [[0] * 6, list(range(6))]
    with pytest.raises(ParameterError, match="adjacency"):
        components(batch)


def test_relay_large_n_with_certain_edges() -> None:
    """N = 17: two fractional edges give four tracker graphs, each a product form."""
    n = 17
    base = np.eye(n)
    for i in range(0, n - 1, 2):  # pairs {0,1}, {2,3}, ..., {16}
        base[i, i + 1] = base[i + 1, i] = 1.0
    p_tt = base.copy()
    (a, b), (c, d) = (0, 3), (5, 8)
    p_tt[a, b] = p_tt[b, a] = 0.4
    p_tt[c, d] = p_tt[d, c] = 0.7
    rng = np.random.default_rng(6)
    x = rng.uniform(size=(9, n))
    x[:, 10] = 1.0
    expected = np.zeros(9)
    for e1 in (0, 1):
        for e2 in (0, 1):
            adj = base > 0
            adj[a, b] = adj[b, a] = bool(e1)
            adj[c, d] = adj[d, c] = bool(e2)
            weight = (0.4 if e1 else 0.6) * (0.7 if e2 else 0.3)
            prod = np.ones(9)
            for comp in components(adj):
                prod *= 1.0 - np.prod(1.0 - x[:, comp], axis=1)
            expected += weight * prod
    methods: tuple[Method, ...] = ("auto", "enumerate", "inclusion_exclusion")
    for method in methods:  # certain edges contract 17 trackers into 9 super-vertices: both work
        got = relay_connectivity_probability(p_tt, x, method=method)
        assert np.allclose(got, expected, rtol=0, atol=1e-14)


def test_relay_unsupported_size_is_a_clear_error() -> None:
    rng = np.random.default_rng(13)
    p_tt = random_matrix(rng, 13, "uniform")  # 13 trackers, 78 fractional edges, nothing to contract
    with pytest.raises(ParameterError, match="p_tt"):
        relay_connectivity_probability(p_tt, rng.uniform(size=(2, 13)))
