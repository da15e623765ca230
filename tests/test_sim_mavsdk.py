"""MAVSDK (the mavsdk 4.x package and its bundled library), a real peer, flies the sim over 127.0.0.1:
connect, position matching the truth, health all OK, arm, goto_location, offboard set_position_global,
under both personalities (fixed-wing and multirotor).

MAVSDK's own timers run on wall time (20 Hz offboard setpoints, 3 s heartbeat timeout), so the sim runs
at a small speed-up here: 20 Hz of wall time is 5 Hz of vehicle time at x4, above PX4's 2 Hz.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Awaitable, Callable

import pytest
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
from mavsdk.plugins.offboard import PositionGlobalYaw
from mavsdk.plugins.telemetry import FlightMode
from sim_support import free_udp_port

from companion.profiles import parse_profile
from sim_vehicles.fleet import build_fleet
from sim_vehicles.motion import Loiter
from sim_vehicles.runner import SimRunner

pytestmark = pytest.mark.timeout(120)
SPEEDUP = 4.0


async def wait_for(cond: Callable[[], Awaitable[bool]], timeout_s: float, what: str) -> None:
    deadline = asyncio.get_running_loop().time() + timeout_s
    while not await cond():
        if asyncio.get_running_loop().time() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        await asyncio.sleep(0.1)


def profile(autopilot: str, kind: str) -> object:
    v: dict[str, object] = {
        "sysid": 1,
        "role": "relay",
        "kind": kind,
        "autopilot": autopilot,
        "start": {"x_m": 0.0, "y_m": 0.0, "alt_m": 150.0},
    }
    if kind == "multirotor":
        v |= {"min_speed_mps": 0.0, "cruise_speed_mps": 10.0, "max_speed_mps": 15.0}
    return parse_profile(
        {"name": "mavsdk", "origin": {"lat_deg": 39.9, "lon_deg": 32.8, "alt_m": 900.0}, "vehicles": [v]}
    )


@pytest.mark.parametrize(
    ("autopilot", "kind"),
    [("ardupilot", "fixed_wing"), ("px4", "fixed_wing"), ("ardupilot", "multirotor"), ("px4", "multirotor")],
)
async def test_mavsdk_connects_arms_and_moves_the_vehicle(autopilot: str, kind: str) -> None:
    port = free_udp_port()
    fleet = build_fleet(profile(autopilot, kind), armed=False, boot_spread_s=5.0)  # type: ignore[arg-type]
    ap = fleet.autopilots[0]
    v = ap.vehicle
    frame = fleet.frame
    runner = SimRunner(fleet, f"udpout:127.0.0.1:{port}", speedup=SPEEDUP)
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as mavsdk:
        await mavsdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        async with runner:
            fly = asyncio.create_task(runner.run())
            try:
                system = await mavsdk.first_autopilot(timeout_s=15.0)
                assert system is not None and await system.get_system_id() == 1
                tel, act, off = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)

                # position matches the truth (the vehicle sits still on the ground, disarmed)
                errors = []
                async for pos in tel.subscribe_position():
                    if math.isnan(pos.latitude_deg):
                        continue  # a new telemetry plugin reads NaN until its first message
                    e, n, _ = frame.to_enu(pos.latitude_deg, pos.longitude_deg, pos.absolute_altitude_m)
                    errors.append(math.hypot(float(e) - v.truth().x_m, float(n) - v.truth().y_m))
                    if len(errors) == 10:
                        break
                assert max(errors) < 15.0 and sum(errors) / len(errors) < 6.0  # GPS noise 3 m per axis
                await wait_for(tel.health_all_ok, 15.0, "health all OK")
                assert not await tel.armed()

                await act.arm()
                await wait_for(tel.armed, 10.0, "armed")
                assert ap.armed

                # goto_location: ArduPilot GUIDED (DO_REPOSITION), PX4 HOLD (DO_REPOSITION)
                lat, lon, amsl = (float(x) for x in frame.to_geodetic(0.0, 2000.0, 150.0))
                await act.goto_location(lat, lon, amsl, 0.0)
                assert ap.mode.name == ("GUIDED" if autopilot == "ardupilot" else "HOLD")
                assert isinstance(v.plan, Loiter)
                assert (v.plan.x_m, v.plan.y_m) == pytest.approx((0.0, 2000.0), abs=1.0)
                d0 = math.hypot(v.truth().x_m, v.truth().y_m - 2000.0)
                await wait_for(
                    lambda: _true(
                        v.airborne and math.hypot(v.truth().x_m, v.truth().y_m - 2000.0) < d0 - 50.0
                    ),
                    30.0,
                    "the vehicle to take off and close 50 m on the goto target",
                )

                # offboard set_position_global (REL_HOME); ArduPlane uses only its altitude
                lat2, lon2, _ = (float(x) for x in frame.to_geodetic(1500.0, 2000.0, 200.0))
                rel = PositionGlobalYaw.AltitudeType.REL_HOME
                await off.set_position_global(PositionGlobalYaw(lat2, lon2, 200.0, 0.0, rel))
                await off.start()
                await wait_for(
                    lambda: _true(abs(v.target_up_m - 200.0) < 0.01), 10.0, "the offboard altitude"
                )
                if autopilot == "ardupilot" and kind == "fixed_wing":
                    assert ap.mode.name == "GUIDED" and (v.plan.x_m, v.plan.y_m) == pytest.approx(
                        (0.0, 2000.0), abs=1.0
                    )
                    assert ap.stats.rejected.get("ArduPlane ignores setpoint position", 0) > 0
                else:
                    assert ap.mode.name == ("GUIDED" if autopilot == "ardupilot" else "OFFBOARD")
                    assert (v.plan.x_m, v.plan.y_m) == pytest.approx((1500.0, 2000.0), abs=1.0)
                    await wait_for(
                        lambda: _mode_is(tel, FlightMode.OFFBOARD), 5.0, "MAVSDK flight mode OFFBOARD"
                    )
                    d1 = math.hypot(v.truth().x_m - 1500.0, v.truth().y_m - 2000.0)
                    await wait_for(
                        lambda: _true(math.hypot(v.truth().x_m - 1500.0, v.truth().y_m - 2000.0) < d1 - 20.0),
                        30.0,
                        "the vehicle to close 20 m on the offboard target",
                    )
                await wait_for(
                    lambda: _true(ap.stats.setpoints_accepted > 5), 10.0, "MAVSDK's setpoint stream"
                )
                await off.stop()
            finally:
                fly.cancel()


async def _true(value: bool) -> bool:
    return value


async def _mode_is(tel: TelemetryAsync, mode: FlightMode) -> bool:
    return bool(await tel.flight_mode() == mode)
