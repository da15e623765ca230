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
silent for longer than that is a *move* (a vehicle that rebooted onto a new source port), not a conflict -
unless ``move_on_silence=False`` (the service): then a new address is always a conflict, and the route moves
only when the caller has evidence it is the same vehicle and calls :meth:`Router.move` (a signed frame, a
consistent reboot; see :mod:`companion.service.identity`). ``pinned=True`` refuses every move (fixed
topologies). Time is whatever ``now()`` says, in seconds (monotonic wall time by default; inject vehicle
time); log lines are rate-limited on wall time.

Bounds (every key is chosen by a peer): at most ``max_routes`` (system, component) routes; a new one then
evicts the oldest-created route of a system that is not :attr:`Router.protected` (the profile's vehicles),
counted in ``evicted``. :meth:`Router.bind` makes a system's traffic go to one component only (the vehicle's
autopilot, so a second component claiming the system is never sent its commands); :attr:`Router.quiet`
systems (unexpected vehicles) are left out of broadcasts.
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
    evicted: int = 0  # routes dropped to keep the table within max_routes
    refused_moves: int = 0  # move() calls refused because routes are pinned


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
        move_on_silence: bool = True,
        pinned: bool = False,
        max_routes: int = 4096,
        log_every_s: float = 5.0,
    ) -> None:
        self._window_s = conflict_window_s
        self._keep = on_conflict == "keep"
        self._now = now
        self._move_on_silence = move_on_silence and not pinned
        self.pinned = pinned
        self._max_routes = max_routes
        self._log_every_s = log_every_s
        self._table: dict[int, dict[int, _Entry]] = {}
        self._order: dict[tuple[int, int], None] = {}  # routes in creation order (eviction)
        self._endpoints: dict[int, Endpoint] = {}
        self._logged_s: dict[int, float] = {}  # system -> wall time of its last conflict log line
        self._bound: dict[int, int] = {}  # system -> the component its traffic goes to
        self.protected: set[int] = set()  # systems never evicted (the profile's vehicles)
        self.quiet: set[int] = set()  # systems left out of broadcasts (unexpected vehicles)
        self._claimants: dict[tuple[int, Address], None] = {}  # conflicting addresses (bounded, FIFO)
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
            self._insert(system_id, component_id, _Entry(endpoint, peer, now))
            return None
        if entry.endpoint is endpoint and entry.peer == peer:
            entry.last_s = now
            return None
        if self._move_on_silence and now - entry.last_s > self._window_s:
            self._moved(system_id, component_id, entry, endpoint, peer, now)
            return None
        conflict = SysidConflict(
            system_id, component_id, _describe(entry.endpoint, entry.peer), _describe(endpoint, peer), now
        )
        self.stats.conflicts += 1
        self.conflicts.append(conflict)
        claimant = (id(endpoint), peer)
        if claimant not in self._claimants:
            if len(self._claimants) >= 256:
                del self._claimants[next(iter(self._claimants))]
            self._claimants[claimant] = None
        wall = time.monotonic()
        if wall - self._logged_s.get(system_id, -float("inf")) > self._log_every_s:
            self._logged_s[system_id] = wall
            log.warning(
                "system id conflict: system %d component %d heard from %s and from %s (%d so far)",
                system_id, component_id, conflict.known, conflict.claimant, self.stats.conflicts,
            )  # fmt: skip
        if not self._keep:
            comps[component_id] = _Entry(endpoint, peer, now)
        return conflict

    def _insert(self, system_id: int, component_id: int, entry: _Entry) -> None:
        if len(self._order) >= self._max_routes:
            self._evict_one()
        self._table.setdefault(system_id, {})[component_id] = entry
        self._order[(system_id, component_id)] = None

    def _evict_one(self) -> None:
        victim = next((k for k in self._order if k[0] not in self.protected), None)
        if victim is None:
            victim = next(iter(self._order))
        del self._order[victim]
        comps = self._table.get(victim[0], {})
        comps.pop(victim[1], None)
        if not comps:
            self._table.pop(victim[0], None)
            self._logged_s.pop(victim[0], None)
        self.stats.evicted += 1

    def _moved(
        self, system_id: int, component_id: int, old: _Entry, endpoint: Endpoint, peer: Address, now: float
    ) -> None:
        self.stats.moves += 1
        self._claimants.pop((id(endpoint), peer), None)
        log.info(
            "system %d component %d moved from %s to %s",
            system_id, component_id, _describe(old.endpoint, old.peer), _describe(endpoint, peer),
        )  # fmt: skip
        self._table[system_id][component_id] = _Entry(endpoint, peer, now)

    def move(self, system_id: int, component_id: int, endpoint: Endpoint, peer: Address) -> bool:
        """Move (system, component)'s route to ``peer`` on ``endpoint`` - the caller has evidence it is the
        same vehicle. False (counted in ``refused_moves``) when routes are pinned."""
        if self.pinned:
            self.stats.refused_moves += 1
            return False
        entry = self._table.get(system_id, {}).get(component_id)
        if entry is None:
            self._insert(system_id, component_id, _Entry(endpoint, peer, self._now()))
        elif not (entry.endpoint is endpoint and entry.peer == peer):
            self._moved(system_id, component_id, entry, endpoint, peer, self._now())
        return True

    def bind(self, system_id: int, component_id: int) -> None:
        """Traffic for ``system_id`` (target component 0 or unknown) goes to ``component_id``'s route only."""
        self._bound[system_id] = component_id

    def route_count(self) -> int:
        return len(self._order)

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
            # not answered: addresses heard only as unexpected systems, claimants, or components of a
            # vehicle other than its bound one (a spoofing second component)
            keep: set[tuple[int, Address]] = set()
            muted: set[tuple[int, Address]] = set(self._claimants)
            for sysid, system in self._table.items():
                bound = self._bound.get(sysid)
                for comp, e in system.items():
                    key = (id(e.endpoint), e.peer)
                    if sysid in self.quiet or (bound is not None and comp != bound):
                        muted.add(key)
                    else:
                        keep.add(key)
            seen |= muted - keep
            for endpoint in self._endpoints.values():
                for peer in endpoint.peers():
                    add(endpoint, peer)
            for system in self._table.values():
                for e in system.values():
                    add(e.endpoint, e.peer)
        else:
            comps = self._table.get(target_system, {})
            bound = self._bound.get(target_system)
            chosen = comps.get(target_component) if target_component else None
            if chosen is None and bound is not None:
                chosen = comps.get(bound)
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
