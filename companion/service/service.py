"""The live service: one owner (an ``asyncio.TaskGroup``) for every task, wired from a profile.

Tasks (all periods in *service time* = vehicle seconds, ``ScaledClock(speedup)``):

==================  ==============================================================================
receive path        no task: endpoints call :class:`~companion.service.ingest.Ingest` synchronously
heartbeat           the companion's HEARTBEAT every ``service.heartbeat_period_s``
status              NAMED_VALUE_FLOATs, ``network`` / estimates / ``service/status`` on the bus
supervisor          stale checks, codec error log lines, every ``service.stale_check_period_s``
planning timer      plans every ``planner.step_s`` when no relay fix triggered one (mission.py)
planner             `service.plan_worker: thread` / `process` only: owns the plans' worker thread
                    (plan_runner.py) or planning process (plan_process.py)
recorder            report samples every ``service.record_period_s``
relay driver        its own tasks via ``ctx.spawn`` (engagement, setpoint stream)
tasking             the ILP every ``ilp.update_period_s`` (when ``ilp.enabled``)
sim                 the profile's sim vehicles (``--sim``), on the same loop and speed-up
mqtt                the MQTT publisher (``--mqtt``), a Bus subscriber
console             rich Live view, in wall time
stopper             ends the group at ``--duration`` (vehicle time), SIGINT/SIGTERM or :meth:`stop`
==================  ==============================================================================

Queues: none in the flight path. The Bus gives each subscriber a bounded drop-oldest queue; endpoints drop
the newest datagram when their send buffer is full (counted in ``tx_dropped``); the tlog buffers at most
1 s of wall time. Stopping cancels the group at once (within one loop pass), then closes links, the tlog
and the sim, and writes the report.
"""

from __future__ import annotations

import asyncio
import logging
import signal
import sys
import time
from collections import Counter
from collections.abc import Coroutine
from typing import Any

from companion.clock import ScaledClock
from companion.commands.options import RunOptions
from companion.core.engine import RelayEngine
from companion.core.frames import FastLocalFrame, GeoPoint, LocalFrame
from companion.errors import EndpointError
from companion.mavlink.base import Endpoint
from companion.mavlink.codec import MavCodec, PeerCodecs
from companion.mavlink.endpoints import create_endpoint
from companion.mavlink.router import Router
from companion.mavlink.tlog import TlogWriter
from companion.service.acks import CommandTracker
from companion.service.bus import Bus
from companion.service.component import ServiceComponent, make_signing
from companion.service.drivers import make_relay_driver, relay_drivers
from companion.service.drivers.base import DriverContext, RelayDriver
from companion.service.fixes import counted_fixes
from companion.service.gcs import Announcer, severity_name
from companion.service.health import Health
from companion.service.hooks import ServiceHooks
from companion.service.host import FlightHost
from companion.service.identity import Claims
from companion.service.ingest import Ingest, IngestHooks
from companion.service.links import Links
from companion.service.live_truth import LiveTruth
from companion.service.mission import Mission, NetworkState
from companion.service.plan_process import ProcessPlanRunner
from companion.service.plan_runner import PlanRunner, SyncPlanRunner, ThreadPlanRunner
from companion.service.report import Recorder
from companion.service.telemetry import (
    VehicleStates,
)
from companion.service.watch import ServiceWatch
from companion.settings import (
    driver_settings,
    make_engine,
    profile_fleet,
    radio_range_m,
    relay_guidance,
    relay_sysids,
)

log = logging.getLogger("companion.service")


class _Stop(Exception):
    """Raised by the stopper task to end the TaskGroup."""


class Service(ServiceHooks, ServiceWatch):
    """``await Service(options).run()`` -> the report dict. See the module docstring."""

    def __init__(self, options: RunOptions) -> None:
        self.opt = options
        p = options.profile
        self.profile = p
        self.clock = ScaledClock(options.speedup)
        o = p.origin
        # pymap3d's results, without its ~1 ms of numpy overhead per scalar conversion (the replay's frame)
        self.frame: LocalFrame = FastLocalFrame(GeoPoint(o.lat_deg, o.lon_deg, o.alt_m))
        self.bus = Bus()
        relay = p.relay
        self.relay_sysid = relay.sysid if relay is not None else None
        self.relay_sysids = relay_sysids(p)  # several relays: each its own driver (drivers/multi.py)
        sysid = p.service.system_id or self.relay_sysid or 1
        self.own = (sysid, p.service.component_id)
        # a route moves only on evidence (companion.service.identity), never because its holder went quiet
        self.router = Router(
            now=self.clock.now_s, on_conflict="keep", move_on_silence=False, pinned=options.pin_routes
        )
        self.router.protected = {v.sysid for v in p.vehicles}
        self.signing = make_signing(options.signing_key_file)  # InputError for a bad key file
        codec = self.signing.sending_codec(*self.own) if self.signing is not None else MavCodec(*self.own)
        self.tlog = TlogWriter(options.tlog, overwrite=options.force) if options.tlog else None
        self.links = Links(self.router, codec, self.tlog)
        s = p.service
        self.fleet = profile_fleet(p, options.speedup)
        self.acks = CommandTracker(self.links.send, options.speedup)
        self.announcer = Announcer(
            self.links.to_observers, self.boot_ms, self._publish_event, heartbeat_send=self.links.broadcast
        )
        self.mission = Mission(
            make_engine(p),  # one relay: RelayEngine; k >= 2: MultiRelayEngine
            self.frame,
            self.fleet,
            relay_sysids=self.relay_sysids,
            range_m=radio_range_m(p),
            mode=p.radio.mode,
            altitude_m=p.planner.altitude_m,
        )
        self.engine: RelayEngine = self.mission.engine  # the estimates (and one relay's planner)
        hooks = IngestHooks(self._on_event, self._on_fix, self._on_operator, self._on_statustext)
        self.ingest = Ingest(
            clock=self.clock,
            frame=self.frame,
            fleet=self.fleet,
            links=self.links,
            acks=self.acks,
            hooks=hooks,
            own=self.own,
            tlog=self.tlog,
            claims=Claims(silent_s=self.fleet.stale_after_s, pinned=options.pin_routes),
        )
        self._identity_said: dict[int, float] = {}  # sysid -> wall time of its last conflict announcement
        if self.signing is not None:  # every link's receiving codecs check signatures (one stream table)
            self.ingest.codecs = PeerCodecs(*self.own, **self.signing.receive_options())
            self.ingest.signed_evidence = True  # a verified signature may move a vehicle's route
        self.component = ServiceComponent(self, self.signing)  # PING, commands, parameters (issue 11)
        self.ingest.admit, self.ingest.component = self.component.admit, self.component.receive
        self.vehicle_states = VehicleStates()  # retained vehicle/<id>/state kept true (mode, armed, stale)
        self.recorder = Recorder()
        self.driver: RelayDriver = make_relay_driver(options.relay_driver or p.relay_driver.kind,
                                                     self.relay_sysids, relay_guidance(p))  # fmt: skip
        self.relay_drivers = relay_drivers(self.driver, self.relay_sysids)
        # `thread` / `process`: plans off the loop while the runner's task runs
        self.plan_runner: PlanRunner = (
            ThreadPlanRunner(self.clock.now_s) if s.plan_worker == "thread"
            else ProcessPlanRunner(self.clock.now_s) if s.plan_worker == "process"
            else SyncPlanRunner()
        )  # fmt: skip
        trackers = [v.sysid for v in p.by_role("tracker")]
        self.fix_log, self.fix_score = counted_fixes(trackers, self.relay_sysids,
                                                     lambda: (self.mission.range_m, self.mission.mode))
        self.host = FlightHost(
            self.mission, self.recorder, self.driver if self.relay_sysid is not None else None,
            self.announcer.event, record_period_s=s.record_period_s, stale_after_s=self.fleet.stale_after_s,
            on_plan=self._publish_plan, drivers=self.relay_drivers, runner=self.plan_runner,
            wall_s=time.monotonic, fixes=self.fix_log,
            marks=self.links.log_only if self.tlog is not None else None,  # the replay plans at them
        )  # fmt: skip
        self.schedule = self._schedule()
        self.health = Health(options.speedup, self._say, shed=self._shed)
        self._hinted_silence = False
        self._guided_since: tuple[float, int] | None = None
        self._wall0 = time.monotonic()
        self.counts: Counter[str] = Counter()
        self.sim: Any = None  # companion.service.simproc.SimProcess with --sim
        self.tasking: Any = None  # companion.service.tasking.TrackerTasking with ilp.enabled
        self.mqtt: Any = None  # companion.service.mqtt.MqttPublisher with --mqtt
        self.mqtt_task: asyncio.Task[None] | None = None
        self.web: Any = None  # companion.web.live.LiveWeb with --web
        self.executors: list[Any] = []  # worker pools (the ILP) shut down after the run
        self.truth_path: str | None = options.truth
        self.live_truth: LiveTruth | None = None  # the sim's truth scored during the run (runtime.before_run)
        self._stop = asyncio.Event()
        self.sim_started = asyncio.Event()  # set at the first vehicle discovered
        self.first_vehicle_s = 0.0
        self._tg: asyncio.TaskGroup | None = None
        self._codec_seen = (0, 0, 0)
        self.wall_s = 0.0
        self._net: NetworkState | None = None  # the network as of the last status tick
        self.t_end_s = 0.0
        self.stopping = False
        self.t0_s = 0.0  # service time when the run (and the sim) started; --duration counts from here
        self.started = False
        self.stopped_by_signal = False  # SIGINT/SIGTERM: the report is written without its plots
        self.signalled_at: float | None = None  # time.monotonic() of the signal (the report says how long)
        self._stop_phases: dict[str, float] = {}  # stop phase -> wall s since the signal (stop_phases_s)

    # --- small helpers ----------------------------------------------------------------------------------
    @property
    def truth_offset_s(self) -> float | None:
        """Sim clock - service clock (the in-process sim only): where the recorder's truth time comes from."""
        return self.host.truth_offset_s

    @truth_offset_s.setter
    def truth_offset_s(self, value: float | None) -> None:
        self.host.truth_offset_s = value

    def _phase(self, name: str) -> None:
        """Mark the end of a stop phase (after a signal): the report says where the stop spent its time."""
        from companion.service import runtime  # imported where used, as _stopper and run() do

        runtime.mark_stop_phase(self._stop_phases, self.signalled_at, name)

    def boot_ms(self) -> int:
        return int(max(0.0, self.clock.now_s()) * 1000.0)

    def stop(self) -> None:
        """Ask the service to stop (thread-unsafe; from the loop)."""
        self._stop.set()

    def spawn(self, coro: Coroutine[Any, Any, None], name: str) -> None:
        assert self._tg is not None, "spawn() is only valid while the service runs"
        self._tg.create_task(coro, name=name)

    def _publish_event(self, text: str, severity: int) -> None:
        self.bus.publish(
            "service/event", {"t_s": self.clock.now_s(), "severity": severity_name(severity), "text": text}
        )

    # --- links ------------------------------------------------------------------------------------------
    async def open_link(self, url: str | Endpoint, kind: str) -> Endpoint:
        """Open (or start) an endpoint and register it; EndpointError naming the URL if it cannot."""
        ep = create_endpoint(url) if isinstance(url, str) else url
        await ep.start(self.ingest.sink_for(ep))
        self.links.add(ep, kind)
        return ep

    async def attach(self, url: str) -> Endpoint:
        """For relay drivers: an extra link bridged to the fleet (like a GCS, but not an operator)."""
        return await self.open_link(url, "attach")

    async def _open_all(self) -> None:
        try:
            for url in self.opt.mavlink:
                await self.open_link(url, "fleet")
            for ep in self.opt.endpoints:
                await self.open_link(ep, "fleet")
            for url in self.opt.gcs:
                await self.open_link(url, "gcs")
            self.component.warn_insecure(self.opt.gcs)
        except EndpointError:
            await self.links.close()
            raise

    # --- run --------------------------------------------------------------------------------------------
    def _driver_context(self) -> DriverContext:
        settings = driver_settings(self.profile)
        assert self.relay_sysid is not None
        return DriverContext(
            clock=self.clock,
            frame=self.frame,
            relay_sysid=self.relay_sysid,
            fleet=self.fleet,
            send=self.links.send,
            acks=self.acks,
            event=self.announcer.event,
            spawn=self.spawn,
            attach=self.attach,
            boot_ms=self.boot_ms,
            settings=settings,
        )

    async def _stopper(self) -> None:
        """Return (ending the group) at ``--duration`` of service time or when :meth:`stop` is called."""
        from companion.service import runtime

        waits: list[asyncio.Future[Any]] = [asyncio.ensure_future(self._stop.wait())]
        if self.opt.duration_s is not None:
            waits.append(asyncio.ensure_future(self.clock.sleep_until(self.t0_s + self.opt.duration_s)))
        try:
            await asyncio.wait(waits, return_when=asyncio.FIRST_COMPLETED)
        finally:
            for w in waits:
                w.cancel()
        self.stopping = True  # the flight is over: what the shutdown takes is neither flown nor "late"
        self.t_end_s = self.clock.now_s()
        self._phase("stopper_woke")
        await runtime.before_stop(self)
        self._phase("before_stop")
        raise _Stop

    def _signalled(self) -> None:
        """SIGINT/SIGTERM: stop now (the stop must take under a second: no plots, see runtime.make_report)."""
        self.stopped_by_signal = True
        if self.signalled_at is None:
            self.signalled_at = time.monotonic()
        self._stop.set()

    def _install_signals(self) -> list[signal.Signals]:
        loop = asyncio.get_running_loop()
        installed: list[signal.Signals] = []
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                loop.add_signal_handler(sig, self._signalled)
                installed.append(sig)
            except (NotImplementedError, RuntimeError, ValueError):  # not the main thread / platform
                pass
        return installed

    async def run(self) -> dict[str, Any]:
        """Open links, run every task until stopped, close everything, return the report."""
        from companion.service import runtime  # sim, MQTT, tasking and report wiring

        await self._open_all()
        self.plan_runner.start()  # a process runner's imports overlap the sim's start; its task owns it then
        sigs = self._install_signals()
        wall0 = self._wall0 = time.monotonic()
        self.bus.publish("service/status", self.status_payload("starting"), retain=True)
        try:
            await runtime.before_run(self)
            self.t0_s = self.clock.now_s()
            self.started = True
            if self.opt.banner:
                print(runtime.banner(self), file=sys.stderr, flush=True)
            try:
                async with asyncio.TaskGroup() as tg:
                    self._tg = tg
                    tg.create_task(self.plan_runner.run(), name="planner")
                    tg.create_task(self.schedule.run(self.clock), name="schedule")
                    if self.relay_sysid is not None:
                        ctx = self._driver_context()
                        self.component.attach_driver(ctx)
                        await self.driver.start(ctx)
                    runtime.spawn_optional(self, tg)
                    tg.create_task(self._stopper(), name="stopper")
            except* _Stop:
                pass
        finally:
            self._tg = None
            await self.plan_runner.close()  # no-op when its task stopped it
            self._phase("tasks_cancelled")
            if not self.stopping:
                self.t_end_s = self.clock.now_s()
            self.wall_s = time.monotonic() - wall0
            # the handlers stay until the report is written: a SIGTERM during the wind-down (a run ended
            # by --duration drawing its plots) only drops the plots; the default action would lose the report
            await self.driver.stop()
            self.acks.cancel_all()
            self._phase("driver_stopped")
            await runtime.after_run(self)
            self._phase("sim_stopped")
            self.bus.publish("service/status", self.status_payload("offline"), retain=True)
            await self.links.close()
            self.component.close()
            self._phase("links_closed")
            if self.tlog is not None:
                self.tlog.close()
            self._phase("tlog_closed")
        try:
            report = runtime.make_report(self, stop_phases=self._stop_phases)
        finally:
            loop = asyncio.get_running_loop()
            for sig in sigs:
                loop.remove_signal_handler(sig)
        self.bus.close()
        return report
