"""The live service's watch: its status tick (NAMED_VALUE_FLOATs, the bus's network / estimates / status),
the supervisor (stale checks, codec error lines), the health monitor's inputs and the one schedule of its
periodic work. A mixin of :class:`~companion.service.service.Service`, which owns the state it names."""

from __future__ import annotations

import logging
import time
from collections import Counter
from typing import Any

from companion.clock import ScaledClock
from companion.core.engine import RelayEngine
from companion.core.frames import LocalFrame
from companion.mavlink.dialect import mavlink as mav
from companion.profiles import Profile
from companion.service.bus import Bus
from companion.service.component import ServiceComponent
from companion.service.drivers.base import RelayDriver
from companion.service.drivers.multi import relay_engagement
from companion.service.fixes import ConnectedCounter
from companion.service.fleet import Fleet, FleetEvent
from companion.service.gcs import Announcer
from companion.service.health import Health
from companion.service.host import FlightHost, Schedule
from companion.service.ingest import Ingest
from companion.service.links import Links
from companion.service.marks import STALE
from companion.service.mission import Mission, NetworkState
from companion.service.telemetry import VehicleStates, estimate_payloads, network_payload

log = logging.getLogger("companion.service")
GUIDANCE_WINDOW_WALL_S = 0.5  # the guidance rate is judged over this much wall time (x100: 50 s of vehicle)
NO_FLEET_HINT_WALL_S = 10.0  # wall s without any vehicle before the service says where it listens


class ServiceWatch:
    """Status, supervision and health of the live service (see the module docstring)."""

    profile: Profile
    clock: ScaledClock
    frame: LocalFrame
    bus: Bus
    fleet: Fleet
    links: Links
    ingest: Ingest
    engine: RelayEngine
    mission: Mission
    host: FlightHost
    fix_score: ConnectedCounter
    schedule: Schedule
    health: Health
    driver: RelayDriver
    announcer: Announcer
    component: ServiceComponent
    vehicle_states: VehicleStates
    relay_sysid: int | None
    counts: Counter[str]
    _codec_seen: tuple[int, int, int]
    _guided_since: tuple[float, int] | None
    _hinted_silence: bool
    _wall0: float
    _net: NetworkState | None
    stopping: bool

    def _on_event(self, ev: FleetEvent) -> None:
        raise NotImplementedError  # ServiceHooks

    def _say(self, text: str, level: str) -> None:
        sev = mav.MAV_SEVERITY_WARNING if level == "warning" else mav.MAV_SEVERITY_NOTICE
        self.announcer.event(text, sev)

    def _shed(self, on: bool) -> None:
        self.counts["load_shed_on" if on else "load_shed_off"] += 1
        self.engine.shed_load(on)

    def _watch_health(self, now: float) -> None:
        """Lag, missed slots, re-inits (health.py); vehicle clock rates; a fleet that never spoke."""
        if self.stopping:
            return
        m = self.mission.counts
        late = self.schedule.take_late()
        d = self.driver.stats() if self.relay_sysid is not None else None
        rate = None  # guidance Hz over a window of >= GUIDANCE_WINDOW_WALL_S of wall time, engaged throughout
        # from the first plan on: before it there is no path to stream (a planning process still starting)
        engaged = d is not None and d.state == "engaged" and self.mission.last_plan is not None
        if not engaged or d is None:
            self._guided_since = None
        elif self._guided_since is None:
            self._guided_since = (now, d.setpoints_sent)
        else:
            t0, n0 = self._guided_since
            if now - t0 >= max(1.0, GUIDANCE_WINDOW_WALL_S * self.clock.speedup):
                rate = (d.setpoints_sent - n0) / (now - t0)
                self._guided_since = (now, d.setpoints_sent)
        self.health.update(now, late, m["plan_slots_missed"], m["estimator_reinitialised"], rate)
        wall = time.monotonic()
        boots = {v.sysid: b for v in self.fleet if (b := v.timebase.last_boot_s) is not None}
        self.health.clock_rate(wall, boots)
        if not self._hinted_silence and len(self.fleet) == 0 and wall - self._wall0 > NO_FLEET_HINT_WALL_S:
            self._hinted_silence = True
            where = ", ".join(ep.spec.url for ep in self.links.of_kind("fleet")) or "no fleet endpoint"
            self.announcer.event(
                f"No vehicle heard after {NO_FLEET_HINT_WALL_S:g} s of wall time on {where}: is the fleet "
                "(or `companion sim PROFILE --connect udpout:HOST:PORT`) running and sending here?",
                mav.MAV_SEVERITY_WARNING,
            )

    # --- planning ---------------------------------------------------------------------------------------
    def _publish_plan(self) -> None:
        if self.bus.wants("relay/plan"):
            payload = self.mission.plan_payload(lambda sid: relay_engagement(self.driver, sid))
            if payload is not None:
                self.bus.publish("relay/plan", payload)
                for sysid, one in (payload.get("relays") or {}).items():  # several relays: each its own
                    self.bus.publish(f"relay/{sysid}/plan", one)

    # --- periodic tasks (one Schedule, companion.service.host) ------------------------------------------
    def _schedule(self) -> Schedule:
        s = self.profile.service
        sched = Schedule()
        sched.every(s.heartbeat_period_s, lambda _t: self.announcer.heartbeat(), "heartbeat")
        sched.every(s.status_period_s, self._status, "status")
        sched.every(s.status_period_s, self._watch_health, "health")
        sched.every(s.stale_check_period_s, self._supervise, "supervisor")
        sched.every(self.mission.step_s, self.host.plan, "planning")
        sched.every(s.record_period_s, self.host.record, "recorder")
        return sched

    def _status(self, now: float) -> None:
        net = self.mission.network(now)
        plan = self.mission.last_plan
        values = {"trackers": float(sum(1 for v in self.fleet.with_role("tracker") if not v.stale))}
        if plan is not None:
            values["conn_prob"] = plan.probability
            values["plan_ms"] = plan.latency_s * 1e3
        if net.connected is not None:
            values["connected"] = 1.0 if net.connected else 0.0
        self.announcer.values(values)
        self._net = net
        if self.bus.wants("network"):
            self.bus.publish("network", network_payload(net, self.mission))
        if self.bus.wants("vehicle/0/estimate"):
            for topic, payload in estimate_payloads(self.mission, self.fleet, self.frame, now):
                self.bus.publish(topic, payload)
        self.bus.publish("service/status", self.status_payload("online"), retain=True)
        for topic, payload in self.vehicle_states.changed(self.fleet):
            self.bus.publish(topic, payload, retain=True)

    def _supervise(self, now: float) -> None:
        self.component.tick()
        events = self.fleet.check_stale(now)
        if events:  # a tlog replay finds them stale here, not on its grid
            self.host.mark(STALE, now)
        for ev in events:
            self._on_event(ev)
        tot = self.ingest.codec_totals()
        seen = (tot.bad_data, tot.unknown_id, tot.bad_signature)
        if seen != self._codec_seen:
            d = [a - b for a, b in zip(seen, self._codec_seen, strict=True)]
            log.warning(
                "MAVLink input: %d bad frames, %d unknown message ids, %d bad signatures dropped (last: %s)",
                d[0],
                d[1],
                d[2],
                tot.last_error,
            )
            self._codec_seen = seen

    def status_payload(self, state: str) -> dict[str, Any]:
        d = self.driver.stats()
        tot = self.ingest.codec_totals()
        net_plan = self.mission.last_plan
        return {
            "state": state,
            "profile": self.profile.name,
            "t_s": self.clock.now_s(),
            "speedup": self.clock.speedup,
            "plans": self.mission.counts["plans"],
            "driver_state": d.state,
            "setpoints_sent": d.setpoints_sent,
            "messages_in": self.ingest.counts["messages_in"],
            "messages_out": self.links.counts["messages_out"],
            "bad_data": tot.bad_data + tot.unknown_id + tot.bad_signature,
            # what the receive budget dropped unparsed (companion.service.receive_budget)
            "rate_limited": self.ingest.counts["rate_limited"],
            "shed_datagrams": self.ingest.counts["shed_datagrams"],
            "probability": net_plan.probability if net_plan is not None else None,
            "connected": self._net.connected if self._net is not None else None,
            "vehicles": len(self.fleet),
            **self.fix_score.running(),  # the network on the fixes received (a real flight's only score)
        }

