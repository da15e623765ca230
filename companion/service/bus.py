"""The service's internal publish/subscribe bus (what the MQTT publisher and the console subscribe to).

>>> bus = Bus()
>>> sub = bus.subscribe("vehicle/+/estimate", maxsize=256)  # MQTT filters: ``+`` one level, ``#`` rest
>>> bus.publish("vehicle/2/estimate", {"t_s": 12.0, ...})        # never blocks, never raises
>>> topic, payload = await sub.get()                             # or ``async for topic, payload in sub``

Contract:

* ``publish`` is synchronous and O(subscribers): the flight loop never waits on a subscriber. Payloads are
  JSON-ready dicts (str keys; numbers, strings, bools, None, lists, dicts) and are shared, not copied:
  subscribers must not mutate them.
* Every subscription has a bounded queue. **Drop policy: drop oldest.** When a subscriber's queue is full
  the oldest queued message is discarded to make room (the subscriber always gets the latest state, which
  is what a telemetry consumer wants), and ``Subscription.dropped`` counts it. ``Bus.stats`` totals
  published / delivered / dropped.
* ``retain=True`` keeps the last payload of that topic; a new subscription first receives every retained
  message matching its filter (MQTT semantics). Publishing an empty dict with ``retain=True`` clears it.
* ``Bus.close()`` ends every subscription: ``get()`` then raises :class:`BusClosed` once the queue is
  drained, and ``async for`` stops.

Topics published by the service (payload fields are SI; times are service vehicle time ``t_s``):

=============================  ========================================================================
``service/status`` (retained)  ``state`` ("starting", "online", "stopping", "offline"), ``profile``,
                               ``t_s``, ``speedup``, counters
``service/event``              ``t_s``, ``severity`` (MAV_SEVERITY name), ``text``
``vehicle/<sysid>/estimate``   ``t_s``, ``sysid``, ``role``, ``x_m``, ``y_m``, ``vx_mps``, ``vy_mps``,
                               ``lat_deg``, ``lon_deg``, ``alt_m``, ``stale``, ``sigma_m``
``vehicle/<sysid>/state``      ``sysid``, ``role``, ``autopilot``, ``mav_type``, ``mode``, ``armed``,
                               ``stale``, ``boots`` (retained)
``network``                    ``t_s``, ``mode``, ``range_m``, ``probability``, ``connected``,
                               ``nodes`` [sysid], ``edges`` [[a, b]] (estimated positions)
``relay/plan``                 ``t_s``, ``algorithm``, ``speed_mps``, ``yaw_rad``, ``probability``,
                               ``latency_ms``, ``path`` [[lat, lon]], ``path_m`` [[x, y]]
``ilp/assignment``             ``t_s``, ``waypoints`` {sysid: [lat, lon]}, ``covered_targets``, ``status``
=============================  ========================================================================
"""

from __future__ import annotations

import asyncio
from collections import deque
from collections.abc import AsyncIterator
from dataclasses import dataclass
from typing import Any

Payload = dict[str, Any]


class BusClosed(Exception):
    """Raised by :meth:`Subscription.get` after :meth:`Bus.close` once the queue is empty."""


def topic_matches(pattern: str, topic: str) -> bool:
    """MQTT filter match: ``+`` matches one level, a trailing ``#`` matches the rest (and the parent)."""
    p_parts = pattern.split("/")
    t_parts = topic.split("/")
    for i, p in enumerate(p_parts):
        if p == "#":
            return i == len(p_parts) - 1
        if i >= len(t_parts):
            return False
        if p not in ("+", t_parts[i]):
            return False
    return len(p_parts) == len(t_parts)


@dataclass(slots=True)
class BusStats:
    published: int = 0
    delivered: int = 0
    dropped: int = 0


class Subscription:
    """A bounded queue of ``(topic, payload)`` for one filter. Drop oldest when full."""

    def __init__(self, bus: Bus, pattern: str, maxsize: int) -> None:
        if maxsize < 1:
            raise ValueError(f"maxsize must be >= 1, got {maxsize}")
        self.pattern = pattern
        self.maxsize = maxsize
        self.dropped = 0
        self.delivered = 0
        self._bus = bus
        self._queue: deque[tuple[str, Payload]] = deque()
        self._waiter: asyncio.Future[None] | None = None
        self._closed = False

    def _push(self, topic: str, payload: Payload) -> bool:
        """Enqueue; returns True when an old message had to be dropped."""
        dropped = False
        if len(self._queue) >= self.maxsize:
            self._queue.popleft()
            self.dropped += 1
            dropped = True
        self._queue.append((topic, payload))
        self.delivered += 1
        self._wake()
        return dropped

    def _wake(self) -> None:
        w = self._waiter
        if w is not None and not w.done():
            w.set_result(None)

    def _close(self) -> None:
        self._closed = True
        self._wake()

    def qsize(self) -> int:
        return len(self._queue)

    def get_nowait(self) -> tuple[str, Payload] | None:
        """The oldest queued message, or None when the queue is empty."""
        return self._queue.popleft() if self._queue else None

    async def get(self) -> tuple[str, Payload]:
        """Wait for the next message; :class:`BusClosed` after the bus closed and the queue drained."""
        while not self._queue:
            if self._closed:
                raise BusClosed(self.pattern)
            self._waiter = asyncio.get_running_loop().create_future()
            try:
                await self._waiter
            finally:
                self._waiter = None
        return self._queue.popleft()

    def unsubscribe(self) -> None:
        self._bus._remove(self)
        self._close()

    def __aiter__(self) -> AsyncIterator[tuple[str, Payload]]:
        return self._iterate()

    async def _iterate(self) -> AsyncIterator[tuple[str, Payload]]:
        while True:
            try:
                yield await self.get()
            except BusClosed:
                return


class Bus:
    """Topic-based fan-out with bounded, drop-oldest subscriber queues and retained messages."""

    def __init__(self) -> None:
        self._subs: list[Subscription] = []
        self._retained: dict[str, Payload] = {}
        self._closed = False
        self.stats = BusStats()

    def subscribe(self, pattern: str = "#", maxsize: int = 1024) -> Subscription:
        """A new subscription to ``pattern``; retained matches are queued first."""
        sub = Subscription(self, pattern, maxsize)
        for topic, payload in self._retained.items():
            if topic_matches(pattern, topic):
                sub._push(topic, payload)
        if self._closed:
            sub._close()
        else:
            self._subs.append(sub)
        return sub

    def publish(self, topic: str, payload: Payload, retain: bool = False) -> None:
        """Deliver to every matching subscription now (non-blocking); see the module docstring."""
        self.stats.published += 1
        if retain:
            if payload:
                self._retained[topic] = payload
            else:
                self._retained.pop(topic, None)
        for sub in self._subs:
            if topic_matches(sub.pattern, topic):
                self.stats.delivered += 1
                if sub._push(topic, payload):
                    self.stats.dropped += 1

    def wants(self, topic: str) -> bool:
        """Does any subscription match ``topic``? (Publishers skip building payloads nobody reads.)"""
        return any(topic_matches(sub.pattern, topic) for sub in self._subs)

    def retained(self, topic: str) -> Payload | None:
        return self._retained.get(topic)

    def subscriptions(self) -> list[Subscription]:
        return list(self._subs)

    def _remove(self, sub: Subscription) -> None:
        if sub in self._subs:
            self._subs.remove(sub)

    def close(self) -> None:
        """End every subscription (consumers drain what is queued, then stop)."""
        self._closed = True
        for sub in self._subs:
            sub._close()
        self._subs.clear()
