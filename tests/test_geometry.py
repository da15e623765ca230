"""Lens areas, chords and smallest enclosing circles: known values, limits, properties."""

from __future__ import annotations

import math
from itertools import combinations

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from scipy.integrate import quad

from companion.core.geometry import (
    chord_partial,
    circle_chord_length,
    circle_intersection_area,
    lens_partial,
    sec_3,
    sec_batch,
    sec_radius_3,
    smallest_enclosing_circle,
)
from companion.errors import ParameterError

radius = st.floats(min_value=0.0, max_value=1e6, allow_nan=False)
pos_radius = st.floats(min_value=1e-3, max_value=1e6, allow_nan=False)
coord = st.floats(min_value=-1e5, max_value=1e5, allow_nan=False)


def test_equal_disks_at_distance_r() -> None:
    for r in (1.0, 50e3, 200e3):
        expected = (2 * math.pi / 3 - math.sqrt(3) / 2) * r * r
        assert float(circle_intersection_area(r, r, r)) == pytest.approx(expected, rel=1e-14)


def test_degenerate_cases_are_exact() -> None:
    assert float(circle_intersection_area(0.0, 2.0, 1.0)) == math.pi  # d = 0
    assert float(circle_intersection_area(0.5, 2.0, 1.0)) == math.pi  # inside
    assert float(circle_intersection_area(1.0, 2.0, 1.0)) == math.pi  # internally tangent
    assert float(circle_intersection_area(3.0, 2.0, 1.0)) == 0.0  # externally tangent
    assert float(circle_intersection_area(7.0, 2.0, 1.0)) == 0.0  # disjoint
    assert float(circle_intersection_area(1.0, 2.0, 0.0)) == 0.0  # zero radius
    assert float(circle_intersection_area(0.0, 0.0, 0.0)) == 0.0
    assert float(circle_intersection_area(0.0, 3.0, 3.0)) == pytest.approx(9 * math.pi, rel=1e-15)


@pytest.mark.parametrize(
    ("d", "r1", "r2", "expected"),
    [  # 40-digit mpmath evaluations of the arccos form (4.30)
        (200000.5, 200000.0, 1.0, 0.61418376677465343453),
        (49500.0, 50000.0, 900.0, 2120810.9330309743217),
        (1.5, 1.0, 1.0, 0.45331175397760975092),
        (30.0, 25.0, 10.0, 53.854322753047414792),
    ],
)
def test_high_precision_values(d: float, r1: float, r2: float, expected: float) -> None:
    # The first case (a 1 m disk on the edge of a 200 km one) defeats the textbook arccos formula.
    assert float(circle_intersection_area(d, r1, r2)) == pytest.approx(expected, rel=1e-13)
    assert float(circle_intersection_area(d, r2, r1)) == pytest.approx(expected, rel=1e-13)


def test_broadcasting_and_shapes() -> None:
    d = np.linspace(0.0, 4.0, 9).reshape(3, 3)
    out = circle_intersection_area(d, 2.0, np.array([1.0, 1.5, 2.0]))
    assert out.shape == (3, 3)
    assert np.asarray(circle_intersection_area(1.0, 1.0, 1.0)).shape == ()


@given(radius, radius, st.floats(min_value=0.0, max_value=3e6, allow_nan=False))
def test_area_bounded_symmetric_finite(r1: float, r2: float, d: float) -> None:
    a = float(circle_intersection_area(d, r1, r2))
    assert math.isfinite(a)
    # 1e-300 absolute: for radii near 1e-160 m the area is a subnormal float with few significant bits
    assert 0.0 <= a <= math.pi * min(r1, r2) ** 2 * (1 + 1e-15) + 1e-300
    assert a == float(circle_intersection_area(d, r2, r1))


@given(pos_radius, pos_radius, st.lists(st.floats(0.0, 1.0), min_size=2, max_size=12))
def test_area_non_increasing_in_distance(r1: float, r2: float, fr: list[float]) -> None:
    d = np.sort(np.asarray(fr)) * 1.2 * (r1 + r2)
    a = circle_intersection_area(d, r1, r2)
    scale = math.pi * min(r1, r2) ** 2
    assert np.all(np.diff(a) <= 1e-12 * scale)


@pytest.mark.parametrize(("r1", "r2"), [(1.0, 1.0), (5.0, 1.0), (1000.0, 3.0)])
def test_chord_is_minus_derivative_of_area(r1: float, r2: float) -> None:
    lo, hi = abs(r1 - r2), r1 + r2
    for d in np.linspace(lo, hi, 7)[1:-1]:
        integral, _ = quad(lambda x: float(circle_chord_length(x, r1, r2)), d, hi, epsabs=1e-12)
        assert float(circle_intersection_area(d, r1, r2)) == pytest.approx(integral, rel=1e-9)
    assert float(circle_chord_length(hi, r1, r2)) == 0.0
    assert float(circle_chord_length(lo, r1, r2)) == 0.0


@given(pos_radius, pos_radius, st.floats(min_value=1e-3, max_value=3e6, allow_nan=False))
def test_clipped_kernels_extend_the_exact_functions(r1: float, r2: float, d: float) -> None:
    """For d > 0 the case-free kernels equal the case-analysed functions, containment and disjoint too."""
    one = np.array([1.0])
    a = float(lens_partial(d * one, r1 * one, r2 * one)[0])
    assert a == pytest.approx(float(circle_intersection_area(d, r1, r2)), rel=1e-12, abs=1e-12 * r1 * r2)
    c = float(chord_partial(d * one, r1 * one, r2 * one)[0])
    assert c == pytest.approx(float(circle_chord_length(d, r1, r2)), rel=1e-12, abs=1e-9 * (r1 + r2))


def _brute_sec_radius(p: np.ndarray) -> float:
    """Smallest enclosing radius by checking every 2- and 3-point circle (independent of sec_3)."""
    best = math.inf
    for i, j in combinations(range(len(p)), 2):
        c = 0.5 * (p[i] + p[j])
        r = 0.5 * float(np.hypot(*(p[i] - p[j])))
        if np.all(np.hypot(*(p - c).T) <= r * (1 + 1e-9) + 1e-9):
            best = min(best, r)
    for i, j, k in combinations(range(len(p)), 3):
        a, b, c3 = p[i], p[j], p[k]
        den = 2 * ((b - a)[0] * (c3 - a)[1] - (b - a)[1] * (c3 - a)[0])
        if abs(den) < 1e-12:
            continue
        ub, uc = float((b - a) @ (b - a)), float((c3 - a) @ (c3 - a))
        o = np.array([(c3 - a)[1] * ub - (b - a)[1] * uc, (b - a)[0] * uc - (c3 - a)[0] * ub]) / den
        r = float(np.hypot(*o))
        if np.all(np.hypot(*(p - (a + o)).T) <= r * (1 + 1e-9) + 1e-9):
            best = min(best, r)
    return best if math.isfinite(best) else 0.0


def test_sec_3_special_triangles() -> None:
    c, r = sec_3(np.array([[0.0, 0.0], [2.0, 0.0], [1.0, math.sqrt(3)]]))  # equilateral: circumcircle
    assert float(r) == pytest.approx(2 / math.sqrt(3), rel=1e-14)
    assert np.allclose(c, [1.0, 1 / math.sqrt(3)])
    c, r = sec_3(np.array([[0.0, 0.0], [4.0, 0.0], [1.0, 0.5]]))  # obtuse: longest side as diameter
    assert float(r) == 2.0 and np.allclose(c, [2.0, 0.0])
    c, r = sec_3(np.array([[0.0, 0.0], [3.0, 0.0], [0.0, 4.0]]))  # right angle
    assert float(r) == pytest.approx(2.5, rel=1e-15)
    c, r = sec_3(np.array([[1.0, 1.0], [3.0, 3.0], [2.0, 2.0]]))  # collinear
    assert float(r) == pytest.approx(math.sqrt(2), rel=1e-15) and np.allclose(c, [2.0, 2.0])
    c, r = sec_3(np.array([[5.0, 5.0]] * 3))  # coincident
    assert float(r) == 0.0 and np.allclose(c, [5.0, 5.0])
    with pytest.raises(ParameterError, match="p"):
        sec_3(np.zeros((4, 2)))


def test_sec_radius_3_batch_matches_brute_force() -> None:
    rng = np.random.default_rng(7)
    p = rng.normal(size=(300, 3, 2)) * rng.uniform(1, 1e5, (300, 1, 1))
    got = sec_radius_3(p)
    assert got.shape == (300,)
    expected = np.array([_brute_sec_radius(t) for t in p])
    assert np.allclose(got, expected, rtol=1e-9)


@given(st.lists(st.tuples(coord, coord), min_size=1, max_size=9))
@example([(0.0, 0.0), (0.0, 1.0), (20203.541059014446, 0.0), (0.0005, 46380.0)])  # tied triples, found in CI
@settings(max_examples=150, deadline=None)
def test_sec_encloses_and_is_minimal(pts: list[tuple[float, float]]) -> None:
    p = np.asarray(pts, dtype=float)
    c, r = smallest_enclosing_circle(p)
    dist = np.hypot(*(p - c).T)
    scale = 1.0 + float(np.abs(p).max())
    assert np.all(dist <= r + 1e-9 * scale)
    # f(x) = max_i |x - p_i| is convex and c minimises it: moving c never lowers it.
    for ang in np.linspace(0.0, 2 * math.pi, 12, endpoint=False):
        step = 1e-6 * scale * np.array([math.cos(ang), math.sin(ang)])
        assert float(np.max(np.hypot(*(p - c - step).T))) >= r - 1e-9 * scale
    assert r == pytest.approx(_brute_sec_radius(p), rel=1e-7, abs=1e-7 * scale)


# sets of k points each (k drawn once per batch), so sec_batch sees several sets in one call
sec_sets = st.integers(1, 9).flatmap(
    lambda k: st.lists(st.lists(st.tuples(coord, coord), min_size=k, max_size=k), min_size=1, max_size=4)
)
TIED = [(0.0, 0.0), (0.0, 1.0), (20203.541059014446, 0.0), (0.0005, 46380.0)]  # triples tied to rounding


@given(sec_sets)
@example([TIED, [(0.0, 0.0), (1.0, 0.0), (0.0, 1.0), (1.0, 1.0)]])  # the tie beside a set without one
@settings(max_examples=150, deadline=None)
def test_sec_batch_encloses_and_matches_the_scalar_sec(sets: list[list[tuple[float, float]]]) -> None:
    p = np.asarray(sets, dtype=float)  # (B, k, 2)
    centres, radii = sec_batch(p)
    assert centres.shape == (p.shape[0], 2) and radii.shape == (p.shape[0],)
    for q, c, r in zip(p, centres, radii, strict=True):
        scale = 1.0 + float(np.abs(q).max())
        assert np.all(np.hypot(*(q - c).T) <= r + 1e-9 * scale)
        assert float(r) == pytest.approx(smallest_enclosing_circle(q)[1], rel=1e-12, abs=1e-12 * scale)


def test_welzl_path_matches_triple_search() -> None:
    rng = np.random.default_rng(11)
    for n in (31, 45, 80):
        for shape in ("gauss", "circle"):
            if shape == "gauss":
                p = rng.normal(size=(n, 2)) * 1e4
            else:
                ang = rng.uniform(0, 2 * math.pi, n)
                p = np.c_[np.cos(ang), np.sin(ang)] * 5e4 + rng.normal(size=(n, 2)) * 1e-3
            c, r = smallest_enclosing_circle(p)  # Welzl (n > 30)
            c2, r2 = sec_batch(p)  # support-triple search
            assert r == pytest.approx(float(r2), rel=1e-10)
            assert np.allclose(c, c2, atol=1e-6 * r)


def test_sec_batch_small_k_and_errors() -> None:
    c, r = sec_batch(np.array([[[1.0, 2.0]]]))
    assert c.shape == (1, 2) and float(r[0]) == 0.0
    c, r = sec_batch(np.array([[0.0, 0.0], [6.0, 8.0]]))
    assert float(r) == 5.0 and np.allclose(c, [3.0, 4.0])
    with pytest.raises(ParameterError, match="points"):
        smallest_enclosing_circle(np.zeros((0, 2)))
    with pytest.raises(ParameterError, match="points"):
        smallest_enclosing_circle(np.array([[0.0, math.nan]]))
