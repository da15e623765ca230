"""Chapter 5 scenario generator: thesis set-up, determinism, kinematic limits and dispersal magnitudes."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from numpy.typing import NDArray

from companion.core.scenario import (
    Chapter5Config,
    chapter5_samples,
    chapter5_scenario,
    measurement_rng,
    scenario_measurements,
)
from companion.core.tracks import Tracks
from companion.errors import ParameterError

RANGES_KM = (50, 100, 150, 200)


def sec_radius(pos: NDArray[np.float64]) -> NDArray[np.float64]:
    """Exact smallest-enclosing-circle radius (T,) of N points (N, T, 2), by brute force.

    The smallest enclosing circle is the smallest circle through 2 points (as a diameter) or 3 points
    (circumcircle) that contains all points; try every pair and triple, vectorised over time.
    """
    n, t = pos.shape[0], pos.shape[1]
    best = np.full(t, np.inf)
    tol = 1e-7

    def consider(centre: NDArray[np.float64], radius: NDArray[np.float64]) -> None:
        dist = np.linalg.norm(pos - centre[None], axis=-1)
        ok = np.all(dist <= radius[None] * (1 + tol) + tol, axis=0)
        np.minimum(best, np.where(ok, radius, np.inf), out=best)

    for i, j in itertools.combinations(range(n), 2):
        c = 0.5 * (pos[i] + pos[j])
        consider(c, 0.5 * np.linalg.norm(pos[i] - pos[j], axis=-1))
    for i, j, k in itertools.combinations(range(n), 3):
        a, b, c = pos[i], pos[j], pos[k]
        ax, ay, bx, by, cx, cy = a[:, 0], a[:, 1], b[:, 0], b[:, 1], c[:, 0], c[:, 1]
        d = 2 * (ax * (by - cy) + bx * (cy - ay) + cx * (ay - by))
        safe = np.where(np.abs(d) < 1e-12, np.nan, d)
        a2, b2, c2 = (a**2).sum(-1), (b**2).sum(-1), (c**2).sum(-1)
        ux = (a2 * (b[:, 1] - c[:, 1]) + b2 * (c[:, 1] - a[:, 1]) + c2 * (a[:, 1] - b[:, 1])) / safe
        uy = (a2 * (c[:, 0] - b[:, 0]) + b2 * (a[:, 0] - c[:, 0]) + c2 * (b[:, 0] - a[:, 0])) / safe
        centre = np.stack([ux, uy], axis=-1)
        r = np.linalg.norm(a - centre, axis=-1)
        consider(np.nan_to_num(centre), np.where(np.isnan(r), np.inf, r))
    return best


def ideal_minutes(tracks: Tracks) -> list[float]:
    """Minutes during which some relay point is within R of every tracker, for each range."""
    r = sec_radius(tracks.pos_m)
    return [float(np.sum(r <= km * 1e3)) * tracks.step_s / 60.0 for km in RANGES_KM]


def test_sec_helper_on_known_cases() -> None:
    # equilateral triangle of side s: circumradius s / sqrt(3); obtuse: half the longest side
    s = 1000.0
    tri = np.array([[[0.0, 0.0]], [[s, 0.0]], [[s / 2, s * math.sqrt(3) / 2]]])
    assert sec_radius(tri)[0] == pytest.approx(s / math.sqrt(3))
    obtuse = np.array([[[0.0, 0.0]], [[10.0, 0.0]], [[5.0, 1.0]]])
    assert sec_radius(obtuse)[0] == pytest.approx(5.0)
    four = np.array([[[0.0, 0.0]], [[4.0, 0.0]], [[0.0, 4.0]], [[1.0, 1.0]]])
    assert sec_radius(four)[0] == pytest.approx(math.sqrt(8))


def test_thesis_initial_conditions_and_grid() -> None:
    tr = chapter5_scenario(0)
    assert tr.names == ("tracker1", "tracker2", "tracker3")
    assert tr.n_samples == 5131 and tr.step_s == 2.0 and tr.duration_s == 10260.0
    np.testing.assert_allclose(tr.pos_m[:, 0], [[0, 0], [500, 500], [1000, 0]])
    c = math.cos(math.pi / 4)
    want = np.array([[25 * c, 25 * c], [30.0, 0.0], [0.0, -35.0]])
    np.testing.assert_allclose(tr.vel_mps[:, 0], want, atol=1e-12)


def test_deterministic_for_a_seed_and_seeds_differ() -> None:
    a, b = chapter5_scenario(7), chapter5_scenario(7)
    np.testing.assert_array_equal(a.pos_m, b.pos_m)
    np.testing.assert_array_equal(a.vel_mps, b.vel_mps)
    c = chapter5_scenario(8)
    assert np.max(np.abs(a.pos_m[:, -1] - c.pos_m[:, -1])) > 1000.0


def test_seed_mapping_is_pinned() -> None:
    """The seed -> scenario mapping is part of the product (scenario numbers in reports); pin it."""
    tr = chapter5_scenario(0)
    np.testing.assert_allclose(
        tr.pos_m[:, 2000],
        [[87292.634566, 20472.073789], [94210.264074, -57517.151216], [-14597.8192, -111293.873401]],
        atol=1e-3,
    )
    np.testing.assert_allclose(
        tr.pos_m[:, 5130],
        [[157468.05979, -123841.114479], [11168.537638, -82608.311311], [-102386.799127, -257633.868797]],
        atol=1e-3,
    )


def test_shorter_duration_is_a_prefix() -> None:
    long, short = chapter5_scenario(5), chapter5_scenario(5, duration_s=3000.0)
    assert short.n_samples == 1501
    np.testing.assert_array_equal(long.pos_m[:, :1501], short.pos_m)


@pytest.mark.parametrize("seed", [0, 13, 41])
def test_speed_and_turn_limits(seed: int) -> None:
    cfg = Chapter5Config()
    tr = chapter5_scenario(seed, config=cfg)
    speed = np.linalg.norm(tr.vel_mps, axis=-1)
    assert speed.min() >= 25.0 - 1e-9 and speed.max() <= 35.0 + 1e-9
    # most of the time the speed sits on one of the set's values (changes take <= 20 s at 0.5 m/s^2)
    on_set = np.min(np.abs(speed[..., None] - np.array(cfg.speeds_mps)), axis=-1) < 1e-6
    assert on_set.mean() > 0.9
    yaw = np.unwrap(np.arctan2(tr.vel_mps[..., 1], tr.vel_mps[..., 0]), axis=1)
    rate = np.abs(np.diff(yaw, axis=1)) / tr.step_s
    assert rate.max() <= cfg.turn_rate_rps * (1 + 1e-9)
    # legs of 240-360 s: over 171 min each tracker turns on ~34 legs, never more than 40 deg per leg
    turning = rate > 1e-9
    starts = np.sum(turning[:, 1:] & ~turning[:, :-1], axis=1) + turning[:, 0]
    assert np.all(starts <= 10260 / 240 + 1) and np.all(starts >= 10)
    total_turn = np.abs(np.diff(yaw, axis=1))
    # a 40 deg change at 3 deg/s takes 13.3 s: no window of 30 s turns more than 40 deg + one step
    window = np.lib.stride_tricks.sliding_window_view(total_turn, 15, axis=1).sum(-1)
    assert window.max() <= cfg.max_turn_rad + cfg.turn_rate_rps * tr.step_s + 1e-9


def _magnitudes(seeds: range) -> NDArray[np.float64]:
    return np.array([ideal_minutes(chapter5_scenario(s)) for s in seeds])


def check_thesis_magnitudes(m: NDArray[np.float64]) -> None:
    """Broad bounds around the thesis's Table 5.1 ideal means (~32 / 76 / 117 / 161 min)."""
    mean, median = m.mean(axis=0), np.median(m, axis=0)
    assert 25.0 <= median[0] <= 40.0 and 25.0 <= mean[0] <= 45.0  # "roughly half an hour" at 50 km
    assert 60.0 <= mean[1] <= 100.0
    assert 100.0 <= mean[2] <= 145.0
    assert 140.0 <= mean[3] <= 171.0  # "most of the 171 minutes" at 200 km
    assert np.all(np.diff(m, axis=1) >= 0)  # more range never less time
    # variety across seeds, like Table 5.1: spread at every range, not every seed saturated at 200 km
    assert m[:, 1].std() > 10.0 and m[:, 2].std() > 10.0
    assert 0.1 <= np.mean(m[:, 3] >= 170.9) <= 0.9
    assert m[:, 0].min() < 35.0 and m[:, 3].min() < 160.0


def test_magnitudes_over_the_tuning_seeds() -> None:
    check_thesis_magnitudes(_magnitudes(range(20)))


def test_magnitudes_hold_on_fresh_seeds() -> None:
    """Not tuned to seeds 0-19: seeds 20-59 give similar statistics."""
    check_thesis_magnitudes(_magnitudes(range(20, 60)))


def test_measurements_noise_and_truth_untouched() -> None:
    tr = chapter5_scenario(2, duration_s=2000.0)
    before = tr.pos_m.copy()
    m = scenario_measurements(tr, measurement_rng(2, 0), gps_sigma_m=3.0, vel_sigma_mps=0.3)
    assert m.pos_m.shape == tr.pos_m.shape and m.vel_mps.shape == tr.vel_mps.shape
    np.testing.assert_array_equal(tr.pos_m, before)
    dp, dv = m.pos_m - tr.pos_m, m.vel_mps - tr.vel_mps
    assert abs(dp.std() - 3.0) < 0.1 and abs(dv.std() - 0.3) < 0.01 and abs(dp.mean()) < 0.1
    again = scenario_measurements(tr, measurement_rng(2, 0))
    np.testing.assert_array_equal(again.pos_m, m.pos_m)
    other = scenario_measurements(tr, measurement_rng(2, 1))
    assert not np.array_equal(other.pos_m, m.pos_m)


def test_a_shortened_run_sees_the_noise_of_its_full_run() -> None:
    full_tr = chapter5_scenario(3, duration_s=1000.0)
    short_tr = chapter5_scenario(3, duration_s=300.0)
    n_full = chapter5_samples(1000.0)
    assert n_full == full_tr.n_samples == 501 and chapter5_samples() == 5131
    full = scenario_measurements(full_tr, measurement_rng(3, 0))
    short = scenario_measurements(short_tr, measurement_rng(3, 0), draw_samples=n_full)
    t = short_tr.n_samples
    np.testing.assert_array_equal(short.pos_m, full.pos_m[:, :t])
    np.testing.assert_array_equal(short.vel_mps, full.vel_mps[:, :t])
    # drawn for its own length it is other noise (what a --duration run saw before)
    alone = scenario_measurements(short_tr, measurement_rng(3, 0))
    assert not np.array_equal(alone.pos_m, short.pos_m)
    # asking for fewer samples than the tracks have draws for the tracks
    fewer = scenario_measurements(full_tr, measurement_rng(3, 0), draw_samples=10)
    np.testing.assert_array_equal(fewer.pos_m, full.pos_m)


def test_bad_parameters_are_named() -> None:
    with pytest.raises(ParameterError, match="step_s"):
        chapter5_scenario(0, step_s=0.0)
    with pytest.raises(ParameterError, match="duration_s"):
        chapter5_scenario(0, duration_s=float("nan"))
    with pytest.raises(ParameterError, match="seed"):
        chapter5_scenario(-1)
    with pytest.raises(ParameterError, match="speeds_mps"):
        Chapter5Config(speeds_mps=())
    with pytest.raises(ParameterError, match="initial_yaw_rad"):
        Chapter5Config(initial_yaw_rad=(0.0,))
    with pytest.raises(ParameterError, match="gps_sigma_m"):
        scenario_measurements(chapter5_scenario(0, duration_s=10.0), measurement_rng(0, 0), gps_sigma_m=-1)


def test_more_trackers_by_config() -> None:
    cfg = Chapter5Config(
        starts_m=((0.0, 0.0), (500.0, 500.0), (1000.0, 0.0), (0.0, 1000.0)),
        initial_yaw_rad=(math.pi / 4, 0.0, -math.pi / 2, 3.0),
        initial_speed_mps=(25.0, 30.0, 35.0, 30.0),
    )
    tr = chapter5_scenario(1, duration_s=600.0, config=cfg)
    assert tr.n == 4 and tr.names[-1] == "tracker4"
    # the first three trackers do not depend on how many follow
    np.testing.assert_array_equal(tr.pos_m[:3], chapter5_scenario(1, duration_s=600.0).pos_m)


def test_sec_helper_agrees_with_the_core_geometry() -> None:
    from companion.core.geometry import sec_batch

    tr = chapter5_scenario(11, duration_s=4000.0)
    core = sec_batch(np.transpose(tr.pos_m, (1, 0, 2)))[1]
    np.testing.assert_allclose(sec_radius(tr.pos_m), core, rtol=1e-9, atol=1e-6)
