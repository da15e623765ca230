"""Random Waypoint mobility: speeds within bounds, inside the map, pauses, determinism from the seed."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.core.mobility import Leg, RandomWaypointWalker, random_waypoint_tracks
from companion.core.tracks import Tracks
from companion.errors import ParameterError

KMH = 1000.0 / 3600.0
W, L = 500e3, 500e3


def test_thesis_targets_speeds_within_bounds_and_inside_the_map() -> None:
    tr = random_waypoint_tracks(10, W, L, (5 * KMH, 60 * KMH), duration_s=8 * 3600, step_s=60, seed=3)
    assert tr.pos_m.shape == (10, 8 * 60 + 1, 2)
    assert (tr.pos_m >= 0).all() and (tr.pos_m[..., 0] <= W).all() and (tr.pos_m[..., 1] <= L).all()
    speed = np.hypot(tr.vel_mps[..., 0], tr.vel_mps[..., 1])
    moving = speed > 0
    assert moving.mean() > 0.99  # no pauses asked for: always on the move
    assert speed[moving].min() >= 5 * KMH - 1e-9 and speed.max() <= 60 * KMH + 1e-9
    # positions are the integral of the velocities (constant within a leg; a leg boundary inside a step
    # only shortens the step, never lengthens it)
    step = np.hypot(*np.diff(tr.pos_m, axis=1).transpose(2, 0, 1))
    assert step.max() <= 60 * KMH * 60 + 1e-6
    # the draws cover the speed range (uniform): some slow and some fast legs over 10 targets x 8 h
    assert speed[moving].min() < 20 * KMH and speed.max() > 45 * KMH


def test_pauses_hold_still_for_the_drawn_time() -> None:
    walker = RandomWaypointWalker(W, L, (20 * KMH, 20 * KMH), pause_s=(300.0, 600.0), rng_or_seed=5)
    legs: list[Leg] = []
    t = 0.0
    while len(legs) < 6:
        walker.state_at(t)
        if not legs or walker.leg is not legs[-1]:
            legs.append(walker.leg)
        t += 30.0
    for leg in legs:
        assert 300.0 <= leg.t_end_s - leg.t_arrive_s <= 600.0
        assert leg.speed_mps == pytest.approx(20 * KMH)
    for a, b in itertools.pairwise(legs):  # the walk is continuous: each leg starts where one ended
        assert b.start_m == a.end_m and b.t0_s == a.t_end_s
    lg = legs[1]
    fresh = RandomWaypointWalker(W, L, (20 * KMH, 20 * KMH), pause_s=(300.0, 600.0), rng_or_seed=5)
    mid_pause = 0.5 * (lg.t_arrive_s + lg.t_end_s)
    fresh.state_at(lg.t0_s)
    x, y, vx, vy = fresh.state_at(mid_pause)
    assert (x, y) == lg.end_m and vx == vy == 0.0


def test_deterministic_from_the_seed_and_streaming_equals_sampled() -> None:
    def tracks(seed: int) -> Tracks:
        return random_waypoint_tracks(3, W, L, (5 * KMH, 60 * KMH), (0.0, 120.0), 7200.0, 60.0, seed)

    a, b, c = tracks(9), tracks(9), tracks(10)
    assert np.array_equal(a.pos_m, b.pos_m) and not np.array_equal(a.pos_m, c.pos_m)
    child = np.random.SeedSequence(9).spawn(3)[1]
    walker = RandomWaypointWalker(W, L, (5 * KMH, 60 * KMH), (0.0, 120.0), child)
    got = np.array([walker.state_at(float(t)) for t in a.t_s])
    assert np.allclose(got[:, :2], a.pos_m[1], atol=1e-6) and np.allclose(got[:, 2:], a.vel_mps[1], atol=1e-9)


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    lo=st.floats(0.5, 30.0),
    span=st.floats(0.0, 30.0),
    w=st.floats(1e3, 1e6),
    ratio=st.floats(0.1, 10.0),
)
def test_any_walk_stays_inside_the_map_at_bounded_speed(
    seed: int, lo: float, span: float, w: float, ratio: float
) -> None:
    length = w * ratio
    walker = RandomWaypointWalker(w, length, (lo, lo + span), (0.0, 50.0), seed)
    for t in np.linspace(0.0, 20 * max(w, length) / lo, 200):
        x, y, vx, vy = walker.state_at(float(t))
        assert 0.0 <= x <= w and 0.0 <= y <= length
        v = math.hypot(vx, vy)
        assert v == 0.0 or lo * (1 - 1e-9) <= v <= (lo + span) * (1 + 1e-9)


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"width_m": 0.0}, "width_m"),
        ({"speed_mps": (0.0, 5.0)}, "speed_mps"),
        ({"speed_mps": (6.0, 5.0)}, "speed_mps"),
        ({"pause_s": (-1.0, 5.0)}, "pause_s"),
        ({"start_m": (-1.0, 0.0)}, "start_m"),
    ],
)
def test_bad_parameters_name_the_parameter(kwargs: dict[str, object], name: str) -> None:
    base: dict[str, object] = {"width_m": W, "length_m": L, "speed_mps": (1.0, 2.0)}
    with pytest.raises(ParameterError) as info:
        RandomWaypointWalker(**{**base, **kwargs})  # type: ignore[arg-type]
    assert info.value.name == name


def test_time_must_not_go_backwards() -> None:
    walker = RandomWaypointWalker(W, L, (1.0, 2.0))
    walker.state_at(10.0)
    with pytest.raises(ParameterError, match="decrease"):
        walker.state_at(5.0)
