"""RelayEngine: decimation, prediction, timing, plans, and building from a profile."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.core.engine import EngineConfig, RelayEngine, RelayPlan
from companion.core.kinematics import unicycle_step
from companion.core.planner import Mode, PlannerConfig, RelayState
from companion.errors import ParameterError


def engine(algorithm: str = "single_hop", period: float = 30.0, mode: Mode = "single",
           f: int = 4) -> RelayEngine:
    cfg = EngineConfig(planner=PlannerConfig(range_m=50_000.0, mode=mode, horizon_steps=f),
                       algorithm=algorithm, update_period_s=period)
    return RelayEngine(cfg)


def feed(e: RelayEngine, t_end: float, step: float = 2.0) -> list[bool]:
    accepted = []
    for k in range(int(t_end / step) + 1):
        t = k * step
        a = e.observe("a", t, (30.0 * t, 0.0), (30.0, 0.0)).accepted
        e.observe("b", t, (0.0, 1000.0 + 25.0 * t), (0.0, 25.0))
        accepted.append(a)
    return accepted


def test_decimation_refreshes_every_update_period() -> None:
    e = engine(period=30.0)
    accepted = feed(e, 120.0)
    times = [2.0 * k for k, a in enumerate(accepted) if a]
    assert times == [0.0, 30.0, 60.0, 90.0, 120.0]
    assert e.bank.counts["decimated"] == 2 * (61 - 5)
    assert e.version == 2 * 5  # two trackers, five accepted measurements each


def test_no_decimation_with_period_zero() -> None:
    e = engine(period=0.0)
    assert all(feed(e, 20.0))


def test_view_extrapolates_the_kalman_mean_exactly() -> None:
    e = engine()
    feed(e, 60.0)
    for t in (61.0, 75.5, 89.0):
        v = e.view(t)
        pred = e.bank.predict_all(t)
        np.testing.assert_allclose(v.pos_m, pred.pos_m, rtol=0, atol=1e-6)
        np.testing.assert_allclose(v.vel_mps, pred.vel_mps, rtol=0, atol=1e-9)
        assert v.ids == ("a", "b")
        # r = k |v| while fresh (k = 30 s)
        np.testing.assert_allclose(v.radius_m, 30.0 * np.hypot(*pred.vel_mps.T))


def test_a_peek_does_not_choose_the_planners_view() -> None:
    """Only a planner's view fixes the prediction later views are moved on from (the anchor's time): the
    status, a page or the recorder looking at some wall-timed moment (``peek``) keep nothing, so the
    planner's view of an update is the same whenever they looked - live, or in a tlog replay."""
    e = engine()
    feed(e, 60.0)
    e.view(60.3, peek=True)
    assert e._anchor is None  # the cache is what this pins
    planned = e.view(61.0)
    assert e._anchor is not None and e._anchor.t_s == 61.0
    e.view(62.5, peek=True)  # a peek after a plan moves on from the plan's anchor, and keeps it
    assert e._anchor.t_s == 61.0 and np.array_equal(e.view(61.0).pos_m, planned.pos_m)
    np.testing.assert_allclose(e.view(70.0, peek=True).pos_m, e.bank.predict_all(70.0).pos_m, atol=1e-6)


def test_uncertainty_grows_once_estimates_are_stale() -> None:
    e = engine()
    feed(e, 30.0)
    fresh = e.view(40.0).radius_m
    stale = e.view(30.0 + 30.0 + 2.0 + 10.0).radius_m  # 10 s beyond period + step
    speed = np.hypot(*e.view(40.0).vel_mps.T)
    np.testing.assert_allclose(stale - fresh, 10.0 * speed, rtol=1e-9)


def test_plan_returns_first_control_horizon_and_latency() -> None:
    e = engine(f=4)
    feed(e, 30.0)
    relay = RelayState(1000.0, 2000.0, 0.5, 30.0)
    assert e.plan_due(30.0)
    plan = e.plan(30.0, relay)
    assert isinstance(plan, RelayPlan)
    assert plan.positions_m.shape == (4, 2)
    np.testing.assert_allclose(plan.times_s, [32.0, 34.0, 36.0, 38.0])
    x, y, yaw = unicycle_step(relay.x_m, relay.y_m, relay.yaw_rad, plan.speed_mps, plan.yaw_change_rad, 2.0)
    np.testing.assert_allclose(plan.target_m, [float(x), float(y)], atol=1e-9)
    assert plan.yaw_rad == pytest.approx(math.remainder(float(yaw), 2 * math.pi))
    nxt = plan.apply(relay, 2.0)
    assert (nxt.x_m, nxt.y_m) == pytest.approx((float(x), float(y)))
    assert 0.0 <= plan.probability <= 1.0 and plan.probability == 1.0  # 2 km from a, 1 km from b
    assert plan.latency_s > 0.0
    assert not e.plan_due(31.0) and e.plan_due(32.0)
    assert plan.tracker_ids == ("a", "b")


def test_engine_with_no_tracker_loiters() -> None:
    e = engine()
    plan = e.plan(0.0, RelayState(0.0, 0.0, 0.0))
    assert plan.probability == 0.0 and plan.tracker_ids == ()


def test_bad_measurements_do_not_reach_the_planner() -> None:
    e = engine(period=0.0)
    feed(e, 10.0)
    before = e.version
    assert not e.observe("a", 12.0, (math.nan, 0.0), (30.0, 0.0)).accepted
    assert not e.observe("a", 5.0, (0.0, 0.0), (30.0, 0.0)).accepted  # old
    assert e.version == before
    assert np.all(np.isfinite(e.view(12.0).pos_m))


def test_config_errors_name_the_parameter() -> None:
    with pytest.raises(ParameterError, match="update_period_s"):
        EngineConfig(planner=PlannerConfig(range_m=1.0), update_period_s=-1.0)
    with pytest.raises(ParameterError, match="range_km"):
        PlannerConfig(range_m=-5.0)
    with pytest.raises(ParameterError, match="algorithm"):
        RelayEngine(EngineConfig(planner=PlannerConfig(range_m=1.0), algorithm="teleport"))


def test_from_profile() -> None:
    from companion.profiles import parse_profile

    prof = parse_profile({
        "name": "t", "origin": {"lat_deg": 45.0, "lon_deg": 7.0},
        "radio": {"range_km": 80.0, "mode": "single"},
        "planner": {"algorithm": "hybrid", "horizon_steps": 3, "speeds_mps": [25.0, 35.0]},
        "vehicles": [{"sysid": 1, "role": "relay"}],
    })
    from companion.settings import engine_config

    cfg = engine_config(prof)
    assert cfg.planner.range_m == 80_000.0 and cfg.planner.mode == "single"
    assert cfg.algorithm == "hybrid" and cfg.planner.horizon_steps == 3
    assert cfg.planner.control_set.speeds_mps == (25.0, 35.0)
    assert cfg.update_period_s == prof.estimator.update_period_s
    assert RelayEngine(cfg).planner.name == "hybrid"
