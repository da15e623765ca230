"""The measurements behind ``companion bench reliability``: the live service (in this process, sim vehicles in
their own, real UDP on 127.0.0.1) under attack and on a bad network, and its receive path under junk.

Each function returns a JSON-able dict; nothing here asserts (the tests check correctness, this measures).
"""

from __future__ import annotations

import asyncio
import gc
import math
import random
import struct
import time
from collections.abc import Callable, Coroutine, Iterator, Sequence
from pathlib import Path
from typing import Any

from companion.mavlink.base import Address, Endpoint, EndpointSpec, EndpointStats, Sink
from companion.mavlink.dialect import mavlink as mav

#: guidance the companion streams to the relay (position targets), by message type
GUIDANCE_TYPES = ("COMMAND_INT", "SET_POSITION_TARGET_GLOBAL_INT", "MISSION_ITEM_INT")
FAKE_NORTH_DEG = 1.35  # 150 km north of the origin: far outside any profile's area
M_PER_DEG = 111_320.0


def rss_mb() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return math.nan


# --- the receive path under 1 M distinct undefined message ids ---------------------------------------------
def undefined_id_frames(n: int, seed: int = 0, distinct: bool = True) -> Iterator[bytes]:
    """``n`` MAVLink 2 frames of message ids the dialect does not define: all distinct (a full-period
    congruential walk over the 24-bit ids, nothing stored) or, ``distinct=False``, all the same id."""
    known = mav.mavlink_map
    rng = random.Random(seed)
    mid, k = rng.randrange(1 << 24), 0
    while mid in known:
        mid = rng.randrange(1 << 24)
    while k < n:
        if distinct:
            mid = (mid * 1_664_525 + 1_013_904_223) & 0xFFFFFF  # full period: each 24-bit id once
            if mid in known:
                continue
        payload = rng.randbytes(8)
        head = _V2_HEAD.pack(0xFD, len(payload), 0, 0, k & 0xFF, 7, 1, mid & 0xFFFF, mid >> 16)
        yield head + payload + rng.randbytes(2)
        k += 1


_V2_HEAD = struct.Struct("<BBBBBBBHB")


def undefined_ids(n: int, profile: str = "ci") -> dict[str, Any]:
    """RSS growth of the service's receive path (``Ingest.receive``) over ``n`` frames of distinct undefined
    ids, against a control run of ``n`` frames of one undefined id (the allocator's own noise)."""
    from companion.commands.options import RunOptions
    from companion.mavlink.endpoints import create_endpoint
    from companion.profiles import load_profile
    from companion.service.service import Service

    svc = Service(RunOptions(profile=load_profile(profile), mavlink=[], console=False))
    ep = create_endpoint("udpin:127.0.0.1:0")
    peer: Address = ("127.0.0.1", 40000)
    out: dict[str, Any] = {"frames": n}
    for name, distinct in (("warmup", True), ("control_one_id", False), ("distinct_ids", True)):
        gc.collect()
        before = rss_mb()
        t0 = time.perf_counter()
        for f in undefined_id_frames(n if name != "warmup" else 20_000, seed=len(out), distinct=distinct):
            svc.ingest.receive(ep, f, peer)
        gc.collect()
        out[name] = {
            "rss_before_mb": before,
            "rss_growth_mb": rss_mb() - before,
            "wall_s": time.perf_counter() - t0,
        }
    out["rss_growth_mb"] = out["distinct_ids"]["rss_growth_mb"]
    out["unknown_id_counted"] = svc.ingest.codec_totals().unknown_id
    return out


# --- the live service with sim vehicles, optionally attacked or on a bad network ---------------------------
class Sender(asyncio.DatagramProtocol):
    """A UDP socket on 127.0.0.1 sending crafted MAVLink, counting what comes back."""

    def __init__(self) -> None:
        self.transport: asyncio.DatagramTransport | None = None
        self.received = 0

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = transport  # type: ignore[assignment]

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        self.received += 1

    def send(self, data: bytes, addr: tuple[str, int]) -> None:
        if self.transport is not None and not self.transport.is_closing():
            self.transport.sendto(data, addr)


async def open_sender() -> Sender:
    _, proto = await asyncio.get_running_loop().create_datagram_endpoint(Sender, local_addr=("127.0.0.1", 0))
    return proto


class FadeEndpoint:
    """Wraps the fleet endpoint: datagrams from ``sysid`` are dropped while ``fading()`` (a radio fade)."""

    def __init__(self, inner: Endpoint, sysid: int, fading: Callable[[], bool]) -> None:
        self.inner = inner
        self._sysid = sysid
        self._fading = fading
        self.dropped = 0

    @property
    def spec(self) -> EndpointSpec:
        return self.inner.spec

    @property
    def stats(self) -> EndpointStats:
        return self.inner.stats

    @property
    def local_address(self) -> Address | None:
        addr: Address | None = getattr(self.inner, "local_address", None)
        return addr

    async def start(self, sink: Sink) -> None:
        def filtered(data: bytes, peer: Address) -> None:
            src = data[5] if len(data) > 5 and data[0] == 0xFD else (data[3] if len(data) > 3 else -1)
            if src == self._sysid and self._fading():
                self.dropped += 1
                return
            sink(data, peer)

        await self.inner.start(filtered)

    def send(self, data: bytes, peer: Address | None = None) -> bool:
        return self.inner.send(data, peer)

    def peers(self) -> list[Address]:
        return self.inner.peers()

    async def close(self) -> None:
        await self.inner.close()


Attack = Callable[[Any, tuple[str, int], dict[str, Any]], Coroutine[Any, Any, None]]


async def run_live(
    profile: str,
    speedup: float,
    *,
    tlog: str | None = None,
    wrap: Callable[[Endpoint, Any], Endpoint] | None = None,
    attack: Attack | None = None,
    duration_s: float | None = None,
    overrides: Sequence[str] = (),
) -> dict[str, Any]:
    """One ``companion run PROFILE --sim`` in this process; ``wrap`` wraps the fleet endpoint (faults),
    ``attack(svc, service_address, stats)`` runs beside it from the moment the endpoint is bound (and fills
    ``stats``); ``overrides``: ``FIELD=VALUE`` profile overrides, as ``companion run --set``."""
    import argparse

    from companion.commands.options import RunOptions, apply_flags
    from companion.mavlink.endpoints import create_endpoint
    from companion.profiles import load_profile, resolve_profile_path
    from companion.service.service import Service

    p = apply_flags(load_profile(profile), argparse.Namespace(set=list(overrides)), "--set")
    inner = create_endpoint("udpin:127.0.0.1:0")
    holder: dict[str, Any] = {}
    ep = wrap(inner, holder) if wrap is not None else inner
    svc = Service(
        RunOptions(
            profile=p,
            profile_path=str(resolve_profile_path(profile)),
            endpoints=[ep],
            speedup=speedup,
            duration_s=duration_s if duration_s is not None else p.sim.duration_s,
            sim=True,
            console=False,
            tlog=tlog,
            force=True,
        )
    )
    holder["svc"] = svc
    run = asyncio.create_task(svc.run())
    while getattr(inner, "local_address", None) is None and not run.done():  # noqa: ASYNC110
        await asyncio.sleep(0.005)
    addr = inner.local_address  # type: ignore[attr-defined]
    extra: dict[str, Any] = {}
    task = (
        asyncio.create_task(attack(svc, ("127.0.0.1", int(addr[1])), extra)) if attack is not None else None
    )
    report = await run
    if task is not None:
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)
    extra.update({k: v for k, v in holder.items() if k != "svc"})
    ing, mission = svc.ingest.counts, svc.mission.counts
    out = {
        "ratio": report.get("ratio"),
        "wall_s": report.get("wall_s"),
        "positions": ing["positions"],
        "reboots": ing["reboot"],
        "reboot_pending": ing["reboot_pending"],
        "time_backwards": ing["time_backwards"],
        "estimator_reinitialised": mission["estimator_reinitialised"],
        "estimator_initialised": mission["estimator_initialised"],
        "identity_conflict": ing["identity_conflict"],
        "route_moved": ing["route_moved"],
        "implausible": {k: v for k, v in ing.items() if k.startswith("implausible_")},
        "fleet_members": len(svc.fleet),
        "unexpected_ids": len(svc.fleet.unexpected_ids),
        "shed_datagrams": ing["shed_datagrams"],
        "rate_limited": ing["rate_limited"],
        **extra,
    }
    if tlog is not None:
        out.update(guidance_north(tlog, p.origin.lat_deg, svc.own))
    return out


def guidance_north(tlog: str, lat0_deg: float, own: tuple[int, int]) -> dict[str, Any]:
    """How far north the companion's guidance targets reached (the fakes sit 150 km north)."""
    from companion.mavlink.tlog import read_tlog

    north: list[float] = []
    for _t, m in read_tlog(tlog):
        if (
            m.get_srcSystem() != own[0]
            or m.get_srcComponent() != own[1]
            or m.get_type() not in GUIDANCE_TYPES
        ):
            continue
        if m.get_type() == "SET_POSITION_TARGET_GLOBAL_INT":
            if int(m.type_mask) & 0b111 == 0b111:
                continue  # position ignored (ArduPlane altitude only)
            lat = m.lat_int / 1e7
        elif m.get_type() == "COMMAND_INT":
            if int(m.command) != mav.MAV_CMD_DO_REPOSITION:
                continue
            lat = m.x / 1e7
        else:
            lat = m.x / 1e7
        north.append((lat - lat0_deg) * M_PER_DEG)
    return {
        "guidance_targets": len(north),
        "guidance_max_north_km": max(north) / 1e3 if north else None,
        "guidance_beyond_100km": sum(1 for n in north if n > 100_000.0),
    }


def jitter_wrap(seed: int) -> Callable[[Endpoint, dict[str, Any]], Endpoint]:
    """The jitter proxy: 10 % loss, 0-200 ms wall jitter, reordering, duplicates, both directions."""
    from companion.mavlink.lossy import LossyEndpoint

    def wrap(inner: Endpoint, holder: dict[str, Any]) -> Endpoint:
        ep = LossyEndpoint(inner, drop=0.10, duplicate=0.05, reorder=0.10, jitter_s=0.2, seed=seed)
        holder["faults"] = ep.faults
        return ep

    return wrap
