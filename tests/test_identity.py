"""Vehicle identity over real UDP on 127.0.0.1: spoofed components, takeovers after a fade, claims made
before the real vehicle boots, floods of fake system ids (companion.service.identity + ingest + router)."""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator
from dataclasses import dataclass
from typing import Any

import pytest
from service_support import FakeVehicle, UdpPeer, free_udp_port, open_peer, wait_for

from companion.commands.options import RunOptions
from companion.mavlink.dialect import mavlink as mav
from companion.profiles import parse_profile
from companion.service.fleet import FleetVehicle
from companion.service.identity import Claims
from companion.service.service import Service

pytestmark = pytest.mark.timeout(90)
ORIGIN = {"lat_deg": 47.397742, "lon_deg": 8.545594, "alt_m": 488.0}
LAT0, LON0 = 473977418, 85455939
NORTH_60KM = 5_400_000  # degE7 of latitude: about 60 km


def _profile() -> Any:
    return parse_profile(
        {
            "name": "identity",
            "origin": ORIGIN,
            "vehicles": [
                {"sysid": 1, "role": "relay"},
                {"sysid": 2, "role": "tracker"},
                {"sysid": 3, "role": "tracker"},
            ],
            "estimator": {"stale_after_s": 5.0},
        }
    )


@dataclass
class Rig:
    svc: Service
    port: int
    run: asyncio.Task[dict[str, Any]]
    peers: list[UdpPeer]

    async def vehicle(self, sysid: int, compid: int = 1, **kw: Any) -> FakeVehicle:
        peer = await open_peer(sysid, compid)
        self.peers.append(peer)
        return FakeVehicle(peer, ("127.0.0.1", self.port), **kw)

    def boot_ms(self, booted_s_ago: float) -> int:
        """A vehicle stamp now, for a vehicle booted ``booted_s_ago`` service seconds ago."""
        return int((booted_s_ago + self.svc.clock.now_s()) * 1000)

    def fix(self, sysid: int) -> Any:
        v = self.svc.fleet.get(sysid)
        return None if v is None else v.fix


async def _rig(pin: bool = False) -> Rig:
    port = free_udp_port()
    opts = RunOptions(
        profile=_profile(), mavlink=[f"udpin:127.0.0.1:{port}"], speedup=10.0, console=False, pin_routes=pin
    )
    svc = Service(opts)
    r = Rig(svc, port, asyncio.create_task(svc.run()), [])
    await wait_for(lambda: svc.started, 10)
    return r


@pytest.fixture
async def rig() -> AsyncIterator[Rig]:
    r = await _rig()
    yield r
    r.svc.stop()
    await asyncio.wait_for(r.run, 30)
    for p in r.peers:
        p.close()


async def fly(
    rig: Rig, v: FakeVehicle, booted_s_ago: float, n: int, lat_e7: int = LAT0, hb: bool = True
) -> None:
    """``n`` positions 0.05 s of wall apart (0.5 s of vehicle time), a HEARTBEAT with every fourth."""
    for k in range(n):
        if hb and k % 4 == 0:
            v.heartbeat()
        v.position(rig.boot_ms(booted_s_ago), lat_e7=lat_e7 + 200 * k, lon_e7=LON0)
        await asyncio.sleep(0.05)


def _addr(p: UdpPeer) -> tuple[str, int]:
    assert p.transport is not None
    host, port = p.transport.get_extra_info("sockname")[:2]
    return (str(host), int(port))


def _routes(rig: Rig, sysid: int) -> list[Any]:
    return [peer for _, peer in rig.svc.router.route(sysid)]


async def test_a_second_component_claiming_the_relay_is_a_conflict_never_merged(rig: Rig) -> None:
    real = await rig.vehicle(1)
    await fly(rig, real, 100.0, 6)
    spoof = await rig.vehicle(1, compid=2)
    ing = rig.svc.ingest
    accepted = ing.counts["positions"]
    await fly(rig, spoof, 100.0, 12, lat_e7=LAT0 + NORTH_60KM)
    assert await wait_for(lambda: ing.counts["identity_conflict"] >= 12)
    assert ing.counts["positions"] == accepted  # not one spoofed fix reached the estimator
    fix = rig.fix(1)
    assert fix is not None and abs(fix.y_m) < 1_000.0
    assert rig.svc.counts["identity_conflict"] == 1  # reported once
    assert _routes(rig, 1) == [_addr(real.peer)]  # commands go to the autopilot only
    # the same trick from the vehicle's own address (a second component on the real link)
    before = ing.counts["identity_conflict"]
    real.peer.codec = type(real.peer.codec)(1, 2)
    await fly(rig, real, 100.0, 4, lat_e7=LAT0 + NORTH_60KM)
    assert await wait_for(lambda: ing.counts["identity_conflict"] >= before + 4)
    assert ing.counts["positions"] == accepted


async def test_a_stranger_cannot_take_a_tracker_over_after_a_fade_but_its_reboot_can(rig: Rig) -> None:
    real = await rig.vehicle(2)
    await fly(rig, real, 100.0, 8)
    ing = rig.svc.ingest
    assert await wait_for(lambda: ing.counts["positions"] >= 8)
    last = rig.fix(2)
    await asyncio.sleep(1.0)  # 10 s of vehicle time: stale
    assert await wait_for(lambda: rig.svc.fleet.get(2).stale)  # type: ignore[union-attr]
    stranger = await rig.vehicle(2)
    await fly(rig, stranger, 5.0, 16, lat_e7=LAT0 + NORTH_60KM)  # a fresh boot, 60 km away
    assert await wait_for(lambda: ing.counts["identity_conflict"] >= 16)
    assert ing.counts["route_moved"] == 0 and _routes(rig, 2) == [_addr(real.peer)]
    assert rig.fix(2) is last
    # the real tracker reboots onto a new source port: boot time reset, HEARTBEAT, continuous position
    rebooted = await rig.vehicle(2)
    await fly(rig, rebooted, 3.0, 10)
    assert await wait_for(lambda: ing.counts["route_moved"] == 1)
    assert _routes(rig, 2) == [_addr(rebooted.peer)]
    assert rig.svc.counts["identity_route_moved"] == 1
    assert await wait_for(lambda: rig.fix(2) is not None and rig.fix(2) is not last)
    assert abs(rig.fix(2).y_m) < 1_000.0


async def test_a_heartbeat_claim_made_before_the_relay_booted_yields_to_the_real_relay(rig: Rig) -> None:
    squatter = await rig.vehicle(1)
    for _ in range(12):  # HEARTBEATs only, for 6 s of vehicle time
        squatter.heartbeat()
        await asyncio.sleep(0.05)
    assert rig.svc.fleet.get(1) is not None and _routes(rig, 1) == [_addr(squatter.peer)]
    real = await rig.vehicle(1)
    await fly(rig, real, 50.0, 8)
    ing = rig.svc.ingest
    assert await wait_for(lambda: ing.counts["route_moved"] == 1)
    assert _routes(rig, 1) == [_addr(real.peer)]
    squatter.heartbeat()
    await fly(rig, real, 50.0, 6)
    assert await wait_for(lambda: rig.fix(1) is not None)
    assert _routes(rig, 1) == [_addr(real.peer)]  # the squatter is now the claimant


async def test_two_hundred_fake_system_ids_are_listed_not_members_and_get_nothing_back(rig: Rig) -> None:
    real = await rig.vehicle(2)
    await fly(rig, real, 100.0, 4)
    flood = await rig.vehicle(10)
    for _ in range(3):
        for sysid in range(10, 210):
            flood.peer.send_raw(
                type(flood.peer.codec)(sysid, 1).encode(
                    mav.MAVLink_heartbeat_message(2, 3, 0, 0, mav.MAV_STATE_ACTIVE, 3)
                ),
                ("127.0.0.1", rig.port),
            )
        await asyncio.sleep(0.2)
    fleet = rig.svc.fleet
    assert await wait_for(lambda: len(fleet.unexpected_ids) == 200)
    assert len(fleet) == 1 and [v.sysid for v in fleet] == [2]
    assert len(fleet.unexpected) <= fleet.max_unexpected
    flood.peer.received.clear()
    await fly(rig, real, 100.0, 20)  # 10 s of vehicle time: ten companion HEARTBEATs
    assert real.peer.of_type("HEARTBEAT")  # the expected vehicle hears the companion ...
    assert flood.peer.received == []  # ... the flood's address hears nothing
    assert rig.svc.counts["identity_unexpected"] >= 1


async def test_pinned_routes_never_move() -> None:
    rig = await _rig(pin=True)
    try:
        real = await rig.vehicle(2)
        await fly(rig, real, 100.0, 8)
        await asyncio.sleep(1.0)
        rebooted = await rig.vehicle(2)
        await fly(rig, rebooted, 3.0, 12)
        ing = rig.svc.ingest
        assert await wait_for(lambda: ing.counts["identity_conflict"] >= 12)
        assert ing.counts["route_moved"] == 0 and _routes(rig, 2) == [_addr(real.peer)]
    finally:
        rig.svc.stop()
        await asyncio.wait_for(rig.run, 30)
        for p in rig.peers:
            p.close()


def test_claims_are_bounded_and_reported_once() -> None:
    claims = Claims(silent_s=5.0, max_claims=8, max_reported=16)
    v = FleetVehicle(2, "tracker", discovered_s=0.0)
    reports = sum(claims.observe(v, ("peer", k), 1.0, heartbeat=True).report for k in range(1000))
    assert reports == 1000 and len(claims) == 8
    assert not claims.observe(v, ("peer", 999), 2.0).report
    assert claims.observe(v, ("peer", 5), 2.0, signed=True).move == "signed"


async def test_a_second_component_that_claimed_the_relay_first_yields_to_the_autopilot(rig: Rig) -> None:
    spoof = await rig.vehicle(1, compid=2)
    await fly(rig, spoof, 100.0, 8, lat_e7=LAT0 + NORTH_60KM)  # before the relay boots, with positions
    assert rig.svc.fleet.get(1) is not None and rig.svc.fleet.get(1).compid == 2  # type: ignore[union-attr]
    real = await rig.vehicle(1)
    await fly(rig, real, 50.0, 8)
    ing = rig.svc.ingest
    assert await wait_for(lambda: ing.counts["route_moved"] == 1)
    assert rig.svc.fleet.get(1).compid == 1  # type: ignore[union-attr]
    assert _routes(rig, 1) == [_addr(real.peer)]
    await fly(rig, spoof, 100.0, 8, lat_e7=LAT0 + NORTH_60KM)
    await fly(rig, real, 50.0, 4)
    assert await wait_for(lambda: rig.fix(1) is not None and abs(rig.fix(1).y_m) < 1_000.0)
    assert ing.counts["route_moved"] == 1  # the spoof cannot take it back
