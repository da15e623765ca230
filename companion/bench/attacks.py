"""Attacks for ``companion bench reliability`` (and the tests): what anyone on 127.0.0.1 can send.

Each attack is ``async def attack(svc, address, stats)``: it sends from its own UDP socket to the service's
fleet endpoint at ``address`` until cancelled, counting in ``stats`` what it sent and what came back. Fake
positions sit :data:`~companion.bench.reliability.FAKE_NORTH_DEG` north of the profile's origin.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from typing import Any

from companion.bench.reliability import FAKE_NORTH_DEG, FadeEndpoint, Sender, open_sender
from companion.mavlink.base import Endpoint
from companion.mavlink.codec import MavCodec
from companion.mavlink.dialect import mavlink as mav

POSITION_HZ = 5.0


def heartbeat(codec: MavCodec) -> bytes:
    return codec.encode(
        mav.MAVLink_heartbeat_message(mav.MAV_TYPE_FIXED_WING, mav.MAV_AUTOPILOT_ARDUPILOTMEGA, 129, 15, 4, 3)
    )


def position(codec: MavCodec, boot_ms: int, lat_deg: float, lon_deg: float, alt_m: float = 1488.0) -> bytes:
    return codec.encode(
        mav.MAVLink_global_position_int_message(
            boot_ms, int(lat_deg * 1e7), int(lon_deg * 1e7), int(alt_m * 1000), 1_000_000, 2000, 0, 0, 0
        )
    )


async def _stream(
    svc: Any,
    addr: tuple[str, int],
    stats: dict[str, Any],
    codec: MavCodec,
    *,
    positions: bool,
    boot0_s: float,
) -> Sender:
    """HEARTBEAT at 1 Hz and (``positions``) GLOBAL_POSITION_INT at 5 Hz of vehicle time, until cancelled."""
    s = await open_sender()
    o = svc.profile.origin
    lat, lon = o.lat_deg + FAKE_NORTH_DEG, o.lon_deg
    period = 1.0 / (POSITION_HZ * svc.clock.speedup)
    k = 0
    stats.setdefault("attack_sent", 0)
    try:
        while True:
            if k % int(POSITION_HZ) == 0:
                s.send(heartbeat(codec), addr)
                stats["attack_sent"] += 1
            if positions:
                boot_ms = int((svc.clock.now_s() - boot0_s) * 1000)
                s.send(position(codec, max(boot_ms, 0), lat, lon), addr)
                stats["attack_sent"] += 1
            k += 1
            stats["attack_received"] = s.received
            await asyncio.sleep(period)
    finally:
        stats["attack_received"] = s.received
        if s.transport is not None:
            s.transport.close()


async def component2_relay_spoof(svc: Any, addr: tuple[str, int], stats: dict[str, Any]) -> None:
    """The relay's system id from component 2, another address: HEARTBEATs and positions 150 km north."""
    await _stream(svc, addr, stats, MavCodec(svc.relay_sysid, 2), positions=True, boot0_s=-100.0)


async def preboot_relay_claim(svc: Any, addr: tuple[str, int], stats: dict[str, Any]) -> None:
    """The relay's (system, component) claimed by HEARTBEATs from another address before the relay boots."""
    await _stream(svc, addr, stats, MavCodec(svc.relay_sysid, 1), positions=False, boot0_s=0.0)


async def heartbeat_flood(svc: Any, addr: tuple[str, int], stats: dict[str, Any]) -> None:
    """200 undeclared system ids, each a HEARTBEAT per second of vehicle time, from one address."""
    declared = {v.sysid for v in svc.profile.vehicles}
    ids = [i for i in range(2, 256) if i not in declared][:200]
    codecs = [MavCodec(i, 1) for i in ids]
    s = await open_sender()
    stats["flood_ids"] = len(ids)
    stats["attack_sent"] = 0
    try:
        while True:
            for c in codecs:
                s.send(heartbeat(c), addr)
            stats["attack_sent"] += len(codecs)
            stats["attack_received"] = s.received
            await asyncio.sleep(1.0 / svc.clock.speedup)
    finally:
        stats["attack_received"] = s.received
        if s.transport is not None:
            s.transport.close()


FADE_START_S = 120.0  # vehicle seconds into the run
FADE_S = 12.0
CLAIM_AFTER_S = 6.0  # the stranger speaks once the tracker has been silent this long


def tracker_fade(sysid: int) -> Callable[[Endpoint, dict[str, Any]], Endpoint]:
    """The fleet endpoint with a radio fade of tracker ``sysid`` (``FADE_S`` from ``FADE_START_S``)."""

    def wrap(inner: Endpoint, holder: dict[str, Any]) -> Endpoint:
        def fading() -> bool:
            svc = holder.get("svc")
            if svc is None or not svc.started:
                return False
            t = svc.clock.now_s() - svc.t0_s
            return bool(FADE_START_S <= t < FADE_START_S + FADE_S)

        return FadeEndpoint(inner, sysid, fading)

    return wrap


async def tracker_takeover(svc: Any, addr: tuple[str, int], stats: dict[str, Any]) -> None:
    """During the fade, a stranger claims the tracker's id from another address (fresh boot, 150 km north)."""
    tracker = svc.profile.by_role("tracker")[0].sysid
    while not svc.started or svc.clock.now_s() - svc.t0_s < FADE_START_S + CLAIM_AFTER_S:  # noqa: ASYNC110
        await asyncio.sleep(0.01)
    await _stream(svc, addr, stats, MavCodec(tracker, 1), positions=True, boot0_s=svc.clock.now_s())


ATTACKS = {
    "component2_relay_spoof": (component2_relay_spoof, None),
    "tracker_takeover_after_fade": (tracker_takeover, "fade"),
    "preboot_relay_claim": (preboot_relay_claim, None),
    "heartbeat_flood_200": (heartbeat_flood, None),
}
