"""Several relays: the k-relay network, the ideal k-relay bound (k = 1 as today, k = 2 exact, k = 3
bracketed) against exhaustive grid search, the placement search, the joint planner's stages, the
N-tracker generator and the bench's bad input."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from conftest import grid_min_need

from companion.cli import main
from companion.core.ideal import ideal_series
from companion.core.kinematics import ControlSet
from companion.core.multirelay.exact2 import closest_pair, two_relays_feasible, two_relays_placement
from companion.core.multirelay.ideal import ideal_k_series, needed_lower_bound
from companion.core.multirelay.network import connected_series_k, needed_range_k
from companion.core.multirelay.placement import evaluate, feasible, search_placement
from companion.core.multirelay.planner import MultiPlannerConfig, make_multi_planner
from companion.core.multirelay.probability import CycleShare, JointContext, augmented_view, joint_single_stage
from companion.core.planner import Mode, PlannerConfig, RelayState, TrackerView
from companion.core.planner.network import tracker_links_many
from companion.core.planner.objectives import single_hop_stage
from companion.core.planner.scoring import connected_series
from companion.core.planner.tree import PlanningTree
from companion.core.scenario import Chapter5Config, chapter5_scenario
from companion.errors import ParameterError

MODES: tuple[Mode, ...] = ("single", "multi")


def test_generator_for_n_trackers() -> None:
    assert Chapter5Config.for_trackers(3) == Chapter5Config()
    three = chapter5_scenario(5, duration_s=600.0)
    eight = chapter5_scenario(5, duration_s=600.0, config=Chapter5Config.for_trackers(8))
    assert eight.pos_m.shape == (8, three.pos_m.shape[1], 2)
    np.testing.assert_array_equal(eight.pos_m[:3], three.pos_m)  # the thesis's trackers fly on unchanged
    starts = np.array(Chapter5Config.for_trackers(12).starts_m)
    assert len({tuple(np.round(s, 6)) for s in starts}) == 12
    assert np.allclose(np.hypot(starts[:, 0] - 500.0, starts[:, 1]), 500.0)
    for bad in (0, 13):
        with pytest.raises(ParameterError, match="trackers"):
            Chapter5Config.for_trackers(bad)


@pytest.mark.parametrize("mode", MODES)
def test_one_relay_network_is_todays(mode: Mode) -> None:
    rng = np.random.default_rng(3)
    p = rng.uniform(0.0, 100.0, (5, 3000, 2))
    q = rng.uniform(0.0, 100.0, (3000, 2))
    got = connected_series_k(p, q[None], 40.0, mode)
    np.testing.assert_array_equal(got, connected_series(p, q, 40.0, mode))


@pytest.mark.parametrize("mode", MODES)
def test_ideal_k1_equals_todays_bound(mode: Mode) -> None:
    tracks = chapter5_scenario(2, duration_s=3000.0, config=Chapter5Config.for_trackers(6))
    ranges = [30e3, 60e3, 100e3]
    res = ideal_k_series(tracks.pos_m, ranges, mode, 1)
    for r, got in zip(ranges, res.ranges, strict=True):
        today = ideal_series(tracks.pos_m, r, mode)
        np.testing.assert_array_equal(got.lower, today)
        np.testing.assert_array_equal(got.upper, today)


def test_two_relay_network_definition() -> None:
    trackers = np.array([[0.0, 0.0], [25.0, 0.0]])
    # single-hop: each tracker on its own relay, relays 9 apart: backbone within R = 10, trackers within 8
    relays = np.array([[8.0, 0.0], [17.0, 0.0]])
    assert needed_range_k(trackers, relays, "single")[0] == pytest.approx(9.0)
    assert needed_range_k(trackers, relays, "multi")[0] == pytest.approx(9.0)
    # tracker-tracker links do not count in single-hop mode
    near = np.array([[0.0, 0.0], [5.0, 0.0], [30.0, 0.0]])
    assert needed_range_k(near, np.array([[5.0, 0.0], [30.0, 0.0]]), "single")[0] == pytest.approx(25.0)
    assert needed_range_k(near, np.array([[5.0, 0.0], [17.5, 0.0]]), "multi")[0] == pytest.approx(12.5)


def test_closest_pair_of_lenses() -> None:
    p = np.array([[0.0, 0.0]])
    q = np.array([[30.0, 0.0]])
    d, x, y = closest_pair(p, q, 10.0)
    assert d == pytest.approx(10.0)
    np.testing.assert_allclose(x, [10.0, 0.0])
    np.testing.assert_allclose(y, [20.0, 0.0])
    # a lens: its closest point to the far disk is a vertex (the lens tips at x = 5)
    lens = np.array([[0.0, -8.0], [0.0, 8.0]])
    d2, x2, _ = closest_pair(lens, np.array([[30.0, 0.0]]), 10.0)
    assert x2[0] == pytest.approx(6.0, abs=1e-9) and d2 == pytest.approx(30.0 - 6.0 - 10.0, abs=1e-9)


@pytest.mark.parametrize("mode", MODES)
def test_two_relays_exact_against_grid(mode: str) -> None:
    """Exact test vs exhaustive search on a fine grid (small cases): a grid placement within R is a real
    placement, so the exact test must agree; and R* is at least the grid minimum minus the grid's
    reach (a relay moves at most h / sqrt 2 to its nearest node: every link changes by <= h sqrt 2)."""
    rng = np.random.default_rng(11 if mode == "single" else 12)
    checked = 0
    for _ in range(8):
        pts = rng.uniform(0.0, 60.0, (int(rng.integers(3, 5)), 2))
        gmin, h = grid_min_need(pts, mode, 2, 33)
        slack = h * math.sqrt(2.0)
        for r in (gmin, gmin * 1.02, gmin - slack - 1e-6, gmin * 0.8):
            if r <= 0:
                continue
            place = two_relays_placement(pts, r, mode)
            if r >= gmin:
                assert place is not None, (pts, r, gmin)
            if r < gmin - slack:
                assert place is None, (pts, r, gmin)
            if place is not None:  # the witness is a real placement
                assert needed_range_k(pts, place, mode)[0] <= r * (1 + 1e-7)
                checked += 1
            assert two_relays_feasible(pts, r, mode) == (place is not None)
    assert checked >= 8


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("k", [2, 3])
def test_lower_bound_and_search_bracket_the_grid(mode: str, k: int) -> None:
    rng = np.random.default_rng(20 + k)
    for _ in range(4):
        pts = rng.uniform(0.0, 80.0, (5, 2))
        gmin, h = grid_min_need(pts, mode, k, 21 if k == 2 else 9)
        lb = float(needed_lower_bound(pts[:, None, :], mode, k)[0])
        x, found = search_placement(pts, mode, k)
        assert found == pytest.approx(float(needed_range_k(pts, x, mode)[0]))  # a certificate
        assert lb <= found + 1e-9
        assert lb <= gmin + 1e-9  # grid placements are real
        assert found <= gmin + h * math.sqrt(2.0)  # the search is at least as good as the grid, nearly


@pytest.mark.parametrize("mode", MODES)
def test_ideal_k_brackets(mode: Mode) -> None:
    tracks = chapter5_scenario(0, duration_s=1200.0, step_s=20.0, config=Chapter5Config.for_trackers(6))
    ranges = [15e3, 25e3]
    one = [ideal_series(tracks.pos_m, r, mode) for r in ranges]
    two = ideal_k_series(tracks.pos_m, ranges, mode, 2)
    three = ideal_k_series(tracks.pos_m, ranges, mode, 3)
    for i, r in enumerate(ranges):
        assert two.ranges[i].exact
        assert np.all(one[i] <= two.ranges[i].lower)  # more relays never hurt
        assert np.all(two.ranges[i].lower <= three.ranges[i].upper)
        assert three.ranges[i].exact
        assert np.all(two.ranges[i].lower <= three.ranges[i].lower)
        for t in np.flatnonzero(two.ranges[i].lower & ~one[i])[:5]:
            assert two_relays_feasible(tracks.pos_m[:, t], r, mode)


def _view(pos: np.ndarray, vel: np.ndarray, radius: np.ndarray) -> TrackerView:
    return TrackerView(0.0, tuple(range(len(pos))), pos, vel, radius, 1)


def test_joint_single_stage_with_one_relay_is_the_thesis_stage() -> None:
    rng = np.random.default_rng(5)
    tree = PlanningTree(ControlSet(), 3)
    relay = RelayState(0.0, 0.0, 0.3, 30.0)
    for _ in range(5):
        pos = rng.uniform(-9e3, 9e3, (4, 2))
        view = _view(pos, rng.uniform(-30, 30, (4, 2)), np.full(4, 600.0))
        ctx = JointContext(tree, relay, augmented_view(view, np.empty((0, 2))), 4, np.empty((3, 0, 2)))
        ref_ctx = tree.context(relay, view)
        for level in (1, 2, 3):
            got = np.broadcast_to(joint_single_stage(9e3)(ctx, level), (9**level,))
            ref = np.broadcast_to(single_hop_stage(9e3)(ref_ctx, level), (9**level,))
            np.testing.assert_allclose(got, ref, rtol=0, atol=1e-12)


@pytest.mark.parametrize("name", ["joint", "independent", "kmeans"])
def test_multi_planners_plan_k_relays(name: str) -> None:
    rng = np.random.default_rng(1)
    pos = rng.uniform(-40e3, 40e3, (6, 2))
    view = _view(pos, rng.uniform(-30, 30, (6, 2)), np.full(6, 300.0))
    cfg = MultiPlannerConfig(PlannerConfig(range_m=30e3, mode="multi", horizon_steps=2), 2)
    planner = make_multi_planner(name, cfg)
    relays = [RelayState(0.0, 0.0, 0.0), RelayState(1e3, 0.0, 1.0)]
    out = planner.plan(view, relays)
    assert len(out) == 2 and all(d.positions_m.shape == (2, 2) for d in out)
    with pytest.raises(ParameterError, match="relays"):
        planner.plan(view, relays[:1])
    with pytest.raises(ParameterError, match="algorithm"):
        make_multi_planner("nope", cfg)
    for bad in (0, 4):
        with pytest.raises(ParameterError, match="relays"):
            MultiPlannerConfig(cfg.planner, bad)


@pytest.mark.parametrize("mode", MODES)
def test_feasible_is_the_needed_range_test(mode: str) -> None:
    rng = np.random.default_rng(11)
    for k in (1, 2, 3):
        pts = rng.uniform(-40e3, 40e3, (8, 2))
        cfg = rng.uniform(-40e3, 40e3, (60, k, 2))
        need = evaluate(pts, cfg, mode)
        for r in (*np.quantile(need, [0.0, 0.3, 0.7, 1.0]), float(need[5]), 0.0, -1.0):
            np.testing.assert_array_equal(feasible(pts, cfg, mode, float(r)), need <= r)


def test_cycle_share_gives_the_same_link_matrix() -> None:
    rng = np.random.default_rng(6)
    tree = PlanningTree(ControlSet(), 3)
    relay = RelayState(0.0, 0.0, 0.3, 30.0)
    for j in (0, 1, 2):
        pos = rng.uniform(-20e3, 20e3, (7, 2))
        view = _view(pos, rng.uniform(-30, 30, (7, 2)), rng.uniform(0.0, 900.0, 7))
        others_now = rng.uniform(-20e3, 20e3, (j, 2))
        others = others_now[None] + rng.uniform(-200.0, 200.0, (3, j, 2))
        aug = augmented_view(view, others_now)
        shared = JointContext(tree, relay, aug, 7, others, CycleShare(view, 3, tree.control_set.step_s))
        alone = JointContext(tree, relay, aug, 7, others)
        np.testing.assert_array_equal(shared.trackers_all(), alone.trackers_all())
        want = tracker_links_many(alone.trackers_all(), aug.radius_m, 12e3)
        assert np.any((want > 0.0) & (want < 1.0))  # some links fractional
        np.testing.assert_array_equal(shared.joint_links(12e3), want)  # bit for bit
        assert shared.cache.get(("P_tt", 12e3)) is not None


@pytest.mark.parametrize("mode", MODES)
def test_placement_with_trackers_together(mode: str) -> None:
    pts = np.array([[0.0, 0.0]] * 4 + [[5e3, 0.0]] * 2)  # fewer distinct positions than relays
    x, need = search_placement(pts, mode, 3)
    assert x.shape == (3, 2) and need == pytest.approx(float(needed_range_k(pts, x, mode)[0]))


def _one_line_error(capsys: pytest.CaptureFixture[str], argv: list[str], needle: str) -> None:
    try:
        code = main(argv)
    except SystemExit as exc:
        code = int(exc.code or 0)
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert code == 2 and len(lines) == 1 and "Traceback" not in err, err
    assert needle in lines[0], lines[0]


def test_bench_bad_fleets(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    out = str(tmp_path / "x.json")
    for argv, needle in (
        (["--relays", "0"], "--relays"),
        (["--relays", "4"], "--relays"),
        (["--trackers", "13"], "--trackers"),
        (["--trackers", "0"], "--trackers"),
        (["--relays", "2", "--algorithm", "lookahead"], "--algorithm"),
        (["--relays", "2", "--clairvoyant"], "--clairvoyant"),
    ):
        _one_line_error(capsys, ["bench", "relay", *argv, "--duration", "10", "--json", out], needle)
    _one_line_error(capsys, ["bench", "planner", "--relays", "0"], "--relays")
    _one_line_error(capsys, ["bench", "planner", "--relays", "2", "--algorithm", "hybrid"], "--algorithm")
