"""Link probabilities (thesis 4.29-4.37): exact limits, quadrature and Monte Carlo references, properties."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import quad

from companion.core.geometry import circle_intersection_area
from companion.core.link import (
    DEFAULT_UNCERTAINTY_K_S,
    relay_link_probability,
    relay_link_vector,
    tracker_link_matrix,
    tracker_link_probability,
    uncertainty_radius_m,
)
from companion.errors import ParameterError


def thesis_reference(d: float, big: float, ri: float, rj: float) -> float:
    """(4.35)-(4.37) by adaptive quadrature: the average over the distance pdf f_{d, r_j} of I(x, R, r_i).

    The integration runs over [max(0, d - r_j), d + r_j], split where either factor has a kink, with the
    substitution x = a + (b - a)(1 - cos t)/2 to soften square-root end points. The pdf's angle uses atan2
    instead of the thesis's arccos (which loses ~8 digits when r_j << d), clipped as the thesis needs when
    d < r_j.
    """

    def f_pdf(x: float) -> float:
        if x <= 0.0:
            return 0.0
        if x <= rj - d:  # the circle of radius x about i lies inside j's disk
            return 2.0 * x / rj**2
        if x <= d - rj or x >= d + rj:
            return 0.0
        k = math.sqrt((x + d + rj) * (x + d - rj) * (x - d + rj) * (-x + d + rj))
        return 2.0 * math.atan2(k, (x - rj) * (x + rj) + d * d) * x / (math.pi * rj * rj)

    def integrand(x: float) -> float:
        return float(circle_intersection_area(x, big, ri)) / (math.pi * ri * ri) * f_pdf(x)

    lo, hi = max(0.0, d - rj), d + rj
    cuts = sorted({c for c in (abs(d - rj), big - ri, big + ri, abs(big - ri)) if lo < c < hi})
    edges = [lo, *cuts, hi]
    total = 0.0
    for a, b in itertools.pairwise(edges):

        def g(t: float, a: float = a, b: float = b) -> float:
            return integrand(a + (b - a) * (1.0 - math.cos(t)) / 2.0) * (b - a) / 2.0 * math.sin(t)

        total += quad(g, 0.0, math.pi, epsabs=1e-15, epsrel=1e-13, limit=200)[0]
    return total


def test_uncertainty_radius_default_and_limits() -> None:
    assert DEFAULT_UNCERTAINTY_K_S == 30.0
    assert float(uncertainty_radius_m(30.0)) == 900.0
    assert np.array_equal(uncertainty_radius_m([-20.0, 0.0, 10.0], k_s=2.0), [40.0, 0.0, 20.0])
    assert float(uncertainty_radius_m(35.0, k_s=0.0)) == 0.0
    with pytest.raises(ParameterError, match="k_s"):
        uncertainty_radius_m(1.0, k_s=-1.0)
    with pytest.raises(ParameterError, match="speed_mps"):
        uncertainty_radius_m(math.nan)


def test_relay_link_exact_cases() -> None:
    big = 50e3
    assert float(relay_link_probability(49e3, big, 1e3)) == 1.0  # d + r = R
    assert float(relay_link_probability(51e3, big, 1e3)) == 0.0  # d = R + r
    assert float(relay_link_probability(0.0, big, 1e3)) == 1.0
    assert float(relay_link_probability(50e3, big, 0.0)) == 1.0  # r = 0: deterministic [d <= R]
    assert float(relay_link_probability(np.nextafter(50e3, 1e9), big, 0.0)) == 0.0
    # On the range circle about half the uncertainty disk is inside (a bit less: the range circle bends).
    half = float(relay_link_probability(big, big, 900.0))
    assert 0.49 < half < 0.5
    # r larger than R: at best R^2 / r^2 of the disk is within range.
    assert float(relay_link_probability(0.0, 100.0, 200.0)) == pytest.approx(0.25, rel=1e-15)


def test_relay_link_degrades_to_deterministic() -> None:
    d = np.linspace(40e3, 60e3, 2001)
    off_edge = d != 50e3
    for r in (1e-3, 1e-6):
        p = relay_link_probability(d, 50e3, r)
        assert np.array_equal(p[off_edge], (d[off_edge] <= 50e3).astype(float))
        assert float(relay_link_probability(50e3, 50e3, r)) == pytest.approx(0.5, abs=1e-6)
    p = relay_link_probability(d, 50e3, 1.0)
    assert np.all(p[d <= 50e3 - 1.0] == 1.0) and np.all(p[d >= 50e3 + 1.0] == 0.0)


def test_relay_link_validation() -> None:
    with pytest.raises(ParameterError, match="range_m"):
        relay_link_probability(1.0, -5.0, 1.0)
    with pytest.raises(ParameterError, match="r_m"):
        relay_link_probability(1.0, 5.0, math.nan)


@given(
    st.floats(1.0, 3e5),
    st.floats(0.0, 5e3),
    st.lists(st.floats(0.0, 1.0), min_size=2, max_size=10),
)
def test_relay_link_in_unit_interval_and_monotone(big: float, r: float, fr: list[float]) -> None:
    d = np.sort(np.asarray(fr)) * (big + 2 * r + 1.0)
    p = relay_link_probability(d, big, r)
    assert np.all((p >= 0.0) & (p <= 1.0))
    assert np.all(np.diff(p) <= 1e-12)


# (d, R, r_i, r_j, value): 30-digit mpmath tanh-sinh quadrature of (4.35)-(4.37).
MPMATH_VALUES = [
    (49800.0, 50000.0, 900.0, 600.0, 0.62953320026651061697),
    (50500.0, 50000.0, 900.0, 900.0, 0.22660820764866667514),
    (100.0, 150.0, 80.0, 20.0, 0.82719202309986991928),
    (0.0, 100.0, 80.0, 60.0, 0.86703311088341078179),
    (30.0, 100.0, 150.0, 40.0, 0.44122114032527271964),  # an uncertainty radius larger than the range
]


@pytest.mark.parametrize(("d", "big", "ri", "rj", "value"), MPMATH_VALUES)
def test_tracker_link_high_precision(d: float, big: float, ri: float, rj: float, value: float) -> None:
    assert float(tracker_link_probability(d, big, ri, rj)) == pytest.approx(value, abs=1e-13)
    assert thesis_reference(d, big, ri, rj) == pytest.approx(value, abs=1e-9)


def test_tracker_link_matches_quadrature_reference() -> None:
    rng = np.random.default_rng(20240605)
    worst = 0.0
    for k in range(300):
        big = 10 ** rng.uniform(2, 5)
        ri, rj = big * 10 ** rng.uniform(-4, 0.3, 2)
        tot = ri + rj
        if k % 3 == 0:  # anywhere in the fractional band
            d = rng.uniform(max(0.0, big - tot), big + tot)
        elif k % 3 == 1:  # close to d + r_i + r_j = R, where the answer approaches 1
            d = max(0.0, big - tot + rng.uniform(0, 1) ** 6 * 2 * tot)
        else:  # two breakpoints nearly coinciding, e.g. d + r_j ~ R + r_i
            signs = rng.choice([-1.0, 1.0], 2)
            d = abs(big + signs[0] * ri + signs[1] * rj + rng.normal() * tot * 10 ** rng.uniform(-8, -1))
        got = float(tracker_link_probability(d, big, ri, rj))
        worst = max(worst, abs(got - thesis_reference(d, big, ri, rj)))
    assert worst < 1e-8


@pytest.mark.parametrize(
    ("d", "big", "ri", "rj"),
    [(49800.0, 50000.0, 900.0, 600.0), (50400.0, 50000.0, 900.0, 300.0), (20.0, 100.0, 70.0, 50.0)],
)
def test_tracker_link_matches_monte_carlo(d: float, big: float, ri: float, rj: float) -> None:
    rng = np.random.default_rng(12345)
    n = 400_000

    def uniform_disk(r: float) -> np.ndarray:
        rad = r * np.sqrt(rng.uniform(size=n))
        ang = rng.uniform(0.0, 2 * math.pi, n)
        out: np.ndarray = np.c_[rad * np.cos(ang), rad * np.sin(ang)]
        return out

    xi = uniform_disk(ri)
    xj = uniform_disk(rj) + np.array([d, 0.0])
    hits = np.hypot(*(xi - xj).T) <= big
    estimate = float(hits.mean())
    p = float(tracker_link_probability(d, big, ri, rj))
    sigma = math.sqrt(p * (1 - p) / n)
    assert abs(estimate - p) < 5 * sigma  # a false alarm has probability ~6e-7


def test_tracker_link_exact_limits() -> None:
    big = 50e3
    assert float(tracker_link_probability(50e3, big, 0.0, 0.0)) == 1.0
    assert float(tracker_link_probability(np.nextafter(50e3, 1e9), big, 0.0, 0.0)) == 0.0
    d = np.linspace(48e3, 52e3, 101)
    one_zero = tracker_link_probability(d, big, 900.0, 0.0)
    assert np.array_equal(one_zero, relay_link_probability(d, big, 900.0))
    assert np.array_equal(tracker_link_probability(d, big, 0.0, 900.0), one_zero)
    assert float(tracker_link_probability(48.5e3, big, 900.0, 600.0)) == 1.0  # d + ri + rj = R
    assert float(tracker_link_probability(51.5e3, big, 900.0, 600.0)) == 0.0  # d = R + ri + rj
    assert float(tracker_link_probability(0.0, big, 900.0, 600.0)) == 1.0
    # tiny radii converge to the deterministic link
    assert float(tracker_link_probability(50e3 - 1.0, big, 1e-3, 1e-3)) == 1.0
    # d = 0 with r_i + r_j > R: fraction of pairs within R of each other, continuous in d
    p0 = float(tracker_link_probability(0.0, 100.0, 80.0, 60.0))
    assert p0 == pytest.approx(float(tracker_link_probability(1e-9, 100.0, 80.0, 60.0)), abs=1e-9)


@given(
    st.floats(10.0, 2e5),
    st.floats(0.0, 3e3),
    st.floats(0.0, 3e3),
    st.lists(st.floats(0.0, 1.0), min_size=2, max_size=8),
)
@settings(max_examples=150, deadline=None)
def test_tracker_link_properties(big: float, ri: float, rj: float, fr: list[float]) -> None:
    d = np.sort(np.asarray(fr)) * (big + ri + rj + 1.0)
    p = tracker_link_probability(d, big, ri, rj)
    assert np.all((p >= 0.0) & (p <= 1.0))
    assert np.all(np.diff(p) <= 1e-12)  # monotone non-increasing in distance
    assert np.array_equal(p, tracker_link_probability(d, big, rj, ri))  # symmetric, bit for bit


def test_matrix_and_vector_helpers() -> None:
    rng = np.random.default_rng(3)
    pos = rng.uniform(0, 100e3, (6, 2))
    r = rng.uniform(0, 2e3, 6)
    m = tracker_link_matrix(pos, r, 50e3)
    assert m.shape == (6, 6) and np.array_equal(m, m.T) and np.all(np.diag(m) == 1.0)
    i, j = 1, 4
    d = float(np.hypot(*(pos[i] - pos[j])))
    assert m[i, j] == float(tracker_link_probability(d, 50e3, r[i], r[j]))
    relay = rng.uniform(0, 100e3, (5, 2))
    v = relay_link_vector(relay, pos, r, 50e3)
    assert v.shape == (5, 6)
    assert v[2, 3] == float(relay_link_probability(np.hypot(*(relay[2] - pos[3])), 50e3, r[3]))
    with pytest.raises(ParameterError, match="pos_m"):
        tracker_link_matrix(np.zeros((3, 3)), r[:3], 50e3)
    with pytest.raises(ParameterError, match="relay_pos_m"):
        relay_link_vector(np.array([[math.nan, 0.0]]), pos, r, 50e3)
