"""MQTT plumbing without I/O: the URL form, topic prefixes, the JSON encoding of payloads, the publisher's
counters and its :class:`Outbox` (latest payload per state topic, bounded FIFO for events). The publisher
(:mod:`companion.service.mqtt`) re-exports all of it; see its docstring for topics and policies."""

from __future__ import annotations

import json
import math
import re
from collections import OrderedDict, deque
from dataclasses import asdict, dataclass
from typing import Any
from urllib.parse import urlsplit

from companion.errors import EndpointError
from companion.service.bus import Payload, topic_matches

DEFAULT_PORT = 1883
#: Fields every payload of a topic carries (Bus topic pattern -> field names); see the module docstring.
TOPIC_FIELDS: dict[str, frozenset[str]] = {
    "service/status": frozenset(
        {
            "state",
            "profile",
            "t_s",
            "speedup",
            "plans",
            "driver_state",
            "setpoints_sent",
            "messages_in",
            "messages_out",
            "bad_data",
            "probability",
            "connected",
            "vehicles",
        }
    ),
    "service/event": frozenset({"t_s", "severity", "text"}),
    "vehicle/+/estimate": frozenset(
        {
            "t_s",
            "sysid",
            "role",
            "x_m",
            "y_m",
            "vx_mps",
            "vy_mps",
            "lat_deg",
            "lon_deg",
            "alt_m",
            "stale",
            "estimated",
        }
    ),
    "vehicle/+/state": frozenset(
        {"sysid", "role", "autopilot", "mav_type", "mode", "armed", "stale", "boots", "service_online"}
    ),
    "network": frozenset({"t_s", "mode", "range_m", "probability", "connected", "nodes", "edges"}),
    "relay/plan": frozenset(
        {"t_s", "algorithm", "speed_mps", "yaw_rad", "probability", "latency_ms", "path", "path_m"}
    ),
    "ilp/assignment": frozenset({"t_s", "solve_s", "status", "covered_targets", "waypoints", "waypoints_m"}),
}
STATUS_TOPIC = "service/status"
EVENT_TOPICS: tuple[str, ...] = ("service/event",)
_BAD_TOPIC_CHARS = re.compile(r"[+#\x00]")


@dataclass(frozen=True, slots=True)
class MqttUrl:
    """A parsed ``mqtt://HOST[:PORT][/PREFIX]``; ``prefix`` is '' when the URL gives none."""

    url: str
    host: str
    port: int
    prefix: str


def parse_mqtt_url(url: str) -> MqttUrl:
    """Parse ``mqtt://HOST[:PORT][/PREFIX]``; raises :class:`EndpointError` naming the URL."""
    form = "expected mqtt://HOST[:PORT][/PREFIX]"
    parts = urlsplit(url)
    if parts.scheme != "mqtt":
        raise EndpointError(f"--mqtt {url!r}: unknown scheme {parts.scheme!r}; {form}")
    try:
        host, port = parts.hostname, parts.port
    except ValueError as exc:  # port out of range / not a number
        raise EndpointError(f"--mqtt {url!r}: bad port; {form}") from exc
    if not host:
        raise EndpointError(f"--mqtt {url!r}: no host; {form}")
    if "#" in url or "?" in url or parts.username or parts.password:
        raise EndpointError(f"--mqtt {url!r}: '?', '#' and credentials are not supported; {form}")
    prefix = parts.path.strip("/")
    if _BAD_TOPIC_CHARS.search(prefix) or "//" in prefix:
        raise EndpointError(f"--mqtt {url!r}: the topic prefix {prefix!r} may not contain '+', '#' or '//'")
    return MqttUrl(url, host, DEFAULT_PORT if port is None else port, prefix)


def default_prefix(profile: str) -> str:
    """``companion/<profile>`` with MQTT-special characters and spaces of the name replaced by '_'."""
    name = re.sub(r"[+#/\s\x00]", "_", profile) or "default"
    return f"companion/{name}"


def _finite(value: Any) -> Any:
    """JSON-ready copy with non-finite floats as None and numpy values as Python ones."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {str(k): _finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    tolist = getattr(value, "tolist", None)  # numpy scalar or array
    if callable(tolist):
        return _finite(tolist())
    return value


def encode_payload(payload: Payload) -> bytes:
    """Compact JSON; NaN/inf become null (strict JSON), numpy values become numbers and lists.

    Raises TypeError / ValueError for a payload that is not JSON-ready (counted by the publisher).
    """
    try:
        text = json.dumps(payload, separators=(",", ":"), allow_nan=False)
    except (TypeError, ValueError):
        text = json.dumps(_finite(payload), separators=(",", ":"), allow_nan=False)
    return text.encode("utf-8")


@dataclass(slots=True)
class MqttStats:
    """Publisher counters (monotonic). ``connected`` and ``last_error`` are the current state."""

    received: int = 0  # messages taken from the Bus
    bus_dropped: int = 0  # dropped by the Bus subscription (drop oldest) before the pump took them
    published: int = 0  # handed to the broker
    coalesced: int = 0  # unsent state replaced by a newer payload of the same topic (keep latest)
    dropped_overflow: int = 0  # outbox full: oldest pending topic / oldest event dropped
    encode_errors: int = 0  # payloads that are not JSON-ready (dropped)
    connects: int = 0  # successful connections (first one included)
    connect_failures: int = 0  # failed connection attempts (refused, timeout, negative CONNACK)
    disconnects: int = 0  # connections lost after being established (incl. publish timeouts)
    after_stop: int = 0  # Bus messages published after stop() (not sent: the last word was said)
    connected: bool = False
    last_error: str = ""

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


class Outbox:
    """Pending messages: latest payload per state topic (insertion order), FIFO for event topics."""

    def __init__(
        self,
        stats: MqttStats,
        max_topics: int = 1024,
        event_queue: int = 256,
        event_topics: tuple[str, ...] = EVENT_TOPICS,
    ) -> None:
        if max_topics < 1 or event_queue < 1:
            raise ValueError("max_topics and event_queue must be >= 1")
        self._stats = stats
        self._max_topics = max_topics
        self._event_topics = event_topics
        self._state: OrderedDict[str, tuple[Payload, bool]] = OrderedDict()
        self._events: deque[tuple[str, Payload, bool]] = deque()
        self._event_max = event_queue

    def __len__(self) -> int:
        return len(self._state) + len(self._events)

    def _is_event(self, topic: str) -> bool:
        return any(topic_matches(p, topic) for p in self._event_topics)

    def put(self, topic: str, payload: Payload, retain: bool) -> None:
        if self._is_event(topic):
            if len(self._events) >= self._event_max:
                self._events.popleft()
                self._stats.dropped_overflow += 1
            self._events.append((topic, payload, retain))
            return
        if topic in self._state:
            self._stats.coalesced += 1
            self._state[topic] = (payload, retain)  # keeps its place in the order
            return
        if len(self._state) >= self._max_topics:
            self._state.popitem(last=False)
            self._stats.dropped_overflow += 1
        self._state[topic] = (payload, retain)

    def put_back(self, topic: str, payload: Payload, retain: bool) -> None:
        """Re-queue a message whose publish failed, unless a newer payload of its topic is pending."""
        if self._is_event(topic):
            if len(self._events) < self._event_max:
                self._events.appendleft((topic, payload, retain))
        elif topic not in self._state and len(self._state) < self._max_topics:
            self._state[topic] = (payload, retain)
            self._state.move_to_end(topic, last=False)

    def pop(self) -> tuple[str, Payload, bool] | None:
        """The next message: events first (rare, ordered), then the oldest pending state topic."""
        if self._events:
            return self._events.popleft()
        if self._state:
            topic, (payload, retain) = self._state.popitem(last=False)
            return topic, payload, retain
        return None
