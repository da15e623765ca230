"""The vectorised tree search equals a brute-force loop over every control sequence."""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable

import numpy as np
import pytest

from companion.core.kinematics import ControlSet, unicycle_step
from companion.core.link import relay_link_probability, tracker_link_matrix
from companion.core.planner import PlannerConfig, RelayState, TrackerView, make_planner
from companion.core.planner.objectives import (
    max_distance_mayer,
    mid_point_mayer,
    multi_hop_stage,
    nearest_point_mayer,
    single_hop_stage,
)
from companion.core.planner.tree import Mayer, PlanningTree, Stage, search
from companion.core.relay_connectivity import relay_connectivity_probability

SMALL = ControlSet((20.0, 40.0), (-math.pi / 6, 0.0, math.pi / 6), 2.0)


def _view(pos: list[list[float]], vel: list[list[float]], r: float = 900.0) -> TrackerView:
    p = np.array(pos, dtype=float)
    return TrackerView(0.0, tuple(range(len(p))), p, np.array(vel, dtype=float), np.full(len(p), r))


def _rho_single(q: np.ndarray, p: np.ndarray, r: np.ndarray, big: float) -> float:
    d = np.hypot(*(p - q).T)
    return float(np.prod(relay_link_probability(d, big, r)))


def _rho_multi(q: np.ndarray, p: np.ndarray, r: np.ndarray, big: float) -> float:
    d = np.hypot(*(p - q).T)
    prt = relay_link_probability(d, big, r)[None, :]
    return float(relay_connectivity_probability(tracker_link_matrix(p, r, big), prt)[0])


Rho = Callable[[np.ndarray, np.ndarray, np.ndarray], float]
MayerRef = Callable[[np.ndarray, np.ndarray], float]
Config = tuple[list[list[float]], list[list[float]]]


def _brute(view: TrackerView, relay: RelayState, cs: ControlSet, depth: int, rho: Rho,
           mayer_fn: MayerRef) -> np.ndarray:
    """Objective of every sequence (C order over the controls), one sequence at a time."""
    v, dy = cs.controls()
    out = []
    for seq in itertools.product(range(cs.size), repeat=depth):
        x, y, yaw = relay.x_m, relay.y_m, relay.yaw_rad
        total = 0.0
        for k, c in enumerate(seq, start=1):
            x, y, yaw = (float(a) for a in unicycle_step(x, y, yaw, v[c], dy[c], cs.step_s))
            total += rho(np.array([x, y]), view.at(k * cs.step_s), view.radius_m)
        out.append(total + mayer_fn(np.array([x, y]), view.at(depth * cs.step_s)))
    return np.array(out)


def _leaf_objectives(view: TrackerView, relay: RelayState, cs: ControlSet, depth: int, stage: Stage,
                     mayer: Mayer) -> np.ndarray:
    tree = PlanningTree(cs, depth)
    ctx = tree.context(relay, view)
    total = np.array(mayer(ctx), dtype=float)
    for k in range(1, depth + 1):
        s = stage(ctx, k)
        total.reshape(-1, tree.block[k - 1])[...] += np.asarray(s).reshape(-1, 1) if np.ndim(s) else s
    return total


# configurations: trackers near the boundary so links are fractional, and far so they are certain
CONFIGS: list[Config] = [
    ([[49_700.0, 0.0], [-300.0, 49_600.0], [200.0, -200.0]], [[30.0, 0.0], [0.0, 25.0], [-20.0, 20.0]]),
    ([[51_000.0, 300.0], [-49_000.0, 1000.0], [0.0, 49_900.0]], [[-10.0, 30.0], [35.0, 0.0], [0.0, -30.0]]),
    ([[20_000.0, 0.0], [0.0, 70_000.0], [-100_000.0, 0.0]], [[30.0, 0.0], [0.0, 30.0], [25.0, 0.0]]),
]


@pytest.mark.parametrize("config", CONFIGS)
@pytest.mark.parametrize("depth", [1, 2, 3])
def test_single_hop_tree_equals_brute_force(config: Config, depth: int) -> None:
    big = 50_000.0
    view = _view(*config)
    relay = RelayState(150.0, -80.0, 0.7)
    eps = 1e-3  # large enough that the Mayer term matters in the comparison

    def mayer_ref(q: np.ndarray, p: np.ndarray) -> float:
        return -eps * float(np.max(np.hypot(*(p - q).T)))

    ref = _brute(view, relay, SMALL, depth, lambda q, p, r: _rho_single(q, p, r, big), mayer_ref)
    got = _leaf_objectives(view, relay, SMALL, depth, single_hop_stage(big), max_distance_mayer(eps))
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-9)


@pytest.mark.parametrize("config", CONFIGS)
@pytest.mark.parametrize("which", ["nearest", "mid"])
def test_multi_hop_tree_equals_brute_force(config: Config, which: str) -> None:
    big = 50_000.0
    view = _view(*config)
    relay = RelayState(-400.0, 300.0, -2.0)
    eps = 1e-3
    depth = 2

    def mayer_ref(q: np.ndarray, p: np.ndarray) -> float:
        d = np.hypot(*(p - q).T)
        nn = np.hypot(*(p[:, None] - p[None]).transpose(2, 0, 1))
        np.fill_diagonal(nn, np.inf)
        k = int(np.argmax(nn.min(axis=1)))
        rest = np.delete(np.arange(len(p)), k)
        other = d[rest].min() if which == "nearest" else float(np.hypot(*(p[rest].mean(axis=0) - q)))
        return -eps * max(float(d[k]), float(other))

    mayer = nearest_point_mayer(eps) if which == "nearest" else mid_point_mayer(eps)
    ref = _brute(view, relay, SMALL, depth, lambda q, p, r: _rho_multi(q, p, r, big), mayer_ref)
    got = _leaf_objectives(view, relay, SMALL, depth, multi_hop_stage(big), mayer)
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-9)


def test_search_picks_the_brute_force_best_and_its_path() -> None:
    big = 50_000.0
    view = _view(*CONFIGS[0])
    relay = RelayState(0.0, 0.0, 0.0)
    depth = 3
    tree = PlanningTree(SMALL, depth)
    ctx = tree.context(relay, view)
    res = search(ctx, single_hop_stage(big), max_distance_mayer(1e-6))
    ref = _brute(view, relay, SMALL, depth, lambda q, p, r: _rho_single(q, p, r, big),
                 lambda q, p: -1e-6 * float(np.max(np.hypot(*(p - q).T))))
    assert res.leaf == int(np.argmax(ref))
    assert res.objective == pytest.approx(float(ref.max()), abs=1e-9)
    b = SMALL.size
    assert res.path == tuple(res.leaf // b ** (depth - k) for k in range(1, depth + 1))


def test_decision_positions_follow_the_kinematics() -> None:
    cfg = PlannerConfig(range_m=50_000.0, mode="single", horizon_steps=3, control_set=SMALL)
    planner = make_planner("single_hop", cfg)
    view = _view(*CONFIGS[0])
    relay = RelayState(10.0, 20.0, 0.4, 30.0)
    d = planner.plan(view, relay)
    v, dy = SMALL.controls()
    assert d.speed_mps == v[d.control_index] and d.yaw_change_rad == dy[d.control_index]
    x, y, yaw = unicycle_step(relay.x_m, relay.y_m, relay.yaw_rad, d.speed_mps, d.yaw_change_rad, 2.0)
    np.testing.assert_allclose(d.positions_m[0], [float(x), float(y)], atol=1e-9)
    assert d.yaws_rad[0] == pytest.approx(float(yaw))
    assert d.positions_m.shape == (3, 2)
    steps = np.hypot(*np.diff(np.vstack([[relay.x_m, relay.y_m], d.positions_m]), axis=0).T)
    assert np.all(steps <= 40.0 * 2.0 + 1e-9) and np.all(steps >= 20.0 * 2.0 - 1e-9)
