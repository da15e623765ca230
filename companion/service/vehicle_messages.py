"""What a discovered vehicle's messages do, by message id (the ingest's per-message handlers).

:class:`~companion.service.ingest.Ingest` has already checked identity (the route's holder, the vehicle's
own component) and handled HEARTBEAT; these handlers see only messages of a discovered vehicle:
positions (timebase, validation, plausibility, then the fix), stamped messages (reboot detection),
COMMAND_ACK / MISSION_ACK, VFR_HUD speeds and STATUSTEXT. Rejections are counted in the ingest's
``counts`` and logged through its rate-limited ``warn``.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable

from companion.core.plausibility import check_report, heading_rad, limits_for
from companion.mavlink.dialect import MAVLinkMessage
from companion.mavlink.dialect import mavlink as mav
from companion.mavlink.units import lat_lon_from_e7
from companion.service.acks import CommandTracker
from companion.service.fleet import Fix, Fleet, FleetEvent, FleetVehicle

#: handler(vehicle, message, service time s, perf_counter at arrival s)
Handler = Callable[[FleetVehicle, MAVLinkMessage, float, float], None]

# stamps watched besides GLOBAL_POSITION_INT (reboots, time going backwards); not ATTITUDE: at 10 Hz it is
# 40 % of an autopilot's stream and adds nothing to what SYSTEM_TIME and positions tell
STAMPED = frozenset({mav.MAVLINK_MSG_ID_SYSTEM_TIME})


class VehicleMessages:
    """The handlers; ``enu(lat_deg, lon_deg, alt_m)`` -> (east, north, up) m in the service's frame; the
    ``on_*`` callbacks are the ingest's hooks (:class:`~companion.service.ingest.IngestHooks`)."""

    def __init__(
        self,
        *,
        fleet: Fleet,
        acks: CommandTracker,
        on_event: Callable[[FleetEvent], None],
        on_fix: Callable[[FleetVehicle, Fix, float], None],
        on_statustext: Callable[[int, str, int], None],
        own_sysid: int,
        counts: Counter[str],
        warn: Callable[..., None],
        enu: Callable[[float, float, float], tuple[float, float, float]],
    ) -> None:
        self.fleet = fleet
        self.acks = acks
        self.on_event = on_event
        self.on_fix = on_fix
        self.on_statustext = on_statustext
        self.own_sysid = own_sysid
        self.counts = counts
        self._warn = warn
        self._enu = enu
        self.handlers: dict[int, Handler] = {
            mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: self.position,
            mav.MAVLINK_MSG_ID_COMMAND_ACK: self.command_ack,
            mav.MAVLINK_MSG_ID_MISSION_ACK: self.mission_ack,
            mav.MAVLINK_MSG_ID_VFR_HUD: self.vfr_hud,
            mav.MAVLINK_MSG_ID_STATUSTEXT: self.statustext,
        }
        for mid in STAMPED:
            self.handlers[mid] = self.stamped

    def stamped(self, v: FleetVehicle, msg: MAVLinkMessage, now: float, _t_in: float) -> None:
        self.stamp(v, msg.time_boot_ms, now)

    def command_ack(self, v: FleetVehicle, msg: MAVLinkMessage, _now: float, _t_in: float) -> None:
        if msg.target_system in (0, self.own_sysid):
            self.acks.on_command_ack(v.sysid, int(msg.command), int(msg.result))

    def mission_ack(self, v: FleetVehicle, msg: MAVLinkMessage, _now: float, _t_in: float) -> None:
        if msg.target_system in (0, self.own_sysid):
            self.acks.on_mission_ack(v.sysid, int(msg.type))

    def vfr_hud(self, v: FleetVehicle, msg: MAVLinkMessage, _now: float, _t_in: float) -> None:
        gs = float(msg.groundspeed)
        if math.isfinite(gs) and math.isfinite(float(msg.airspeed)):
            v.groundspeed_mps = gs
        else:
            self.counts["nonfinite"] += 1
            self._warn("nonfinite", "system %d: VFR_HUD speed is not a number (ignored)", v.sysid)

    def statustext(self, v: FleetVehicle, msg: MAVLinkMessage, _now: float, _t_in: float) -> None:
        text = msg.text if isinstance(msg.text, str) else str(msg.text)
        self.on_statustext(v.sysid, text.rstrip("\x00"), int(msg.severity))

    def stamp(self, v: FleetVehicle, time_boot_ms: int, now: float) -> float:
        """Map a vehicle stamp to service time; NaN when the message's time cannot be used."""
        st = v.timebase.observe(time_boot_ms, now)
        counts = self.counts
        if st.event == "reboot":
            counts["reboot"] += 1
            self._warn(
                "reboot", "system %d rebooted (time_boot_ms reset, confirmed): re-initialised", v.sysid
            )
            self.on_event(self.fleet.reboot(v, now))
        elif st.event == "backwards":
            counts["time_backwards"] += 1
            self._warn("time_backwards", "system %d: time_boot_ms older than the newest (dropped)", v.sysid)
        elif st.event == "pending":
            counts["time_backwards"] += 1
            counts["reboot_pending"] += 1
            self._warn("reboot_pending", "system %d: time_boot_ms far back, a reboot? (dropped)", v.sysid)
        elif st.event == "jump":
            counts["time_jump"] += 1
            self._warn("time_jump", "system %d: time_boot_ms jumped ahead, timebase re-synchronised", v.sysid)
        return st.t_s

    def position(self, v: FleetVehicle, msg: MAVLinkMessage, now: float, t_in: float) -> None:
        t_s = self.stamp(v, msg.time_boot_ms, now)
        if not math.isfinite(t_s):
            return
        try:
            lat, lon = lat_lon_from_e7(int(msg.lat), int(msg.lon))
        except ValueError as exc:
            self.counts["bad_position"] += 1
            self._warn("bad_position", "system %d: GLOBAL_POSITION_INT rejected: %s", v.sysid, exc)
            return
        alt = msg.alt / 1000.0
        hdg = int(msg.hdg)
        lim = limits_for(v.vehicle_class)
        vn, ve = msg.vx / 100.0, msg.vy / 100.0
        reason = check_report(lat, lon, alt, vn, ve, msg.vz / 100.0, hdg, lim)
        e, n, _ = self._enu(lat, lon, alt) if reason is None else (0.0, 0.0, 0.0)
        if reason is None and not v.jump_gate.check(t_s, e, n, lim):
            reason = "jump"
        if reason is not None:
            key = "implausible_" + reason
            self.counts[key] += 1
            self._warn(key, "system %d: GLOBAL_POSITION_INT rejected (" + reason + ")", v.sysid)
            return
        fix = Fix(t_s, e, n, msg.relative_alt / 1000.0, ve, vn, lat, lon, alt, heading_rad(hdg),
                  msg.time_boot_ms / 1000.0)  # fmt: skip
        v.fix = fix
        v.counts["positions"] += 1
        self.counts["positions"] += 1
        self.on_fix(v, fix, t_in)
