"""The joint planner's per-relay programme (companion/core/multirelay/programme.py)."""

from __future__ import annotations

import json
import math
from collections.abc import Generator
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import companion.core.multirelay.planner as planner_module
from companion.cli import main
from companion.core.multirelay.network import needed_range_k
from companion.core.multirelay.planner import MultiPlannerConfig, make_multi_planner
from companion.core.multirelay.programme import WithRelays, best_path, flown, pick, refine_targets, scores
from companion.core.multirelay.strategic import Targets
from companion.core.planner import Mode, PlannerConfig, RelayState, TrackerView
from companion.core.planner.margin import needed_range_m
from companion.core.planner.strategic import ValueGrid, run_to_end

coord = st.floats(-80_000.0, 80_000.0, allow_nan=False)


def _view(pos: np.ndarray, vel: np.ndarray, t_s: float = 100.0) -> TrackerView:
    n = pos.shape[0]
    return TrackerView(t_s, tuple(range(n)), pos, vel, np.full(n, 300.0))


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(coord, coord), min_size=1, max_size=8), st.tuples(coord, coord),
       st.tuples(coord, coord))
def test_one_relay_beside_a_fixed_one_is_the_two_relay_network(trackers: list[tuple[float, float]],
                                                               other: tuple[float, float],
                                                               relay: tuple[float, float]) -> None:
    # multi-hop: the range trackers + relays need is the one-relay range with the other relay as a node
    p = np.array(trackers)
    two = needed_range_k(p, np.array([[relay, other]]), "multi")[0]
    one = needed_range_m(np.vstack([p, [other]]), np.array([relay]), "multi")[0]
    assert abs(two - one) <= 1e-6 * max(1.0, two)


def test_the_other_relays_fly_their_targets() -> None:
    pos = np.array([[0.0, 0.0], [10_000.0, 0.0]])
    vel = np.array([[10.0, 0.0], [0.0, -5.0]])
    view = _view(pos, vel)
    pts = np.zeros((3, 3, 2))
    pts[:, 0] = [[0, 0], [300, 0], [600, 0]]
    pts[:, 1] = [[1000, 0], [1000, 900], [1000, 1800]]
    pts[:, 2] = [[-5, -5], [-5, -5], [-5, -5]]
    nodes = WithRelays(view, Targets(view.t_s, 30.0, pts), [1, 2])
    assert nodes.vel_mps.shape == (4, 2) and not nodes.vel_mps[2:].any()
    np.testing.assert_allclose(nodes.at(45.0), [[450, 0], [10_000, -225], [1000, 1350], [-5, -5]])
    np.testing.assert_allclose(nodes.at(500.0)[2:], [[1000, 1800], [-5, -5]])  # held at the last target


def _grid(values: np.ndarray, cell_m: float = 600.0) -> ValueGrid:
    n = values.shape[1]
    half = (n - 1) // 2
    return ValueGrid(0.0, 30.0, -half * cell_m, -half * cell_m, cell_m, values, np.zeros_like(values))


def test_best_path_flies_within_reach_to_the_value_and_ties_to_the_prior() -> None:
    n, steps = 41, 8
    axis = (np.arange(n) - 20) * 600.0
    # a value to go that grows toward x = +7,200 m, y = 0 (cell 32 of 41; the centre is 20)
    cone = -np.hypot(axis[None, :] - 7200.0, axis[:, None]) / 1e5
    values = np.broadcast_to(cone, (steps + 1, n, n)).copy()
    prior = np.zeros((steps + 1, 2))
    prior[:, 1] = 3000.0  # the placement programme's target: north
    path = best_path(_grid(values), np.zeros(2), 2.0, prior, 1e-9)
    step = np.hypot(*np.diff(path, axis=0).T)
    assert np.all(step <= 2.25 * 600.0 + 1e-9)  # the programme's reach per coarse step
    assert path[0].tolist() == [0.0, 0.0]
    # 12 cells at <= 2.25 per step: there by step 6, and then it stays
    assert np.all(path[6:] == [7200.0, 0.0])
    flat = best_path(_grid(np.zeros((steps + 1, n, n))), np.zeros(2), 2.0, prior, 1e-9)
    assert flat[-1].tolist() == [0.0, 3000.0]  # nothing to win: it goes where the placement target is


def test_a_relay_whose_placement_target_is_useless_is_sent_where_the_network_needs_it() -> None:
    # two static trackers 90 km apart, R = 50 km: one relay near the midpoint bridges them; the placement
    # targets send relay 0 100 km off (relay 1 stays beside tracker 0), so only the programme can tell
    # relay 0 where to go
    view = _view(np.array([[0.0, 0.0], [90_000.0, 0.0]]), np.zeros((2, 2)))
    pc = PlannerConfig(range_m=50_000.0, mode="multi")
    relays = np.array([[30_000.0, 10_000.0], [0.0, 10_000.0]])
    n = round(pc.lookahead.lookahead_s / pc.lookahead.coarse_step_s) + 1
    placed = np.empty((n, 2, 2))
    placed[:, 0] = [0.0, 100_000.0]
    placed[:, 1] = [0.0, 10_000.0]
    t = Targets(view.t_s, pc.lookahead.coarse_step_s, placed)
    out = run_to_end(refine_targets(view, relays, pc, t))
    reach = pc.control_set.max_speed_mps * pc.lookahead.coarse_step_s
    end = out.points_m[-1, 0]
    assert max(math.hypot(*end), math.hypot(end[0] - 90_000.0, end[1])) < 50_000.0 - pc.lookahead.margin0_m
    sc = scores(view, np.stack([flown(out.points_m, relays, reach), flown(placed, relays, reach)]), pc)
    assert sc[0] > sc[1] + 5


def test_pick_keeps_a_placement_target_that_flies_better() -> None:
    view = _view(np.array([[0.0, 0.0], [90_000.0, 0.0]]), np.zeros((2, 2)))
    pc = PlannerConfig(range_m=50_000.0, mode="multi")
    relays = np.array([[45_000.0, 0.0], [0.0, 10_000.0]])
    good = np.broadcast_to(relays, (21, 2, 2)).copy()  # relay 0 bridging where it is, relay 1 by tracker 0
    bad = good.copy()
    bad[:, 0] = [45_000.0, 80_000.0]  # a "refinement" that takes relay 0 off the bridge
    assert np.array_equal(pick(view, relays, pc, good, bad)[:, 0], good[:, 0])
    assert np.array_equal(pick(view, relays, pc, bad, good)[:, 0], good[:, 0])


def test_the_joint_planner_refines_in_multi_hop_only_and_when_asked(monkeypatch: pytest.MonkeyPatch) -> None:
    calls: list[str] = []

    def spy(view: TrackerView, xy: np.ndarray, pc: PlannerConfig, t: Targets,
            pair: bool = True) -> Generator[None, None, Targets]:
        calls.append(pc.mode)
        return (yield from refine_targets(view, xy, pc, t, pair=pair))

    monkeypatch.setattr(planner_module, "refine_targets", spy)
    view = _view(np.array([[0.0, 0.0], [90_000.0, 0.0], [40_000.0, 30_000.0]]), np.zeros((3, 2)))
    relays = [RelayState(30_000.0, 10_000.0, 0.0), RelayState(0.0, 10_000.0, 0.0)]
    cases: tuple[tuple[Mode, bool], ...] = (("multi", False), ("single", True), ("multi", True))
    for mode, programme in cases:
        pc = PlannerConfig(range_m=50_000.0, mode=mode)
        planner = make_multi_planner("joint", MultiPlannerConfig(pc, 2, programme=programme))
        assert len(planner.plan(view, relays)) == 2
    assert calls == ["multi"]


def test_bench_records_the_joint_programme(tmp_path: Path) -> None:
    out = tmp_path / "b.json"
    code = main(["bench", "relay", "--relays", "2", "--trackers", "6", "--scenarios", "0", "--ranges", "100",
                 "--mode", "multi", "--algorithm", "joint", "--no-joint-programme", "--duration", "300",
                 "--workers", "1", "--no-plots", "--json", str(out)])
    assert code == 0
    doc = json.loads(out.read_text())
    assert doc["settings"]["joint_programme"] is False and len(doc["runs"]) == 1


def test_the_pair_programme_is_in_the_pick_when_asked(monkeypatch: pytest.MonkeyPatch) -> None:
    import companion.core.multirelay.programme as programme_module

    seen: list[bool] = []
    real = programme_module.pick

    def spy(*args: object) -> np.ndarray:
        seen.append(len(args) > 5 and args[5] is not None)
        return real(*args)  # type: ignore[arg-type]

    monkeypatch.setattr(programme_module, "pick", spy)
    view = _view(np.array([[0.0, 0.0], [90_000.0, 0.0], [40_000.0, 30_000.0]]), np.zeros((3, 2)))
    relays = [RelayState(30_000.0, 10_000.0, 0.0), RelayState(0.0, 10_000.0, 0.0)]
    pc = PlannerConfig(range_m=50_000.0, mode="multi")
    for pair in (True, False):
        make_multi_planner("joint", MultiPlannerConfig(pc, 2, pair_far=pair)).plan(view, relays)
    assert seen == [True, False]
