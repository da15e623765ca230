"""Unit tests of the service's pure parts: bus, timebase, guidance, commands, fleet, mission, report."""

from __future__ import annotations

import asyncio
import math
from typing import Any

import numpy as np
import pytest

from companion.core.frames import GeoPoint, LocalFrame
from companion.mavlink.codec import MavCodec
from companion.mavlink.dialect import mavlink as mav
from companion.service.acks import CommandTracker, result_name
from companion.service.bus import Bus, BusClosed, topic_matches
from companion.service.drivers.autopilots import choose_guidance, guided_mode, mode_matches
from companion.service.drivers.guidance import (
    MASK_ALT_ONLY,
    MASK_POS_VEL,
    GuidanceEncoder,
    PlannedPath,
    target_on_path,
)
from companion.service.fleet import Fleet, is_vehicle_heartbeat
from companion.service.gcs import named_value, statustext
from companion.service.report import Recorder, Truth, estimator_error, score_truth
from companion.service.timebase import VehicleTimebase

FRAME = LocalFrame(GeoPoint(47.397742, 8.545594, 488.0))


# --- bus ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("pattern", "topic", "ok"),
    [
        ("#", "a/b", True),
        ("a/#", "a", True),
        ("a/#", "a/b/c", True),
        ("a/+/c", "a/b/c", True),
        ("a/+/c", "a/b/d", False),
        ("a/+", "a/b/c", False),
        ("a/b", "a/b", True),
        ("a/b", "a", False),
    ],
)
def test_topic_matching_follows_mqtt(pattern: str, topic: str, ok: bool) -> None:
    assert topic_matches(pattern, topic) is ok


async def test_bus_drops_oldest_when_a_subscriber_is_full_and_never_blocks() -> None:
    bus = Bus()
    sub = bus.subscribe("vehicle/+/estimate", maxsize=3)
    other = bus.subscribe("network", maxsize=10)
    for i in range(10):
        bus.publish(f"vehicle/{i}/estimate", {"i": i})
    assert sub.qsize() == 3 and sub.dropped == 7 and bus.stats.dropped == 7
    assert [(await sub.get())[1]["i"] for _ in range(3)] == [7, 8, 9]  # the latest survive
    assert other.qsize() == 0
    assert bus.wants("vehicle/0/estimate") and not bus.wants("relay/plan")


async def test_bus_retained_messages_reach_late_subscribers_and_close_ends_iteration() -> None:
    bus = Bus()
    bus.publish("service/status", {"state": "online"}, retain=True)
    bus.publish("service/event", {"text": "not retained"})
    late = bus.subscribe("service/#")
    assert late.get_nowait() == ("service/status", {"state": "online"})
    assert late.get_nowait() is None
    bus.publish("service/status", {}, retain=True)  # clears
    assert bus.retained("service/status") is None
    bus.close()
    got = [m async for m in late]
    assert got == [("service/status", {})]
    with pytest.raises(BusClosed):
        await late.get()


# --- timebase -------------------------------------------------------------------------------------------
def test_timebase_maps_each_vehicle_with_its_least_delayed_offset() -> None:
    tb = VehicleTimebase(window_s=30.0)
    # vehicle booted 100 s before the service: boot 100.0 s arrives at service time 0.05 (50 ms late)
    assert tb.observe(100_000, 0.05).event == "first"
    st = tb.observe(100_200, 0.21)  # 10 ms late: a better offset
    assert st.event == "ok"
    assert tb.offset_s == pytest.approx(0.21 - 100.2)
    late = tb.observe(100_400, 0.90)  # queued 0.5 s somewhere: mapped by the best offset, not its arrival
    assert late.t_s == pytest.approx(100.4 + tb.offset_s) and late.t_s < 0.9
    other = VehicleTimebase()
    other.observe(5_000, 0.01)  # booted at a different time: its own offset, the same service timebase
    assert other.to_service(5.2) == pytest.approx(0.21, abs=0.02)


def test_timebase_drops_backwards_stamps_and_confirms_reboots() -> None:
    tb = VehicleTimebase(reboot_backstep_s=1.0)
    for k in range(10):
        tb.observe(60_000 + 200 * k, 0.2 * k)
    assert tb.observe(61_000, 2.0).event == "backwards"  # 0.8 s back: a stale/reordered message
    assert tb.observe(1_000, 2.1).event == "pending"  # far back: maybe a reboot, not yet trusted
    assert tb.observe(61_900, 2.2).event == "ok"  # ... it was a lone bad stamp
    assert tb.boots == 0
    assert tb.observe(500, 2.4).event == "pending"
    assert tb.observe(700, 2.6).event == "pending"  # consistent, but no HEARTBEAT since the reset yet
    tb.heartbeat(2.65)
    st = tb.observe(900, 2.8)  # the third consistent stamp of the new epoch, after a HEARTBEAT
    assert st.event == "reboot" and tb.boots == 1
    assert st.t_s == pytest.approx(2.8)
    assert tb.observe(1_100, 3.0).event == "ok"
    assert tb.observe(float("nan"), 3.0).event == "backwards"


def test_timebase_resynchronises_when_a_vehicle_clock_jumps_ahead() -> None:
    tb = VehicleTimebase(resync_s=5.0)
    tb.observe(10_000, 1.0)
    assert tb.observe(30_000, 1.5).event == "jump"  # 20 s of vehicle time in 0.5 s of ours
    assert tb.to_service(30.0) == pytest.approx(1.5)


# --- guidance -------------------------------------------------------------------------------------------
def test_guidance_kind_and_mode_follow_the_autopilot_and_type() -> None:
    assert choose_guidance("ardupilot", "fixed_wing") == "reposition"
    assert choose_guidance("ardupilot", "multirotor") == "setpoint"
    assert choose_guidance("px4", "fixed_wing") == "setpoint"
    assert choose_guidance("ardupilot", "fixed_wing", "mission_item") == "mission_item"
    plane, copter, px4 = (
        guided_mode("ardupilot", "fixed_wing"),
        guided_mode("ardupilot", "multirotor"),
        guided_mode("px4", "multirotor"),
    )
    assert plane is not None and (plane.name, plane.param2, plane.custom_mode) == ("GUIDED", 15.0, 15)
    assert copter is not None and copter.custom_mode == 4
    assert px4 is not None and px4.name == "OFFBOARD" and px4.param2 == 6.0
    assert mode_matches("px4", px4, 6 << 16) and not mode_matches("px4", px4, (4 << 16) | (3 << 24))
    assert guided_mode("generic", "other") is None


def test_planned_path_interpolates_and_fixed_wing_gets_a_carrot_on_the_current_segment() -> None:
    path = PlannedPath.from_plan(
        10.0, (0.0, 0.0), np.array([12.0, 14.0]), np.array([[60.0, 0.0], [60.0, 60.0]]), 1000.0
    )
    assert path.at(11.0) == pytest.approx((30.0, 0.0, 30.0, 0.0))
    assert path.at(13.0) == pytest.approx((60.0, 30.0, 0.0, 30.0))
    assert path.at(16.0) == pytest.approx((60.0, 120.0, 0.0, 30.0))  # extrapolated straight
    multi = target_on_path(path, 11.0, "multirotor", 60.0)
    fw = target_on_path(path, 11.0, "fixed_wing", 60.0)
    assert (multi.x_m, multi.y_m) == pytest.approx((30.0, 0.0))
    assert (fw.x_m, fw.y_m, fw.speed_mps) == pytest.approx((30.0 + 1800.0, 0.0, 30.0))


def test_guidance_messages_round_trip_with_the_right_fields() -> None:
    enc = GuidanceEncoder(FRAME, 7, 1)
    tx, rx = MavCodec(1, 191), MavCodec(255, 190)
    tgt = target_on_path(
        PlannedPath.from_plan(0.0, (1000.0, 2000.0), np.array([2.0]), np.array([[1060.0, 2000.0]]), 900.0),
        0.0,
        "multirotor",
        0.0,
    )
    sp = rx.decode(tx.encode(enc.setpoint(1234, tgt)))[0]
    lat, lon, _ = FRAME.to_geodetic(1000.0, 2000.0, 0.0)
    assert sp.get_type() == "SET_POSITION_TARGET_GLOBAL_INT" and sp.target_system == 7
    assert sp.type_mask == MASK_POS_VEL and sp.coordinate_frame == mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    assert sp.lat_int == round(float(lat) * 1e7) and sp.lon_int == round(float(lon) * 1e7)
    assert (sp.vx, sp.vy, sp.alt) == pytest.approx((0.0, 30.0, 900.0))  # NED: east speed in vy
    alt = rx.decode(tx.encode(enc.altitude_only(1, 750.0)))[0]
    assert alt.type_mask == MASK_ALT_ONLY and alt.alt == pytest.approx(750.0)
    rep = rx.decode(tx.encode(enc.reposition(tgt, speed_mps=30.0, change_mode=True)))[0]
    assert rep.command == mav.MAV_CMD_DO_REPOSITION and rep.param1 == 30.0
    assert int(rep.param2) & mav.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE
    item = rx.decode(tx.encode(enc.mission_item(tgt)))[0]
    assert (
        item.get_type() == "MISSION_ITEM_INT"
        and item.current == 2
        and item.command == mav.MAV_CMD_NAV_WAYPOINT
    )


def test_statustext_chunks_long_texts_and_named_values_truncate_names() -> None:
    msgs = statustext("x" * 120, mav.MAV_SEVERITY_INFO, 9)
    assert [m.chunk_seq for m in msgs] == [0, 1, 2] and {m.id for m in msgs} == {9}
    assert len(statustext("short", 6, 1)) == 1
    nv = MavCodec(255, 1).decode(MavCodec(1, 191).encode(named_value(5, "connection_probability", 0.5)))[0]
    assert nv.name == "connection" and nv.value == pytest.approx(0.5)


# --- command tracker ------------------------------------------------------------------------------------
async def test_command_tracker_retries_on_silence_and_returns_the_ack() -> None:
    sent: list[int] = []
    acks = CommandTracker(lambda m, s: sent.append(m.confirmation) or True, speedup=1.0, min_wall_s=0.01)
    msg = GuidanceEncoder(FRAME, 3).set_mode(guided_mode("ardupilot", "fixed_wing"))  # type: ignore[arg-type]
    res = await acks.command(msg, 3, timeout_s=0.02, retries=2)
    assert res.result is None and res.attempts == 3 and sent == [0, 1, 2]
    assert result_name(res.result) == "NO_ACK"

    async def answer() -> None:
        await asyncio.sleep(0.005)
        acks.on_command_ack(3, mav.MAV_CMD_DO_SET_MODE, mav.MAV_RESULT_IN_PROGRESS)
        await asyncio.sleep(0.005)
        acks.on_command_ack(3, mav.MAV_CMD_DO_SET_MODE, mav.MAV_RESULT_DENIED)

    task = asyncio.create_task(answer())
    res = await acks.command(msg, 3, timeout_s=1.0, retries=0)
    await task
    assert res.result == mav.MAV_RESULT_DENIED and not res.accepted and res.attempts == 1
    assert acks.on_command_ack(9, 1, 0) is False  # unsolicited: only counted


# --- fleet ----------------------------------------------------------------------------------------------
def test_fleet_discovers_vehicles_marks_them_stale_and_back() -> None:
    fleet = Fleet({2: "tracker"}, stale_after_s=5.0)
    assert not is_vehicle_heartbeat(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID)
    assert is_vehicle_heartbeat(mav.MAV_TYPE_FIXED_WING, mav.MAV_AUTOPILOT_ARDUPILOTMEGA)
    ev = fleet.heartbeat(2, mav.MAV_TYPE_FIXED_WING, mav.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 15, 4, 1.0)
    assert ev is not None and ev.kind == "discovered"
    v = fleet.get(2)
    assert v is not None and v.role == "tracker" and v.mode_name() == "GUIDED" and v.family == "ardupilot"
    fleet.heartbeat(9, mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_PX4, 0, 6 << 16, 4, 1.0)
    assert fleet.get(9).role == "other" and fleet.get(9).mode_name() == "OFFBOARD"  # type: ignore[union-attr]
    assert [e.kind for e in fleet.check_stale(7.0)] == ["stale", "stale"]
    back = fleet.touch(v, 7.5)
    assert back is not None and back.kind == "back" and not v.stale


# --- report ---------------------------------------------------------------------------------------------
def test_recorder_memory_is_bounded() -> None:
    rec = Recorder(max_samples=100)
    for k in range(10_000):
        rec.sample(float(k), (0.0, 0.0), {2: (1.0, 1.0)}, True, 0.9, 1.0)
    assert len(rec.samples) < 100 and rec.samples.stride > 1
    assert rec.connected_est_s == 10_000.0


def test_score_truth_uses_the_bench_rules_and_estimator_error_interpolates() -> None:
    t = np.arange(0.0, 10.0, 2.0)  # 5 samples -> 4 scored steps of 2 s
    r = 10_000.0
    tracker = np.stack([np.zeros_like(t), np.zeros_like(t)], axis=1)
    relay = np.stack([np.array([0, 5e3, 20e3, 5e3, 50e3]), np.zeros_like(t)], axis=1)
    truth = Truth(t, {2: tracker, 1: relay}, {2: "tracker", 1: "relay"})
    sc = score_truth(truth, r, "single")
    assert sc["connected_s"] == 6.0  # steps starting at t=0, 2, 6 connected; the last sample is not scored
    assert sc["scored_steps"] == 4
    assert sc["ideal_s"] == 8.0 and sc["ratio"] == pytest.approx(0.75)  # one tracker: always possible
    rec = Recorder()
    rec.sample(1.0, None, {2: (3.0, 4.0)}, None, math.nan, 2.0)
    assert estimator_error(rec, truth)["rmse_m"] == pytest.approx(5.0)


# --- console --------------------------------------------------------------------------------------------
def test_console_renders_every_vehicle_and_the_status_line() -> None:
    from rich.console import Console

    from companion.service.console import render, summary_line

    fleet = Fleet({1: "relay", 2: "tracker"})
    fleet.heartbeat(1, mav.MAV_TYPE_FIXED_WING, mav.MAV_AUTOPILOT_ARDUPILOTMEGA, 129, 15, 4, 0.0)
    fleet.heartbeat(2, mav.MAV_TYPE_FIXED_WING, mav.MAV_AUTOPILOT_PX4, 129, 6 << 16, 4, 0.0)
    fleet.check_stale(100.0)
    status = {"t_s": 100.0, "speedup": 50.0, "connected": True, "probability": 0.93, "plans": 12,
              "driver_state": "engaged", "setpoints_sent": 40, "messages_in": 999}  # fmt: skip
    con = Console(record=True, width=140)
    con.print(render(fleet, status))
    text = con.export_text()
    assert "GUIDED" in text and "OFFBOARD" in text and "stale" in text and "p=0.930" in text
    assert "engaged" in summary_line(status) and "connected=1" in summary_line(status)


async def test_summary_lines_are_plain_text_that_rich_never_caches() -> None:
    """Without the live view the console writes one plain summary line per period. Through rich, each
    line's new numbers would enter its word-width cache (0.67 MB an hour in the soak)."""
    import io

    from rich.cells import cached_cell_len
    from rich.console import Console

    from companion.service.console import run_console

    out = io.StringIO()
    n = {"i": 0}
    enough = asyncio.Event()

    def status() -> dict[str, Any]:
        n["i"] += 1
        if n["i"] >= 50:
            enough.set()
        i = n["i"]
        return {"t_s": 1234.5 + 17.3 * i, "connected": True, "plans": 9871 * i, "driver_state": "engaged",
                "setpoints_sent": 31337 * i, "messages_in": 7 * i}  # fmt: skip

    before = cached_cell_len.cache_info().currsize
    task = asyncio.create_task(
        run_console(Fleet({}), status, enabled=False, log_every_s=0.001, console=Console(file=out))
    )
    await asyncio.wait_for(enough.wait(), 30.0)
    task.cancel()
    with pytest.raises(asyncio.CancelledError):
        await task
    lines = out.getvalue().splitlines()
    assert len(lines) >= 49 and all(line.startswith("t=") and "connected=1" in line for line in lines)
    assert "\x1b" not in out.getvalue()
    assert cached_cell_len.cache_info().currsize == before


# --- tasking: the service's tasker is the ILP package's TargetTasker ------------------------------------
def test_service_tasker_is_the_ilp_target_tasker_with_its_reach_rule() -> None:
    from companion.ilp.tracking import TargetTasker
    from companion.profiles import parse_profile
    from companion.service.tasking import make_tasker, waypoints_of

    p = parse_profile({
        "name": "t", "origin": {"lat_deg": 47.0, "lon_deg": 8.0}, "vehicles": [{"sysid": 1, "role": "relay"}],
        "ilp": {"enabled": True, "width_km": 100, "length_km": 100, "drone_grid_km": 20, "cover_grid_km": 10,
                "r_cov_km": 15, "r_com_km": 30, "hops": 2, "time_limit_s": 20},
    })  # fmt: skip
    tasker = make_tasker(p)
    assert isinstance(tasker, TargetTasker)
    targets = np.array([[15e3, 15e3], [25e3, 15e3], [85e3, 85e3], [50e3, 50e3]])
    trackers = np.array([[0.0, 0.0], [100e3, 100e3], [50e3, 0.0]])
    a = tasker.assign(0.0, targets, trackers)
    wp = waypoints_of(a, 3)
    # every waypoint is within one 600 s period at 70 km/h (no tracker in the profile: the default speed)
    assert (np.hypot(*(wp - trackers).T) <= 600.0 * 70 / 3.6 + 1e-6).all()
    # scattered trackers cannot link up in one period: they head towards the thesis's placement, whose
    # connected trio cannot reach both the pair near (20, 15) km and the far corner: it takes the pair
    assert a.reach_relaxed and a.goal_targets_watched == 2
