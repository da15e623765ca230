"""TargetTasker: the reach rule, exactness of both steps against enumeration, odd input, the profile."""

from __future__ import annotations

import itertools
import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.errors import ParameterError
from companion.ilp.enumerate import enumerate_optimum
from companion.ilp.grid import Geometry, placement_hops
from companion.ilp.problem import CoverageProblem
from companion.ilp.tracking import TargetTasker, TaskerConfig

KM = 1000.0
# A small map (5 x 5 placement cells of 40 km) so that every solve takes a few tens of ms.
SMALL = TaskerConfig(width_m=200 * KM, length_m=200 * KM, drone_grid_m=40 * KM, cover_grid_m=20 * KM,
                     drone_fit="exact", r_cov_m=50 * KM, r_com_m=80 * KM, hops=2, period_s=600.0,
                     tracker_speed_mps=20.0)  # fmt: skip
REACH_M = 600.0 * 20.0


def _connected_start(tasker: TargetTasker, targets: np.ndarray, n: int) -> np.ndarray:
    free = TargetTasker(replace(tasker.config, tracker_speed_mps=None))
    return np.array(free.assign(0.0, targets, np.zeros((n, 2))).waypoints_m)


points = st.tuples(st.floats(0.0, 200 * KM), st.floats(0.0, 200 * KM))


@settings(max_examples=12, deadline=None)
@given(
    trackers=st.lists(points, min_size=3, max_size=3),
    targets=st.lists(points, min_size=0, max_size=6),
    speeds=st.lists(st.floats(5.0, 30.0), min_size=3, max_size=3),
)
def test_a_tracker_is_never_sent_farther_than_one_period_at_its_speed(
    trackers: list[tuple[float, float]], targets: list[tuple[float, float]], speeds: list[float]
) -> None:
    tasker = TargetTasker(SMALL)
    pos = np.array(trackers)
    a = tasker.assign(0.0, np.array(targets).reshape(-1, 2), pos, tracker_speeds_mps=speeds)
    wp = np.array(a.waypoints_m)
    assert (np.hypot(*(wp - pos).T) <= 600.0 * np.array(speeds) * (1 + 1e-9) + 1e-6).all()
    assert ((wp >= 0) & (wp <= 200 * KM)).all()
    assert a.connected or a.reach_relaxed  # a connected choice is only given up when none exists


def test_reach_step_is_the_best_connected_choice_of_reachable_sites() -> None:
    rng = np.random.default_rng(4)
    tasker = TargetTasker(SMALL)
    for _ in range(3):
        targets = rng.uniform(0, 200 * KM, (6, 2))
        pos = _connected_start(tasker, rng.uniform(0, 200 * KM, (6, 2)), 3)
        a = tasker.assign(0.0, targets, pos)
        assert not a.reach_relaxed and a.connected and a.optimal
        # brute force over every combination of the candidate sites the tasker offers
        _, _, _, tcells = tasker._targets(targets, None)
        sites = tasker.sites(pos, np.full(3, REACH_M), a.goal_cells)
        best = -1
        for combo in itertools.product(*sites):
            xy = np.array(combo)
            d = np.linalg.norm(xy[:, None] - xy[None], axis=2)
            comm = d <= SMALL.r_com_m * (1 + 1e-9)
            np.fill_diagonal(comm, False)
            if placement_hops(comm, np.arange(3))[0].max() > SMALL.hops:
                continue
            geo = Geometry(tasker.grid, SMALL.r_cov_m, SMALL.r_com_m, xy)
            best = max(best, int(geo.cover[:, tcells].any(axis=0).sum()))
        assert a.targets_watched == best


def test_without_the_reach_rule_the_goal_is_the_thesis_optimum() -> None:
    cfg = replace(SMALL, tracker_speed_mps=None)
    tasker = TargetTasker(cfg)
    rng = np.random.default_rng(1)
    for _ in range(3):
        targets = rng.uniform(0, 200 * KM, (8, 2))
        pos = rng.uniform(0, 200 * KM, (3, 2))
        a = tasker.assign(60.0, targets, pos)
        w, _, _, _ = tasker._targets(targets, None)
        truth = enumerate_optimum(CoverageProblem(tasker.geometry, 3, cfg.hops, w, 0.0))
        assert a.targets_watched == truth.best_weighted_coverage == a.goal_targets_watched
        assert tuple(sorted(a.cells)) in truth.best_cells and a.connected and a.status == "goal"
        # trackers are matched to the cells by least total distance
        centres = tasker.geometry.drone_xy_m
        cost = sum(np.hypot(*(centres[c] - p)) for c, p in zip(a.cells, pos, strict=True))
        for perm in itertools.permutations(a.cells):
            assert cost <= sum(np.hypot(*(centres[c] - p)) for c, p in zip(perm, pos, strict=True)) + 1e-6


def test_scattered_trackers_head_for_their_goals_and_link_up() -> None:
    tasker = TargetTasker(SMALL)
    targets = np.array([[100 * KM, 100 * KM], [120 * KM, 100 * KM]])
    pos = np.array([[0.0, 0.0], [200 * KM, 200 * KM], [0.0, 200 * KM]])
    relaxed = []
    for k in range(20):
        a = tasker.assign(600.0 * k, targets, pos)
        relaxed.append(a.reach_relaxed)
        goal = tasker.geometry.drone_xy_m[list(a.goal_cells)]
        new = np.array(a.waypoints_m)
        if a.reach_relaxed:  # straight towards the goal by one period's flight
            before, after = np.hypot(*(goal - pos).T), np.hypot(*(goal - new).T)
            assert np.allclose(after, np.maximum(before - REACH_M, 0.0), atol=1e-6)
        pos = new
    assert relaxed[0] and not relaxed[-1]
    assert a.connected and a.targets_watched == 2


def test_priorities_change_who_is_watched() -> None:
    cfg = replace(SMALL, tracker_speed_mps=None, hops=1)
    tasker = TargetTasker(cfg)
    # two targets at opposite corners: two linked trackers (80 km) cannot watch both
    targets = np.array([[10 * KM, 10 * KM], [190 * KM, 190 * KM]])
    pos = np.zeros((2, 2))
    for hi in (0, 1):
        w = np.ones(2)
        w[hi] = 5.0
        a = tasker.assign(0.0, targets, pos, target_weights=w)
        assert a.targets_watched == 1 and a.weighted_watched == 5.0
        assert any(hi in seen for seen in a.watched)


def test_odd_input() -> None:
    tasker = TargetTasker(SMALL)
    pos = np.array([[100 * KM, 100 * KM], [140 * KM, 100 * KM], [60 * KM, 100 * KM]])
    a = tasker.assign(0.0, np.array([[math.nan, 0.0], [100 * KM, 120 * KM], [900 * KM, 100 * KM]]), pos)
    assert a.ignored_targets == (0,) and a.targets_watched >= 1
    assert len(tasker.assign(0.0, np.zeros((0, 2)), pos).waypoints_m) == 3  # no targets: still a tasking
    bad = pos.copy()
    bad[1, 0] = math.inf
    for args, name in (
        ((0.0, np.zeros((1, 2)), bad), "tracker_positions_m"),
        ((0.0, np.zeros((1, 3)), pos), "target_positions_m"),
        ((math.nan, np.zeros((1, 2)), pos), "t_s"),
    ):
        with pytest.raises(ParameterError) as info:
            tasker.assign(*args)
        assert info.value.name == name
    with pytest.raises(ParameterError) as info:
        tasker.assign(0.0, np.zeros((1, 2)), pos, tracker_speeds_mps=[1.0, 0.0, 1.0])
    assert info.value.name == "tracker_speeds_mps"
    with pytest.raises(ParameterError) as info:
        TaskerConfig(tracker_speed_mps=-1.0)
    assert info.value.name == "tracker_speed_mps"


def test_the_target_tracking_profile_drives_the_section_3_3_2_tasker() -> None:
    from companion.profiles import load_profile, resolve_profile_path
    from companion.service.tasking import make_tasker

    tasker = make_tasker(load_profile(resolve_profile_path("mission_profiles/target_tracking.yaml")))
    assert isinstance(tasker, TargetTasker)
    cfg = tasker.config
    assert (cfg.width_m, cfg.drone_grid_m, cfg.cover_grid_m, cfg.r_cov_m, cfg.r_com_m) == (
        500 * KM, 70 * KM, 10 * KM, 100 * KM, 150 * KM)  # fmt: skip
    assert tasker.grid.drone_shape == (7, 7) and cfg.period_s == 600.0 and cfg.hops == 3
    assert cfg.tracker_speed_mps == pytest.approx(16.7)  # the trackers' cruise speed
