"""Router over real UDP sockets on 127.0.0.1: vehicles sharing one udpin endpoint, broadcast, conflicts."""

from __future__ import annotations

import asyncio
import logging
from dataclasses import dataclass, field

import pytest
from mavlink_support import wait_for

from companion.mavlink.codec import MavCodec, PeerCodecs
from companion.mavlink.dialect import MAVLinkMessage, mavlink
from companion.mavlink.endpoints import (
    Address,
    Endpoint,
    EndpointSpec,
    EndpointStats,
    Sink,
    UdpInEndpoint,
    open_endpoint,
)
from companion.mavlink.router import Router


@dataclass
class Vehicle:
    """A udpout 'vehicle' with its own source port, sending as ``sysid`` and recording what it receives."""

    sysid: int
    endpoint: Endpoint
    codec: MavCodec
    inbox: list[MAVLinkMessage] = field(default_factory=list)

    def heartbeat(self) -> None:
        self.endpoint.send(self.codec.encode(mavlink.MAVLink_heartbeat_message(1, 3, 0, 0, 4, 3)))


class Service:
    """The service side: one udpin endpoint, per-peer codecs, and the router observing every message."""

    def __init__(self, router: Router) -> None:
        self.router = router
        self.codecs = PeerCodecs(255, 190)
        self.codec = MavCodec(255, 190)
        self.endpoint: Endpoint | None = None
        self.seen: list[tuple[int, Address]] = []

    def sink(self, data: bytes, peer: Address) -> None:
        assert self.endpoint is not None
        for msg in self.codecs.decode(data, peer):
            self.router.observe_message(msg, self.endpoint, peer)
            self.seen.append((msg.get_srcSystem(), peer))

    def command(self, target: int) -> int:
        msg = mavlink.MAVLink_command_long_message(target, 0, 512, 0, 33, 0, 0, 0, 0, 0, 0)
        return self.router.send(self.codec.encode(msg), target)


async def start_vehicle(port: int, sysid: int) -> Vehicle:
    inbox: list[MAVLinkMessage] = []
    rx = MavCodec(sysid, 1)
    endpoint = await open_endpoint(f"udpout:127.0.0.1:{port}", lambda d, p: inbox.extend(rx.decode(d)))
    return Vehicle(sysid, endpoint, MavCodec(sysid, 1), inbox)


async def fleet(router: Router, sysids: list[int]) -> tuple[Service, list[Vehicle]]:
    service = Service(router)
    service.endpoint = await open_endpoint("udpin:127.0.0.1:0", service.sink)
    assert isinstance(service.endpoint, UdpInEndpoint) and service.endpoint.local_address is not None
    port = service.endpoint.local_address[1]
    vehicles = [await start_vehicle(port, s) for s in sysids]
    for v in vehicles:
        v.heartbeat()
    await wait_for(lambda: len(service.seen) == len(vehicles))
    return service, vehicles


async def close_all(service: Service, vehicles: list[Vehicle]) -> None:
    for v in vehicles:
        await v.endpoint.close()
    assert service.endpoint is not None
    await service.endpoint.close()


def commands(v: Vehicle) -> list[int]:
    return [m.target_system for m in v.inbox if m.get_type() == "COMMAND_LONG"]


async def test_vehicles_sharing_one_udpin_endpoint_get_only_their_own_commands() -> None:
    service, (v1, v2) = await fleet(Router(), [1, 2])
    try:
        assert {s for s, _ in service.seen} == {1, 2}
        assert service.seen[0][1] != service.seen[1][1]  # different source ports, same endpoint
        for _ in range(3):
            assert service.command(2) == 1
        assert service.command(1) == 1
        v2.heartbeat()  # v2 spoke last: its route must not capture commands for v1
        await wait_for(lambda: len(service.seen) == 3)
        assert service.command(1) == 1
        await wait_for(lambda: len(commands(v1)) == 2 and len(commands(v2)) == 3)
        await asyncio.sleep(0.05)
        assert commands(v1) == [1, 1] and commands(v2) == [2, 2, 2]
        assert service.router.stats.conflicts == 0
    finally:
        await close_all(service, [v1, v2])


async def test_broadcast_reaches_every_vehicle_and_unknown_target_none() -> None:
    service, vehicles = await fleet(Router(), [1, 2, 3])
    try:
        assert service.command(0) == 3
        assert service.command(9) == 0
        assert service.router.stats.unroutable == 1
        await wait_for(lambda: all(commands(v) == [0] for v in vehicles))
    finally:
        await close_all(service, vehicles)


async def test_forward_goes_to_the_target_and_never_back_to_the_source() -> None:
    router = Router()
    service, (v1, v2) = await fleet(router, [1, 2])
    gcs_inbox: list[MAVLinkMessage] = []
    gcs_codec = MavCodec(255, 190)
    gcs_server = await open_endpoint("udpin:127.0.0.1:0", lambda d, p: gcs_inbox.extend(gcs_codec.decode(d)))
    assert isinstance(gcs_server, UdpInEndpoint) and gcs_server.local_address is not None
    gcs_link = await open_endpoint(f"udpout:127.0.0.1:{gcs_server.local_address[1]}", lambda d, p: None)
    router.add_endpoint(gcs_link)  # a GCS no system has been heard on yet still gets broadcasts
    try:
        assert service.endpoint is not None
        hb = service.codecs.decode(v1.codec.encode(mavlink.MAVLink_heartbeat_message(1, 3, 0, 0, 4, 3)), "x")[
            0
        ]
        source = router.where(1)[0]
        assert router.forward(hb, source) == 2  # v2 and the GCS, not v1
        cmd = mavlink.MAVLink_command_long_message(2, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
        from_gcs = MavCodec(255, 190).decode(MavCodec(250, 190).encode(cmd))[0]
        assert router.forward(from_gcs, (gcs_link, gcs_link.peers()[0])) == 1  # only v2
        await wait_for(lambda: len(gcs_inbox) == 1 and len(v2.inbox) == 2)
        await asyncio.sleep(0.05)
        assert [m.get_type() for m in v1.inbox] == []
        assert [m.get_type() for m in v2.inbox] == ["HEARTBEAT", "COMMAND_LONG"]
        assert gcs_inbox[0].get_srcSystem() == 1
    finally:
        await gcs_link.close()
        await gcs_server.close()
        await close_all(service, [v1, v2])


async def test_second_address_claiming_a_live_sysid_is_a_conflict(caplog: pytest.LogCaptureFixture) -> None:
    service, (v1, v2) = await fleet(Router(conflict_window_s=30.0), [1, 2])
    assert isinstance(service.endpoint, UdpInEndpoint) and service.endpoint.local_address is not None
    port = service.endpoint.local_address[1]
    impostor = await start_vehicle(port, 1)  # same sysid as v1, another source port
    try:
        with caplog.at_level(logging.WARNING, logger="companion.mavlink"):
            impostor.heartbeat()
            await wait_for(lambda: len(service.seen) == 3)
        router = service.router
        assert router.stats.conflicts == 1
        (conflict,) = router.conflicts
        assert conflict.system_id == 1 and conflict.component_id == 1
        assert conflict.known != conflict.claimant
        assert "system id conflict: system 1" in caplog.text
        # "latest" (mavlink-router) policy: the route follows the latest sender
        assert service.command(1) == 1
        await wait_for(lambda: commands(impostor) == [1])
        assert commands(v1) == []
    finally:
        await close_all(service, [v1, v2, impostor])


class FakeEndpoint:
    """Just enough of an Endpoint for table logic with an injected clock."""

    def __init__(self, url: str) -> None:
        self._spec = EndpointSpec(url=url, kind="memory", device=url)
        self._stats = EndpointStats()
        self.sent: list[tuple[bytes, Address | None]] = []

    @property
    def spec(self) -> EndpointSpec:
        return self._spec

    @property
    def stats(self) -> EndpointStats:
        return self._stats

    async def start(self, sink: Sink) -> None:
        pass

    def send(self, data: bytes, peer: Address | None = None) -> bool:
        self.sent.append((data, peer))
        return True

    def peers(self) -> list[Address]:
        return []

    async def close(self) -> None:
        pass


def test_keep_policy_and_moves_on_injected_time() -> None:
    t = [0.0]
    ep = FakeEndpoint("udpin:0.0.0.0:14540")
    keep = Router(conflict_window_s=5.0, on_conflict="keep", now=lambda: t[0])
    a, b, c = ("10.0.0.1", 1000), ("10.0.0.2", 1000), ("10.0.0.3", 1000)
    assert keep.observe(1, 1, ep, a) is None
    t[0] = 1.0
    assert keep.observe(1, 1, ep, b) is not None  # a is alive: conflict, a keeps the route
    assert keep.where(1) == [(ep, a)]
    t[0] = 10.0  # a silent for 9 s > window: b's claim is now a move
    assert keep.observe(1, 1, ep, b) is None
    assert keep.where(1) == [(ep, b)] and keep.stats.moves == 1 and keep.stats.conflicts == 1
    # another component of the same system at another address is not a conflict (companion computer)
    assert keep.observe(1, 191, ep, c) is None
    assert sorted(p for _, p in keep.route(1)) == [b, c]
    assert keep.route(1, 191) == [(ep, c)]
    assert keep.route(1, 42) == keep.route(1)  # unknown component of a known system: all of them
    assert keep.observe(0, 0, ep, a) is None and keep.stats.ignored == 1
    assert keep.systems() == [1]
