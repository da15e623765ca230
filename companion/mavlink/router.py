"""Where to send what is meant for a MAVLink system: mavlink-router semantics over (endpoint, peer) routes.

Every received message is *observed*: the router remembers, per (system id, component id), the endpoint
and peer address it last came from. Several vehicles may share one ``udpin`` endpoint from different
source addresses; each keeps its own route, so a command for system 2 goes to system 2's address, never to
whoever spoke last. :meth:`Router.route`:

- ``target_system == 0`` (broadcast): every peer of every endpoint the router knows, plus every route;
- a known system: the routes of its components (of ``target_component`` alone if that one is known);
- an unknown system: nothing (counted in ``unroutable``), as mavlink-router and ArduPilot do.

The source of a message is excluded when forwarding it, so nothing echoes back where it came from.

*Conflict*: a second address claims a (system, component) whose route was heard within
``conflict_window_s`` - two vehicles configured with the same SYSID. It is counted, logged (at most once
per ``conflict_window_s`` per system) and kept in :attr:`Router.conflicts` (the last 100). With
``on_conflict="latest"`` (mavlink-router's behaviour) the route follows the latest sender; with ``"keep"``
the first holder keeps it until silent for ``conflict_window_s``. An address change after the old one went
silent for longer than that is a *move* (a vehicle that rebooted onto a new source port), not a conflict.
Time is whatever ``now()`` says, in seconds (monotonic wall time by default; inject vehicle time).
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

from companion.mavlink.base import Address, Endpoint, format_address, log
from companion.mavlink.dialect import MAVLinkMessage

Route = tuple[Endpoint, Address]


@dataclass(frozen=True, slots=True)
class SysidConflict:
    """Two live addresses claiming one (system, component)."""

    system_id: int
    component_id: int
    known: str  # "URL peer" of the route held so far
    claimant: str  # "URL peer" of the new claimant
    t_s: float


@dataclass(slots=True)
class RouterStats:
    observed: int = 0
    routed: int = 0  # route() calls that found at least one destination
    unroutable: int = 0  # targeted at a system never heard from
    conflicts: int = 0
    moves: int = 0
    ignored: int = 0  # messages claiming system id 0 (invalid as a source)


@dataclass(slots=True)
class _Entry:
    endpoint: Endpoint
    peer: Address
    last_s: float


def _describe(endpoint: Endpoint, peer: Address) -> str:
    return f"{endpoint.spec.url} {format_address(peer)}"


class Router:
    """Routing table of (system, component) -> (endpoint, peer); see the module docstring."""

    def __init__(
        self,
        *,
        conflict_window_s: float = 5.0,
        on_conflict: Literal["latest", "keep"] = "latest",
        now: Callable[[], float] = time.monotonic,
    ) -> None:
        self._window_s = conflict_window_s
        self._keep = on_conflict == "keep"
        self._now = now
        self._table: dict[int, dict[int, _Entry]] = {}
        self._endpoints: dict[int, Endpoint] = {}
        self._logged_s: dict[int, float] = {}
        self.conflicts: deque[SysidConflict] = deque(maxlen=100)
        self.stats = RouterStats()

    def add_endpoint(self, endpoint: Endpoint) -> None:
        """Include ``endpoint``'s peers in broadcasts even before any system is heard on it (a GCS)."""
        self._endpoints[id(endpoint)] = endpoint

    def observe(
        self, system_id: int, component_id: int, endpoint: Endpoint, peer: Address
    ) -> SysidConflict | None:
        """Record that (system, component) just sent from ``peer`` on ``endpoint``; the conflict, if any."""
        self.stats.observed += 1
        if system_id == 0:
            self.stats.ignored += 1
            return None
        self._endpoints.setdefault(id(endpoint), endpoint)
        now = self._now()
        comps = self._table.setdefault(system_id, {})
        entry = comps.get(component_id)
        if entry is None:
            comps[component_id] = _Entry(endpoint, peer, now)
            return None
        if entry.endpoint is endpoint and entry.peer == peer:
            entry.last_s = now
            return None
        if now - entry.last_s > self._window_s:
            self.stats.moves += 1
            log.info(
                "system %d component %d moved from %s to %s",
                system_id, component_id, _describe(entry.endpoint, entry.peer), _describe(endpoint, peer),
            )  # fmt: skip
            comps[component_id] = _Entry(endpoint, peer, now)
            return None
        conflict = SysidConflict(
            system_id, component_id, _describe(entry.endpoint, entry.peer), _describe(endpoint, peer), now
        )
        self.stats.conflicts += 1
        self.conflicts.append(conflict)
        if now - self._logged_s.get(system_id, -float("inf")) > self._window_s:
            self._logged_s[system_id] = now
            log.warning(
                "system id conflict: system %d component %d heard from %s and from %s (%d so far)",
                system_id, component_id, conflict.known, conflict.claimant, self.stats.conflicts,
            )  # fmt: skip
        if not self._keep:
            comps[component_id] = _Entry(endpoint, peer, now)
        return conflict

    def observe_message(self, msg: MAVLinkMessage, endpoint: Endpoint, peer: Address) -> SysidConflict | None:
        return self.observe(msg.get_srcSystem(), msg.get_srcComponent(), endpoint, peer)

    def where(self, system_id: int, component_id: int | None = None) -> list[Route]:
        """The routes of a system (or of one of its components); empty if never heard."""
        comps = self._table.get(system_id, {})
        entries = (
            comps.values() if component_id is None else [e for c, e in comps.items() if c == component_id]
        )
        return [(e.endpoint, e.peer) for e in entries]

    def systems(self) -> list[int]:
        return sorted(self._table)

    def route(
        self, target_system: int, target_component: int = 0, *, exclude: Route | None = None
    ) -> list[Route]:
        """Destinations for a message to ``target_system`` (0 = broadcast), without ``exclude``."""
        out: list[Route] = []
        seen: set[tuple[int, Address]] = set()
        if exclude is not None:
            seen.add((id(exclude[0]), exclude[1]))

        def add(endpoint: Endpoint, peer: Address) -> None:
            key = (id(endpoint), peer)
            if key not in seen:
                seen.add(key)
                out.append((endpoint, peer))

        if target_system == 0:
            for endpoint in self._endpoints.values():
                for peer in endpoint.peers():
                    add(endpoint, peer)
            for system in self._table.values():
                for e in system.values():
                    add(e.endpoint, e.peer)
        else:
            comps = self._table.get(target_system, {})
            chosen = comps.get(target_component) if target_component else None
            for e in [chosen] if chosen is not None else comps.values():
                add(e.endpoint, e.peer)
        if out:
            self.stats.routed += 1
        elif target_system != 0:
            self.stats.unroutable += 1
        return out

    def send(
        self, data: bytes, target_system: int, target_component: int = 0, *, exclude: Route | None = None
    ) -> int:
        """Send ``data`` on every route for the target; how many sends the endpoints accepted."""
        return sum(
            ep.send(data, peer) for ep, peer in self.route(target_system, target_component, exclude=exclude)
        )

    def forward(self, msg: MAVLinkMessage, source: Route) -> int:
        """Forward a received message unchanged (its original bytes) to where its target lives."""
        target_system = int(getattr(msg, "target_system", 0))
        target_component = int(getattr(msg, "target_component", 0))
        return self.send(bytes(msg.get_msgbuf()), target_system, target_component, exclude=source)
