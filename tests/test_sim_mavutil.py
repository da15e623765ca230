"""pymavlink's mavutil, a real peer, locks on to a sim vehicle: wait_heartbeat, mode, arming, params."""

from __future__ import annotations

import asyncio
import os

import pytest
from sim_support import free_udp_port

from companion.profiles import parse_profile
from sim_vehicles.fleet import build_fleet
from sim_vehicles.runner import SimRunner

os.environ["MAVLINK20"] = "1"  # mavutil reads this when it picks its dialect
from pymavlink import mavutil

pytestmark = pytest.mark.timeout(60)
mavutil.set_dialect("ardupilotmega")  # in case another test imported mavutil before MAVLINK20 was set


@pytest.mark.parametrize(("autopilot", "mode"), [("ardupilot", "LOITER"), ("px4", "LOITER")])
async def test_mavutil_wait_heartbeat_locks_on_to_the_vehicle(autopilot: str, mode: str) -> None:
    port = free_udp_port()
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255, source_component=190)
    profile = parse_profile({
        "name": "one", "origin": {"lat_deg": 39.9, "lon_deg": 32.8},
        "vehicles": [{"sysid": 17, "role": "relay", "autopilot": autopilot}],
    })  # fmt: skip
    runner = SimRunner(build_fleet(profile), f"udpout:127.0.0.1:{port}", speedup=5.0)
    try:
        async with runner:
            task = asyncio.create_task(runner.run(duration_s=200.0))
            hb = await asyncio.to_thread(conn.wait_heartbeat, timeout=10)
            assert hb is not None and hb.get_srcSystem() == 17
            assert conn.target_system == 17  # mavutil locks the system id only
            assert conn.mavlink20()
            assert conn.motors_armed()
            assert conn.flightmode == mode  # mavutil's name for ArduPlane 12 / PX4 AUTO.LOITER
            gpi = await asyncio.to_thread(
                conn.recv_match, type="GLOBAL_POSITION_INT", blocking=True, timeout=5
            )
            assert gpi is not None and abs(gpi.lat / 1e7 - 39.9) < 0.01
            conn.mav.param_request_read_send(
                17, 1, b"SYSID_THISMAV" if autopilot == "ardupilot" else b"MAV_SYS_ID", -1
            )
            pv = await asyncio.to_thread(conn.recv_match, type="PARAM_VALUE", blocking=True, timeout=5)
            assert pv is not None and pv.param_count >= 8
            task.cancel()
    finally:
        conn.close()
