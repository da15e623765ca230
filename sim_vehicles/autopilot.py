"""The MAVLink side of a sim vehicle: messages in -> messages out, given vehicle time. Pure (no I/O).

:class:`Autopilot` wraps a :class:`~sim_vehicles.models.SimVehicle` and behaves on the wire like the
chosen :class:`~sim_vehicles.personalities.Personality`:

* :meth:`Autopilot.handle` takes one decoded message and the vehicle time and returns what to send back
  (:class:`Out`: to the requesting peer, or to every peer). Commands get a COMMAND_ACK with the result
  the real autopilot gives (:mod:`sim_vehicles.commands`); guidance is handled in
  :mod:`sim_vehicles.guidance`.
* :meth:`Autopilot.poll` runs the timeouts (PX4 offboard loss, takeoff complete, touchdown).
* :meth:`Autopilot.telemetry` builds a stream message; position messages come in two phases
  (:meth:`sample` then :meth:`finish`) so a runner can convert many positions to geodetic at once.

Wire positions are ``LocalFrame.to_geodetic(x, y, up)`` of the ENU state, so ``LocalFrame.to_enu`` of a
received fix gives back exactly the ENU the sim flew; ``relative_alt`` is the ENU ``up`` (height above
the flat ground of the home point). Bad input never raises: it is counted in :attr:`Autopilot.stats`
and answered with the right COMMAND_ACK / MISSION_ACK result or a rate-limited STATUSTEXT.
"""

from __future__ import annotations

import math

import numpy as np

from companion.core.frames import LocalFrame
from companion.mavlink.dialect import MAVLinkMessage
from companion.mavlink.dialect import mavlink as mav
from sim_vehicles import commands, guidance
from sim_vehicles import streams as st
from sim_vehicles.models import Measurement, SimVehicle
from sim_vehicles.params import AutopilotSettings, ParamStore, build_params, decode_value
from sim_vehicles.personalities import Mode, Personality
from sim_vehicles.protocol import (
    COMPONENT_ID,
    PROTECTED,
    STATUSTEXT_CHUNK,
    STATUSTEXT_MIN_INTERVAL_S,
    AutopilotStats,
    Out,
    Setpoint,
)


class Autopilot:
    """One sim autopilot (system ``vehicle.spec.sysid``, component 1)."""

    def __init__(
        self,
        vehicle: SimVehicle,
        personality: Personality,
        frame: LocalFrame,
        *,
        mode: Mode | None = None,
        armed: bool = True,
        boot_t_s: float = 0.0,
        unix0_s: float = 1.7e9,
        position_hz: float = 5.0,
        gps_noise_m: float = 3.0,
        vel_noise_mps: float = 0.3,
        rng: np.random.Generator | None = None,
        signing_required: bool = False,
        takeoff_up_m: float | None = None,
    ) -> None:
        self.vehicle = vehicle
        self.p = personality
        self.frame = frame
        self.sysid = vehicle.spec.sysid
        self.kind = vehicle.kind
        self.mode = mode or personality.initial_mode(vehicle.kind, vehicle.spec.role, vehicle.scripted)
        self.armed = bool(armed) or vehicle.scripted
        self.boot_t_s = float(boot_t_s)
        self.unix0_s = float(unix0_s)
        self.gps_noise_m = float(gps_noise_m)
        self.vel_noise_mps = float(vel_noise_mps)
        self.rng = rng if rng is not None else np.random.default_rng(vehicle.spec.sysid)
        self.signing_required = signing_required
        self.stats = AutopilotStats()
        self.streams = st.StreamTable(position_hz)
        self.settings = AutopilotSettings(
            sysid_param=self.sysid,
            takeoff_up_m=takeoff_up_m if takeoff_up_m is not None else max(vehicle.spec.up_m, 10.0),
        )
        self.params: ParamStore = build_params(personality.name, vehicle, self.settings)
        self.home_xy_m = (vehicle.spec.x_m, vehicle.spec.y_m)
        lat, lon, alt = frame.to_geodetic(vehicle.spec.x_m, vehicle.spec.y_m, 0.0)
        self.home_geo = (float(lat), float(lon), float(alt))
        self.last_fix_geo = self.home_geo  # latest reported (lat, lon, alt): cheap altitude conversions
        self.last_setpoint: Setpoint | None = None  # PX4: the offboard "proof of life" and its value
        self.target: Setpoint | None = None  # what POSITION_TARGET_GLOBAL_INT reports
        self._text_last: dict[str, float] = {}
        self._text_id = 0

    # --- time ------------------------------------------------------------------------------------------
    def boot_ms(self, t_s: float) -> int:
        return round(max(0.0, t_s - self.boot_t_s) * 1000.0) & 0xFFFFFFFF

    def boot_us(self, t_s: float) -> int:
        return round(max(0.0, t_s - self.boot_t_s) * 1e6)

    # --- receive ---------------------------------------------------------------------------------------
    def handle(self, msg: MAVLinkMessage, now_s: float) -> list[Out]:
        """React to one message received at vehicle time ``now_s``; never raises on bad content."""
        self.stats.messages_in += 1
        self.vehicle.advance_to(now_s)
        out = self.poll(now_s)
        mid = msg.get_msgId()
        if not self._for_me(msg, now_s, out):
            return out
        if self.signing_required and mid in PROTECTED and not msg.get_signed():
            self.stats.unsigned_dropped += 1
            self.stats.reject("unsigned")
            out += self.say(f"Signing: dropped unsigned {msg.get_type()}", "unsigned", now_s)
            return out
        try:
            out += self._dispatch(msg, mid, now_s)
        except (ValueError, OverflowError, ArithmeticError) as exc:  # malformed field values
            self.stats.reject("bad value")
            out += self.say(f"Rejected {msg.get_type()}: {exc}", "bad value", now_s)
        return out

    def _for_me(self, msg: MAVLinkMessage, now_s: float, out: list[Out]) -> bool:
        ts = getattr(msg, "target_system", None)
        if ts is None or ts in (0, self.sysid):
            tc = getattr(msg, "target_component", 0)
            return tc in (0, COMPONENT_ID) or msg.get_msgId() == mav.MAVLINK_MSG_ID_PING
        if msg.get_msgId() == mav.MAVLINK_MSG_ID_PING:
            return True  # a ping response for someone else: handled (ignored) below
        self.stats.wrong_target += 1
        self.stats.reject("wrong target_system")
        out += self.say(
            f"Ignored {msg.get_type()} for system {ts}", "wrong target", now_s, mav.MAV_SEVERITY_NOTICE
        )
        return False

    def _dispatch(self, msg: MAVLinkMessage, mid: int, now_s: float) -> list[Out]:
        c, g = commands, guidance
        if mid in (mav.MAVLINK_MSG_ID_COMMAND_LONG, mav.MAVLINK_MSG_ID_COMMAND_INT):
            return c.handle_command(self, msg, now_s)
        if mid == mav.MAVLINK_MSG_ID_SET_MODE:
            return c.handle_set_mode_message(self, msg, now_s)
        if mid == mav.MAVLINK_MSG_ID_SET_POSITION_TARGET_GLOBAL_INT:
            return g.handle_setpoint(self, msg, now_s)
        if mid == mav.MAVLINK_MSG_ID_MISSION_ITEM_INT:
            return g.handle_mission_item(self, msg, now_s)
        if mid in (
            mav.MAVLINK_MSG_ID_MISSION_REQUEST_LIST,
            mav.MAVLINK_MSG_ID_MISSION_COUNT,
            mav.MAVLINK_MSG_ID_MISSION_CLEAR_ALL,
            mav.MAVLINK_MSG_ID_MISSION_ITEM,
        ):
            return g.handle_mission_protocol(self, msg, now_s)
        if mid == mav.MAVLINK_MSG_ID_PARAM_REQUEST_LIST:
            return [Out(self.params.param_value(n)) for n in self.params.names()]
        if mid == mav.MAVLINK_MSG_ID_PARAM_REQUEST_READ:
            return self._param_read(msg, now_s)
        if mid == mav.MAVLINK_MSG_ID_PARAM_SET:
            return self._param_set(msg, now_s)
        if mid == mav.MAVLINK_MSG_ID_PING:
            return self._ping(msg)
        if mid == mav.MAVLINK_MSG_ID_TIMESYNC:
            if msg.tc1 == 0:
                return [Out(mav.MAVLink_timesync_message(self.boot_us(now_s) * 1000, msg.ts1))]
            return []
        if mid == mav.MAVLINK_MSG_ID_REQUEST_DATA_STREAM:
            return self._request_data_stream(msg, now_s)
        return []  # HEARTBEAT of a GCS, and everything else an autopilot may ignore

    # --- parameters, ping, data streams ----------------------------------------------------------------
    def _param_read(self, msg: MAVLinkMessage, now_s: float) -> list[Out]:
        name: str | int = msg.param_index if msg.param_index >= 0 else str(msg.param_id)
        d = self.params.definition(name)
        if d is None:
            self.stats.reject("unknown parameter")
            return self.say(f"Unknown parameter {name}", "unknown parameter", now_s)
        return [Out(self.params.param_value(d.name))]

    def _param_set(self, msg: MAVLinkMessage, now_s: float) -> list[Out]:
        name = str(msg.param_id)
        d = self.params.definition(name)
        if d is None:
            self.stats.reject("unknown parameter")
            return self.say(f"Unknown parameter {name}", "unknown parameter", now_s)
        value = decode_value(float(msg.param_value), d.param_type, self.params.bytewise)
        reason = self.params.set(name, value)
        if reason:
            self.stats.reject("bad parameter value")
            return [Out(self.params.param_value(name)), *self.say(reason, "bad parameter value", now_s)]
        return [Out(self.params.param_value(name), reply=False)]

    def _ping(self, msg: MAVLinkMessage) -> list[Out]:
        if msg.target_system != 0:
            return []  # a response to someone's ping, not a request
        h = msg.get_header()
        return [Out(mav.MAVLink_ping_message(msg.time_usec, msg.seq, h.srcSystem, h.srcComponent))]

    def _request_data_stream(self, msg: MAVLinkMessage, now_s: float) -> list[Out]:
        if self.p.name != "ardupilot":
            self.stats.reject("REQUEST_DATA_STREAM unsupported")
            return []  # PX4 ignores the legacy stream requests
        if not self.streams.set_data_stream(
            msg.req_stream_id, float(msg.req_message_rate), bool(msg.start_stop)
        ):
            self.stats.reject("bad data stream")
            return self.say(f"Unknown data stream {msg.req_stream_id}", "bad data stream", now_s)
        return []

    # --- STATUSTEXT ------------------------------------------------------------------------------------
    def say(
        self,
        text: str,
        key: str,
        now_s: float,
        severity: int = mav.MAV_SEVERITY_WARNING,
        *,
        interval_s: float = STATUSTEXT_MIN_INTERVAL_S,
    ) -> list[Out]:
        """STATUSTEXT to every peer, at most one per ``key`` per ``interval_s`` of vehicle time (the count
        of suppressed ones is kept in :attr:`stats`)."""
        last = self._text_last.get(key)
        if last is not None and now_s - last < interval_s:
            self.stats.statustext_suppressed += 1
            return []
        self._text_last[key] = now_s
        self.stats.statustext_sent += 1
        data = text.encode("ascii", "replace")
        if len(data) <= STATUSTEXT_CHUNK:
            return [Out(mav.MAVLink_statustext_message(severity, data, 0, 0), reply=False)]
        self._text_id = self._text_id % 65535 + 1
        chunks = [data[i : i + STATUSTEXT_CHUNK] for i in range(0, len(data), STATUSTEXT_CHUNK)]
        return [
            Out(mav.MAVLink_statustext_message(severity, c, self._text_id, k), reply=False)
            for k, c in enumerate(chunks)
        ]

    # --- modes -----------------------------------------------------------------------------------------
    def set_mode(self, mode: Mode, now_s: float) -> tuple[int, str]:
        """Switch to ``mode`` if the autopilot would; returns (MAV_RESULT, reason if refused)."""
        if mode == self.mode:
            return mav.MAV_RESULT_ACCEPTED, ""
        v, b = self.vehicle, mode.behaviour
        if b == "init":
            return mav.MAV_RESULT_FAILED, f"cannot enter {mode.name}"
        if b == "auto" and not v.scripted:
            return self.p.refused_result, f"{mode.name}: no mission"
        if b == "offboard" and not guidance.offboard_signal_ok(self, now_s):
            return mav.MAV_RESULT_TEMPORARILY_REJECTED, "Offboard: no setpoint stream (>2 Hz)"
        if b == "land" and self.kind == "fixed_wing":
            return self.p.refused_result, f"{mode.name} unsupported for fixed-wing"
        self.mode = mode
        if b in ("guided", "hold", "takeoff"):
            v.command_hold()
        elif b == "rtl":
            v.command_loiter(*self.home_xy_m)
        elif b == "land":
            v.command_hold()
            v.command_altitude(0.0)
        elif b == "manual":
            truth = v.truth()
            if self.kind == "fixed_wing" and v.active:
                v.command_velocity(truth.vx_mps, truth.vy_mps)
            else:
                v.command_hold()
        elif b == "offboard" and self.last_setpoint is not None:
            guidance.apply_setpoint(self, self.last_setpoint, now_s)
        return mav.MAV_RESULT_ACCEPTED, ""

    # --- timeouts --------------------------------------------------------------------------------------
    def poll(self, now_s: float) -> list[Out]:
        """Run the timeouts at vehicle time ``now_s`` (the vehicle is assumed advanced to it)."""
        v, b = self.vehicle, self.mode.behaviour
        if b == "offboard":
            last = self.last_setpoint.t_s if self.last_setpoint is not None else -math.inf
            if now_s - last > self.settings.offboard_loss_s:
                self.stats.failsafes += 1
                action = {3: "rtl", 4: "land"}.get(int(self.settings.offboard_loss_action), "hold")
                if action == "land" and self.kind == "fixed_wing":
                    action = "hold"
                target = self.p.mode_for(self.kind, action)  # type: ignore[arg-type]
                self.set_mode(target, now_s)
                return self.say(
                    f"Failsafe: offboard lost, switching to {target.name}",
                    "offboard lost",
                    now_s,
                    mav.MAV_SEVERITY_CRITICAL,
                )
        elif b == "takeoff" and v.active and abs(v.up_m - v.target_up_m) < 1.0 and self.p.name == "px4":
            self.set_mode(self.p.mode_for(self.kind, "hold"), now_s)
        elif b == "land" and v.active and v.up_m < 0.5:
            self.armed = False
            v.deactivate()
            return self.say("Landed, disarmed", "landed", now_s, mav.MAV_SEVERITY_INFO)
        return []

    def launch_if_armed(self, up_m: float | None) -> None:
        """An armed vehicle on the ground takes off when it is given somewhere to go."""
        v = self.vehicle
        if self.armed and not v.active:
            v.activate(up_m if up_m is not None and up_m > 1.0 else self.settings.takeoff_up_m)

    # --- telemetry -------------------------------------------------------------------------------------
    def heartbeat(self) -> MAVLinkMessage:
        status = mav.MAV_STATE_ACTIVE if self.armed else mav.MAV_STATE_STANDBY
        return mav.MAVLink_heartbeat_message(
            self.p.mav_type(self.kind),
            self.p.mav_autopilot,
            self.p.base_mode(self.mode, self.armed),
            self.mode.custom_mode,
            status,
            3,
        )

    def sample(self, t_s: float) -> Measurement:
        """Phase 1 of a position message: advance to ``t_s`` and draw the noisy fix (6 normals)."""
        self.vehicle.advance_to(t_s)
        return self.vehicle.measurement(self.rng, self.gps_noise_m, self.vel_noise_mps)

    def finish(
        self, msg_id: int, t_s: float, m: Measurement, lat: float, lon: float, alt: float
    ) -> MAVLinkMessage:
        """Phase 2: the message for fix ``m`` whose geodetic position is (lat, lon, alt)."""
        self.last_fix_geo = (lat, lon, alt)
        if msg_id == st.GPS_RAW_INT:
            return st.gps_raw_int(self.boot_us(m.t_s), lat, lon, alt, m, self.gps_noise_m)
        return st.global_position_int(self.boot_ms(m.t_s), lat, lon, alt, m, self.vehicle.yaw_rad)

    def telemetry(self, msg_id: int, t_s: float) -> MAVLinkMessage | None:
        """Any stream message at ``t_s`` (position ones converted here, one at a time)."""
        self.vehicle.advance_to(t_s)
        if msg_id in st.POSITION_MESSAGES:
            m = self.sample(t_s)
            lat, lon, alt = self.frame.to_geodetic(m.x_m, m.y_m, m.up_m)
            return self.finish(msg_id, t_s, m, float(lat), float(lon), float(alt))
        truth = self.vehicle.truth()
        if msg_id == st.HEARTBEAT:
            return self.heartbeat()
        if msg_id == st.ATTITUDE:
            return st.attitude(self.boot_ms(truth.t_s), truth, self.kind == "fixed_wing")
        if msg_id == st.VFR_HUD:
            return st.vfr_hud(truth, self.last_fix_geo[2], self.armed)
        if msg_id == st.SYS_STATUS:
            return st.sys_status()
        if msg_id == st.EXTENDED_SYS_STATE:
            return st.extended_sys_state(truth.airborne)
        if msg_id == st.SYSTEM_TIME:
            return st.system_time(self.unix0_s + truth.t_s, self.boot_ms(truth.t_s))
        if msg_id == st.HOME_POSITION:
            return st.home_position(*self.home_geo, self.boot_us(t_s))
        if msg_id == st.POSITION_TARGET_GLOBAL_INT:
            tg = self.target
            if tg is None:
                return None
            return st.position_target_global_int(
                self.boot_ms(t_s), tg.frame, tg.type_mask, tg.lat_deg, tg.lon_deg, tg.alt_m
            )
        if msg_id == mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return self.autopilot_version()
        return None

    def autopilot_version(self) -> MAVLinkMessage:
        uid = 0x5349_4D00_0000_0000 | self.sysid  # "SIM" + sysid: stable and unique per vehicle
        return mav.MAVLink_autopilot_version_message(
            self.p.capabilities,
            self.p.flight_sw_version,
            0,
            0,
            0,
            [0] * 8,
            [0] * 8,
            [0] * 8,
            0,
            0,
            uid,
            [0] * 18,
        )
