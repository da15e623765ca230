"""Per-tracker Kalman filters and the estimator bank."""

from __future__ import annotations

import math

import numpy as np
import pytest
from filterpy.common import Q_continuous_white_noise, Q_discrete_white_noise
from numpy.typing import NDArray

from companion.core.estimator import (
    EstimatorConfig,
    TrackerFilter,
    process_noise,
    transition,
)
from companion.core.estimator_bank import EstimatorBank
from companion.core.scenario import chapter5_scenario, measurement_rng, scenario_measurements
from companion.errors import ParameterError
from companion.profiles import Estimator

FloatArray = NDArray[np.float64]


def state(f: TrackerFilter) -> tuple[FloatArray, FloatArray, float, int]:
    return f.x, f.P, f.t_s, f.pending


def assert_same_state(a: tuple[FloatArray, FloatArray, float, int], b: TrackerFilter) -> None:
    np.testing.assert_array_equal(a[0], b.x)
    np.testing.assert_array_equal(a[1], b.P)
    assert a[2] == b.t_s


# --- process noise -------------------------------------------------------------------------------------


@pytest.mark.parametrize("dt", [0.2, 2.0, 30.0])
def test_process_noise_forms_match_filterpy(dt: float) -> None:
    var = 2.25
    dwna = Q_discrete_white_noise(dim=2, dt=dt, var=var, block_size=2, order_by_dim=False)
    cwna = Q_continuous_white_noise(dim=2, dt=dt, spectral_density=var, block_size=2, order_by_dim=False)
    np.testing.assert_allclose(process_noise(dt, var, "dwna"), dwna, rtol=1e-12)
    np.testing.assert_allclose(process_noise(dt, var, "cwna"), cwna, rtol=1e-12)
    # and they are the G G^T form / its integral, with the cross terms the thesis's (4.15) drops
    assert process_noise(dt, var, "dwna")[0, 2] == pytest.approx(var * dt**3 / 2)


def test_cwna_is_additive_over_split_intervals_and_dwna_is_not() -> None:
    a, b, var = 0.7, 1.9, 1.0
    for model, additive in (("cwna", True), ("dwna", False)):
        split = transition(b) @ process_noise(a, var, model) @ transition(b).T + process_noise(b, var, model)
        assert np.allclose(split, process_noise(a + b, var, model)) is additive


# --- accuracy ------------------------------------------------------------------------------------------


def run_filter(cfg: EstimatorConfig, seed: int, run: int, duration_s: float, jitter: bool = False
               ) -> tuple[float, float, float]:
    """Position RMSE, velocity RMSE of the posterior and raw GPS RMSE (horizontal, over trackers)."""
    tr = chapter5_scenario(seed, duration_s=duration_s, step_s=0.5 if jitter else 2.0)
    rng = measurement_rng(seed, run)
    m = scenario_measurements(tr, rng)
    keep = np.arange(tr.n_samples)
    if jitter:  # irregular arrivals: keep a random ~1/4 of a 0.5 s grid (gaps of 0.5 s to several s)
        keep = np.flatnonzero(rng.random(tr.n_samples) < 0.25)
        keep[0] = 0
    e_pos, e_vel, e_raw = [], [], []
    for i in range(tr.n):
        f = TrackerFilter.from_measurement(cfg, float(tr.t_s[0]), m.pos_m[i, 0], m.vel_mps[i, 0])
        for k in keep[1:]:
            assert f.update(float(tr.t_s[k]), m.pos_m[i, k], m.vel_mps[i, k]).accepted
            if tr.t_s[k] > 300.0:  # past the initial transient
                e_pos.append(f.x[:2] - tr.pos_m[i, k])
                e_vel.append(f.x[2:] - tr.vel_mps[i, k])
                e_raw.append(m.pos_m[i, k] - tr.pos_m[i, k])

    def rms(e: list[FloatArray]) -> float:
        return float(np.sqrt(np.mean(np.sum(np.square(e), axis=1))))

    return rms(e_pos), rms(e_vel), rms(e_raw)


@pytest.mark.parametrize("cfg", [EstimatorConfig(), EstimatorConfig(noise_scale=10.0, process_noise="dwna")],
                         ids=["default", "thesis"])
def test_rmse_well_below_raw_gps_over_several_seeds(cfg: EstimatorConfig) -> None:
    pos, vel, raw = np.array([run_filter(cfg, seed, run=seed, duration_s=3000.0) for seed in (0, 4, 9)]).T
    assert np.all(raw > 4.0) and np.all(raw < 4.5)  # 3 m per axis -> 4.24 m horizontal
    assert np.all(pos < 0.6 * raw)  # the filter roughly halves the GPS error
    assert np.all(vel < 0.9 * 0.3 * math.sqrt(2))  # and beats the raw 0.42 m/s velocity error


def test_irregular_arrivals_are_as_accurate_as_a_regular_grid() -> None:
    cfg = EstimatorConfig()
    regular = np.array([run_filter(cfg, s, 0, 2000.0) for s in (1, 2)])
    irregular = np.array([run_filter(cfg, s, 0, 2000.0, jitter=True) for s in (1, 2)])
    assert np.all(irregular[:, 0] < 0.6 * irregular[:, 2])
    np.testing.assert_allclose(irregular[:, 0], regular[:, 0], rtol=0.25)


def test_exact_on_a_constant_velocity_track_for_any_spacing() -> None:
    rng = np.random.default_rng(1)
    times = np.cumsum(rng.uniform(0.01, 20.0, 200))
    v = np.array([21.0, -13.0])
    f = TrackerFilter.from_measurement(EstimatorConfig(), 0.0, [5.0, 6.0], v)
    for t in times:
        assert f.update(float(t), [5.0 + v[0] * t, 6.0 + v[1] * t], v).accepted
    np.testing.assert_allclose(f.x, [5.0 + v[0] * times[-1], 6.0 + v[1] * times[-1], *v], atol=1e-6)


def test_time_shift_invariance() -> None:
    tr = chapter5_scenario(3, duration_s=600.0)
    m = scenario_measurements(tr, measurement_rng(3, 0))
    a = TrackerFilter.from_measurement(EstimatorConfig(), 0.0, m.pos_m[0, 0], m.vel_mps[0, 0])
    b = TrackerFilter.from_measurement(EstimatorConfig(), 5000.0, m.pos_m[0, 0], m.vel_mps[0, 0])
    for k in range(1, tr.n_samples):
        a.update(float(tr.t_s[k]), m.pos_m[0, k], m.vel_mps[0, k])
        b.update(5000.0 + float(tr.t_s[k]), m.pos_m[0, k], m.vel_mps[0, k])
    np.testing.assert_allclose(a.x, b.x, rtol=1e-9)
    np.testing.assert_allclose(a.P, b.P, rtol=1e-6)


def test_update_uses_the_prior_predict_state_returns() -> None:
    cfg = EstimatorConfig()
    f = TrackerFilter.from_measurement(cfg, 0.0, [0.0, 0.0], [30.0, 0.0])
    f.update(1.3, [40.0, 1.0], [30.5, 0.2])
    x_pr, p_pr = f.predict_state(4.1)
    z = np.array([123.0, 2.0, 29.0, 0.4])
    gain = p_pr @ np.linalg.inv(p_pr + cfg.R)
    res = f.update(4.1, z[:2], z[2:])
    assert res.accepted and res.reason == "accepted"
    np.testing.assert_allclose(f.x, x_pr + gain @ (z - x_pr), rtol=1e-10)
    np.testing.assert_allclose(f.P, (np.eye(4) - gain) @ p_pr, rtol=1e-8, atol=1e-10)
    innov = z - x_pr
    assert res.mahalanobis_sq == pytest.approx(innov @ np.linalg.solve(p_pr + cfg.R, innov))


# --- prediction ----------------------------------------------------------------------------------------


def test_predictions_do_not_mutate_and_agree() -> None:
    f = TrackerFilter.from_measurement(EstimatorConfig(), 10.0, [100.0, -50.0], [25.0, 5.0])
    f.update(12.0, [150.5, -40.2], [25.1, 4.9])
    before = state(f)
    times = np.array([5.0, 12.0, 13.0, 40.0, 600.0])
    xs, ps = f.predict_states(times)
    for k, t in enumerate(times):
        x, p = f.predict_state(float(t))
        np.testing.assert_allclose(xs[k], x)
        np.testing.assert_allclose(ps[k], p)
    np.testing.assert_allclose(f.predict_positions(times), xs[:, :2])
    x12, p12 = f.predict_state(12.0)
    np.testing.assert_array_equal(x12, f.x)
    np.testing.assert_allclose(p12, f.P)
    assert np.all(np.diff(ps[2:, 0, 0]) > 0)  # uncertainty grows with the horizon
    x12[0] = 1e9  # returned arrays are not views of the filter
    assert_same_state(before, f)


# --- rejection -----------------------------------------------------------------------------------------


@pytest.fixture
def warm() -> TrackerFilter:
    f = TrackerFilter.from_measurement(EstimatorConfig(), 0.0, [0.0, 0.0], [30.0, 0.0])
    for k in range(1, 20):
        f.update(2.0 * k, [60.0 * k, 0.0], [30.0, 0.0])
    return f


@pytest.mark.parametrize(
    ("t", "pos", "vel", "reason"),
    [
        (40.0, [float("nan"), 0.0], [30.0, 0.0], "nonfinite"),
        (40.0, [1200.0, 0.0], [30.0, float("inf")], "nonfinite"),
        (float("nan"), [1200.0, 0.0], [30.0, 0.0], "nonfinite"),
        (37.0, [1110.0, 0.0], [30.0, 0.0], "old"),
        (38.0, [1140.0, 0.0], [30.0, 0.0], "old"),  # same time as the last accepted
        (40.0, [1200.0, 400.0], [30.0, 0.0], "gate"),  # 400 m off
        (40.0, [1200.0, 0.0], [30.0, 25.0], "gate"),  # 25 m/s off
    ],
)
def test_bad_measurements_leave_the_state_alone(
    warm: TrackerFilter, t: float, pos: list[float], vel: list[float], reason: str
) -> None:
    before = state(warm)
    res = warm.update(t, pos, vel)
    assert not res.accepted and res.reason == reason
    assert_same_state(before, warm)
    ok = warm.update(40.0, [1200.0, 0.0], [30.0, 0.0])
    assert ok.accepted and warm.pending == 0
    np.testing.assert_allclose(warm.x, [1200.0, 0.0, 30.0, 0.0], atol=1e-6)


def test_a_real_jump_reinitialises_after_consistent_rejections(warm: TrackerFilter) -> None:
    # the vehicle's position source jumps 5 km north and then keeps flying consistently
    reasons = [warm.update(2.0 * k, [60.0 * k, 5000.0], [30.0, 0.0]).reason for k in range(20, 28)]
    assert warm.config.reinit_after == 5
    assert reasons[:5] == ["gate"] * 4 + ["reinitialised"]
    assert reasons[5:] == ["accepted"] * 3
    assert warm.reinit_count == 1
    np.testing.assert_allclose(warm.x, [60.0 * 27, 5000.0, 30.0, 0.0], atol=1e-6)


def test_reinit_after_is_configurable() -> None:
    f = TrackerFilter.from_measurement(EstimatorConfig(reinit_after=1), 0.0, [0.0, 0.0], [30.0, 0.0])
    f.update(2.0, [60.0, 0.0], [30.0, 0.0])
    assert f.update(4.0, [120.0, 9000.0], [30.0, 0.0]).reason == "reinitialised"


def test_scattered_outliers_never_reinitialise(warm: TrackerFilter) -> None:
    rng = np.random.default_rng(0)
    t = 38.0
    for _ in range(10):  # 20 s of coasting: 800 m is still > 5 sigma of the prediction
        t += 2.0
        ang = rng.uniform(0, 2 * math.pi)
        bad = [30.0 * t + 800.0 * math.cos(ang), 800.0 * math.sin(ang)]
        assert warm.update(t, bad, [30.0, 0.0]).reason == "gate"
    assert warm.reinit_count == 0
    t += 2.0
    # the estimate coasted on the last good state and a good measurement is still accepted
    assert warm.update(t, [30.0 * t, 0.0], [30.0, 0.0]).reason == "accepted"
    np.testing.assert_allclose(warm.x[:2], [30.0 * t, 0.0], atol=1.0)


def test_an_isolated_outlier_clears_the_chain(warm: TrackerFilter) -> None:
    assert warm.update(40.0, [1200.0, 3000.0], [30.0, 0.0]).reason == "gate"
    assert warm.pending == 1
    assert warm.update(42.0, [1260.0, 0.0], [30.0, 0.0]).reason == "accepted"
    assert warm.pending == 0
    for k in range(22, 26):  # four consistent rejections: one short of re-initialising
        assert warm.update(2.0 * k, [60.0 * k, 3000.0], [30.0, 0.0]).reason == "gate"
    assert warm.pending == 4 and warm.reinit_count == 0


# --- bank ----------------------------------------------------------------------------------------------


def test_bank_decimates_counts_and_predicts() -> None:
    bank = EstimatorBank(EstimatorConfig(), update_period_s=30.0)
    accepted = {1: [], "b": []}  # type: dict[object, list[float]]
    for k in range(0, 121):
        t = 0.1 + 2.0 * k * 0.25  # 0.5 s steps with float rounding, 60 s in all
        for vid, y in ((1, 0.0), ("b", 1000.0)):
            res = bank.update(vid, t, [30.0 * t, y], [30.0, 0.0])
            if res.accepted:
                accepted[vid].append(t)
    assert accepted[1] == pytest.approx([0.1, 30.1, 60.1]) and accepted["b"] == accepted[1]
    assert bank.ids == (1, "b") and len(bank) == 2 and "b" in bank
    assert bank.counts["initialised"] == 2 and bank.counts["accepted"] == 4
    assert bank.counts["decimated"] == 2 * 121 - 6
    assert bank.counts_for(1) == {"initialised": 1, "accepted": 2, "decimated": 118}
    assert bank.last_update_s("b") == pytest.approx(60.1) and bank.last_update_s(7) is None
    assert bank.update(1, 59.0, [0.0, 0.0], [0.0, 0.0]).reason == "old"
    assert bank.update(1, 61.0, [float("nan"), 0.0], [0.0, 0.0]).reason == "nonfinite"
    pred = bank.predict_all(70.1)
    assert pred.ids == (1, "b") and pred.pos_m.shape == (2, 2) and pred.cov.shape == (2, 4, 4)
    np.testing.assert_allclose(pred.pos_m, [[30.0 * 70.1, 0.0], [30.0 * 70.1, 1000.0]], atol=1e-6)
    np.testing.assert_allclose(pred.vel_mps, [[30.0, 0.0]] * 2, atol=1e-9)
    np.testing.assert_allclose(pred.last_update_s, [60.1, 60.1])
    assert bank.predict_all(70.1, ids=["b"]).ids == ("b",)
    assert bank.stale_ids(70.0, stale_after_s=5.0) == (1, "b")
    assert bank.stale_ids(62.0, stale_after_s=5.0) == ()
    bank.reset(1)
    assert 1 not in bank and bank.update(1, 80.0, [5.0, 5.0], [1.0, 1.0]).reason == "initialised"
    with pytest.raises(ParameterError, match="vehicle"):
        bank.filter("nobody")


def test_bank_decimates_on_the_vehicles_own_clock_when_given() -> None:
    """The same messages keep the same measurements however their service times jitter: a 30.0 s gap on
    the vehicle's clock is kept even when the service times say 29.999 s (a mapping a millisecond off),
    and a 29.8 s one is decimated even when they say 30.001 s; without the vehicle's clock, and when it went
    back, service time decides."""
    on_clock, on_service = EstimatorBank(update_period_s=30.0), EstimatorBank(update_period_s=30.0)
    rows = [(0.0, 100.0), (29.999, 130.0), (60.001, 159.8), (60.2, 160.0)]  # (service s, vehicle clock s)
    kept = [on_clock.update(1, t, [30.0 * t, 0.0], [30.0, 0.0], clock).reason for t, clock in rows]
    assert kept == ["initialised", "accepted", "decimated", "accepted"]
    assert [on_service.update(1, t, [30.0 * t, 0.0], [30.0, 0.0]).reason for t, _ in rows] == [
        "initialised", "decimated", "accepted", "decimated"]  # fmt: skip
    back = EstimatorBank(update_period_s=30.0)
    back.update(1, 0.0, [0.0, 0.0], [30.0, 0.0], 500.0)
    assert back.update(1, 31.0, [930.0, 0.0], [30.0, 0.0], 2.0).reason == "accepted"  # clock went back


def test_bank_every_message_and_a_nan_first_message() -> None:
    bank = EstimatorBank()
    assert bank.update(3, 0.0, [float("nan"), 0.0], [0.0, 0.0]).reason == "nonfinite"
    assert 3 not in bank
    assert bank.update(3, 0.0, [0.0, 0.0], [30.0, 0.0]).reason == "initialised"
    assert all(bank.update(3, 0.2 * k, [6.0 * k, 0.0], [30.0, 0.0]).accepted for k in range(1, 50))


def test_adopt_an_explicit_initial_state() -> None:
    cfg = EstimatorConfig()
    bank = EstimatorBank(cfg, update_period_s=30.0)
    bank.adopt("t1", TrackerFilter.from_state(cfg, 0.0, [0.0, 0.0, 17.7, 17.7]))
    assert bank.update("t1", 2.0, [35.0, 35.0], [17.7, 17.7]).reason == "decimated"
    assert bank.update("t1", 30.0, [531.0, 531.0], [17.7, 17.7]).reason == "accepted"
    np.testing.assert_allclose(bank.filter("t1").P[0, 0] < cfg.P0[0, 0] + 1e4, True)


def test_config_validation_and_profile() -> None:
    for name, bad in (("noise_scale", 0.0), ("sigma_gps_m", float("nan")), ("gate_sigma", -1.0)):
        with pytest.raises(ParameterError, match=name):
            EstimatorConfig(**{name: bad})  # type: ignore[arg-type]
    with pytest.raises(ParameterError, match="process_noise"):
        EstimatorConfig(process_noise="bogus")  # type: ignore[arg-type]
    with pytest.raises(ParameterError, match="reinit_after"):
        EstimatorConfig(reinit_after=0)
    with pytest.raises(ParameterError, match="update_period_s"):
        EstimatorBank(update_period_s=-1.0)
    from companion.settings import estimator_config

    cfg = estimator_config(Estimator(noise_scale=7.0, process_noise="dwna"))
    assert cfg.noise_scale == 7.0 and cfg.process_noise == "dwna"
    assert estimator_config(Estimator()) == EstimatorConfig()
    np.testing.assert_allclose(np.diag(cfg.R), [441.0, 441.0, 4.41, 4.41])
    np.testing.assert_allclose(np.diag(cfg.P0), [16.0, 16.0, 1.6, 1.6])
