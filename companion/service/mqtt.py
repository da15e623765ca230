"""MQTT publisher (aiomqtt): the service's :class:`~companion.service.bus.Bus` mirrored to a broker as JSON.

>>> pub = MqttPublisher(bus, "mqtt://127.0.0.1:1883", profile="demo")   # EndpointError on a bad URL
>>> task = tg.create_task(pub.run())        # connects, reconnects, never raises MqttError
>>> pub.stop(); await task                  # publishes the retained "offline" status, disconnects cleanly

URL: ``mqtt://HOST[:PORT][/PREFIX]`` (port 1883 by default). Every Bus topic ``T`` is published as
``PREFIX/T``; the default prefix is ``companion/<profile>``. Payloads are JSON objects (SI units, ``t_s`` =
service vehicle time, non-finite floats as ``null``); every payload also carries ``wall_unix_s`` (the wall
clock, UNIX seconds, when it was handed to the publisher; in the last will: when the connection was made)
and ``t_s`` (added where the topic has none). The fields each topic always has (:data:`TOPIC_FIELDS`) and
a JSON Schema per topic (``companion/schemas/*.json``, :func:`companion.schemas.schema_for`) are checked
against a live run through a real broker in the tests::

    <prefix>/service/status           retained, QoS 1: state ("starting", "online", "stopping", "offline"),
                                      profile, t_s, speedup, plans, driver_state, setpoints_sent,
                                      messages_in, messages_out, bad_data, rate_limited, shed_datagrams
                                      (input dropped unparsed), probability, connected, vehicles.
                                      Last will (set at every connect): {"state": "offline", "profile",
                                      "reason": "connection lost"}; a clean stop publishes "offline" too.
    <prefix>/service/event            t_s, severity (MAV_SEVERITY name), text [, sysid of the sender]
    <prefix>/vehicle/<sysid>/estimate t_s, sysid, role, x_m, y_m, vx_mps, vy_mps, lat_deg, lon_deg, alt_m,
                                      stale, estimated (False: the raw last fix, not a Kalman estimate)
    <prefix>/vehicle/<sysid>/state    retained, refreshed on every mode / armed / stale / boot change:
                                      sysid, role, autopilot, mav_type, mode, armed, stale, boots,
                                      service_online (false, with stale true, once the service stopped)
    <prefix>/network                  t_s, mode, range_m, probability, connected, nodes [sysid],
                                      edges [[a, b]] (hard-range links between the estimates and the relay)
    <prefix>/relay/plan               t_s, algorithm, speed_mps, yaw_rad, probability, latency_ms,
                                      path [[lat, lon]], path_m [[x, y]] (one relay: its plan; several:
                                      the first relay's, with relay (its sysid) and relays {sysid: the
                                      payload of relay/<sysid>/plan})
    <prefix>/relay/<sysid>/plan       several relays only, one per relay at every joint plan: the fields
                                      of relay/plan for this relay and sysid, engagement {state, guidance,
                                      mode, setpoints_sent, engagements, pauses, resumes, mode_lost} (its
                                      own engagement machine), guidance_m [x, y] / guidance_deg [lat, lon]
                                      (the next guidance point: the target its driver last commanded
                                      while it streams, null while it sends nothing - paused, waiting)
    <prefix>/ilp/assignment           t_s, solve_s, status, covered_targets, waypoints {sysid: [lat, lon]},
                                      waypoints_m {sysid: [x, y]}

Flow control - the flight loop never waits on MQTT:

* ``Bus.publish`` is synchronous; the publisher's Bus subscription (``bus_queue`` messages, drop oldest)
  is drained at once by a pump task into an :class:`Outbox`.
* **Outbox drop policy: keep the latest per topic.** A state topic holds at most one unsent payload; a
  newer one replaces it (counted in ``coalesced``). At most ``max_topics`` topics are pending; beyond that
  the oldest pending topic is dropped (``dropped_overflow``). Event topics (``service/event``) are not
  state: they queue FIFO, at most ``event_queue`` of them, dropping the oldest (``dropped_overflow``).
  While the broker is away nothing is sent and the outbox keeps the latest state, which is published on
  reconnect; retained topics are re-published at every connect (a restarted broker has forgotten them).
* Publishes are awaited one at a time in the publisher's own task (at most one message in flight in
  paho's buffer), each bounded by ``publish_timeout_s``; a timeout counts as a lost connection.
* Reconnect forever with jittered exponential backoff (``U(0.5, 1) * min(max, initial * 2**n)`` of wall
  time, :class:`companion.mavlink.base.Backoff`); the connect itself runs in aiomqtt's executor thread and
  is bounded by ``connect_timeout_s``. Broker time is wall time, not vehicle time.

Counters: :attr:`MqttPublisher.stats` (:class:`MqttStats`); ``stats.as_dict()`` is JSON-ready.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import time
import uuid
from collections.abc import Callable

import aiomqtt

from companion.mavlink.base import Backoff
from companion.service.bus import Bus, Payload, Subscription
from companion.service.mqtt_outbox import (  # re-exported: the publisher's public names
    DEFAULT_PORT,
    EVENT_TOPICS,
    STATUS_TOPIC,
    TOPIC_FIELDS,
    MqttStats,
    MqttUrl,
    Outbox,
    default_prefix,
    encode_payload,
    parse_mqtt_url,
)

log = logging.getLogger("companion.mqtt")

__all__ = [
    "DEFAULT_PORT",
    "EVENT_TOPICS",
    "STATUS_TOPIC",
    "TOPIC_FIELDS",
    "MqttPublisher",
    "MqttStats",
    "MqttUrl",
    "Outbox",
    "default_prefix",
    "encode_payload",
    "parse_mqtt_url",
]


class _Lost(Exception):
    """The broker connection went away (raised inside a session)."""


class MqttPublisher:
    """Mirror a :class:`Bus` to an MQTT broker (see the module docstring for topics and policies)."""

    def __init__(
        self,
        bus: Bus,
        url: str | MqttUrl,
        *,
        profile: str,
        prefix: str | None = None,
        client_id: str | None = None,
        bus_queue: int = 4096,
        max_topics: int = 1024,
        event_queue: int = 256,
        keepalive_s: int = 10,
        connect_timeout_s: float = 5.0,
        publish_timeout_s: float = 5.0,
        stop_timeout_s: float = 1.0,
        backoff: Backoff | None = None,
        service_time: Callable[[], float] | None = None,
        wall_time: Callable[[], float] = time.time,
    ) -> None:
        self.url = parse_mqtt_url(url) if isinstance(url, str) else url
        self._service_time = service_time
        self._wall_time = wall_time
        self.profile = profile
        self.prefix = prefix or self.url.prefix or default_prefix(profile)
        self.client_id = client_id or f"companion-{os.getpid()}-{uuid.uuid4().hex[:8]}"
        self.stats = MqttStats()
        self.keepalive_s = keepalive_s
        self.connect_timeout_s = connect_timeout_s
        self.publish_timeout_s = publish_timeout_s
        self.stop_timeout_s = stop_timeout_s
        self._bus = bus
        self._sub: Subscription = bus.subscribe("#", maxsize=bus_queue)
        self._outbox = Outbox(self.stats, max_topics, event_queue)
        self._retained: dict[str, Payload] = {}  # last retained payload per Bus topic (re-sent on connect)
        self._backoff = backoff or Backoff(initial_s=0.2, max_s=10.0)
        self._wake = asyncio.Event()
        self._stopping = asyncio.Event()
        self._reason = "stopped"

    # --- topics and payloads --------------------------------------------------------------------------
    def topic(self, bus_topic: str) -> str:
        """The MQTT topic of a Bus topic: ``PREFIX/bus_topic``."""
        return f"{self.prefix}/{bus_topic}"

    def stamp(self, payload: Payload) -> Payload:
        """``payload`` with ``wall_unix_s`` (wall clock, UNIX s) and ``t_s`` (service time) when it has none
        (an empty payload, which clears a retained topic, stays empty)."""
        if not payload:
            return payload
        out = dict(payload)
        out.setdefault("wall_unix_s", self._wall_time())
        if self._service_time is not None and "t_s" not in out:
            out["t_s"] = self._service_time()
        return out

    def _offline(self, reason: str) -> Payload:
        return self.stamp({"state": "offline", "profile": self.profile, "reason": reason})

    def _will(self) -> aiomqtt.Will:
        # the broker sends it later: its wall_unix_s is when this connection was made, not when it was lost
        payload = self.stamp({"state": "offline", "profile": self.profile, "reason": "connection lost"})
        return aiomqtt.Will(self.topic(STATUS_TOPIC), encode_payload(payload), qos=1, retain=True)

    # --- control --------------------------------------------------------------------------------------
    def stop(self, reason: str = "stopped") -> None:
        """Ask :meth:`run` to flush, publish the retained "offline" status and disconnect cleanly.

        :meth:`run` returns within about ``stop_timeout_s`` of wall time even if the broker is stuck.
        """
        self._reason = reason
        while (item := self._sub.get_nowait()) is not None:  # what the service published up to now goes out
            self._take(*item)
        self._stopping.set()
        self._wake.set()

    async def run(self) -> None:
        """Pump the Bus and keep a broker connection until :meth:`stop` (or the Bus closing).

        Never raises for broker trouble (it is logged and counted); cancellation is honoured (a best-effort
        "offline" status is published first, so a cancelled service does not stay "online").
        """
        pump = asyncio.create_task(self._pump(), name="mqtt-pump")
        conn = asyncio.create_task(self._connection_loop(), name="mqtt-connection")
        try:
            await self._stopping.wait()
            try:
                await asyncio.wait_for(asyncio.shield(conn), self.stop_timeout_s)
            except TimeoutError:
                log.warning(
                    "mqtt %s: no clean stop within %.1f s; dropping the connection",
                    self.url.url,
                    self.stop_timeout_s,
                )
        finally:
            for task in (pump, conn):
                task.cancel()
            await asyncio.gather(pump, conn, return_exceptions=True)
            self._sub.unsubscribe()
            self.stats.connected = False

    async def _pump(self) -> None:
        """Bus -> outbox, as fast as the Bus delivers (this is what keeps the Bus queue from dropping)."""
        async for topic, payload in self._sub:
            self._take(topic, payload)
        self.stop("bus closed")  # the service closed its bus: flush and go offline

    def _take(self, topic: str, payload: Payload) -> None:
        if self._stopping.is_set():  # e.g. a vehicle heard again while the links close: stale by now
            self.stats.after_stop += 1
            return
        self.stats.received += 1
        self.stats.bus_dropped = self._sub.dropped
        retain = self._bus.retained(topic) is payload
        payload = self.stamp(payload)
        if retain:
            self._retained[topic] = payload
        elif not payload and topic in self._retained:  # an empty retained publish clears the topic
            del self._retained[topic]
            retain = True
        self._outbox.put(topic, payload, retain)
        self._wake.set()

    # --- connection -----------------------------------------------------------------------------------
    async def _connection_loop(self) -> None:
        while not self._stopping.is_set():
            client = aiomqtt.Client(
                self.url.host, self.url.port, identifier=self.client_id, will=self._will(),
                keepalive=self.keepalive_s, timeout=self.connect_timeout_s, clean_session=True,
            )  # fmt: skip
            connected = False
            try:
                async with client:
                    connected = True
                    self._on_connected()
                    await self._session(client)
                    return  # stopped cleanly (aexit sends DISCONNECT: no will)
            except (aiomqtt.MqttError, _Lost) as exc:
                self._on_failure(connected, exc)
            delay = self._backoff.next_delay_s()
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._stopping.wait(), delay)

    def _on_connected(self) -> None:
        self.stats.connects += 1
        self.stats.connected = True
        self._backoff.reset()
        log.info("mqtt %s: connected (prefix %s)", self.url.url, self.prefix)

    def _on_failure(self, connected: bool, exc: BaseException) -> None:
        self.stats.connected = False
        self.stats.last_error = str(exc) or type(exc).__name__
        if connected:
            self.stats.disconnects += 1
            log.warning("mqtt %s: connection lost (%s); reconnecting with backoff", self.url.url, exc)
        else:
            self.stats.connect_failures += 1
            if self.stats.connect_failures == 1 or self.stats.connect_failures % 50 == 0:
                log.warning(
                    "mqtt %s: cannot connect (%s), attempt %d; retrying with backoff",
                    self.url.url,
                    exc,
                    self.stats.connect_failures,
                )

    async def _session(self, client: aiomqtt.Client) -> None:
        lost = asyncio.create_task(self._watch(client), name="mqtt-watch")
        try:
            await self._announce(client, lost)
            while True:
                item = self._outbox.pop()
                if item is None:
                    if self._stopping.is_set():
                        await self._publish(client, lost, STATUS_TOPIC, self._offline(self._reason), True)
                        return
                    self._wake.clear()
                    waiter = asyncio.create_task(self._wake.wait())
                    try:
                        await asyncio.wait((waiter, lost), return_when=asyncio.FIRST_COMPLETED)
                    finally:
                        waiter.cancel()
                    if lost.done():
                        raise _Lost(str(lost.exception() or "disconnected"))
                    continue
                topic, payload, retain = item
                try:
                    await self._publish(client, lost, topic, payload, retain)
                except BaseException:
                    self._outbox.put_back(topic, payload, retain)
                    raise
        except asyncio.CancelledError:
            # Cancelled without stop(): say "offline" before aexit's clean DISCONNECT suppresses the will.
            with contextlib.suppress(Exception, asyncio.CancelledError):
                await asyncio.wait_for(
                    client.publish(self.topic(STATUS_TOPIC), encode_payload(self._offline("cancelled")),
                                   qos=0, retain=True), 0.2)  # fmt: skip
            raise
        finally:
            lost.cancel()

    @staticmethod
    async def _watch(client: aiomqtt.Client) -> None:
        """Returns (with MqttError) when the connection drops; we subscribe to nothing."""
        async for _ in client.messages:
            pass

    async def _announce(self, client: aiomqtt.Client, lost: asyncio.Task[None]) -> None:
        """At every connect: the retained topics again (status first; "online" if the service has none)."""
        status = self._retained.get(STATUS_TOPIC)
        if status is None:
            status = {"state": "online", "profile": self.profile, "wall_unix_s": time.time()}
        await self._publish(client, lost, STATUS_TOPIC, status, True)
        for topic, payload in list(self._retained.items()):
            if topic != STATUS_TOPIC:
                await self._publish(client, lost, topic, payload, True)

    async def _publish(
        self, client: aiomqtt.Client, lost: asyncio.Task[None], topic: str, payload: Payload, retain: bool
    ) -> None:
        if lost.done():
            raise _Lost(str(lost.exception() or "disconnected"))
        try:
            data = encode_payload(payload) if payload else b""
        except (TypeError, ValueError) as exc:
            self.stats.encode_errors += 1
            self.stats.last_error = f"{topic}: payload is not JSON-ready: {exc}"
            return
        qos = 1 if topic == STATUS_TOPIC else 0
        await client.publish(self.topic(topic), data, qos=qos, retain=retain, timeout=self.publish_timeout_s)
        self.stats.published += 1
