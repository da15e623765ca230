"""What two parts of the live service use of it, as structural types (no import of the service).

:class:`~companion.service.service.Service` imports :mod:`companion.service.runtime` (the optional parts
of a run and the report) and :mod:`companion.service.component` (the MAVLink component) and hands itself
to them; they take a :class:`RunHost` or a :class:`ComponentHost` instead of importing ``Service`` back,
so there is no import cycle, not even one for annotations. Each protocol names what its module reads,
calls or sets, with ``Service``'s own types; mypy checks that ``Service`` satisfies both where it hands
itself over.
"""

from __future__ import annotations

import asyncio
from collections import Counter
from typing import TYPE_CHECKING, Any, Protocol

if TYPE_CHECKING:
    from companion.clock import ScaledClock
    from companion.commands.options import RunOptions
    from companion.core.frames import LocalFrame
    from companion.mavlink.router import Router
    from companion.mavlink.tlog import TlogWriter
    from companion.profiles import Profile
    from companion.service.acks import CommandTracker
    from companion.service.bus import Bus
    from companion.service.drivers.base import RelayDriver
    from companion.service.fixes import ConnectedCounter, FixLog
    from companion.service.fleet import Fleet
    from companion.service.gcs import Announcer
    from companion.service.health import Health
    from companion.service.host import FlightHost, Schedule
    from companion.service.ingest import Ingest
    from companion.service.links import Links
    from companion.service.live_truth import LiveTruth
    from companion.service.mission import Mission
    from companion.service.report import Recorder
    from companion.service.telemetry import VehicleStates


class ComponentHost(Protocol):
    """What :class:`~companion.service.component.ServiceComponent` uses of the service."""

    profile: Profile
    opt: RunOptions
    own: tuple[int, int]
    clock: ScaledClock
    links: Links
    announcer: Announcer
    relay_sysid: int | None
    driver: RelayDriver
    mission: Mission
    ingest: Ingest
    tlog: TlogWriter | None
    tasking: Any  # companion.service.tasking.TrackerTasking with ilp.enabled

    def operator_request(self, action: str, source: str) -> tuple[bool, str]: ...


class ReportCounters(Protocol):
    def counters(self) -> dict[str, Any]: ...


class RunHost(Protocol):
    """What :mod:`companion.service.runtime` uses of the service: start-up of the optional parts, the
    tasks it spawns, the stop and the report."""

    profile: Profile
    opt: RunOptions
    clock: ScaledClock
    frame: LocalFrame
    bus: Bus
    links: Links
    router: Router
    fleet: Fleet
    acks: CommandTracker
    announcer: Announcer
    mission: Mission
    ingest: Ingest
    driver: RelayDriver
    host: FlightHost
    schedule: Schedule
    health: Health
    recorder: Recorder
    fix_log: FixLog
    fix_score: ConnectedCounter
    vehicle_states: VehicleStates
    relay_sysid: int | None
    counts: Counter[str]
    executors: list[Any]
    sim_started: asyncio.Event
    first_vehicle_s: float
    t0_s: float
    t_end_s: float
    wall_s: float
    stopped_by_signal: bool
    signalled_at: float | None
    # set by runtime.before_run (Any: their modules are imported only when chosen)
    sim: Any
    tasking: Any
    mqtt: Any
    mqtt_task: asyncio.Task[None] | None
    web: Any
    truth_path: str | None
    truth_offset_s: float | None
    live_truth: LiveTruth | None

    @property
    def component(self) -> ReportCounters: ...

    def status_payload(self, state: str) -> dict[str, Any]: ...
