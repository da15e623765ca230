"""The covering proof that k relays cannot connect an instant (companion/core/multirelay/cover.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import grid_min_need
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.core.geometry import smallest_enclosing_circle
from companion.core.ideal import ideal_series
from companion.core.multirelay.cover import candidates, cover_ruled_out, meet, touch_masks
from companion.core.multirelay.exact2 import two_relays_feasible
from companion.core.multirelay.exact3 import three_relays_single_placement
from companion.core.multirelay.exact3m import three_relays_multi_placement
from companion.core.multirelay.ideal import ideal_k_series, needed_lower_bound
from companion.core.multirelay.network import needed_range_k
from companion.core.multirelay.placement import search_placement
from companion.core.scenario import Chapter5Config, chapter5_scenario

coords = st.floats(min_value=0.0, max_value=60e3, allow_nan=False, allow_infinity=False)
fleets = st.lists(st.tuples(coords, coords), min_size=2, max_size=7).map(lambda p: np.array(p, dtype=float))
ranges = st.floats(min_value=2e3, max_value=40e3)


@settings(max_examples=150, deadline=None)
@given(fleets, ranges)
def test_one_relay_single_hop_is_exactly_the_enclosing_circle(pts: np.ndarray, r: float) -> None:
    """k = 1, single-hop, covering is the whole question: ruled out iff the trackers' SEC exceeds R (away
    from the rounding band). Fails if a candidate the proof needs is missing."""
    radius = smallest_enclosing_circle(pts)[1]
    if abs(radius - r) > 1e-3 * r:
        assert cover_ruled_out(pts, r, "single", 1) == (radius > r)


@settings(max_examples=150, deadline=None)
@given(fleets, ranges)
def test_one_relay_multi_hop_is_exactly_the_one_relay_ideal(pts: np.ndarray, r: float) -> None:
    """k = 1, multi-hop: one relay connects iff it touches every component, today's exact ideal."""
    ok = bool(ideal_series(pts[:, None, :], r, "multi")[0])
    lo = bool(ideal_series(pts[:, None, :], r * (1 - 1e-3), "multi")[0])
    hi = bool(ideal_series(pts[:, None, :], r * (1 + 1e-3), "multi")[0])
    if lo == hi:  # away from the rounding band
        assert cover_ruled_out(pts, r, "multi", 1) == (not ok)


@settings(max_examples=60, deadline=None)
@given(fleets, ranges, st.sampled_from(["single", "multi"]))
def test_two_relays_ruled_out_only_when_the_exact_test_says_no(pts: np.ndarray, r: float, mode: str) -> None:
    if cover_ruled_out(pts, r, mode, 2):
        assert not two_relays_feasible(pts, r * (1 + 1e-6), mode)


@pytest.mark.parametrize("mode", ["single", "multi"])
def test_a_placement_that_connects_is_never_ruled_out(mode: str) -> None:
    rng = np.random.default_rng(41)
    for _ in range(40):
        pts = rng.uniform(0.0, 100e3, (int(rng.integers(4, 10)), 2))
        for k in (2, 3):
            x, need = search_placement(pts, mode, k)
            assert float(needed_range_k(pts, x, mode)[0]) == pytest.approx(need)
            assert not cover_ruled_out(pts, need, mode, k)
            assert not cover_ruled_out(pts, need * 1.01, mode, k)


def test_candidates_and_masks() -> None:
    pts = np.array([[0.0, 0.0], [6.0, 0.0], [100.0, 0.0]])
    c = candidates(pts, 5.0)
    assert c.shape == (3 + 2, 2)  # the trackers, and the two points where the first two circles meet
    assert np.allclose(sorted(c[3:, 1]), [-4.0, 4.0]) and np.allclose(c[3:, 0], 3.0)
    masks, full = touch_masks(pts, 5.0, "single")
    assert full == 0b111 and set(masks.tolist()) == {0b001, 0b010, 0b011, 0b100}
    masks, full = touch_masks(pts, 6.0, "multi")  # trackers 0 and 1 link: two components
    assert full == 0b11 and set(masks.tolist()) == {0b01, 0b10}


def test_a_chain_too_long_for_three_relays() -> None:
    """Seven trackers on a line 1.5 R apart: six gaps, and a relay touches at most two trackers, so three
    relays touch at most six of the seven components. The MST bounds do not see it; the ideal's upper side
    now does (and four relays' worth of gaps is the truth: k = 3 cannot)."""
    r = 10e3
    pts = np.stack([np.arange(7) * 1.5 * r, np.zeros(7)], axis=1)
    assert float(needed_lower_bound(pts[:, None, :], "multi", 3)[0]) <= r
    assert cover_ruled_out(pts, r, "multi", 3)
    assert not cover_ruled_out(pts[:6], r, "multi", 3)  # six trackers, five gaps: not ruled out
    ik = ideal_k_series(pts[:, None, :], [r], "multi", 3).ranges[0]
    assert not ik.upper[0] and not ik.lower[0]


def test_the_three_relay_ideal_is_exact() -> None:
    """On a 9-tracker scenario: lower == upper, every instant the search certified stays, and none the
    proven lower bound ruled out comes back."""
    tracks = chapter5_scenario(3, duration_s=3000.0, step_s=30.0, config=Chapter5Config.for_trackers(9))
    for mode in ("single", "multi"):
        ik = ideal_k_series(tracks.pos_m, [20e3, 35e3], mode, 3)
        for res in ik.ranges:
            assert res.exact
            assert np.all(res.lower >= (ik.found_m <= res.range_m))
            assert not np.any(res.upper & (ik.bound_m > res.range_m))


EXACT3 = {"single": three_relays_single_placement, "multi": three_relays_multi_placement}


@pytest.mark.parametrize(("mode", "seed"), [("single", 31), ("multi", 32)])
def test_three_relays_exact_against_the_grid(mode: str, seed: int) -> None:
    """Exact test vs exhaustive search on a grid (small cases): a grid placement within R is a real one,
    so the test must find a witness there; below the grid minimum less its reach (each relay moves at most
    h / sqrt 2 to a grid node, every link by <= h sqrt 2) it must find none. Witnesses are real."""
    rng = np.random.default_rng(seed)
    decided = 0
    for _ in range(8):
        pts = rng.uniform(0.0, 90.0, (int(rng.integers(4, 7)), 2))
        gmin, h = grid_min_need(pts, mode, 3, 11)
        for r in (gmin, gmin * 1.03, gmin - h * math.sqrt(2.0) - 1e-6, 0.8 * gmin):
            if r <= 0:
                continue
            w = EXACT3[mode](pts, r)
            if r >= gmin:
                assert w is not None, (pts, r)
            if r < gmin - h * math.sqrt(2.0):
                assert w is None, (pts, r, gmin)
                decided += 1
            if w is not None:
                assert float(needed_range_k(pts, w, mode)[0]) <= r * (1 + 1e-7)
    assert decided >= 8


@pytest.mark.parametrize("mode", ["single", "multi"])
@pytest.mark.parametrize("n", [5, 9, 12])
def test_three_relays_agree_with_the_search(mode: str, n: int) -> None:
    """Where the placement search connects, the exact test does too; where the covering proof rules an
    instant out, the exact test finds nothing; never a witness that does not connect."""
    rng = np.random.default_rng(50 + n + (10 if mode == "multi" else 0))
    for _ in range(25):
        pts = rng.uniform(0.0, 120e3 if mode == "single" else 150e3, (n, 2))
        _, need = search_placement(pts, mode, 3)
        for r in (need, 0.98 * need, 0.9 * need):
            w = EXACT3[mode](pts, r)
            if r == need:
                assert w is not None
            if cover_ruled_out(pts, r, mode, 3):
                assert w is None
            if w is not None:
                assert float(needed_range_k(pts, w, mode)[0]) <= r * (1 + 1e-7)


def test_three_relays_need_a_backbone() -> None:
    """Three tight clusters 3.3 R apart: three relays cover them (one each) and every tracker is within 2 R
    of the centre, so neither the covering proof nor the MST and circle bounds rule it out; but no
    middle relay within R of one cluster has the other two within 2 R (at 1.25 R it has: b 1.25 R from A
    toward the far side). The ideal is exact here, and agrees with the search at 1.25 R."""
    r = 10e3
    ang = np.array([0.0, 2.0, 4.0]) * np.pi / 3
    corners = 3.3 * r / math.sqrt(3.0) * np.stack([np.cos(ang), np.sin(ang)], axis=1)
    pts = np.concatenate([corners + off for off in ([0.0, 0.0], [50.0, 0.0], [0.0, 50.0])])
    assert not cover_ruled_out(pts, r, "single", 3)
    assert float(needed_lower_bound(pts[:, None, :], "single", 3)[0]) <= r
    assert three_relays_single_placement(pts, r) is None
    assert three_relays_single_placement(pts, 1.25 * r) is not None
    assert search_placement(pts, "single", 3)[1] <= 1.25 * r
    ik = ideal_k_series(pts[:, None, :], [r, 1.25 * r], "single", 3)
    assert [bool(x.upper[0]) for x in ik.ranges] == [False, True]
    assert all(x.exact for x in ik.ranges)


def test_three_relays_multi_hop_need_their_links() -> None:
    """Three tight clusters 2.9 R apart: one relay each covers them, but none touches two (2.9 R > 2 R),
    so they must link: a pair bridging two clusters leaves the third's relay unlinked, and a middle relay
    within R of one cluster is 2.09 R from the others. At 1.1 R the chain reaches (1.84 R). The MST and
    covering bounds see none of it."""
    r = 10e3
    ang = np.array([0.0, 2.0, 4.0]) * np.pi / 3
    corners = 2.9 * r / math.sqrt(3.0) * np.stack([np.cos(ang), np.sin(ang)], axis=1)
    pts = np.concatenate([corners + off for off in ([0.0, 0.0], [40.0, 0.0], [0.0, 40.0])])
    assert not cover_ruled_out(pts, r, "multi", 3)
    assert float(needed_lower_bound(pts[:, None, :], "multi", 3)[0]) <= r
    assert three_relays_multi_placement(pts, r) is None
    w = three_relays_multi_placement(pts, 1.1 * r)
    assert w is not None and float(needed_range_k(pts, w, "multi")[0]) <= 1.1 * r * (1 + 1e-7)
    ik = ideal_k_series(pts[:, None, :], [r, 1.1 * r], "multi", 3)
    assert [bool(x.upper[0]) for x in ik.ranges] == [False, True]
    assert all(x.exact for x in ik.ranges)


def test_a_linked_relays_partners_are_within_range_and_touch_what_they_say() -> None:
    """exact3m's partners of a middle relay b: every point within R of b (b itself where a row has none),
    and each mask is what the point touches; the witnesses it builds rest on that."""
    from companion.core.multirelay.cover import component_bits, reach_m, touch
    from companion.core.multirelay.exact3 import middle_candidates
    from companion.core.multirelay.exact3m import _partners

    rng = np.random.default_rng(71)
    r = 20e3
    reach = reach_m(r)
    assert reach == r * (1 + 1e-9) + 1e-6
    for _ in range(5):
        pts = rng.uniform(0.0, 120e3, (8, 2))
        bits, _ = component_bits(pts, reach)
        base = candidates(pts, r)
        bs = middle_candidates(pts, r)[::7]
        masks, xs = _partners(pts, base, touch(pts, base, bits, reach), bits, bs, r, reach)
        assert np.all(np.hypot(*(xs - bs[:, None, :]).transpose(2, 0, 1)) <= reach * (1 + 1e-9))
        assert np.array_equal(masks, touch(pts, xs.reshape(-1, 2), bits, reach).reshape(masks.shape))


@given(st.lists(st.tuples(st.floats(-5e3, 5e3), st.floats(-5e3, 5e3), st.floats(1.0, 5e3)), min_size=2,
                max_size=2))  # fmt: skip
def test_circles_meet_exactly_where_both_radii_hold_and_nowhere_when_apart(
    circles: list[tuple[float, float, float]],
) -> None:
    (x1, y1, r1), (x2, y2, r2) = circles
    c1, c2 = np.array([x1, y1]), np.array([x2, y2])
    d = float(np.hypot(*(c2 - c1)))
    ok, left, right = meet(c1, c2, r1, r2)
    apart = d > (r1 + r2) * (1 + 1e-6) or d < abs(r1 - r2) * (1 - 1e-6) or d == 0.0
    inside = abs(r1 - r2) * (1 + 1e-6) < d < (r1 + r2) * (1 - 1e-6)
    assert not (apart and ok) and not (inside and not ok)
    if ok:
        for q in (left, right):  # on both circles (up to the tolerance a tangent is accepted with)
            assert math.hypot(*(q - c1)) == pytest.approx(r1, abs=1e-4 * max(r1, r2))
            assert math.hypot(*(q - c2)) == pytest.approx(r2, abs=1e-4 * max(r1, r2))
        cross = (c2 - c1)[0] * (left - c1)[1] - (c2 - c1)[1] * (left - c1)[0]
        assert cross >= -1e-6 * d * max(r1, r2)  # left of c1 -> c2


def test_component_bits_number_components_in_order_of_first_appearance() -> None:
    from companion.core.multirelay.cover import component_bits

    p = np.array([[0.0, 0.0], [100.0, 0.0], [50.0, 0.0], [0.0, 20.0], [120.0, 0.0]])
    bits, full = component_bits(p, 25.0)
    assert full == 0b111 and bits.tolist() == [1, 2, 4, 1, 2]
    bits, full = component_bits(p, 60.0)
    assert full == 1 and bits.tolist() == [1] * 5
