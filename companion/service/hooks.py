"""The live service's ingest hooks (fleet events, identity events, fixes, operator commands, STATUSTEXT) and
the operator hook. A mixin of :class:`~companion.service.service.Service`, which owns the state it names."""

from __future__ import annotations

import asyncio
import logging
import time
from collections import Counter
from typing import Any

from companion.clock import ScaledClock
from companion.mavlink.dialect import MAVLinkMessage
from companion.mavlink.dialect import mavlink as mav
from companion.service.bus import Bus
from companion.service.drivers.base import RelayDriver
from companion.service.fleet import Fix, Fleet, FleetEvent, FleetVehicle
from companion.service.gcs import Announcer, severity_name
from companion.service.host import FlightHost
from companion.service.mission import Mission
from companion.service.telemetry import vehicle_state_payload

log = logging.getLogger("companion.service")
IDENTITY_EVENT_EVERY_S = 10.0  # wall seconds between announcements of conflicts for one vehicle


class ServiceHooks:
    """What the ingest calls (see the module docstring)."""

    clock: ScaledClock
    bus: Bus
    fleet: Fleet
    mission: Mission
    host: FlightHost
    driver: RelayDriver
    announcer: Announcer
    relay_sysid: int | None
    relay_drivers: dict[int, RelayDriver]  # sysid -> its driver (one relay: {sysid: driver})
    counts: Counter[str]
    sim_started: asyncio.Event
    first_vehicle_s: float
    _identity_said: dict[int, float]
    tasking: Any  # companion.service.tasking.TrackerTasking with ilp.enabled

    # --- ingest hooks -----------------------------------------------------------------------------------
    def _on_event(self, ev: FleetEvent) -> None:
        v = ev.vehicle
        label = f"{v.role.capitalize()} {v.sysid}"
        if ev.kind in ("unexpected", "conflict", "route_moved") or not v.expected:
            self._on_identity_event(ev, label)
        else:
            if ev.kind == "discovered" and not self.sim_started.is_set():
                self.first_vehicle_s = ev.t_s
                self.sim_started.set()
            self.host.on_fleet_event(ev)
        self.bus.publish(f"vehicle/{v.sysid}/state", vehicle_state_payload(v), retain=True)

    def _on_identity_event(self, ev: FleetEvent, label: str) -> None:
        """Unexpected ids, conflicts, route moves (announced, rate-limited per vehicle on wall time)."""
        v = ev.vehicle
        self.counts[f"identity_{ev.kind}"] += 1
        if ev.kind == "route_moved":
            self.mission.reset_vehicle(v.sysid)  # a new source: its estimate starts afresh
            if v.sysid in self.relay_drivers:  # whatever the old source showed, its engagement starts again
                self.relay_drivers[v.sysid].identity_changed()
            self.announcer.event(f"{label} route moved to {ev.detail}", mav.MAV_SEVERITY_WARNING)
        elif ev.kind in ("unexpected", "conflict"):
            wall, key = time.monotonic(), v.sysid if ev.kind == "conflict" else -1
            if wall - self._identity_said.get(key, -1e9) < IDENTITY_EVENT_EVERY_S:
                return
            self._identity_said[key] = wall
            if ev.kind == "unexpected":
                ids = ",".join(str(i) for i in sorted(self.fleet.unexpected_ids))
                self.announcer.event(
                    f"Unexpected system ids (not planned with): {ids}", mav.MAV_SEVERITY_WARNING
                )
            else:
                self.announcer.event(
                    f"{label}: identity conflict, {ev.detail} ignored", mav.MAV_SEVERITY_CRITICAL
                )
        else:
            return  # stale / back / reboot of an unexpected vehicle: not the operator's concern
        if v.expected:
            self.bus.publish(f"vehicle/{v.sysid}/state", vehicle_state_payload(v), retain=True)

    def _on_fix(self, v: FleetVehicle, fix: Fix, t_in: float) -> None:
        self.host.on_fix(v, fix, self.clock.now_s(), t_in)

    def _on_operator(self, target: int, msg: MAVLinkMessage) -> None:
        self.counts["operator_commands"] += 1
        if self.relay_sysid is not None and target == 0:
            self.driver.operator_command(msg)  # every relay's driver
        elif target in self.relay_drivers:  # that relay's own: the others stay guided
            self.relay_drivers[target].operator_command(msg)
        v = self.fleet.get(target)
        if self.tasking is not None and v is not None and v.role == "tracker":
            self.tasking.operator_command(target, msg)

    def operator_request(self, action: str, source: str) -> tuple[bool, str]:
        """The operator hook: ``pause`` or ``resume`` the companion's guidance of the relay and its tasking
        of the trackers (from a MAVLink command, the web page or an API); (accepted, what happened). See
        companion.core.engagement."""
        self.counts[f"operator_{action}"] += 1
        if self.tasking is not None and action in ("pause", "resume"):
            self.tasking.operator_request(action, source)
        if self.relay_sysid is None:
            return False, "no relay in this profile"
        return self.driver.operator_request(action, source)

    def _on_statustext(self, sysid: int, text: str, severity: int) -> None:
        log.info("system %d says [%s] %s", sysid, severity_name(severity), text)
        self.bus.publish(
            "service/event",
            {"t_s": self.clock.now_s(), "sysid": sysid, "severity": severity_name(severity), "text": text},
        )

