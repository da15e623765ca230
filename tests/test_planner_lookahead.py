"""The lookahead planner: its strategic programme, its triage, and pre-positioning in closed loop."""

from __future__ import annotations

import math
from collections.abc import Generator

import numpy as np
import pytest

from companion.core.ideal import ideal_series
from companion.core.planner import LookaheadSettings, PlannerConfig, RelayState, TrackerView, make_planner
from companion.core.planner.lookahead import LookaheadPlanner
from companion.core.planner.scoring import connected_series
from companion.core.planner.strategic import disk_offsets, far_value, run_stages, run_to_end, solve
from companion.errors import ParameterError


def view(pos: list[list[float]], vel: list[list[float]], t_s: float = 0.0, version: int = 0) -> TrackerView:
    p = np.array(pos, dtype=float)
    v = np.array(vel, dtype=float)
    return TrackerView(t_s, tuple(range(len(p))), p, v, np.full(len(p), 500.0), version)


def test_disk_offsets_keep_the_reach_isotropic() -> None:
    off = disk_offsets(2.0)
    assert (0, 2) in off and (1, 2) in off and (2, 2) not in off
    assert len(off) == 21


def test_value_prefers_where_connection_lasts() -> None:
    """A tracker at 60 m/s east outruns the relay (40 m/s): being ahead of it keeps the link longer."""
    v = view([[0.0, 0.0]], [[60.0, 0.0]])
    values = {}
    for x in (9_000.0, -9_000.0):  # the grid is centred on the relay: V_0 is known about it only
        grid = solve(v, np.array([x, 0.0]), 10_000.0, "single", 40.0,
                     LookaheadSettings(lookahead_s=600.0, far_s=0.0))
        values[x] = grid.lookup(0.0, np.array([x]), np.array([0.0]))[0]
        assert np.all(np.isfinite(grid.values)) and np.all(np.isfinite(grid.continuation))
        # the value at the last step is that step's reward: without the far programme, the continuation
        # there is 0
        assert np.all(grid.continuation[-1] == 0.0)
    # ahead: connected all 10 minutes (catches up while the tracker passes); behind: lost after ~50 s
    assert values[9_000.0] > values[-9_000.0] + 5.0


@pytest.mark.parametrize(("pos", "vel", "relay", "expect"), [
    # three trackers 10 km from the relay, slow: connected with margin all window long
    ([[10_000.0, 0.0], [0.0, 10_000.0], [-10_000.0, 0.0]], [[1.0, 0.0]] * 3, (0.0, 0.0), "comfortable"),
    # trackers 500 km apart flying apart: no position can ever connect them within the window
    ([[0.0, 0.0], [500_000.0, 0.0]], [[-30.0, 0.0], [30.0, 0.0]], (0.0, 0.0), "hopeless"),
    # splitting soon: the programme must run
    ([[0.0, 0.0], [90_000.0, 0.0]], [[-30.0, 0.0], [30.0, 0.0]], (45_000.0, 0.0), "solve"),
])
def test_triage(pos: list[list[float]], vel: list[list[float]], relay: tuple[float, float],
                expect: str) -> None:
    for mode in ("single", "multi"):
        planner = LookaheadPlanner(PlannerConfig(range_m=50_000.0, mode=mode))
        assert planner.triage(view(pos, vel), RelayState(relay[0], relay[1], 0.0)) == expect


def _closed_loop(name: str, p0: np.ndarray, vel: np.ndarray, relay: RelayState, range_m: float,
                 steps: int, mode: str = "multi") -> tuple[np.ndarray, np.ndarray]:
    cfg = PlannerConfig(range_m=range_m, mode=mode, horizon_steps=4)  # type: ignore[arg-type]
    planner = make_planner(name, cfg)
    t = 2.0 * np.arange(steps)
    truth = p0[:, None, :] + vel[:, None, :] * t[None, :, None]  # (N, T, 2)
    xy = np.empty((steps, 2))
    for k in range(steps):
        xy[k] = relay.x_m, relay.y_m
        version = int(t[k] // 30.0)  # refreshed every 30 s, as in the bench
        v = TrackerView(t[k], tuple(range(len(p0))), truth[:, k], vel, np.full(len(p0), 900.0), version)
        d = planner.plan(v, relay)
        relay = RelayState(float(d.positions_m[0, 0]), float(d.positions_m[0, 1]), float(d.yaws_rad[0]),
                           d.speed_mps)
    return truth, xy


def test_lookahead_prepositions_before_a_link_breaks() -> None:
    """A and B hold still 40 km apart; C leaves B eastwards at 25 m/s. The relay starts between A and B,
    flying west (connected through them); the B-C link breaks after 400 s, and from then the network needs
    the relay within 50 km of C and of B: at least 11 km east of where it starts. Flying there only once
    the link is gone is too late (40 m/s): it has to go beforehand and then follow the lens eastwards."""
    p0 = np.array([[0.0, 0.0], [40_000.0, 0.0], [80_000.0, 0.0]])
    vel = np.array([[0.0, 0.0], [0.0, 0.0], [25.0, 0.0]])
    truth, xy = _closed_loop("lookahead", p0, vel, RelayState(30_000.0, -10_000.0, math.pi), 50_000.0, 900)
    ideal = ideal_series(truth, 50_000.0, "multi")
    conn = connected_series(truth, xy, 50_000.0, "multi")
    assert ideal.all()  # C stays within 2 R of B for these 30 minutes
    assert conn.all()
    assert float(np.hypot(*(xy[-1] - truth[1, -1]))) < 50_000.0  # bridging B and C at the end


@pytest.mark.parametrize("mode", ["single", "multi"])
def test_lookahead_holds_a_shrinking_single_hop_region_to_its_end(mode: str) -> None:
    """Three trackers diverge; single-hop is possible until their SEC radius reaches R. The relay starts
    20 km off the centre and must stay connected essentially as long as the ideal relay."""
    p0 = np.array([[0.0, 0.0], [20_000.0, 0.0], [10_000.0, 15_000.0]])
    vel = np.array([[-20.0, -10.0], [20.0, -10.0], [0.0, 25.0]])
    truth, xy = _closed_loop("lookahead", p0, vel, RelayState(10_000.0, 25_000.0, 0.0), 40_000.0, 1200,
                             mode="single")
    ideal = ideal_series(truth, 40_000.0, "single")
    conn = connected_series(truth, xy, 40_000.0, "single")
    assert ideal[:100].all() and not ideal[-1]
    assert conn.sum() >= ideal.sum() - 3  # at most a few 2 s steps short of the ideal


def test_multi_hop_lookahead_waits_where_any_tracker_link_can_break() -> None:
    """Trackers connected on their own (links 30-40 km, R = 50 km): the network's own margin is the same
    anywhere near them, so the relay must use the star margin and settle within range of all of them (the
    SEC centre), ready for whichever link breaks first, instead of idling beside one tracker."""
    p0 = np.array([[0.0, 0.0], [30_000.0, 0.0], [15_000.0, 35_000.0]])
    vel = np.zeros((3, 2))
    truth, xy = _closed_loop("lookahead", p0, vel, RelayState(-20_000.0, -5_000.0, 0.0), 50_000.0, 1200)
    far = np.hypot(*(truth[:, -1, :] - xy[-1]).T).max()
    assert np.hypot(*(truth[:, 0, :] - xy[0]).T).max() > 50_000.0  # starts out of reach of C
    assert far < 22_000.0  # SEC radius ~ 19.5 km: ends within reach of every tracker, near the centre


def test_weakest_link_at_risk() -> None:
    """The robust margin's link (the longest MST edge within R) is at risk when it is, or at constant
    velocity will be, within the slack of R; a closing pair is safe; no link within R is never at risk."""
    from companion.core.planner.margin import tracker_mst_edges, weakest_link_at_risk

    p = np.array([[0.0, 0.0], [40_000.0, 0.0]])
    edges = tracker_mst_edges(p)
    closing = np.array([[5.0, 0.0], [-5.0, 0.0]])
    parting = -closing
    assert not weakest_link_at_risk(p, closing, edges, 50_000.0, 1800.0, 3000.0)
    assert weakest_link_at_risk(p, parting, edges, 50_000.0, 1800.0, 3000.0)  # 40 + 18 km > 50 km
    assert not weakest_link_at_risk(p, parting, edges, 50_000.0, 300.0, 3000.0)  # 43 + 3 km <= 50 km
    assert weakest_link_at_risk(p, np.zeros((2, 2)), edges, 42_000.0, 1800.0, 3000.0)  # within slack now
    assert not weakest_link_at_risk(p, parting, edges, 30_000.0, 1800.0, 3000.0)  # no link at all
    # three trackers: only the longest link within R counts (A-B 20 km parting, B-C 45 km still)
    p3 = np.array([[0.0, 0.0], [20_000.0, 0.0], [65_000.0, 0.0]])
    v3 = np.array([[-5.0, 0.0], [0.0, 0.0], [0.0, 0.0]])
    e3 = tracker_mst_edges(p3)
    assert not weakest_link_at_risk(p3, v3, e3, 50_000.0, 1800.0, 3000.0)
    assert weakest_link_at_risk(p3, v3[::-1] * -1, e3, 50_000.0, 1800.0, 3000.0)  # C leaves B at 5 m/s


def test_robust_weight_applies_while_the_weakest_link_is_at_risk() -> None:
    from companion.core.planner.margin import tracker_mst_edges
    from companion.core.planner.strategic import robust_weight_for

    p = np.array([[0.0, 0.0], [40_000.0, 0.0]])
    edges = tracker_mst_edges(p)
    closing = np.array([[5.0, 0.0], [-5.0, 0.0]])
    s = LookaheadSettings(robust_weight=4.0, safe_robust_weight=0.05, risk_horizon_s=1800.0)
    assert robust_weight_for(p, closing, edges, 50_000.0, s) == 0.05
    assert robust_weight_for(p, -closing, edges, 50_000.0, s) == 4.0
    always = LookaheadSettings(robust_weight=4.0, risk_horizon_s=0.0)
    assert robust_weight_for(p, closing, edges, 50_000.0, always) == 4.0
    with pytest.raises(ParameterError, match="safe_robust_weight"):
        LookaheadSettings(safe_robust_weight=-1.0)


def test_network_runs_out_when_no_relay_position_will_connect_it() -> None:
    """Two trackers 100 km apart, R = 60 km multi-hop: a relay between them connects them while they are
    within 2 R = 120 km. Parting at 20 m/s they pass it after 1000 s; closing, never; already beyond it,
    there is no slack left to run out of (nothing connects them now)."""
    from companion.core.planner.margin import network_runs_out

    p = np.array([[0.0, 0.0], [100_000.0, 0.0]])
    parting = np.array([[-10.0, 0.0], [10.0, 0.0]])
    assert network_runs_out(p, parting, 60_000.0, "multi", 1800.0)
    assert not network_runs_out(p, parting, 60_000.0, "multi", 900.0)
    assert not network_runs_out(p, -parting, 60_000.0, "multi", 1800.0)
    assert not network_runs_out(p * 1.3, -parting, 60_000.0, "multi", 1800.0)  # 130 km: unconnectable now
    assert not network_runs_out(p, parting, 60_000.0, "multi", 0.0)
    assert not network_runs_out(p[:1], parting[:1], 60_000.0, "multi", 1800.0)  # one tracker: nothing to lose
    # single-hop: the star needs the SEC radius (50 km now, 60 km after 1000 s)
    assert network_runs_out(p, parting, 60_000.0, "single", 1800.0)
    assert not network_runs_out(p, parting, 60_000.0, "single", 900.0)


def test_endgame_drops_the_hedge_in_the_programme_and_keeps_it_in_the_tie_break() -> None:
    """Trackers whose weakest link is at risk get the robust weight; once the whole network is predicted
    to become unconnectable within ``risk_horizon_s`` the planner flags the end game and its programme
    uses the safe weight, while the tactical tie-break keeps the hedge (the same decision as without the
    end game when no value grid is in play; the safe weight there would steer elsewhere)."""
    from companion.core.planner.margin import tracker_mst_edges
    from companion.core.planner.strategic import robust_weight_for

    pos = [[0.0, 0.0], [40_000.0, 0.0], [20_000.0, 60_000.0]]
    vel = [[-12.0, 0.0], [12.0, 0.0], [0.0, 20.0]]
    s = LookaheadSettings(robust_weight=4.0, safe_robust_weight=0.05, risk_horizon_s=1800.0)
    p = np.array(pos)
    edges = tracker_mst_edges(p)
    assert robust_weight_for(p, np.array(vel), edges, 50_000.0, s) == 4.0
    relay = RelayState(0.0, 20_000.0, 0.0)  # beside A: the hedge and the margin steer apart here
    plans: dict[tuple[bool, float], list[list[float]]] = {}
    for endgame, robust in ((True, 4.0), (False, 4.0), (False, 0.05)):
        la = LookaheadSettings(robust_weight=robust, safe_robust_weight=0.05, endgame=endgame)
        planner = LookaheadPlanner(PlannerConfig(range_m=50_000.0, mode="multi", lookahead=la))
        planner.plan(view(pos, vel), relay)
        assert planner.endgame is endgame
        in_force = planner.strategic_settings
        assert robust_weight_for(p, np.array(vel), edges, 50_000.0, in_force) == (0.05 if endgame else robust)
        planner.grid, planner._job, planner.strategic_paused = None, None, True  # the tie-break alone
        plans[(endgame, robust)] = planner.plan(view(pos, vel), relay).positions_m.tolist()
    assert plans[(True, 4.0)] == plans[(False, 4.0)]
    assert plans[(False, 0.05)] != plans[(False, 4.0)]  # the hedge matters here: the check can fail
    assert LookaheadSettings().endgame is True  # the default (endgame=False above: the flag stays down)
    on = LookaheadSettings(endgame=True)
    still = LookaheadPlanner(PlannerConfig(range_m=50_000.0, mode="multi", lookahead=on))
    still.plan(view(pos, [[0.0, 0.0]] * 3), relay)
    assert still.endgame is False  # the same trackers holding still never run out


def _breaking_later() -> TrackerView:
    """A and B hold still 40 km apart; C leaves B east at 30 m/s from 5 km: the B-C link (R = 50 km) breaks
    after 1,500 s, past the 600 s window; the network then needs the relay east of x = 40 km."""
    return view([[0.0, 0.0], [40_000.0, 0.0], [45_000.0, 0.0]], [[0.0, 0.0], [0.0, 0.0], [30.0, 0.0]])


def test_far_programme_values_being_near_where_the_network_will_need_the_relay() -> None:
    """Both starts keep the network connected all window long; only the far programme tells that the one
    40 km west of A cannot reach the bridge B-C needs after the break (the relay flies 40 m/s, the bridge
    moves east at 30 m/s), while the one between B and C can."""
    gain = {}
    for far_s in (0.0, 1200.0):
        value = {}
        for x in (-40_000.0, 20_000.0):  # V_0 is known about the relay only: one solve per start
            grid = solve(_breaking_later(), np.array([x, 0.0]), 50_000.0, "multi", 40.0,
                         LookaheadSettings(far_s=far_s))
            value[x] = grid.lookup(0.0, np.array([x]), np.array([0.0]))[0]
            assert np.all(np.isfinite(grid.values))
            assert (grid.continuation[-1].max() > 0) == (far_s > 0)  # the far value enters at the last step
        gain[far_s] = value[20_000.0] - value[-40_000.0]
    assert gain[1200.0] > gain[0.0] + 0.5  # in coarse steps of connected time
    # multi-hop only (single-hop was not measured with it)
    single = far_value(_breaking_later(), np.zeros(2), 50_000.0, "single", 40.0, LookaheadSettings(), 600.0)
    assert single is None


def test_triage_counts_the_far_steps() -> None:
    relay = RelayState(20_000.0, 0.0, 0.0)
    near = LookaheadPlanner(PlannerConfig(range_m=50_000.0, mode="multi",
                                          lookahead=LookaheadSettings(far_s=0.0)))
    far = LookaheadPlanner(PlannerConfig(range_m=50_000.0, mode="multi"))  # far_s 1,200 s by default
    assert near.triage(_breaking_later(), relay) == "comfortable"
    assert far.triage(_breaking_later(), relay) == "far"  # the window is, the far steps are not


def test_the_end_game_waits_while_the_window_is_comfortable() -> None:
    """C leaves B at 60 m/s: no relay position connects the network after ~1,600 s (the end game), yet a relay
    between A and B is comfortable for the whole window; there the programme runs for the far steps with the
    hedge kept, while a relay at the edge of A's reach (not comfortable) gets the end game's safe weight."""
    v = view([[0.0, 0.0], [40_000.0, 0.0], [45_000.0, 0.0]], [[0.0, 0.0], [0.0, 0.0], [60.0, 0.0]])
    settings = LookaheadSettings()
    for x, window, weight in ((20_000.0, "far", settings.robust_weight),
                              (-48_000.0, "solve", settings.safe_robust_weight)):
        planner = LookaheadPlanner(PlannerConfig(range_m=50_000.0, mode="multi", lookahead=settings))
        planner.plan(v, RelayState(x, 0.0, 0.0))
        assert planner.endgame and planner.window == window
        assert planner.strategic_settings.robust_weight == weight


def test_a_staged_computation_runs_the_stages_it_is_given() -> None:
    def job() -> Generator[None, None, str]:
        for _ in range(3):
            yield
        return "done"

    j = job()
    assert run_stages(j, 2) is None  # two of its three stages
    assert run_stages(j, 1) is None  # the third; it has not returned yet
    assert run_stages(j, 5) == ("done",)  # returns within the budget, which is not spent
    assert run_stages(job(), -1) == ("done",) == (run_to_end(job()),)  # negative: all of them
    assert run_stages(job(), 0) is None


def test_the_uncertainty_grows_with_the_lead_for_numbers_and_arrays() -> None:
    s = LookaheadSettings(margin0_m=300.0, margin_rate_mps=5.0)
    assert s.uncertainty_m(0.0) == 300.0 and s.uncertainty_m(60.0) == 600.0
    assert np.array_equal(s.uncertainty_m(np.array([0.0, 60.0])), np.array([300.0, 600.0]))
