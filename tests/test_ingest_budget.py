"""The receive budget (companion.service.receive_budget): the per-source rate budget (token buckets, the
strangers' pool, the bounded source table) and garbage on stream transports (TCP, serial) under the same
parsing budget as UDP's - unit tests of the buckets, then the service over real loopback sockets and a pty.

Correctness only: the burst figure comes from ``companion bench reliability``.
"""

from __future__ import annotations

import asyncio
import os
import random
import time
from collections import Counter
from collections.abc import AsyncIterator
from dataclasses import dataclass
from typing import Any

import pytest
from conftest import free_udp_port
from service_support import FakeVehicle, open_peer, wait_for

from companion.commands.options import RunOptions
from companion.mavlink.codec import MavCodec
from companion.mavlink.dialect import mavlink as mav
from companion.mavlink.endpoints import create_endpoint
from companion.mavlink.memory import MemoryEndpoint
from companion.profiles import parse_profile
from companion.service.receive_budget import ReceiveBudget, SourceRates
from companion.service.service import Service

pytestmark = pytest.mark.timeout(120)
ORIGIN = {"lat_deg": 47.397742, "lon_deg": 8.545594, "alt_m": 488.0}
HUGE = 1e12  # bytes: a bucket that never runs dry


def _budget(**rates: Any) -> tuple[ReceiveBudget, Counter[str]]:
    counts: Counter[str] = Counter()
    b = ReceiveBudget(counts, lambda *_a: None)
    kw: dict[str, Any] = dict(
        source_bytes_s=HUGE, source_burst_bytes=HUGE, strangers_bytes_s=HUGE, strangers_burst_bytes=HUGE,
        overhead_bytes=0,
    )  # fmt: skip
    kw.update(rates)
    b.rates = SourceRates(**kw)
    return b, counts


# --- the buckets (pure: times given) ----------------------------------------------------------------------
def test_a_source_over_its_rate_is_dropped_newest_and_refills_with_wall_time() -> None:
    b, counts = _budget(source_bytes_s=1000.0, source_burst_bytes=1000.0)
    src, other = (1, ("127.0.0.1", 9)), (1, ("127.0.0.1", 10))
    assert [b.take(src, 0.0, 100, True) for _ in range(12)] == [""] * 10 + ["source"] * 2
    assert counts["rate_limited"] == 2 and counts["rate_limited_bytes"] == 200
    assert b.take(src, 0.1, 100, True) == ""  # 0.1 s refilled 100 bytes
    assert b.take(src, 0.1, 100, True) == "source"
    assert b.take(other, 0.1, 100, True) == ""  # another address has its own bucket
    assert b.take(src, 100.0, 100, True) == ""  # a full bucket holds the burst, no more
    assert [b.take(src, 100.0, 100, True) for _ in range(10)].count("") == 9


def test_the_overhead_charges_every_datagram_whatever_its_size() -> None:
    b, _ = _budget(source_bytes_s=1000.0, source_burst_bytes=1000.0, overhead_bytes=64)
    src = (1, "a")
    assert [b.take(src, 0.0, 0, True) for _ in range(16)].count("") == 15  # 15 * 64 = 960 <= 1000


def test_the_strangers_pool_caps_a_flood_spread_over_addresses_but_not_gcs_links() -> None:
    b, counts = _budget(strangers_bytes_s=1000.0, strangers_burst_bytes=1000.0)
    got = [b.take((1, ("10.0.0.1", port)), 0.0, 100, True) for port in range(20)]
    assert got == [""] * 10 + ["strangers"] * 10
    assert b.take((2, ("127.0.0.1", 14550)), 0.0, 100, False) == ""  # a GCS link: its own bucket only
    assert counts["rate_limited"] == 10


def test_the_source_table_is_bounded_oldest_created_first() -> None:
    b, counts = _budget(max_sources=8)
    for port in range(100):
        b.take((1, ("10.0.0.1", port)), 0.0, 10, True)
    assert b.sources() == 8 and counts["rate_sources_evicted"] == 92


def test_no_rates_no_limit() -> None:
    b, counts = _budget()
    b.rates = None
    assert all(b.take((1, "a"), 0.0, 10**9, True) == "" for _ in range(100))
    assert counts["rate_limited"] == 0


# --- the garbage charge (one parse; the budget's own clock is perf_counter) ------------------------------
def test_parse_charged_charges_garbage_but_not_whole_frames() -> None:
    b, _ = _budget()
    tx = MavCodec(2, 1)
    frames = _hb(tx) + _hb(tx)
    for datagram in (True, False):  # a fresh codec for each parse: nothing carries over
        t0 = time.perf_counter() - 1.0  # a second ago: a charge would be >= 1 s
        msgs, t_done = b.parse_charged(MavCodec(1, 1), frames, t0, datagram=datagram)
        assert len(msgs) == 2 and t_done >= t0 + 1.0 and b.spent_s == 0.0
        junk = random.Random(1).randbytes(300)
        msgs, t_done = b.parse_charged(MavCodec(1, 1), junk, t0, datagram=datagram)
        assert msgs == [] and b.spent_s == t_done - t0
        msgs, _ = b.parse_charged(MavCodec(1, 1), b"\x00" * 20 + frames, t_done, datagram=datagram)
        assert len(msgs) == 2 and b.spent_s > t_done - t0  # messages, but bad data on the way: charged
        b.spent_s = 0.0


def test_parse_charged_decodes_a_datagram_alone_and_a_stream_piece_in_sequence() -> None:
    b, _ = _budget()
    frame = _hb(MavCodec(2, 1))
    half = len(frame) // 2
    for datagram, want in ((True, 0), (False, 1)):  # a frame never spans datagrams
        rx = MavCodec(1, 1)
        assert b.parse_charged(rx, frame[:half], time.perf_counter(), datagram=datagram)[0] == []
        assert len(b.parse_charged(rx, frame[half:], time.perf_counter(), datagram=datagram)[0]) == want


def test_ingest_charges_a_strangers_garbage_datagram_then_sheds_once_spent() -> None:
    svc = Service(RunOptions(profile=_profile(), mavlink=[], console=False))
    ing, budget = svc.ingest, svc.ingest.budget
    budget.rates = None  # the parsing budget alone
    budget.window_s = 1e9  # one window for the whole test: nothing resets what was spent
    udp = create_endpoint("udpin:127.0.0.1:0")
    stranger, c = ("127.0.0.1", 9), MavCodec(77, 1)
    ing.receive(udp, _hb(c, mav.MAV_TYPE_QUADROTOR) * 2, stranger)  # whole frames: parsed, not charged
    assert ing.by_type["HEARTBEAT"] == 2 and budget.spent_s == 0.0
    garbage = random.Random(2).randbytes(1400)
    ing.receive(udp, garbage, stranger)
    assert budget.spent_s > 0.0 and ing.counts["shed_datagrams"] == 0
    budget.budget_s = budget.spent_s  # spent: the next garbage is shed unparsed, whole frames still parsed
    ing.receive(udp, garbage, stranger)
    assert ing.counts["shed_datagrams"] == 1 and ing.counts["shed_bytes"] == 1400
    ing.receive(udp, _hb(c, mav.MAV_TYPE_QUADROTOR) * 2, stranger)
    assert ing.by_type["HEARTBEAT"] == 4


# --- the service over loopback -----------------------------------------------------------------------------
def _profile() -> Any:
    return parse_profile(
        {
            "name": "budget",
            "origin": ORIGIN,
            "vehicles": [{"sysid": 1, "role": "relay"}, {"sysid": 2, "role": "tracker"}],
            "estimator": {"stale_after_s": 30.0},
        }
    )


@dataclass
class Rig:
    svc: Service
    run: asyncio.Task[dict[str, Any]]


@pytest.fixture
async def rig_factory() -> AsyncIterator[Any]:
    rigs: list[Rig] = []

    async def make(*urls: str) -> Rig:
        svc = Service(RunOptions(profile=_profile(), mavlink=list(urls), speedup=5.0, console=False))
        r = Rig(svc, asyncio.create_task(svc.run()))
        rigs.append(r)
        assert await wait_for(lambda: svc.started, 30)
        return r

    yield make
    for r in rigs:
        r.svc.stop()
        await asyncio.wait_for(r.run, 60)


def _local(svc: Service, kind: str) -> tuple[str, int]:
    ep = next(e for e in svc.links.of_kind("fleet") if e.spec.kind == kind)
    addr = getattr(ep, "local_address", None)
    assert addr is not None
    return (str(addr[0]), int(addr[1]))


def _hb(codec: MavCodec, sysid_type: int = mav.MAV_TYPE_FIXED_WING) -> bytes:
    return codec.encode(
        mav.MAVLink_heartbeat_message(sysid_type, mav.MAV_AUTOPILOT_ARDUPILOTMEGA, 129, 0, 4, 3)
    )


def _stamp(svc: Service) -> int:
    """time_boot_ms now of a vehicle booted 60 s before the service started."""
    return int((svc.clock.now_s() + 60.0) * 1000)


def _gpi(codec: MavCodec, boot_ms: int, k: int) -> bytes:
    return codec.encode(
        mav.MAVLink_global_position_int_message(boot_ms, 473977418 + 100 * k, 85455939, 1_488_000, 1_000_000,
                                                0, 300, 0, 9000)
    )  # fmt: skip


async def test_a_udp_flooder_is_rate_limited_while_the_vehicles_stream_is_not(rig_factory: Any) -> None:
    rig: Rig = await rig_factory(f"udpin:127.0.0.1:{free_udp_port()}")
    svc = rig.svc
    budget = svc.ingest.budget
    budget.rates = SourceRates(source_bytes_s=2_000.0, source_burst_bytes=4_000.0, strangers_bytes_s=HUGE,
                               strangers_burst_bytes=HUGE)  # fmt: skip
    target = _local(svc, "udpin")
    vehicle, flooder = await open_peer(2), await open_peer(77)
    try:
        v = FakeVehicle(vehicle, target)
        v.heartbeat()
        n = 100
        for k in range(n):  # 100 positions from the vehicle, 30 flood datagrams between each two
            for _ in range(30):
                flooder.send(mav.MAVLink_heartbeat_message(mav.MAV_TYPE_QUADROTOR, 3, 129, 0, 4, 3), target)
            v.position(_stamp(svc), lat_e7=473977418 + 100 * k)
            await asyncio.sleep(0.005)
        assert await wait_for(lambda: svc.ingest.counts["positions"] == n, 30), svc.ingest.counts
        counts = svc.ingest.counts
        assert (
            counts["rate_limited"] > n * 30 // 2
        )  # most of the flood: 3,000 x 85 bytes against 4 kB + 2 kB/s
        assert counts["rate_limited_bytes"] >= counts["rate_limited"] * 21
        assert svc.ingest.by_type["HEARTBEAT"] < 1 + n * 30 // 2  # what was parsed of it
    finally:
        vehicle.close()
        flooder.close()


async def _tcp_client(addr: tuple[str, int]) -> tuple[asyncio.StreamReader, asyncio.StreamWriter]:
    return await asyncio.open_connection(*addr)


async def test_a_tcp_flooder_is_rate_limited_and_its_garbage_shed_under_the_budget(rig_factory: Any) -> None:
    rig: Rig = await rig_factory("tcpin:127.0.0.1:0")
    svc = rig.svc
    budget = svc.ingest.budget
    budget.budget_s = 1e-6  # one piece of garbage per 50 ms window
    addr = _local(svc, "tcpin")
    _r1, stranger = await _tcp_client(addr)
    _r2, vehicle = await _tcp_client(addr)
    vc = MavCodec(2, 1)
    try:
        vehicle.write(_hb(vc))
        await vehicle.drain()
        assert await wait_for(lambda: svc.ingest.by_type["HEARTBEAT"] >= 1, 30)
        rng = random.Random(5)
        n = 60
        for k in range(n):  # 64 kB of garbage from the stranger between each two vehicle positions
            stranger.write(rng.randbytes(65_536))
            vehicle.write(_gpi(vc, _stamp(svc), k))
            await asyncio.gather(stranger.drain(), vehicle.drain())
            await asyncio.sleep(0.01)
        assert await wait_for(lambda: svc.ingest.counts["positions"] == n, 30), svc.ingest.counts
        counts = svc.ingest.counts
        assert counts["shed_datagrams"] > 0 or counts["rate_limited"] > 0
        assert counts["shed_bytes"] + counts["rate_limited_bytes"] > n * 65_536 // 2
        # the per-source rate alone, budget off: the same stranger is dropped unparsed
        budget.budget_s, before = 1.0, counts["rate_limited"]
        budget.rates = SourceRates(source_bytes_s=1_000.0, source_burst_bytes=1_000.0)
        for _ in range(20):
            stranger.write(rng.randbytes(4096))
            await stranger.drain()
            await asyncio.sleep(0.005)
        assert await wait_for(lambda: counts["rate_limited"] > before, 30)
    finally:
        stranger.close()
        vehicle.close()


async def test_garbage_on_a_serial_line_is_shed_until_the_vehicle_is_known_then_never(
    rig_factory: Any,
) -> None:
    master, slave = os.openpty()
    path = os.ttyname(slave)
    os.set_blocking(master, False)
    try:
        rig: Rig = await rig_factory(f"serial:{path}:115200")
        svc = rig.svc
        budget = svc.ingest.budget
        budget.rates = None  # the parsing budget alone (a serial line has one source: the device)
        budget.budget_s = 1e-6
        rng = random.Random(6)

        async def write(data: bytes) -> None:
            view = memoryview(data)
            while view:
                try:
                    n = os.write(master, view[:4096])
                except BlockingIOError:
                    await asyncio.sleep(0.002)
                    continue
                view = view[n:]
                await asyncio.sleep(0)

        counts = svc.ingest.counts
        for _ in range(20):  # 20 x 16 kB of line noise before the vehicle is known
            await write(rng.randbytes(16_384))
            await asyncio.sleep(0.01)
        assert await wait_for(lambda: counts["shed_datagrams"] > 0, 30), counts
        vc = MavCodec(2, 1)
        k = 0
        while counts["positions"] < 3 and k < 500:  # frames only, until the vehicle is known (trusted)
            await write(_hb(vc) + _gpi(vc, _stamp(svc), k))
            k += 1
            await asyncio.sleep(0.02)
        assert counts["positions"] >= 3
        shed, positions = counts["shed_datagrams"], counts["positions"]
        for j in range(30):  # now noise between frames: all parsed, nothing shed
            await write(rng.randbytes(2_000) + _gpi(vc, _stamp(svc), k + j))
            await asyncio.sleep(0.01)
        assert await wait_for(lambda: counts["positions"] >= positions + 25, 30), counts
        assert counts["shed_datagrams"] == shed
    finally:
        os.close(master)
        os.close(slave)


def test_memory_links_are_never_rate_limited() -> None:
    svc = Service(RunOptions(profile=_profile(), mavlink=[], console=False))
    ing = svc.ingest
    ing.budget.rates = SourceRates(source_bytes_s=1.0, source_burst_bytes=1.0, strangers_bytes_s=1.0,
                                   strangers_burst_bytes=1.0)  # fmt: skip
    mem, _other = MemoryEndpoint.pair("a", "b")
    udp = create_endpoint("udpin:127.0.0.1:0")
    c = MavCodec(77, 1)
    for _ in range(50):
        ing.receive(mem, _hb(c, mav.MAV_TYPE_QUADROTOR), "stranger")
    assert ing.counts["rate_limited"] == 0 and ing.by_type["HEARTBEAT"] == 50
    for _ in range(50):
        ing.receive(udp, _hb(c, mav.MAV_TYPE_QUADROTOR), ("127.0.0.1", 9))
    assert ing.counts["rate_limited"] == 50  # the first one is over 1 byte already
