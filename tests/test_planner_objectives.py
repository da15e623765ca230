"""Behaviour of each planner objective on hand-made configurations, and the exact fast paths."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.typing import ArrayLike

from companion.core.connectivity import components, connectivity_probability_enumeration
from companion.core.link import tracker_link_matrix
from companion.core.planner import PlannerConfig, RelayState, TrackerView, make_planner
from companion.core.planner.margin import needed_range_m
from companion.core.planner.network import network_probability, tracker_links
from companion.core.planner.objectives import isolated_index, probability_at, relay_links
from companion.core.planner.thesis import single_hop_achievable
from companion.core.relay_connectivity import relay_connectivity_probability


def view(pos: ArrayLike, vel: ArrayLike | None = None, r: float = 0.0, t_s: float = 0.0,
         version: int = 0) -> TrackerView:
    p = np.array(pos, dtype=float)
    v = np.zeros_like(p) if vel is None else np.array(vel, dtype=float)
    return TrackerView(t_s, tuple(range(len(p))), p, v, np.full(len(p), r), version)


def fly(name: str, cfg: PlannerConfig, v: TrackerView, relay: RelayState, steps: int) -> list[RelayState]:
    """Closed loop against trackers moving at constant velocity (the view is re-based every step)."""
    planner = make_planner(name, cfg)
    out = [relay]
    for k in range(steps):
        now = TrackerView(k * cfg.step_s, v.ids, v.at(k * cfg.step_s), v.vel_mps, v.radius_m, 0)
        d = planner.plan(now, relay)
        relay = RelayState(float(d.positions_m[0, 0]), float(d.positions_m[0, 1]), float(d.yaws_rad[0]),
                           d.speed_mps)
        out.append(relay)
    return out


def dist(a: RelayState, p: ArrayLike) -> float:
    p = np.asarray(p, dtype=float)
    return math.hypot(a.x_m - p[0], a.y_m - p[1])


@pytest.mark.parametrize("horizon", [0, 4])
def test_single_hop_flies_toward_the_trackers_when_disconnected(horizon: int) -> None:
    trackers = [[70_000.0, 10_000.0], [80_000.0, -10_000.0], [90_000.0, 0.0]]  # SEC radius ~ 11 km
    cfg = PlannerConfig(range_m=50_000.0, mode="single", horizon_steps=horizon)
    path = fly("single_hop", cfg, view(trackers), RelayState(0.0, 0.0, math.pi / 2), 700)
    far = [max(dist(s, p) for p in trackers) for s in path]
    assert far[0] >= 90_000.0
    assert far[-1] < 50_000.0  # closed in (700 steps of at most 80 m) and reached the single-hop region
    connected = [f < 50_000.0 for f in far]
    assert all(connected[connected.index(True):])  # and stays there once in
    assert abs(math.remainder(path[-1].yaw_rad, 2 * math.pi)) < math.pi  # sanity: finite, wrapped


def test_isolated_tracker_is_s1() -> None:
    p = np.array([[0.0, 0.0], [1000.0, 0.0], [30_000.0, 5000.0]])
    assert isolated_index(p) == 2
    assert isolated_index(p[[2, 0, 1]]) == 0
    # two symmetric pairs: ties go to the larger sum of distances, then to the lower index
    q = np.array([[0.0, 0.0], [1.0, 0.0], [10.0, 0.0], [11.0, 0.0]])
    assert isolated_index(q) == 0


NEAREST_TARGET = np.array([(60_000.0 + 20_000.0) / 2, 0.0])  # between C and S2's nearest member, B
MID_TARGET = np.array([(60_000.0 + 10_000.0) / 2, 0.0])  # between C and the mean of A and B


@pytest.mark.parametrize(("name", "target", "other"), [
    ("nearest_point", NEAREST_TARGET, MID_TARGET),
    ("mid_point", MID_TARGET, NEAREST_TARGET),
])
def test_nearest_and_mid_point_go_between_s1_and_s2(name: str, target: np.ndarray, other: np.ndarray) -> None:
    """S1 = the far tracker C; S2 = {A, B}. Nothing is connected (R = 5 km), so only the Mayer term acts.

    The relay passes through the minimiser of max(d_k, d_l) and then slides along the bisector ridge: it
    cannot stop (>= 20 m/s) and a short horizon sees every turn-back as worse than sliding (a thesis trap).
    """
    trackers = [[0.0, 0.0], [20_000.0, 0.0], [60_000.0, 0.0]]  # A, B 20 km apart; C 40 km beyond B
    cfg = PlannerConfig(range_m=5_000.0, mode="multi", horizon_steps=2)
    path = fly(name, cfg, view(trackers), RelayState(30_000.0, 20_000.0, 0.0), 500)
    assert min(dist(s, target) for s in path) < 200.0
    assert min(dist(s, other) for s in path) > 3_000.0


def test_hybrid_switches_between_single_hop_and_mid_point() -> None:
    relay = RelayState(1000.0, -2000.0, 0.3)
    close = view([[0.0, 0.0], [30_000.0, 0.0], [15_000.0, 20_000.0]], r=500.0)  # SEC radius < 50 km
    wide = view([[0.0, 0.0], [60_000.0, 0.0], [150_000.0, 10_000.0]], r=500.0)  # SEC radius > 50 km
    assert single_hop_achievable(close.pos_m, 50_000.0) and not single_hop_achievable(wide.pos_m, 50_000.0)
    cfg = PlannerConfig(range_m=50_000.0, mode="multi", horizon_steps=2)
    cfg_single = PlannerConfig(range_m=50_000.0, mode="single", horizon_steps=2)
    hyb = make_planner("hybrid", cfg)
    sh = make_planner("single_hop", cfg_single)
    mp = make_planner("mid_point", cfg)
    assert hyb.plan(close, relay).control_index == sh.plan(close, relay).control_index
    assert np.array_equal(hyb.plan(close, relay).positions_m, sh.plan(close, relay).positions_m)
    # from here single-hop heads toward A (the farthest), mid point toward C (S1): the branches differ
    east = RelayState(82_000.0, 40_000.0, -math.pi / 2)
    assert np.array_equal(hyb.plan(wide, east).positions_m, mp.plan(wide, east).positions_m)
    assert not np.array_equal(sh.plan(wide, east).positions_m, mp.plan(wide, east).positions_m)


def test_center_of_mass_reaches_the_centroid() -> None:
    trackers = [[10_000.0, 0.0], [0.0, 30_000.0], [-4000.0, -6000.0]]
    centroid = np.mean(trackers, axis=0)
    cfg = PlannerConfig(range_m=50_000.0, mode="single", horizon_steps=0)
    path = fly("center_of_mass", cfg, view(trackers), RelayState(-20_000.0, 20_000.0, 0.0), 600)
    assert dist(path[0], centroid) > 20_000.0
    assert max(dist(s, centroid) for s in path[-50:]) < 250.0


@pytest.mark.parametrize("name", ["center_of_mass", "single_hop", "nearest_point", "mid_point", "hybrid",
                                  "lookahead"])
def test_planners_are_deterministic(name: str) -> None:
    rng = np.random.default_rng(7)
    pos = rng.uniform(-60_000, 60_000, size=(4, 2))
    vel = rng.uniform(-30, 30, size=(4, 2))
    cfg = PlannerConfig(range_m=50_000.0, mode="multi", horizon_steps=3)
    a = fly(name, cfg, view(pos, vel, r=600.0), RelayState(0.0, 0.0, 0.0), 60)
    b = fly(name, cfg, view(pos, vel, r=600.0), RelayState(0.0, 0.0, 0.0), 60)
    assert a == b


def test_no_trackers_loiters_in_place() -> None:
    cfg = PlannerConfig(range_m=50_000.0, mode="single", horizon_steps=4)
    for name in ("single_hop", "lookahead"):
        path = fly(name, cfg, view(np.empty((0, 2))), RelayState(0.0, 0.0, 0.0), 60)
        assert max(dist(s, (0.0, 0.0)) for s in path) < 200.0


# --- exact fast paths ------------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", range(8))
def test_tracker_links_equal_link_matrix(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 7))
    p = rng.uniform(-60_000, 60_000, size=(n, 2))
    r = rng.uniform(0, 3000, size=n)
    r[0] = 0.0
    np.testing.assert_allclose(tracker_links(p, r, 50_000.0), tracker_link_matrix(p, r, 50_000.0), atol=1e-15)


@pytest.mark.parametrize("seed", range(12))
def test_network_probability_is_exact(seed: int) -> None:
    rng = np.random.default_rng(100 + seed)
    n = int(rng.integers(1, 7))
    ptt = rng.choice([0.0, 1.0, 0.5], size=(n, n), p=[0.4, 0.4, 0.2]) * rng.uniform(0.2, 1.0, size=(n, n))
    ptt = np.where(ptt > 0.9, 1.0, ptt)
    ptt = np.triu(ptt, 1) + np.triu(ptt, 1).T + np.eye(n)
    prt = rng.choice([0.0, 1.0, 0.3], size=(5, n)) * rng.uniform(0.5, 1.0, size=(5, n))
    got = network_probability(ptt, prt)
    np.testing.assert_allclose(got, relay_connectivity_probability(ptt, prt), atol=1e-12)
    for m in range(prt.shape[0]):
        full = np.ones((n + 1, n + 1))
        full[:n, :n] = ptt
        full[n, :n] = full[:n, n] = prt[m]
        assert got[m] == pytest.approx(connectivity_probability_enumeration(full), abs=1e-12)


def _connected_at(points: np.ndarray, r: float) -> bool:
    d = np.hypot(*(points[:, None] - points[None]).transpose(2, 0, 1))
    return len(components(d <= r)) == 1


@pytest.mark.parametrize("seed", range(10))
@pytest.mark.parametrize("mode", ["single", "multi"])
def test_needed_range_is_the_exact_threshold(seed: int, mode: str) -> None:
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 7))
    trackers = rng.uniform(-50_000, 50_000, size=(n, 2))
    cands = rng.uniform(-60_000, 60_000, size=(20, 2))
    need = needed_range_m(trackers, cands, mode)  # type: ignore[arg-type]
    for q, r in zip(cands, need, strict=True):
        if mode == "single":
            assert r == pytest.approx(np.max(np.hypot(*(trackers - q).T)))
        else:
            pts = np.vstack([trackers, q])
            assert _connected_at(pts, r * (1 + 1e-9))
            assert not _connected_at(pts, r * (1 - 1e-9))


@pytest.mark.parametrize("seed", range(30))
def test_single_hop_achievable_matches_the_sec(seed: int) -> None:
    from companion.core.geometry import smallest_enclosing_circle

    rng = np.random.default_rng(seed)
    p = rng.uniform(-80_000, 80_000, size=(int(rng.integers(2, 8)), 2))
    radius = float(smallest_enclosing_circle(p)[1])
    for r in (radius * 0.999, radius, radius * 1.001, radius * 1.2, radius * 0.8):
        assert single_hop_achievable(p, r) == (radius <= r)


@pytest.mark.parametrize("seed", range(10))
def test_guide_and_robust_ranges(seed: int) -> None:
    from companion.core.planner.margin import needed_ranges, tracker_mst_edges

    rng = np.random.default_rng(50 + seed)
    n = int(rng.integers(2, 7))
    big = 50_000.0
    trackers = rng.uniform(-70_000, 70_000, size=(n, 2))
    cands = rng.uniform(-90_000, 90_000, size=(40, 2))
    dist = np.hypot(cands[None, :, 0] - trackers[:, None, 0], cands[None, :, 1] - trackers[:, None, 1])
    edges = tracker_mst_edges(trackers)
    need, robust, guide = needed_ranges(dist, edges, "multi", big)
    dt = np.hypot(*(trackers[:, None] - trackers[None]).transpose(2, 0, 1))
    comps = components(dt <= big)
    g = np.max([dist[c].min(axis=0) for c in comps], axis=0)
    connected = need <= big
    np.testing.assert_allclose(guide[connected], need[connected])
    np.testing.assert_allclose(guide[~connected], g[~connected])
    assert np.all(robust >= need - 1e-9)  # losing a link never helps
    assert np.all(robust <= dist.max(axis=0) + 1e-9)  # a star never needs the trackers' links
    links = [w for w, _, _ in edges if w <= big]
    if not links:
        np.testing.assert_allclose(robust, dist.max(axis=0))


def test_one_point_probability_fast_path_matches_the_general_network_probability() -> None:
    """probability_at settles all-certain configurations in plain Python: same value as the general path,
    over configurations mixing certain and fractional links (uncertainty radii 0 or up to 900 m)."""
    rng = np.random.default_rng(11)
    certain = 0
    for _ in range(1500):
        n = int(rng.integers(2, 7))
        p = rng.uniform(0.0, 300e3, (n, 2))
        r = rng.choice([0.0, 900.0], n) * rng.uniform(0.0, 1.0, n)
        x = rng.uniform(0.0, 300e3, 2)
        fast = probability_at("multi", 100e3, x, p, r)
        prt = relay_links(x, p, r, 100e3)
        slow = float(network_probability(tracker_links(p, r, 100e3), prt[None, :])[0])
        assert fast == pytest.approx(slow, abs=1e-12)
        certain += fast in (0.0, 1.0)
    assert 100 < certain < 1500  # both paths were exercised
