"""The ideal-relay bound against a brute-force grid, the thesis's N = 3 case analysis, and properties."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.sparse.csgraph import connected_components

from companion.core.ideal import Mode, best_relay_point, ideal_feasible, ideal_series
from companion.errors import ParameterError

GRID = 400


def needed_range(x: np.ndarray, p: np.ndarray, big: float, mode: str) -> np.ndarray:
    """Range the relay needs at points x (G, 2): single-hop the farthest tracker; multi-hop the worst
    component's nearest member (components of the trackers' own graph at range ``big``, by scipy)."""
    dist = np.hypot(x[:, None, 0] - p[None, :, 0], x[:, None, 1] - p[None, :, 1])  # (G, N)
    if mode == "single":
        out: np.ndarray = dist.max(axis=1)
        return out
    pair = np.hypot(*(p[:, None, :] - p[None, :, :]).transpose(2, 0, 1))
    k, labels = connected_components(pair <= big, directed=False)
    if k == 1:
        zero: np.ndarray = np.zeros(x.shape[0])  # connected already: any point in range of a tracker
        return zero
    out = np.max([dist[:, labels == c].min(axis=1) for c in range(k)], axis=0)
    return out


def grid_search(p: np.ndarray, big: float, mode: str) -> tuple[float, float]:
    """(min over a GRID x GRID lattice of the needed range, half-diagonal of a cell) over the box that
    holds every candidate point (the trackers' bounding box grown by R)."""
    lo, hi = p.min(axis=0) - big, p.max(axis=0) + big
    xs, ys = np.linspace(lo[0], hi[0], GRID), np.linspace(lo[1], hi[1], GRID)
    xx, yy = np.meshgrid(xs, ys)
    best = float(needed_range(np.c_[xx.ravel(), yy.ravel()], p, big, mode).min())
    half_diag = 0.5 * math.hypot(xs[1] - xs[0], ys[1] - ys[0])
    return best, half_diag


def threshold_range(p: np.ndarray, mode: Mode) -> float:
    """Smallest R at which the instance becomes feasible (feasibility is monotone in R), by bisection."""
    lo, hi = 1e-9, 10.0 * float(np.ptp(p, axis=0).max() + 1.0)
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if ideal_feasible(p, mid, mode) else (mid, hi)
    return hi


def check_against_grid(p: np.ndarray, big: float, mode: Mode) -> None:
    feasible = ideal_feasible(p, big, mode)
    assert bool(ideal_series(p[:, None, :], big, mode)[0]) == feasible
    point, margin = best_relay_point(p, big, mode)
    grid_best, h = grid_search(p, big, mode)
    g_point = float(needed_range(point[None, :], p, big, mode)[0])
    connected = grid_best == 0.0 and mode == "multi"
    if not connected:
        assert g_point == pytest.approx(big - margin, rel=1e-9, abs=1e-9 * big)  # margin = R - g(point)
        assert g_point <= grid_best + 1e-9 * big  # the point beats every grid point ...
        assert grid_best <= g_point + h * (1 + 1e-9)  # ... and the grid gets within a cell of it
    assert feasible == (margin >= 0.0)
    if grid_best <= big:  # a grid point is a witness
        assert feasible
    if feasible:  # g is 1-Lipschitz: the grid point nearest a feasible point needs at most R + h
        assert grid_best <= big + h * (1 + 1e-9)
        if margin > h:
            assert grid_best <= big
    else:
        assert grid_best > big


@pytest.mark.parametrize("mode", ["single", "multi"])
@pytest.mark.parametrize("n", [3, 4, 5, 6])
def test_against_brute_force_grid_near_the_boundary(n: int, mode: Mode) -> None:
    rng = np.random.default_rng(31 * n + len(mode))
    for _ in range(4):
        p = rng.normal(size=(n, 2)) * rng.uniform(10e3, 100e3)
        if rng.uniform() < 0.5:  # two clusters far apart: the relay must bridge them
            p[: n // 2] += rng.uniform(50e3, 150e3)
        star = threshold_range(p, mode)
        for factor in (0.97, 0.995, 1.005, 1.03, rng.uniform(0.5, 2.0)):
            check_against_grid(p, star * factor, mode)


def test_single_hop_flips_exactly_at_the_sec_radius() -> None:
    rng = np.random.default_rng(12)
    for n in (3, 4, 6, 9):
        for _ in range(20):
            p = rng.normal(size=(n, 2)) * 30e3
            # independent exact SEC radius: every 2- and 3-point circle that encloses the set
            best = math.inf
            for i in range(n):
                for j in range(i + 1, n):
                    c, r = 0.5 * (p[i] + p[j]), 0.5 * float(np.hypot(*(p[i] - p[j])))
                    if np.all(np.hypot(*(p - c).T) <= r * (1 + 1e-12)):
                        best = min(best, r)
                    for k in range(j + 1, n):
                        a, b, cc = p[i], p[j], p[k]
                        m = np.array([b - a, cc - a])
                        if abs(np.linalg.det(m)) < 1e-6:
                            continue
                        o = np.linalg.solve(2 * m, [float((b - a) @ (b - a)), float((cc - a) @ (cc - a))])
                        r = float(np.hypot(*o))
                        if np.all(np.hypot(*(p - (a + o)).T) <= r * (1 + 1e-12)):
                            best = min(best, r)
            assert ideal_feasible(p, best * (1 + 1e-9), "single")
            assert not ideal_feasible(p, best * (1 - 1e-9), "single")


def test_thesis_three_tracker_case_analysis() -> None:
    """Section 5.3.1 for N = 3 with d12 <= d13 <= d23: all connected if d13 <= R; if only d12 <= R,
    feasible iff d13 <= 2R; with no tracker link, iff the three range disks meet (SEC radius <= R)."""
    rng = np.random.default_rng(8)
    for _ in range(400):
        p = rng.uniform(0, 100e3, (3, 2))
        big = rng.uniform(10e3, 80e3)
        d = {(i, j): float(np.hypot(*(p[i] - p[j]))) for i in range(3) for j in range(i + 1, 3)}
        short = sorted(d.values())
        if short[1] <= big:
            expected = True
        elif short[0] <= big:
            expected = short[1] <= 2 * big
        else:
            expected = ideal_feasible(p, big, "single")
        assert ideal_feasible(p, big, "multi") == expected


def test_series_matches_pointwise_and_is_fast_path_consistent() -> None:
    rng = np.random.default_rng(4)
    for n in (2, 3, 5):
        steps = 300
        pos = np.cumsum(rng.normal(size=(n, steps, 2)) * 2e3, axis=1) + rng.normal(size=(n, 1, 2)) * 40e3
        for mode in ("single", "multi"):
            series = ideal_series(pos, 50e3, mode)
            assert series.shape == (steps,)
            pointwise = [ideal_feasible(pos[:, t], 50e3, mode) for t in range(steps)]
            assert series.tolist() == pointwise
            assert 0 < series.sum() < steps  # the walk crosses the boundary: the check is not vacuous


def test_known_instances() -> None:
    big = 50e3
    tri = np.array(
        [[0.0, 0.0], [2 * big * math.cos(math.pi / 6), 0.0], [big * math.cos(math.pi / 6), 1.5 * big]]
    )
    # equilateral with circumradius R: single-hop exactly at the limit
    assert ideal_feasible(tri * 0.999, big, "single")
    assert not ideal_feasible(tri * 1.001, big, "single")
    pair = np.array([[0.0, 0.0], [2 * big, 0.0]])
    assert ideal_feasible(pair, big, "multi")
    point, margin = best_relay_point(pair, big, "multi")
    assert np.allclose(point, [big, 0.0]) and margin == pytest.approx(0.0, abs=1e-6)
    assert not ideal_feasible(pair * 1.0001, big, "multi")
    assert ideal_feasible(np.zeros((1, 2)), big, "single")
    # a connected chain longer than 2R: single-hop impossible, multi-hop trivially feasible
    chain = np.c_[np.arange(6) * 0.9 * big, np.zeros(6)]
    assert not ideal_feasible(chain, big, "single")
    assert ideal_feasible(chain, big, "multi")
    point, margin = best_relay_point(chain, big, "multi")
    assert margin == pytest.approx(big - float(np.min(np.hypot(*(chain - point).T))))
    assert margin >= 0.0
    # a tight connected group: the SEC centre, margin R - distance to the nearest tracker
    group = np.array([[0.0, 0.0], [10e3, 0.0], [5e3, 8e3]])
    point, margin = best_relay_point(group, big, "multi")
    assert margin == pytest.approx(big - float(np.min(np.hypot(*(group - point).T))))


@given(
    st.lists(st.tuples(st.floats(-1e5, 1e5), st.floats(-1e5, 1e5)), min_size=1, max_size=7),
    st.floats(1e3, 1e5),
    st.floats(1.0, 3.0),
)
@settings(max_examples=120, deadline=None)
def test_monotone_in_range_and_single_implies_multi(
    pts: list[tuple[float, float]], big: float, k: float
) -> None:
    p = np.asarray(pts)
    for mode in ("single", "multi"):
        if ideal_feasible(p, big, mode):
            assert ideal_feasible(p, big * k, mode)
    if ideal_feasible(p, big, "single"):
        assert ideal_feasible(p, big, "multi")
    _, m_single = best_relay_point(p, big, "single")
    assert (m_single >= 0.0) == ideal_feasible(p, big, "single")


def test_bad_input() -> None:
    with pytest.raises(ParameterError, match="range_m"):
        ideal_feasible(np.zeros((3, 2)), -1.0, "single")
    with pytest.raises(ParameterError, match="mode"):
        ideal_feasible(np.zeros((3, 2)), 1.0, "star")  # type: ignore[arg-type]
    with pytest.raises(ParameterError, match="points"):
        best_relay_point(np.array([[0.0, math.inf]]), 1.0, "multi")
    with pytest.raises(ParameterError, match="pos"):
        ideal_series(np.zeros((3, 2)), 1.0, "multi")
