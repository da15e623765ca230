"""The pair's joint programme past the window (companion/core/multirelay/pairfar.py)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.core.multirelay.network import needed_range_k
from companion.core.multirelay.pairfar import PairFar, _dilate, pair_connected, pair_far
from companion.core.multirelay.programme import pick
from companion.core.planner import PlannerConfig, TrackerView
from companion.core.planner.strategic import run_to_end
from companion.errors import ParameterError

coord = st.floats(-60_000.0, 60_000.0, allow_nan=False)
points = st.lists(st.tuples(coord, coord), min_size=1, max_size=7)


def _view(pos: np.ndarray, vel: np.ndarray) -> TrackerView:
    n = pos.shape[0]
    return TrackerView(0.0, tuple(range(n)), pos, vel, np.full(n, 300.0))


@settings(max_examples=80, deadline=None)
@given(points, st.lists(st.tuples(coord, coord), min_size=1, max_size=5),
       st.lists(st.tuples(coord, coord), min_size=1, max_size=5), st.floats(5_000.0, 60_000.0))
def test_the_pair_test_is_the_spanning_tree_s(trackers: list[tuple[float, float]],
                                              a: list[tuple[float, float]], b: list[tuple[float, float]],
                                              range_m: float) -> None:
    p, pa, pb = np.array(trackers), np.array(a), np.array(b)
    d = np.hypot(pa[:, None, 0] - pb[None, :, 0], pa[:, None, 1] - pb[None, :, 1]).astype(np.float32)
    got = pair_connected(pa, pb, d, p, range_m)
    configs = np.array([[x, y] for x, y in itertools.product(pa, pb)])
    need = needed_range_k(p, configs, "multi").reshape(len(a), len(b))
    far_from_edge = np.abs(need - range_m) > 1e-3 * range_m  # float32 distances at the boundary
    assert np.array_equal(got[far_from_edge], (need <= range_m)[far_from_edge])


def test_the_pair_test_holds_past_sixteen_components() -> None:
    # 20 trackers on a line 10 km apart, R = 6 km: 20 components, one bit each in a 64-bit mask
    p = np.stack([np.arange(20) * 10_000.0, np.zeros(20)], axis=1)
    rng = np.random.default_rng(5)
    a, b = rng.uniform(-5_000.0, 195_000.0, (40, 2)), rng.uniform(-5_000.0, 195_000.0, (40, 2))
    d = np.hypot(a[:, None, 0] - b[None, :, 0], a[:, None, 1] - b[None, :, 1]).astype(np.float32)
    assert not pair_connected(a, b, d, p, 6_000.0).any()  # two relays cannot join 20 components
    two = p[:2]  # ... but two components: a relay between them, or the pair as a chain
    a2 = np.array([[5_000.0, 0.0], [3_500.0, 0.0], [50_000.0, 0.0]])
    b2 = np.array([[9_000.0, 0.0], [60_000.0, 0.0]])
    d2 = np.hypot(a2[:, None, 0] - b2[None, :, 0], a2[:, None, 1] - b2[None, :, 1]).astype(np.float32)
    got = pair_connected(a2, b2, d2, two, 6_000.0)
    assert got.tolist() == [[True, False], [True, False], [False, False]]
    many = np.stack([np.arange(65) * 10_000.0, np.zeros(65)], axis=1)
    with pytest.raises(ParameterError, match="65 components"):
        pair_connected(a, b, d, many, 6_000.0)


def test_a_far_step_moves_each_relay_one_cell_along_an_axis() -> None:
    rng = np.random.default_rng(3)
    v = rng.normal(size=(4, 3, 4, 3)).astype(np.float32)
    moves = [(0, 0), (1, 0), (-1, 0), (0, 1), (0, -1)]
    want = np.full_like(v, -np.inf)
    for idx in itertools.product(*(range(k) for k in v.shape)):
        for (da, ea), (db, eb) in itertools.product(moves, moves):
            j = (idx[0] + da, idx[1] + ea, idx[2] + db, idx[3] + eb)
            if all(0 <= x < k for x, k in zip(j, v.shape, strict=True)):
                want[idx] = max(want[idx], v[j])
    np.testing.assert_array_equal(_dilate(v), want)


def test_lookup_is_the_table_on_cells_and_linear_between() -> None:
    cont = np.arange(3**4, dtype=np.float32).reshape(3, 3, 3, 3)
    far = PairFar(np.array([[0.0, 0.0], [1000.0, 0.0]]), 100.0, cont)
    a = np.array([[100.0, 200.0], [150.0, 200.0]])
    b = np.array([[1000.0, 100.0], [1000.0, 100.0]])
    got = far.lookup(a, b)
    assert abs(got[0] - cont[2, 1, 1, 0]) < 1e-4  # (y, x) of a, then of b
    assert abs(got[1] - (cont[2, 1, 1, 0] + cont[2, 2, 1, 0]) / 2) < 1e-4


def test_only_two_relays_in_multi_hop_have_a_pair_programme() -> None:
    view = _view(np.array([[0.0, 0.0]]), np.zeros((1, 2)))
    multi = PlannerConfig(range_m=50_000.0, mode="multi")
    single = PlannerConfig(range_m=50_000.0, mode="single")
    assert run_to_end(pair_far(view, np.zeros((2, 2)), single)) is None
    assert run_to_end(pair_far(view, np.zeros((3, 2)), multi)) is None
    assert run_to_end(pair_far(view, np.zeros((2, 2)), multi)) is not None


def test_where_the_window_ties_the_pick_keeps_the_pair_the_network_will_need_spread() -> None:
    # R = 50 km: trackers 0 and 1 40 km apart, tracker 2 leaving tracker 1 at 70 m/s. Over the 10-minute
    # window the network connects with the pair together beside tracker 1 or strung out after tracker 2;
    # after it, tracker 2 outruns the relays (40 m/s) and only the strung-out pair keeps the chain longest
    view = _view(np.array([[0.0, 0.0], [40_000.0, 0.0], [40_000.0, 0.0]]),
                 np.array([[0.0, 0.0], [0.0, 0.0], [70.0, 0.0]]))
    pc = PlannerConfig(range_m=50_000.0, mode="multi")
    relays = np.array([[60_000.0, 0.0], [80_000.0, 0.0]])
    n = round(pc.lookahead.lookahead_s / pc.lookahead.coarse_step_s) + 1
    together = np.broadcast_to([[60_000.0, 0.0], [60_000.0, 0.0]], (n, 2, 2)).copy()
    spread = np.broadcast_to([[60_000.0, 0.0], [100_000.0, 0.0]], (n, 2, 2)).copy()
    far = run_to_end(pair_far(view, relays, pc))
    assert far is not None
    ends = far.lookup(np.array([[60_000.0, 0.0]] * 2), np.array([[60_000.0, 0.0], [100_000.0, 0.0]]))
    assert ends[1] > ends[0] + 1.0  # a far step is worth 4 coarse steps: more than a quarter of one
    assert np.array_equal(pick(view, relays, pc, spread, together), together)  # the window alone ties
    assert np.array_equal(pick(view, relays, pc, spread, together, far), spread)
