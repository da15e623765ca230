"""Reboots under reordering, bounded tables keyed by what a peer picks, the receive budget, the jitter proxy.

Correctness only: speed and memory figures come from ``companion bench reliability`` / ``bench soak``.
"""

from __future__ import annotations

import asyncio
import os
import random
from typing import Any

import pytest
from service_support import wait_for

from companion.bench.reliability import undefined_id_frames
from companion.commands.options import RunOptions
from companion.mavlink import fastframe
from companion.mavlink.codec import MavCodec
from companion.mavlink.dialect import mavlink as mav
from companion.mavlink.endpoints import create_endpoint
from companion.mavlink.lossy import LossyEndpoint
from companion.mavlink.memory import MemoryEndpoint
from companion.mavlink.router import Router
from companion.profiles import parse_profile
from companion.service.service import Service
from companion.service.timebase import VehicleTimebase

ORIGIN = {"lat_deg": 47.397742, "lon_deg": 8.545594, "alt_m": 488.0}


def _service(**kw: Any) -> Service:
    p = parse_profile(
        {
            "name": "rel",
            "origin": ORIGIN,
            "vehicles": [{"sysid": 1, "role": "relay"}, {"sysid": 2, "role": "tracker"}],
        }
    )
    return Service(RunOptions(profile=p, mavlink=[], console=False, **kw))


# --- reboots and reordering -------------------------------------------------------------------------------
def _jittered(tb: VehicleTimebase, boot0_s: float, t0_s: float, n: int, rng: random.Random, jitter_s: float,
              rate_hz: float = 5.0) -> list[str]:  # fmt: skip
    """Stamps sent at ``rate_hz`` (vehicle time), each delivered ``U(0, jitter_s)`` late; a HEARTBEAT every
    second arrives the same way. Returns the events."""
    arrivals = []
    for k in range(n):
        sent = t0_s + k / rate_hz
        arrivals.append((sent + rng.uniform(0, jitter_s), "pos", boot0_s + k / rate_hz))
        if k % int(rate_hz) == 0:
            arrivals.append((sent + rng.uniform(0, jitter_s), "hb", 0.0))
    events: list[str] = []
    for t, kind, boot_s in sorted(arrivals):
        if kind == "hb":
            tb.heartbeat(t)
        else:
            events.append(tb.observe(int(boot_s * 1000), t).event)
    return events


def test_jitter_of_five_vehicle_seconds_never_makes_a_reboot() -> None:
    """x25 with 0-200 ms of wall jitter = 0-5 s of vehicle time, with 5 % duplicates: no reboot at all."""
    rng = random.Random(1)
    tb = VehicleTimebase(reboot_backstep_s=1.0, resync_s=6.25, confirm_s=7.5)
    events = _jittered(tb, 3600.0, 0.0, 20_000, rng, 5.0)
    assert tb.boots == 0 and "reboot" not in events
    assert events.count("ok") > 1_000  # fresh stamps keep being used
    assert "pending" in events  # late stamps were seen, and only dropped


def test_a_real_reboot_under_the_same_jitter_is_confirmed_once() -> None:
    rng = random.Random(2)
    tb = VehicleTimebase(reboot_backstep_s=1.0, resync_s=6.25, confirm_s=7.5)
    _jittered(tb, 3600.0, 0.0, 2_000, rng, 5.0)  # 400 s of flight
    events = _jittered(tb, 2.0, 420.0, 500, rng, 5.0)  # rebooted: the clock starts again near zero
    assert events.count("reboot") == 1 and tb.boots == 1
    assert tb.offset_s == pytest.approx(418.0, abs=5.5)


def test_a_reset_without_a_heartbeat_is_not_a_reboot() -> None:
    tb = VehicleTimebase(reboot_backstep_s=1.0)
    for k in range(10):
        tb.observe(60_000 + 200 * k, 0.2 * k)
    events = [tb.observe(500 + 200 * k, 2.2 + 0.2 * k).event for k in range(10)]
    assert set(events) == {"pending"} and tb.boots == 0


# --- bounded state ----------------------------------------------------------------------------------------
def test_the_fast_frame_cache_ignores_undefined_ids() -> None:
    before = len(fastframe._plans)
    for f in undefined_id_frames(5_000):
        assert fastframe.decode_frame(f) is None
    assert len(fastframe._plans) <= max(before, len(mav.mavlink_map))
    assert all(mid in mav.mavlink_map for mid in fastframe._plans)


def test_the_router_table_is_bounded_and_keeps_the_profiles_vehicles() -> None:
    ep = create_endpoint("udpin:127.0.0.1:0")
    r = Router(max_routes=64)
    r.protected = {1}
    r.observe(1, 1, ep, ("127.0.0.1", 1))
    for sysid in range(2, 256):
        for comp in range(4):
            r.observe(sysid, comp, ep, ("127.0.0.1", 1000 + sysid))
    assert r.route_count() <= 64 and r.stats.evicted > 0
    assert r.where(1, 1) == [(ep, ("127.0.0.1", 1))]


def test_undeclared_ids_are_quiet_in_broadcasts() -> None:
    a, _b = MemoryEndpoint.pair("a", "b")
    r = Router()
    r.observe(2, 1, a, "vehicle")
    r.observe(77, 1, a, "stranger")
    r.quiet.add(77)
    peers = [p for _, p in r.route(0)]
    assert "vehicle" in peers and "stranger" not in peers


# --- the receive budget -----------------------------------------------------------------------------------
def _frames(sysid: int, n: int) -> bytes:
    c = MavCodec(sysid, 1)
    hb = mav.MAVLink_heartbeat_message(
        mav.MAV_TYPE_FIXED_WING, mav.MAV_AUTOPILOT_ARDUPILOTMEGA, 129, 15, 4, 3
    )
    return b"".join(c.encode(hb) for _ in range(n))


def test_a_garbage_burst_is_shed_but_a_vehicles_multi_frame_datagrams_never_are() -> None:
    svc = _service()
    ing = svc.ingest
    ing.budget.rates = None  # the parsing budget alone (the per-source rates: test_ingest_budget.py)
    ep = create_endpoint("udpin:127.0.0.1:0")
    vehicle, stranger = ("127.0.0.1", 5001), ("127.0.0.1", 6001)
    ing.receive(ep, _frames(2, 1), vehicle)  # discovered: its address is trusted from now on
    rng = random.Random(3)
    for _ in range(3_000):  # 4 MB of garbage, then a vehicle datagram, interleaved
        ing.receive(ep, rng.randbytes(1400), stranger)
        ing.receive(ep, _frames(2, 4), vehicle)
    assert ing.counts["shed_datagrams"] > 0
    assert ing.by_type["HEARTBEAT"] == 1 + 3_000 * 4  # every vehicle frame was parsed
    before = ing.by_type["HEARTBEAT"]
    ing.receive(ep, rng.randbytes(1400), stranger)
    ing.receive(ep, _frames(9, 3), ("127.0.0.1", 7001))  # whole frames from a stranger: parsed
    assert ing.by_type["HEARTBEAT"] == before + 3
    big = os.urandom(20_000)
    shed = ing.counts["shed_datagrams"]
    ing.receive(ep, big, stranger)
    assert ing.counts["shed_datagrams"] == shed + 1  # over 16 KiB: never parsed


# --- the jitter proxy -------------------------------------------------------------------------------------
async def test_the_jitter_proxy_delays_reorders_duplicates_and_drops() -> None:
    a, b = MemoryEndpoint.pair("a", "b")
    got: list[bytes] = []
    lossy = LossyEndpoint(a, drop=0.1, duplicate=0.05, reorder=0.1, jitter_s=0.05, seed=4, tx=False)
    await lossy.start(lambda d, _p: got.append(d))
    await b.start(lambda d, _p: None)
    sent = [k.to_bytes(4, "big") for k in range(500)]
    for d in sent:
        b.send(d)
    assert await wait_for(lambda: lossy.faults.passed >= 500 - lossy.faults.dropped - 5, 10)
    await asyncio.sleep(0.2)
    order = [int.from_bytes(d, "big") for d in got]
    assert len(set(order)) == 500 - lossy.faults.dropped
    assert order != sorted(order)  # reordered by the jitter
    assert len(order) > len(set(order))  # duplicates
    assert lossy.faults.dropped > 20
    await lossy.close()
    await b.close()


def test_codec_error_reasons_are_a_bounded_table() -> None:
    from companion.mavlink.codec import MAX_REASONS, CodecStats

    st, total = CodecStats(), CodecStats()
    for k in range(10_000):
        st.count(f"invalid MAVLink message length. Got {k} expected 9")
    for _ in range(3):
        total.add(st)
    assert len(st.by_reason) <= MAX_REASONS + 1 and len(total.by_reason) <= MAX_REASONS + 1
    assert sum(st.by_reason.values()) == 10_000 and st.by_reason["other"] == 10_000 - MAX_REASONS


def test_a_second_component_of_a_bound_vehicle_is_not_broadcast_to() -> None:
    a, _b = MemoryEndpoint.pair("a", "b")
    r = Router()
    r.observe(1, 1, a, "autopilot")
    r.observe(1, 2, a, "spoof")
    r.bind(1, 1)
    peers = [p for _, p in r.route(0)]
    assert "autopilot" in peers and "spoof" not in peers
    r.observe(1, 2, a, "autopilot")  # a real second component beside the autopilot: its address is kept
    assert "autopilot" in [p for _, p in r.route(0)]
