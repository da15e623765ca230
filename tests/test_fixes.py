"""The network on the reported fixes (companion.service.fixes): the grid built in chunks is the grid built
at once, the connected steps counted as they come are the bench's count on it, and what a silent vehicle
or a late fix does."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.core.multirelay.network import connected_series_k
from companion.service.fixes import SCORE_STEP_S, ConnectedCounter, FixLog, GridKeeper

ROLES = {1: "tracker", 2: "tracker", 11: "relay"}
IDS = (1, 2, 11)


def feed(chunk_s: float, fixes: list[tuple[int, float, float, float]], *, range_m: float = 1e3,
         mode: str = "multi") -> tuple[FixLog, GridKeeper, ConnectedCounter]:  # fmt: skip
    keeper, counter = GridKeeper(), ConnectedCounter([1, 2], [11], lambda: (range_m, mode))
    log = FixLog(IDS, [keeper, counter], chunk_s=chunk_s)
    for f in fixes:
        log.add(*f)
    log.flush()
    return log, keeper, counter


@st.composite
def streams(draw: st.DrawFn) -> list[tuple[int, float, float, float]]:
    """Three vehicles' fixes, each at its own irregular times, interleaved in time order."""
    out = []
    for sid in IDS:
        gaps = draw(st.lists(st.floats(0.05, 3.0), min_size=2, max_size=60))
        t0 = draw(st.floats(0.0, 5.0))
        xy = draw(st.lists(st.tuples(st.floats(-2e3, 2e3), st.floats(-2e3, 2e3)), min_size=len(gaps),
                           max_size=len(gaps)))  # fmt: skip
        out += [(sid, t0 + float(np.sum(gaps[: k + 1])), x, y) for k, (x, y) in enumerate(xy)]
    return sorted(out, key=lambda f: f[1])


@settings(max_examples=60, deadline=None)
@given(streams(), st.floats(500.0, 3e3), st.sampled_from(["single", "multi"]))
def test_the_grid_in_chunks_is_the_grid_at_once_and_the_count_is_the_bench_count(
    fixes: list[tuple[int, float, float, float]], range_m: float, mode: str
) -> None:
    _, whole, counted = feed(1e9, fixes, range_m=range_m, mode=mode)  # one chunk at the end
    log, chunked, _ = feed(2.0, fixes, range_m=range_m, mode=mode)
    a, b = whole.truth(ROLES), chunked.truth(ROLES)
    assert np.array_equal(a.t_s, b.t_s) and all(np.allclose(a.pos_m[s], b.pos_m[s]) for s in a.pos_m)
    assert log.dropped == 0
    if a.t_s.size:  # every grid point is where all three are known, on the 2 s grid
        first = max(min(f[1] for f in fixes if f[0] == s) for s in IDS)
        last = min(max(f[1] for f in fixes if f[0] == s) for s in IDS)
        assert first <= a.t_s[0] < first + SCORE_STEP_S and last - SCORE_STEP_S < a.t_s[-1] <= last
        assert np.allclose(np.diff(a.t_s), SCORE_STEP_S) and np.allclose(a.t_s % SCORE_STEP_S, 0.0)
    if a.t_s.size == 0:
        assert counted.steps == counted.connected_steps == 0
        return
    conn = connected_series_k(np.stack([a.pos_m[1], a.pos_m[2]]), a.pos_m[11][None], range_m, mode)
    assert counted.steps == a.t_s.size - 1 and counted.connected_steps == int(np.sum(conn[:-1]))


def test_interpolated_between_a_vehicles_fixes_and_a_late_or_foreign_fix_is_ignored() -> None:
    fixes = [(1, 0.7, 0.0, 0.0), (2, 3.1, 5.0, 5.0), (11, 1.0, 0.0, 0.0), (1, 10.7, 100.0, 50.0),
             (1, 5.0, 9e9, 9e9), (7, 6.0, 9e9, 9e9), (2, 20.0, 5.0, 5.0), (11, 30.0, 0.0, 0.0)]  # fmt: skip
    log, keeper, counter = feed(60.0, fixes)
    grid = keeper.truth(ROLES)
    assert grid.t_s.tolist() == [4.0, 6.0, 8.0, 10.0] and set(grid.pos_m) == set(IDS)
    assert np.allclose(grid.pos_m[1][0], [33.0, 16.5])
    assert counter.as_dict(log)["scored_steps"] == 3 and log.grid_points == 4
    running = counter.running()  # the status payload's figures (MQTT service/status, the page)
    assert running["on_fixes_scored_s"] == 6.0
    assert running["on_fixes_connected_s"] == counter.as_dict(log)["connected_s"]


def test_a_silent_vehicle_holds_the_grid_back_and_the_others_wait_within_the_bound() -> None:
    keeper = GridKeeper()
    log = FixLog(IDS, [keeper], chunk_s=2.0, max_pending=50)
    for k in range(200):
        for sid in (1, 2):
            log.add(sid, float(k), float(k), 0.0)
        if k == 0:
            log.add(11, 0.0, 0.0, 0.0)  # the relay reports once, then never again
    log.flush()
    assert keeper.truth(ROLES).t_s.tolist() == [0.0] and log.grid_points == 1
    assert log.dropped == 2 * (200 - 50)  # the oldest of each waiting vehicle given up, counted


def test_no_score_before_two_grid_points_and_none_without_a_relay() -> None:
    counter = ConnectedCounter([1, 2], [11], lambda: (1e3, "multi"))
    assert counter.as_dict(FixLog(IDS, []))["connected_s"] is None
    assert counter.running() == {"on_fixes_connected_s": None, "on_fixes_scored_s": None}
    alone = ConnectedCounter([1, 2], [], lambda: (1e3, "multi"))
    log = FixLog([1, 2], [alone])
    for k in range(10):
        log.add(1, float(k), 0.0, 0.0)
        log.add(2, float(k), 1.0, 0.0)
    log.flush()
    assert alone.as_dict(log)["connected_s"] is None and log.grid_points == 5
