"""sim_vehicles physics: limits respected, plans flown, scripts followed, noise seeded, determinism."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.core.scenario import chapter5_scenario
from sim_vehicles.models import SimVehicle, VehicleLimits, VehicleSpec
from sim_vehicles.motion import Loiter, TrackSource, Velocity


def fixed_wing(**kw: float) -> SimVehicle:
    lim = VehicleLimits(20.0, 40.0, 30.0, math.radians(15.0), 5.0, 5.0, 60.0)
    return SimVehicle(VehicleSpec(1, "fw", limits=lim, up_m=1000.0, **kw))  # type: ignore[arg-type]


def multirotor(**kw: float) -> SimVehicle:
    lim = VehicleLimits(0.0, 15.0, 10.0, math.radians(90.0), 3.0, 3.0)
    return SimVehicle(VehicleSpec(2, "mc", kind="multirotor", limits=lim, up_m=100.0, **kw))  # type: ignore[arg-type]


def test_fixed_wing_respects_speed_and_turn_limits_while_chasing_targets() -> None:
    v = fixed_wing()
    targets = [(5000.0, 0.0), (-3000.0, 4000.0), (0.0, -8000.0)]
    prev_yaw = v.truth().yaw_rad
    for k in range(3000):
        if k % 1000 == 0:
            v.command_loiter(*targets[k // 1000])
        v.step(0.2)
        tr = v.truth()
        assert 20.0 - 1e-9 <= tr.speed_mps <= 40.0 + 1e-9
        dyaw = (tr.yaw_rad - prev_yaw + math.pi) % (2 * math.pi) - math.pi
        assert abs(dyaw) <= math.radians(15.0) * 0.2 + 1e-9
        prev_yaw = tr.yaw_rad
        assert tr.up_m == pytest.approx(1000.0)


def test_fixed_wing_converges_onto_its_loiter_circle() -> None:
    v = fixed_wing()
    v.command_loiter(4000.0, 3000.0)
    v.advance_to(600.0)
    r = v.loiter_radius_m
    assert r == pytest.approx(max(60.0, 1.2 * 30.0 / math.radians(15.0)))
    for _ in range(200):
        v.step(0.2)
        tr = v.truth()
        assert math.hypot(tr.x_m - 4000.0, tr.y_m - 3000.0) == pytest.approx(r, rel=0.05)
    # clockwise: the angular momentum about the centre points down
    tr = v.truth()
    cross = (tr.x_m - 4000.0) * tr.vy_mps - (tr.y_m - 3000.0) * tr.vx_mps
    assert cross < 0


def test_multirotor_arrives_stops_and_holds() -> None:
    v = multirotor()
    v.command_loiter(300.0, -200.0, up_m=150.0)
    v.advance_to(120.0)
    tr = v.truth()
    assert math.hypot(tr.x_m - 300.0, tr.y_m + 200.0) < 0.5
    assert tr.speed_mps < 0.2
    assert tr.up_m == pytest.approx(150.0)


def test_velocity_command_expires_into_a_hold() -> None:
    v = multirotor()
    v.command_velocity(5.0, 0.0, duration_s=3.0)
    v.advance_to(2.9)
    assert isinstance(v.plan, Velocity)
    assert v.truth().vx_mps > 3.0
    v.advance_to(3.3)
    assert isinstance(v.plan, Loiter)
    v.advance_to(20.0)
    assert v.truth().speed_mps < 0.2


def test_scripted_vehicle_follows_the_chapter5_track_exactly() -> None:
    tracks = chapter5_scenario(2, duration_s=600.0)
    v = SimVehicle(VehicleSpec(3, "tracker", source=TrackSource(tracks, 1), up_m=800.0))
    for t in (0.0, 1.0, 77.7, 300.0, 599.0):
        v.advance_to(t)
        (x, y), (vx, vy) = tracks.state_at(1, t)
        tr = v.truth()
        assert (tr.x_m, tr.y_m, tr.vx_mps, tr.vy_mps) == pytest.approx((x, y, vx, vy), abs=1e-9)
    v.advance_to(700.0)  # after the end of the script: stopped at its last point
    assert v.truth().speed_mps == 0.0
    assert (v.truth().x_m, v.truth().y_m) == pytest.approx(tuple(tracks.pos_m[1, -1]))


def test_released_script_holds_where_it_is() -> None:
    tracks = chapter5_scenario(0, duration_s=100.0)
    v = SimVehicle(VehicleSpec(3, "tracker", source=TrackSource(tracks, 0)))
    v.advance_to(50.0)
    x, y = v.truth().x_m, v.truth().y_m
    v.release_script()
    assert not v.scripted
    assert v.plan == Loiter(x, y)


def test_measurement_noise_has_the_configured_sigma_and_is_seeded() -> None:
    v = fixed_wing()
    rng = np.random.default_rng(11)
    ms = [v.measurement(rng, 3.0, 0.3) for _ in range(4000)]
    dx = np.array([m.x_m - v.truth().x_m for m in ms])
    dvy = np.array([m.vy_mps - v.truth().vy_mps for m in ms])
    assert abs(dx.mean()) < 0.2 and dx.std() == pytest.approx(3.0, rel=0.05)
    assert dvy.std() == pytest.approx(0.3, rel=0.05)
    again = v.measurement(np.random.default_rng(11), 3.0, 0.3)
    assert again == ms[0]


def test_identical_commands_give_identical_trajectories() -> None:
    def fly() -> list[tuple[float, float]]:
        v = fixed_wing(heading_rad=1.0)
        out = []
        for k in range(500):
            if k == 100:
                v.command_loiter(2000.0, 2000.0)
            if k == 300:
                v.set_cruise_speed(38.0)
            v.advance_to(k * 0.37)
            out.append((v.truth().x_m, v.truth().y_m))
        return out

    assert fly() == fly()


def test_inactive_vehicle_sits_on_the_ground_until_activated() -> None:
    v = SimVehicle(VehicleSpec(4, "fw", up_m=500.0), active=False)
    v.command_loiter(1000.0, 0.0)
    v.advance_to(30.0)
    assert v.truth().speed_mps == 0.0 and v.truth().up_m == 0.0 and not v.airborne
    v.activate(200.0)
    v.advance_to(100.0)
    tr = v.truth()
    assert v.airborne and tr.up_m == pytest.approx(200.0) and tr.speed_mps >= 20.0


def test_limits_are_validated() -> None:
    with pytest.raises(ValueError, match="cruise"):
        VehicleLimits(min_speed_mps=30.0, cruise_speed_mps=20.0)
    v = fixed_wing()
    with pytest.raises(ValueError):
        v.set_limits(max_speed_mps=10.0)
    assert v.set_cruise_speed(99.0) == 40.0
