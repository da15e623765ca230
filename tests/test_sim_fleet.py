"""Building a profile's sim fleet: scripted sources, limits, seeds and boot times, errors that name the
field; and the offline use the replay makes of it (deterministic stepping, no sockets)."""

from __future__ import annotations

import hashlib
import math
from pathlib import Path

import numpy as np
import pytest
from sim_support import PROFILES

from companion.core.scenario import chapter5_scenario
from companion.errors import ProfileError
from companion.mavlink.dialect import mavlink as mav
from companion.profiles import load_profile, parse_profile
from companion.tracks_io import save_tracks_csv
from sim_vehicles import streams as st
from sim_vehicles.fleet import build_fleet, signing_key_bytes


def small() -> object:
    return load_profile(PROFILES / "sim_small.yaml")


def test_fleet_from_the_small_profile() -> None:
    fleet = build_fleet(small(), profile_path=PROFILES / "sim_small.yaml")  # type: ignore[arg-type]
    assert fleet.names() == ["relay-1", "tracker-2", "tracker-3", "tracker-4", "tracker-5"]
    modes = {ap.sysid: ap.mode.name for ap in fleet.autopilots}
    assert modes == {1: "LOITER", 2: "AUTO", 3: "AUTO", 4: "HOLD", 5: "GUIDED"}
    mc = fleet.by_sysid(4).vehicle.limits
    assert (mc.min_speed_mps, mc.max_speed_mps) == (0.0, 15.0)
    fw = fleet.by_sysid(1).vehicle.limits
    assert fw.max_turn_rate_rps == pytest.approx(math.radians(15.0)) and fw.loiter_radius_m == 60.0
    assert fleet.by_sysid(2).vehicle.scripted and not fleet.by_sysid(5).vehicle.scripted
    offsets = [-ap.boot_t_s for ap in fleet.autopilots]
    assert all(0.0 <= o <= 30.0 for o in offsets) and len(set(offsets)) == 5
    again = build_fleet(small(), profile_path=PROFILES / "sim_small.yaml")  # type: ignore[arg-type]
    assert [-ap.boot_t_s for ap in again.autopilots] == offsets


def test_offline_stepping_is_deterministic_for_a_seed() -> None:
    def fly(seed: int) -> str:
        fleet = build_fleet(small(), seed=seed, unix0_s=0.0)  # type: ignore[arg-type]
        h = hashlib.sha256()
        for k in range(1, 301):
            t = k * 0.2
            for ap in fleet.autopilots:
                m = ap.sample(t)
                h.update(np.array([m.x_m, m.y_m, m.up_m, m.vx_mps, m.vy_mps], dtype=float).tobytes())
            if k == 50:  # guidance in the middle, like the replay's relay driver
                fleet.by_sysid(5).vehicle.command_loiter(5000.0, 5000.0)
        return h.hexdigest()

    assert fly(3) == fly(3)
    assert fly(3) != fly(4)


def test_scripted_tracker_altitude_and_positions_on_the_wire() -> None:
    fleet = build_fleet(small(), seed=3)  # type: ignore[arg-type]
    ap = fleet.by_sysid(3)
    ap.gps_noise_m = 0.0
    msg = ap.telemetry(st.GLOBAL_POSITION_INT, 100.0)
    assert msg is not None
    ref = chapter5_scenario(3, duration_s=200.0)
    e, n, up = fleet.frame.to_enu(msg.lat / 1e7, msg.lon / 1e7, msg.alt / 1000.0)
    (x, y), _ = ref.state_at(1, 100.0)
    assert (float(e), float(n)) == pytest.approx((x, y), abs=0.02)  # degE7 rounding: ~1 cm
    assert msg.relative_alt == 800_000 and float(up) == pytest.approx(800.0, abs=0.01)


def test_csv_tracks_and_errors_that_name_the_field(tmp_path: Path) -> None:
    tracks = chapter5_scenario(1, duration_s=100.0)
    save_tracks_csv(tracks, tmp_path / "t.csv")
    base = {"name": "csv", "origin": {"lat_deg": 10.0, "lon_deg": 20.0}}
    ok = parse_profile(
        base
        | {
            "vehicles": [
                {
                    "sysid": 9,
                    "role": "tracker",
                    "motion": {"kind": "csv", "file": "t.csv", "vehicle": "tracker2"},
                }
            ]
        }
    )
    fleet = build_fleet(ok, profile_path=tmp_path / "p.yaml")
    v = fleet.by_sysid(9).vehicle
    v.advance_to(50.0)
    assert (v.truth().x_m, v.truth().y_m) == pytest.approx(tuple(tracks.state_at(1, 50.0)[0]), abs=1e-6)
    bad_name = parse_profile(
        base
        | {
            "vehicles": [
                {
                    "sysid": 9,
                    "role": "tracker",
                    "motion": {"kind": "csv", "file": "t.csv", "vehicle": "nobody"},
                }
            ]
        }
    )
    with pytest.raises(ProfileError, match=r"vehicles\[0\]\.motion\.vehicle: 'nobody'"):
        build_fleet(bad_name, profile_path=tmp_path / "p.yaml")
    missing = parse_profile(
        base
        | {
            "vehicles": [
                {"sysid": 9, "role": "tracker", "motion": {"kind": "csv", "file": "nope.csv", "vehicle": "x"}}
            ]
        }
    )
    with pytest.raises(ProfileError, match=r"vehicles\[0\]\.motion: .*nope\.csv"):
        build_fleet(missing, profile_path=tmp_path / "p.yaml")
    # an index past the generated fleet is refused when the profile is read, naming the vehicle's motion
    motion = {"kind": "chapter5", "scenario": 0, "index": 3}
    with pytest.raises(ProfileError, match=r"vehicles\.0\.motion\.chapter5: index 3 is not below trackers"):
        parse_profile(base | {"vehicles": [{"sysid": 9, "role": "tracker", "motion": motion}]})


def test_signing_key_from_hex_or_passphrase() -> None:
    raw = bytes(range(32))
    assert signing_key_bytes(raw.hex()) == raw
    assert signing_key_bytes("correct horse") == hashlib.sha256(b"correct horse").digest()


def test_disarmed_start_puts_guided_vehicles_on_the_ground() -> None:
    fleet = build_fleet(small(), armed=False)  # type: ignore[arg-type]
    assert [ap.armed for ap in fleet.autopilots] == [False, True, True, False, False]
    assert fleet.by_sysid(1).vehicle.up_m == 0.0 and fleet.by_sysid(2).vehicle.up_m == 800.0


def test_random_waypoint_targets_walk_inside_the_map_as_rovers() -> None:
    from companion.core.mobility import RandomWaypointWalker

    profile = load_profile(PROFILES / "sim_targets.yaml")
    fleet = build_fleet(profile)
    targets = [ap for ap in fleet.autopilots if ap.vehicle.spec.role == "target"]
    assert [ap.heartbeat().type for ap in targets] == [mav.MAV_TYPE_GROUND_ROVER] * 3
    assert [ap.mode.name for ap in targets] == ["AUTO", "AUTO", "MISSION"]
    speeds = {ap.sysid: [] for ap in targets}
    for k in range(1, 1801):
        t = 2.0 * k
        for ap in targets:
            ap.vehicle.advance_to(t)
            tr = ap.vehicle.truth()
            assert 0.0 <= tr.x_m <= 20_000.0 and 0.0 <= tr.y_m <= 20_000.0 and tr.up_m == 0.0
            speeds[ap.sysid].append(tr.speed_mps)
    for sysid, lo, hi in ((11, 5.0, 60.0), (13, 20.0, 30.0)):
        moving = [s for s in speeds[sysid] if s > 0]
        assert min(moving) >= lo / 3.6 - 1e-9 and max(moving) <= hi / 3.6 + 1e-9
    assert speeds[12].count(0.0) > 10  # it pauses
    # the same walk as a standalone walker with the documented seed
    seed = np.random.SeedSequence(5, spawn_key=(0x3A, 13))
    ref = RandomWaypointWalker(20_000.0, 20_000.0, (20 / 3.6, 30 / 3.6), (0.0, 0.0), seed, (5000.0, 18000.0))
    v13 = build_fleet(profile).by_sysid(13).vehicle
    for t in (10.0, 500.0, 3000.0):
        v13.advance_to(t)
        assert (v13.truth().x_m, v13.truth().y_m) == pytest.approx(ref.state_at(t)[:2], abs=1e-9)


def test_a_target_outside_its_map_is_a_profile_error() -> None:
    bad = parse_profile(
        {
            "name": "bad",
            "origin": {"lat_deg": 0.0, "lon_deg": 0.0},
            "ilp": {"width_km": 1.0, "length_km": 1.0},
            "vehicles": [
                {
                    "sysid": 11,
                    "role": "target",
                    "kind": "ground",
                    "start": {"x_m": 5000.0},
                    "motion": {"kind": "random_waypoint"},
                }
            ],
        }
    )
    with pytest.raises(ProfileError, match=r"vehicles\[0\]\.motion: start_m"):
        build_fleet(bad)
