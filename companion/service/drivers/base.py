"""What every relay driver shares: its settings, statistics, the service context and the driver protocol.

A driver turns the planner's path into what the relay's autopilot flies, and is an adapter around the
one :class:`~companion.core.engagement.EngagementMachine` (who flies the relay). It gets a
:class:`DriverContext` from the service (clock, frame, the fleet record of the relay, a routed ``send``,
the :class:`~companion.service.acks.CommandTracker`, an ``event`` sink for STATUSTEXT + MQTT + console,
``spawn`` to run tasks under the service's TaskGroup, and ``attach`` to open an extra MAVLink endpoint
bridged to the fleet - what the MAVSDK driver connects to).

* ``await start(ctx)`` - begin (spawn the driver's tasks); returns at once.
* ``update_plan(path, t_s)`` - a new :class:`~companion.service.drivers.guidance.PlannedPath`.
* ``on_relay_fix(t_s, t_in_perf)`` - the relay's position just arrived: guidance goes out now (at most
  ``max_hz``), so position-in to setpoint-out is one pass through the event loop.
* ``operator_command(msg)`` - a ground station's command to the relay, seen on a GCS link.
* ``operator_request(action, source)`` - an explicit ``pause`` / ``resume`` for the companion.
* ``identity_changed()`` - the relay's route moved to another source (a spoofer held it before): the
  engagement starts again from discovery, by the start-up policy.
* ``await stop()`` - stop commanding. Nothing is sent on stop: ArduPilot GUIDED loiters at the last
  target and PX4 leaves OFFBOARD for HOLD by itself when the stream stops.
"""

from __future__ import annotations

from collections import Counter, deque
from collections.abc import Awaitable, Callable, Coroutine
from dataclasses import dataclass, field
from typing import Any, Protocol

from companion.clock import Clock
from companion.core.engagement import OnStart
from companion.core.frames import LocalFrame
from companion.mavlink.dialect import MAVLinkMessage
from companion.service.acks import CommandTracker
from companion.service.drivers.guidance import PlannedPath
from companion.service.fleet import Fleet

Event = Callable[[str, int], None]  # (text, MAV_SEVERITY)


@dataclass(frozen=True)
class DriverSettings:
    """Relay driver settings (profile ``relay_driver``); periods in vehicle seconds."""

    kind: str = "pymavlink"
    guidance: str = "auto"
    stream_hz: float = 4.0
    max_hz: float = 10.0
    carrot_s: float = 60.0
    ack_timeout_s: float = 1.0
    mode_retries: int = 3
    retry_interval_s: float = 5.0
    prime_s: float = 1.0
    on_start: OnStart = "engage"
    altitude_m: float = 1000.0


@dataclass
class DriverStats:
    state: str = "waiting"
    guidance: str = "-"
    mode: str = "-"
    setpoints_sent: int = 0
    mode_requests: int = 0
    mode_failures: int = 0
    engagements: int = 0
    mode_lost: int = 0
    pauses: int = 0
    resumes: int = 0
    speed_commands: int = 0
    acks: Counter[str] = field(default_factory=Counter)
    latencies_s: deque[float] = field(default_factory=lambda: deque(maxlen=20_000))  # bounded: the last 20k

    def as_dict(self) -> dict[str, Any]:
        return {
            "state": self.state,
            "guidance": self.guidance,
            "mode": self.mode,
            "setpoints_sent": self.setpoints_sent,
            "mode_requests": self.mode_requests,
            "mode_failures": self.mode_failures,
            "engagements": self.engagements,
            "mode_lost": self.mode_lost,
            "pauses": self.pauses,
            "resumes": self.resumes,
            "speed_commands": self.speed_commands,
            "acks": dict(self.acks),
        }


@dataclass
class DriverContext:
    clock: Clock
    frame: LocalFrame
    relay_sysid: int
    fleet: Fleet
    send: Callable[[MAVLinkMessage, int], bool]
    acks: CommandTracker
    event: Event
    spawn: Callable[[Coroutine[Any, Any, None], str], None]
    attach: Callable[[str], Awaitable[Any]]
    boot_ms: Callable[[], int]
    settings: DriverSettings


class RelayDriver(Protocol):
    name: str

    async def start(self, ctx: DriverContext) -> None: ...

    def update_plan(self, path: PlannedPath, t_s: float) -> None: ...

    def on_relay_fix(self, t_s: float, t_in_perf: float | None = None) -> None: ...

    def operator_command(self, msg: MAVLinkMessage) -> None: ...

    def operator_request(self, action: str, source: str) -> tuple[bool, str]: ...

    def identity_changed(self) -> None: ...

    async def stop(self) -> None: ...

    def stats(self) -> DriverStats: ...
