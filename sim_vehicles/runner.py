"""Run a fleet of sim autopilots on asyncio sockets (``companion.mavlink.endpoints``), on a sim clock.

One scheduler task serves every vehicle: a heap of next-due (vehicle time, vehicle, message) entries.
Each wake pops everything due, advances the vehicles, draws the noisy fixes, converts all of them to
geodetic in one vectorised ``LocalFrame.to_geodetic`` call, encodes and sends. Received datagrams are
handled synchronously in the endpoint's sink (parse -> ``Autopilot.handle`` -> replies).

Endpoints: with a client URL (``udpout:``, ``tcp:``) every vehicle opens its own endpoint, so each
system id has its own source address (what a router expects); with a server URL (``udpin:``, ``tcpin:``)
or a serial device all vehicles share one and incoming messages are routed by ``target_system`` (0 = all).
Tests can pass ready-made endpoints (``MemoryEndpoint``) instead of a URL.
"""

from __future__ import annotations

import asyncio
import heapq
import logging
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import partial
from typing import Any

import numpy as np

from companion.clock import ScaledClock
from companion.mavlink.base import Address, Endpoint, parse_endpoint
from companion.mavlink.codec import MavCodec, PeerCodecs
from companion.mavlink.dialect import MAVLinkMessage
from companion.mavlink.endpoints import open_endpoint
from sim_vehicles import streams as st
from sim_vehicles.autopilot import Autopilot
from sim_vehicles.fleet import Fleet
from sim_vehicles.protocol import COMPONENT_ID, Out
from sim_vehicles.truth import TruthWriter

log = logging.getLogger("sim_vehicles")

MIN_SLEEP_WALL_S = 0.002  # wake at most ~500 times a second: batches positions, costs <= 2 ms of lag
MAX_SLEEP_WALL_S = 0.25  # so a stop request is seen within a quarter second
MAX_BATCH = 4096
MAX_DATAGRAM_BYTES = 1200  # coalesced telemetry datagrams stay below any path MTU
_TRUTH = -1


@dataclass
class RunnerStats:
    """What a run did. ``lag_s``: vehicle time between the clock and the last event processed."""

    wall_s: float = 0.0
    vehicle_s: float = 0.0
    processed_until_s: float = 0.0
    messages_out: int = 0
    bytes_out: int = 0
    tx_dropped: int = 0
    messages_in: int = 0
    unrouted_in: int = 0
    wakes: int = 0
    max_lag_s: float = 0.0
    final_lag_s: float = 0.0
    by_type: dict[str, int] = field(default_factory=dict)

    @property
    def achieved_speedup(self) -> float:
        return self.processed_until_s / self.wall_s if self.wall_s > 0 else 0.0


@dataclass
class _Link:
    index: int
    ap: Autopilot
    encoder: MavCodec
    decoders: PeerCodecs
    endpoint: Endpoint | None = None


class SimRunner:
    """Fly ``fleet`` on ``connect`` (a pymavlink-style URL) or on the given ``endpoints``."""

    def __init__(
        self,
        fleet: Fleet,
        connect: str | None = "udpout:127.0.0.1:14540",
        *,
        speedup: float = 1.0,
        signing_key: bytes | None = None,
        truth: TruthWriter | None = None,
        truth_period_s: float = 2.0,
        endpoints: Sequence[Endpoint] | None = None,
    ) -> None:
        self.fleet = fleet
        self.connect = connect
        self.speedup = float(speedup)
        self.signing_key = signing_key
        self.truth = truth
        self.truth_period_s = truth_period_s
        self._given = list(endpoints) if endpoints is not None else None
        self.clock = ScaledClock(self.speedup)
        self.stats = RunnerStats()
        self.links: list[_Link] = []
        for i, ap in enumerate(fleet.autopilots):
            enc = MavCodec(ap.sysid, COMPONENT_ID, signing_key=signing_key)
            self.links.append(_Link(i, ap, enc, PeerCodecs(ap.sysid, COMPONENT_ID, **self._codec_options())))
        self._by_sysid = {link.ap.sysid: link for link in self.links}
        self._shared: Endpoint | None = None
        self._shared_decoders = PeerCodecs(0, 0, **self._codec_options())
        self._heap: list[tuple[float, int, int, int, int]] = []
        self._seq = 0
        self._started = False
        self._wall0 = 0.0

    def _codec_options(self) -> dict[str, Any]:
        """Receive codecs verify signatures but let unsigned frames through: the autopilot decides (it
        drops unsigned commands and guidance, and says so), so a GCS without the key still gets telemetry."""
        if self.signing_key is None:
            return {}
        return {"signing_key": self.signing_key, "allow_unsigned": lambda _mid: True}

    # --- lifecycle -------------------------------------------------------------------------------------
    async def start(self) -> None:
        """Open the endpoints (EndpointError naming the URL if one cannot be opened) and start the clock."""
        if self._given is not None:
            if len(self._given) == 1 and len(self.links) > 1:
                self._shared = await open_endpoint(self._given[0], self._on_shared)
            else:
                if len(self._given) != len(self.links):
                    raise ValueError("need one endpoint per vehicle, or one shared endpoint")
                for link, ep in zip(self.links, self._given, strict=True):
                    link.endpoint = await open_endpoint(ep, partial(self._on_datagram, link))
        else:
            assert self.connect is not None
            spec = parse_endpoint(self.connect)
            if spec.kind in ("udpin", "tcpin", "serial"):
                self._shared = await open_endpoint(spec, self._on_shared)
            else:
                try:
                    for link in self.links:
                        link.endpoint = await open_endpoint(spec, partial(self._on_datagram, link))
                except BaseException:
                    await self.close()
                    raise
        self.clock = ScaledClock(self.speedup)
        self._wall0 = time.monotonic()
        for link in self.links:
            for mid, interval in link.ap.streams.intervals.items():
                if interval is not None:
                    self._push(st.first_due(interval, 0.0), link.index, mid, link.ap.streams.generation[mid])
            link.ap.streams.changed.clear()
        if self.truth is not None:
            self._push(0.0, _TRUTH, 0, 0)
        self._started = True

    async def close(self) -> None:
        for link in self.links:
            if link.endpoint is not None:
                await link.endpoint.close()
                link.endpoint = None
        if self._shared is not None:
            await self._shared.close()
            self._shared = None
        if self.truth is not None:
            self.truth.close()

    async def run(self, duration_s: float | None = None, stop: asyncio.Event | None = None) -> RunnerStats:
        """Fly until ``duration_s`` of vehicle time has passed or ``stop`` is set (then returns within
        one wake). Endpoints stay open; call :meth:`close` (or use ``async with``)."""
        if not self._started:
            await self.start()
        end = float("inf") if duration_s is None else duration_s
        try:
            while stop is None or not stop.is_set():
                now = min(self.clock.now_s(), end)
                behind = self._process(now)
                if now >= end:
                    break
                if behind:
                    await asyncio.sleep(0)
                    continue
                nxt = self._heap[0][0] if self._heap else now + 1.0
                delay = self.clock.wall_s_until(min(nxt, end))
                await asyncio.sleep(min(max(delay, MIN_SLEEP_WALL_S), MAX_SLEEP_WALL_S))
        finally:
            self._finish_stats()
        return self.stats

    async def __aenter__(self) -> SimRunner:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    def _finish_stats(self) -> None:
        s = self.stats
        s.wall_s = time.monotonic() - self._wall0
        s.vehicle_s = self.clock.now_s()
        s.final_lag_s = max(0.0, s.vehicle_s - self._oldest_due())
        s.tx_dropped = sum(link.endpoint.stats.tx_dropped for link in self.links if link.endpoint is not None)
        if self._shared is not None:
            s.tx_dropped += self._shared.stats.tx_dropped

    def _oldest_due(self) -> float:
        return self._heap[0][0] if self._heap else self.clock.now_s()

    # --- scheduling ------------------------------------------------------------------------------------
    def _push(self, t: float, index: int, mid: int, gen: int) -> None:
        self._seq += 1
        heapq.heappush(self._heap, (t, self._seq, index, mid, gen))

    def _schedule_changes(self, link: _Link, now: float) -> None:
        table = link.ap.streams
        for mid in table.changed:
            interval = table.intervals[mid]
            if interval is not None:
                self._push(st.next_due(interval, now), link.index, mid, table.generation[mid])
        table.changed.clear()

    def _process(self, now: float) -> bool:
        """Emit everything due by ``now``; True if it stopped early (more is due: we are behind)."""
        heap, links = self._heap, self.links
        batch: list[tuple[float, int, int]] = []
        while heap and heap[0][0] <= now and len(batch) < MAX_BATCH:
            t, _, index, mid, gen = heapq.heappop(heap)
            if index == _TRUTH:
                assert self.truth is not None
                self.truth.write(t, self.fleet.autopilots)
                self._push(t + self.truth_period_s, _TRUTH, 0, 0)
                continue
            table = links[index].ap.streams
            if table.generation.get(mid) != gen:
                continue  # the rate changed since this entry was scheduled
            interval = table.intervals[mid]
            if interval is None:
                continue
            self._push(st.next_due(interval, t), index, mid, gen)
            batch.append((t, index, mid))
        if batch:
            self.stats.wakes += 1
            self._emit(batch)
            self.stats.processed_until_s = max(self.stats.processed_until_s, batch[-1][0])
        lag = now - self._oldest_due()
        self.stats.max_lag_s = max(self.stats.max_lag_s, lag)
        return bool(heap) and heap[0][0] <= now

    def _emit(self, batch: list[tuple[float, int, int]]) -> None:
        links = self.links
        order: list[tuple[_Link, MAVLinkMessage | int, int]] = []
        samples = []
        for t, index, mid in batch:
            link = links[index]
            ap = link.ap
            ap.vehicle.advance_to(t)
            order.extend((link, out.msg, 0) for out in ap.poll(t))
            if mid in st.POSITION_MESSAGES:
                samples.append(ap.sample(t))
                order.append((link, len(samples) - 1, mid))
            else:
                msg = ap.telemetry(mid, t)
                if msg is not None:
                    order.append((link, msg, mid))
        if samples:
            xs = np.fromiter((m.x_m for m in samples), float, len(samples))
            ys = np.fromiter((m.y_m for m in samples), float, len(samples))
            us = np.fromiter((m.up_m for m in samples), float, len(samples))
            lat, lon, alt = (a.tolist() for a in self.fleet.frame.to_geodetic(xs, ys, us))
        frames: dict[int, list[bytes]] = {}
        for link, item, mid in order:
            if isinstance(item, int):
                m = samples[item]
                msg = link.ap.finish(mid, m.t_s, m, lat[item], lon[item], alt[item])
            else:
                msg = item
            frames.setdefault(link.index, []).append(self._encode(link, msg))
        for index, chunk in frames.items():
            self._send_frames(links[index], chunk)

    # --- I/O -------------------------------------------------------------------------------------------
    def _encode(self, link: _Link, msg: MAVLinkMessage) -> bytes:
        data = link.encoder.encode(msg)
        s = self.stats
        s.messages_out += 1
        s.bytes_out += len(data)
        name = msg.get_type()
        s.by_type[name] = s.by_type.get(name, 0) + 1
        return data

    def _send(self, link: _Link, msg: MAVLinkMessage, peer: Address | None) -> None:
        ep = link.endpoint if link.endpoint is not None else self._shared
        if ep is not None:
            ep.send(self._encode(link, msg), peer)

    def _send_frames(self, link: _Link, frames: list[bytes]) -> None:
        """Telemetry of one wake, several MAVLink frames per datagram (at most :data:`MAX_DATAGRAM_BYTES`),
        as telemetry radios and routers do; every MAVLink parser reads all frames of a datagram."""
        ep = link.endpoint if link.endpoint is not None else self._shared
        if ep is None:
            return
        buf: list[bytes] = []
        size = 0
        for f in frames:
            if size + len(f) > MAX_DATAGRAM_BYTES and buf:
                ep.send(b"".join(buf))
                buf, size = [], 0
            buf.append(f)
            size += len(f)
        if buf:
            ep.send(b"".join(buf))

    def _deliver(self, link: _Link, msg: MAVLinkMessage, peer: Address) -> None:
        outs: list[Out] = link.ap.handle(msg, self.clock.now_s())
        for out in outs:
            self._send(link, out.msg, peer if out.reply else None)
        if link.ap.streams.changed:
            self._schedule_changes(link, self.clock.now_s())

    def _on_datagram(self, link: _Link, data: bytes, peer: Address) -> None:
        for msg in link.decoders.decode(data, peer):
            self.stats.messages_in += 1
            self._deliver(link, msg, peer)

    def _on_shared(self, data: bytes, peer: Address) -> None:
        for msg in self._shared_decoders.decode(data, peer):
            self.stats.messages_in += 1
            target = getattr(msg, "target_system", 0)
            if target == 0:
                for link in self.links:
                    self._deliver(link, msg, peer)
                continue
            routed = self._by_sysid.get(target)
            if routed is None:
                self.stats.unrouted_in += 1
                continue
            self._deliver(routed, msg, peer)

    # --- views -----------------------------------------------------------------------------------------
    def codec_totals(self) -> dict[str, int]:
        """Receive-side codec counters summed over every vehicle (bad data, bad signatures, ...)."""
        total = self._shared_decoders.totals()
        for link in self.links:
            total.add(link.decoders.totals())
        return {
            "messages": total.messages,
            "bad_data": total.bad_data,
            "bad_signature": total.bad_signature,
            "unknown_id": total.unknown_id,
        }
