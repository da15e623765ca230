"""The service's MAVLink links: endpoints by kind, the routed send path, the tlog of everything out.

Kinds: ``fleet`` (where vehicles are: ``--mavlink URL``), ``gcs`` (``--gcs URL``: a ground station that
sees the fleet's traffic and may command it) and ``attach`` (an internal bridge opened by a relay driver,
e.g. MAVSDK's ``mavsdk_server``: treated like a GCS for forwarding, but its commands are not an
operator's). One :class:`~companion.mavlink.router.Router` knows where every system id was last heard.

Sending (:meth:`Links.send`): the message is packed by the companion's codec (its own system/component
id and sequence), logged to the tlog, and sent where the router says the target lives (``target_system``
0 = every known peer of every link). Forwarding fleet traffic to the GCS/attach links sends each message's
original bytes, except messages addressed to the companion itself.
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass

from companion.mavlink.base import Address, Endpoint
from companion.mavlink.codec import MavCodec
from companion.mavlink.dialect import MAVLinkMessage
from companion.mavlink.router import Router
from companion.mavlink.tlog import TlogWriter


@dataclass(frozen=True, slots=True)
class Link:
    endpoint: Endpoint
    kind: str  # "fleet" | "gcs" | "attach"


class Links:
    """Endpoints, the router and the send path (see the module docstring)."""

    def __init__(
        self,
        router: Router,
        codec: MavCodec,
        tlog: TlogWriter | None = None,
        wall_time: Callable[[], float] = time.time,
    ) -> None:
        self.router = router
        self.codec = codec
        self.tlog = tlog
        self._wall = wall_time
        self.links: list[Link] = []
        self.observers: list[Endpoint] = []  # the GCS / attach links: where fleet traffic is forwarded
        self._kind_of: dict[int, str] = {}
        self.counts: Counter[str] = Counter()

    # --- registry ---------------------------------------------------------------------------------------
    def add(self, endpoint: Endpoint, kind: str) -> None:
        self.links.append(Link(endpoint, kind))
        if kind != "fleet":
            self.observers.append(endpoint)
        self._kind_of[id(endpoint)] = kind
        self.router.add_endpoint(endpoint)

    def kind_of(self, endpoint: Endpoint) -> str:
        return self._kind_of.get(id(endpoint), "fleet")

    def of_kind(self, *kinds: str) -> list[Endpoint]:
        return [lk.endpoint for lk in self.links if lk.kind in kinds]

    # --- sending ----------------------------------------------------------------------------------------
    def pack(self, msg: MAVLinkMessage) -> bytes:
        frame = self.codec.encode(msg)
        self.counts["messages_out"] += 1
        if self.tlog is not None:
            self.tlog.write(frame, self._wall())
        return frame

    def log_only(self, msg: MAVLinkMessage) -> None:
        """``msg`` into the tlog only, right after the record logged last (a loop mark,
        :mod:`companion.service.marks`); never sent, not counted as out."""
        if self.tlog is not None:
            self.tlog.write_after_last(self.codec.encode(msg))

    def send(self, msg: MAVLinkMessage, target_system: int, target_component: int = 0) -> bool:
        """Pack, log and send ``msg`` to where ``target_system`` lives (0 = broadcast). True if sent."""
        frame = self.pack(msg)
        routes = self.router.route(target_system, target_component)
        if not routes:
            self.counts["unroutable"] += 1
            return False
        sent = 0
        for ep, peer in routes:
            sent += ep.send(frame, peer)
        if not sent:
            self.counts["send_failed"] += 1
        return sent > 0

    def broadcast(self, msg: MAVLinkMessage) -> bool:
        """Pack once and send to every peer of every link (HEARTBEAT, STATUSTEXT, NAMED_VALUE_FLOAT) - except
        addresses heard only as unexpected systems or identity claimants (the router's broadcast routes)."""
        frame = self.pack(msg)
        sent = 0
        for ep, peer in self.router.route(0):
            sent += ep.send(frame, peer)
        return sent > 0

    def to_observers(self, msg: MAVLinkMessage) -> bool:
        """Pack once and send to every GCS / attach link only (the companion's STATUSTEXT and values:
        vehicles do not need them, and at a large speed-up they would crowd the vehicles' receive buffers)."""
        frame = self.pack(msg)
        sent = 0
        for lk in self.links:
            if lk.kind != "fleet":
                sent += lk.endpoint.send(frame, None)
        return sent > 0

    def forward_to_observers(self, frame: bytes) -> None:
        """Fleet traffic -> every GCS and attach link (original bytes)."""
        for lk in self.links:
            if lk.kind != "fleet":
                if lk.endpoint.send(frame, None):
                    self.counts["forwarded_to_gcs"] += 1
                else:
                    self.counts["forward_dropped"] += 1

    def forward_from_observer(self, msg: MAVLinkMessage, endpoint: Endpoint, peer: Address) -> int:
        """GCS/attach traffic -> where its target lives (never back to its source)."""
        n = self.router.forward(msg, (endpoint, peer))
        self.counts["forwarded_to_fleet" if n else "forward_unroutable"] += 1
        return n

    async def close(self) -> None:
        for lk in self.links:
            await lk.endpoint.close()
