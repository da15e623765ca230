"""What each personality does with guidance: ArduPlane takes only the setpoint altitude and is steered by
DO_REPOSITION / MISSION_ITEM_INT current=2; ArduCopter and PX4 fly the setpoint; frames, type_masks,
bad values; the vehicle keeps its last valid plan after a rejection."""

from __future__ import annotations

import math

import pytest
from sim_support import FRAME, Gcs, ack_result, geo, make_autopilot, of_type, texts

from companion.mavlink.dialect import mavlink as mav
from companion.mavlink.units import INT32_MAX
from sim_vehicles.guidance import wire_to_enu
from sim_vehicles.motion import Loiter, PosVel, Velocity

POS = 0b110111111000  # position only (x, y, z used; velocity, acceleration, yaw ignored)
VEL = 0b110111000111  # velocity only
POSVEL = 0b110111000000
ALT_ONLY = 0b110111111011


def setpoint(
    mask: int,
    lat_e7: int,
    lon_e7: int,
    alt: float,
    vn: float = 0.0,
    ve: float = 0.0,
    frame: int = 6,
    target: int = 1,
) -> mav.MAVLink_set_position_target_global_int_message:
    return mav.MAVLink_set_position_target_global_int_message(
        0, target, 1, frame, mask, lat_e7, lon_e7, alt, vn, ve, 0, 0, 0, 0, 0, 0
    )


def distance_to(ap: object, x: float, y: float) -> float:
    tr = ap.vehicle.truth()  # type: ignore[attr-defined]
    return math.hypot(tr.x_m - x, tr.y_m - y)


def test_arduplane_guided_takes_only_the_setpoint_altitude() -> None:
    ap = make_autopilot("ardupilot", "fixed_wing")
    gcs = Gcs(ap)
    assert gcs.set_mode("GUIDED") == mav.MAV_RESULT_ACCEPTED
    plan_before = ap.vehicle.plan
    lat, lon, _ = geo(20_000.0, 0.0, 0.0)
    out = gcs.send(setpoint(POS, lat, lon, 1500.0), 2.0)
    assert ap.vehicle.plan == plan_before  # lat/lon ignored: still loitering where GUIDED began
    assert ap.vehicle.target_up_m == 1500.0
    assert "altitude used" in texts(out)[0]
    ap.vehicle.advance_to(400.0)
    assert distance_to(ap, 0.0, 0.0) < 400.0 and ap.vehicle.up_m == pytest.approx(1500.0)
    out = gcs.send(setpoint(VEL, 0, 0, 0.0, 10.0, 0.0), 401.0)
    assert ap.stats.setpoints_rejected == 1 and "DO_REPOSITION" in texts(out)[0]


def test_arduplane_is_steered_by_do_reposition() -> None:
    ap = make_autopilot("ardupilot", "fixed_wing")
    gcs = Gcs(ap)
    lat, lon, alt = geo(8000.0, 6000.0, 1200.0)
    # outside GUIDED without the change-mode flag: refused
    assert (
        ack_result(gcs.command_int(mav.MAV_CMD_DO_REPOSITION, 0, -1, 0, 0, 0, lat, lon, alt))
        == mav.MAV_RESULT_FAILED
    )
    assert (
        ack_result(gcs.command_int(mav.MAV_CMD_DO_REPOSITION, 0, -1, 1, 0, 0, lat, lon, alt))
        == mav.MAV_RESULT_ACCEPTED
    )
    assert ap.mode.name == "GUIDED"
    assert isinstance(ap.vehicle.plan, Loiter)
    assert (ap.vehicle.plan.x_m, ap.vehicle.plan.y_m) == pytest.approx((8000.0, 6000.0), abs=0.05)
    ap.vehicle.advance_to(900.0)
    assert distance_to(ap, 8000.0, 6000.0) == pytest.approx(ap.vehicle.loiter_radius_m, rel=0.1)
    assert ap.vehicle.up_m == pytest.approx(1200.0, abs=0.01)


def test_arduplane_guided_waypoint_mission_item_current_2() -> None:
    ap = make_autopilot("ardupilot", "fixed_wing")
    gcs = Gcs(ap)
    lat, lon, _ = geo(-5000.0, 2000.0, 800.0)
    item = mav.MAVLink_mission_item_int_message(
        1, 1, 0, 6, mav.MAV_CMD_NAV_WAYPOINT, 2, 0, 0, 0, 0, 0, lat, lon, 800.0, 0
    )
    (ack,) = of_type(gcs.send(item, 1.0), "MISSION_ACK")
    assert ack.type == mav.MAV_MISSION_ERROR  # not in GUIDED
    gcs.set_mode("GUIDED", 2.0)
    (ack,) = of_type(gcs.send(item, 3.0), "MISSION_ACK")
    assert ack.type == mav.MAV_MISSION_ACCEPTED and (ack.target_system, ack.target_component) == (255, 190)
    assert isinstance(ap.vehicle.plan, Loiter) and ap.vehicle.target_up_m == pytest.approx(800.0)
    assert (ap.vehicle.plan.x_m, ap.vehicle.plan.y_m) == pytest.approx((-5000.0, 2000.0), abs=0.05)
    alt_change = mav.MAVLink_mission_item_int_message(
        1, 1, 0, 6, mav.MAV_CMD_NAV_WAYPOINT, 3, 0, 0, 0, 0, 0, 0, 0, 950.0, 0
    )
    assert of_type(gcs.send(alt_change, 4.0), "MISSION_ACK")[0].type == mav.MAV_MISSION_ACCEPTED
    assert ap.vehicle.target_up_m == 950.0 and isinstance(ap.vehicle.plan, Loiter)
    bad = [
        (
            mav.MAVLink_mission_item_int_message(1, 1, 0, 6, 16, 2, 0, 0, 0, 0, 0, INT32_MAX, lon, 800.0, 0),
            mav.MAV_MISSION_INVALID_PARAM5_X,
        ),
        (
            mav.MAVLink_mission_item_int_message(
                1, 1, 0, 6, 16, 2, 0, 0, 0, 0, 0, lat, 1_900_000_000, 800.0, 0
            ),
            mav.MAV_MISSION_INVALID_PARAM6_Y,
        ),
        (
            mav.MAVLink_mission_item_int_message(1, 1, 0, 6, 16, 2, 0, 0, 0, 0, 0, lat, lon, math.nan, 0),
            mav.MAV_MISSION_INVALID_PARAM7,
        ),
        (
            mav.MAVLink_mission_item_int_message(1, 1, 0, 1, 16, 2, 0, 0, 0, 0, 0, lat, lon, 800.0, 0),
            mav.MAV_MISSION_UNSUPPORTED_FRAME,
        ),
        (
            mav.MAVLink_mission_item_int_message(1, 1, 0, 6, 21, 2, 0, 0, 0, 0, 0, lat, lon, 800.0, 0),
            mav.MAV_MISSION_UNSUPPORTED,
        ),
    ]
    plan = ap.vehicle.plan
    for k, (msg, result) in enumerate(bad):
        assert of_type(gcs.send(msg, 10.0 + k), "MISSION_ACK")[0].type == result
    assert ap.vehicle.plan == plan  # keeps flying the last valid plan


def test_px4_rejects_guided_mission_items() -> None:
    gcs = Gcs(make_autopilot("px4", "fixed_wing"))
    item = mav.MAVLink_mission_item_int_message(
        1, 1, 0, 6, 16, 2, 0, 0, 0, 0, 0, 399_000_000, 328_000_000, 800, 0
    )
    (ack,) = of_type(gcs.send(item, 1.0), "MISSION_ACK")
    assert ack.type == mav.MAV_MISSION_UNSUPPORTED


@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
def test_multirotor_flies_position_velocity_and_position_velocity_setpoints(autopilot: str) -> None:
    ap = make_autopilot(autopilot, "multirotor", up_m=100.0)
    gcs = Gcs(ap)
    if autopilot == "px4":
        gcs.send(setpoint(POS, *geo(0.0, 0.0, 0.0)[:2], 100.0), 0.9)
    gcs.set_mode("GUIDED" if autopilot == "ardupilot" else "OFFBOARD", 1.0)
    lat, lon, _ = geo(400.0, 300.0, 0.0)
    t = 1.0
    for _ in range(240):  # stream at 5 Hz for 48 s
        t += 0.2
        gcs.send(setpoint(POS, lat, lon, 120.0), t)
    assert distance_to(ap, 400.0, 300.0) < 1.0 and ap.vehicle.up_m == pytest.approx(120.0, abs=0.5)
    for _ in range(10):
        t += 0.2
        gcs.send(setpoint(VEL, 0, 0, 0.0, 4.0, -2.0), t)  # 4 m/s north, 2 m/s west
    assert isinstance(ap.vehicle.plan, Velocity)
    assert (ap.vehicle.plan.vx_mps, ap.vehicle.plan.vy_mps) == (-2.0, 4.0)
    for _ in range(5):
        t += 0.2
        gcs.send(setpoint(POSVEL, lat, lon, 120.0, 1.0, 0.0), t)
    assert isinstance(ap.vehicle.plan, PosVel)


def test_arducopter_velocity_lasts_guid_timeout_then_holds() -> None:
    ap = make_autopilot("ardupilot", "multirotor", up_m=100.0)
    gcs = Gcs(ap)
    gcs.set_mode("GUIDED", 1.0)
    gcs.send(setpoint(VEL, 0, 0, 0.0, 5.0, 0.0), 1.0)
    ap.vehicle.advance_to(3.9)
    assert ap.vehicle.truth().vy_mps > 3.0
    ap.vehicle.advance_to(12.0)  # GUID_TIMEOUT = 3 s: stopped
    assert isinstance(ap.vehicle.plan, Loiter) and ap.vehicle.truth().speed_mps < 0.5


def test_px4_fixed_wing_offboard_position_only() -> None:
    ap = make_autopilot("px4", "fixed_wing")
    gcs = Gcs(ap)
    out = gcs.send(setpoint(VEL, 0, 0, 0.0, 10.0, 0.0), 1.0)
    assert "position setpoint" in texts(out)[0] and ap.last_setpoint is None
    lat, lon, _ = geo(6000.0, 0.0, 1000.0)
    gcs.send(setpoint(POSVEL | 0x3000, lat, lon, 1000.0, 5.0, 5.0), 2.0)  # loiter setpoint type, vel ignored
    assert gcs.set_mode("OFFBOARD", 2.1) == mav.MAV_RESULT_ACCEPTED
    assert isinstance(ap.vehicle.plan, Loiter) and ap.vehicle.plan.x_m == pytest.approx(6000.0, abs=0.05)
    plan = ap.vehicle.plan
    out = gcs.send(setpoint(POS | 0x1000, lat, lon, 1000.0), 2.2)  # takeoff setpoint type: unsupported
    assert "type_mask" in texts(out)[0] and ap.vehicle.plan == plan


def test_not_guided_setpoints_are_ignored_and_counted() -> None:
    ap = make_autopilot("ardupilot", "multirotor", up_m=100.0)
    gcs = Gcs(ap)
    plan = ap.vehicle.plan
    out = gcs.send(setpoint(POS, *geo(100.0, 0.0, 0.0)[:2], 100.0), 1.0)
    assert ap.vehicle.plan == plan and ap.stats.rejected["setpoint outside GUIDED"] == 1
    assert "needs GUIDED" in texts(out)[0]


@pytest.mark.parametrize(
    ("msg_kw", "reason"),
    [
        ({"frame": 7}, "Invalid coord frame"),  # MAV_FRAME_LOCAL_OFFSET_NED
        ({"frame": 1}, "Invalid coord frame"),  # MAV_FRAME_LOCAL_NED
        ({"mask": 0b110000111111}, "Acceleration"),
        ({"mask": 0b110111111001}, "x and y"),
        ({"mask": 0b110111111111}, "ignores every field"),
        ({"mask": POS | 0x8000}, "type_mask"),
        ({"lat": INT32_MAX}, "INT32_MAX"),
        ({"lat": 950_000_000}, "out of"),
        ({"alt": math.nan}, "altitude"),
        ({"alt": math.inf}, "altitude"),
        ({"mask": VEL, "vn": math.nan}, "velocity"),
        ({"mask": VEL, "vn": 1e6}, "velocity"),
    ],
)
def test_bad_setpoints_are_rejected_and_the_plan_is_kept(msg_kw: dict[str, float], reason: str) -> None:
    ap = make_autopilot("ardupilot", "multirotor", up_m=100.0)
    gcs = Gcs(ap)
    gcs.set_mode("GUIDED", 1.0)
    lat, lon, _ = geo(200.0, 100.0, 0.0)
    gcs.send(setpoint(POS, lat, lon, 110.0), 2.0)
    plan, up = ap.vehicle.plan, ap.vehicle.target_up_m
    kw = {"mask": POS, "lat": lat, "lon": lon, "alt": 110.0, "vn": 0.0, "frame": 6} | msg_kw
    out = gcs.send(
        setpoint(int(kw["mask"]), int(kw["lat"]), int(kw["lon"]), kw["alt"], kw["vn"], 0.0, int(kw["frame"])),
        3.0,
    )
    assert ap.vehicle.plan == plan and ap.vehicle.target_up_m == up
    assert ap.stats.setpoints_rejected == 1
    assert reason in texts(out)[0]


def test_px4_accepts_only_int_global_frames() -> None:
    ap = make_autopilot("px4", "multirotor", up_m=100.0)
    out = Gcs(ap).send(setpoint(POS, *geo(0.0, 0.0, 0.0)[:2], 100.0, frame=3), 1.0)
    assert "frame 3 unsupported" in texts(out)[0] and ap.last_setpoint is None


@pytest.mark.parametrize("frame", [0, 5, 3, 6, 10, 11])
def test_wire_coordinates_round_trip_exactly_far_from_the_origin(frame: int) -> None:
    ap = make_autopilot()
    x, y, up = 310_000.0, -220_000.0, 1000.0
    lat, lon, alt = (float(v) for v in FRAME.to_geodetic(x, y, up))
    wire_alt = alt if frame in (0, 5) else up
    ex, ny, u = wire_to_enu(ap, frame, lat, lon, wire_alt)
    assert (ex, ny, u) == pytest.approx((x, y, up), abs=1e-3)


def test_reposition_bad_input_results() -> None:
    ap = make_autopilot("ardupilot", "multirotor", up_m=100.0)
    gcs = Gcs(ap)
    lat, lon, alt = geo(100.0, 100.0, 100.0)
    cases = [
        (mav.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE, INT32_MAX, lon, alt, 6),
        (mav.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE, lat, lon, math.nan, 6),
        (mav.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE, lat, lon, alt, 7),
        (0, lat, lon, alt, 6),  # not GUIDED, no change-mode flag
    ]
    for k, (flags, la, lo, z, frame) in enumerate(cases):
        out = gcs.command_int(mav.MAV_CMD_DO_REPOSITION, frame, -1, flags, 0, 0, la, lo, z, t_s=1.0 + 3 * k)
        assert ack_result(out) == mav.MAV_RESULT_DENIED
    px4 = Gcs(make_autopilot("px4", "multirotor", up_m=100.0))
    assert (
        ack_result(px4.command_int(mav.MAV_CMD_DO_REPOSITION, 5, -1, 0, 0, 0, lat, lon, alt))
        == mav.MAV_RESULT_UNSUPPORTED
    )
    assert (
        ack_result(px4.command_int(mav.MAV_CMD_DO_REPOSITION, 5, -1, 1, 0, 0, lat, lon, alt))
        == mav.MAV_RESULT_ACCEPTED
    )
    assert px4.ap.mode.name == "HOLD"  # PX4 repositions in HOLD


def test_do_change_speed() -> None:
    ap = make_autopilot()
    gcs = Gcs(ap)
    assert ack_result(gcs.command(mav.MAV_CMD_DO_CHANGE_SPEED, 0, 36.0, -1)) == mav.MAV_RESULT_ACCEPTED
    assert ap.vehicle.cruise_mps == 36.0
    assert ack_result(gcs.command(mav.MAV_CMD_DO_CHANGE_SPEED, 0, 99.0, -1)) == mav.MAV_RESULT_ACCEPTED
    assert ap.vehicle.cruise_mps == 40.0  # clamped to the envelope
    assert ack_result(gcs.command(mav.MAV_CMD_DO_CHANGE_SPEED, 0, math.nan)) == mav.MAV_RESULT_DENIED
