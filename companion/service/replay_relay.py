"""The relay driver of ``companion replay``: the pymavlink driver's rules, stepped synchronously.

The live :class:`~companion.service.relay_driver.PymavlinkDriver` runs as asyncio tasks on a clock; the
replay has no loop and no clock, so this driver is *called*: :meth:`ReplayRelayDriver.tick` at every replay
step and :meth:`ReplayRelayDriver.on_fix` at every relay fix, at the vehicle time of the step. It makes the
same decisions from the same pure pieces (:mod:`companion.service.guidance`):

* guidance kind and mode from the relay's HEARTBEAT (``choose_guidance``, ``guided_mode``; the profile's
  override wins), re-checked every ``ENGAGE_POLL_S`` like the live engagement loop;
* PX4: setpoints streamed for ``prime_s`` before DO_SET_MODE OFFBOARD; a refused or unanswered mode change
  is retried after ``retry_interval_s`` (doubling, capped at 8x); re-engagement when the relay leaves the
  mode (HEARTBEATs disagreeing for ``MODE_LOST_S``, as live);
* while engaged: guidance at every relay fix (at most ``max_hz``) and at ``stream_hz`` otherwise: a
  setpoint, DO_REPOSITION or MISSION_ITEM_INT to the point on / the carrot ahead on the planned path,
  the altitude-only setpoint for ArduPlane, DO_CHANGE_SPEED for a fixed-wing when the speed changes.

``send(msg)`` delivers one message to the relay and returns its replies (the sim autopilot answers at
once, so a COMMAND_ACK is known when ``send`` returns). ``send=None`` is the *dry* mode of the tlog replay:
nothing is delivered, every message is only counted (``would_send``), and the mode change is taken as
accepted (the report says what guidance *would* have been sent).
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable

from companion.core.frames import LocalFrame
from companion.mavlink.dialect import MAVLinkMessage
from companion.mavlink.dialect import mavlink as mav
from companion.service.acks import result_name
from companion.service.fleet import Fleet
from companion.service.guidance import (
    GuidanceEncoder,
    GuidanceKind,
    ModeRequest,
    PlannedPath,
    Target,
    choose_guidance,
    guided_mode,
    mode_matches,
    target_on_path,
)
from companion.service.relay_driver import MODE_LOST_S, DriverSettings, DriverStats

ENGAGE_POLL_S = 0.5  # the live engagement loop's polling period (vehicle s)
Send = Callable[[MAVLinkMessage], list[MAVLinkMessage]]
Event = Callable[[str, int], None]


class ReplayRelayDriver:
    """See the module docstring. ``targets`` keeps (t_s, x_m, y_m) of every guidance target sent."""

    name = "replay"

    def __init__(
        self, settings: DriverSettings, frame: LocalFrame, fleet: Fleet, relay_sysid: int, send: Send | None,
        event: Event, *, keep_targets: bool = False,
    ) -> None:  # fmt: skip
        self.settings = settings
        self.fleet = fleet
        self.relay_sysid = relay_sysid
        self.send = send
        self.event = event
        self.enc = GuidanceEncoder(frame, relay_sysid, 1)
        self.path: PlannedPath | None = None
        self.kind: GuidanceKind | None = None
        self.request: ModeRequest | None = None
        self.engaged = False
        self.mismatch_since: float | None = None
        self.priming_since: float | None = None
        self.next_engage_s = -math.inf
        self.backoff = 1.0
        self.last_sent_s = -math.inf
        self.last_speed: float | None = None
        self.last_speed_s = -math.inf
        self.last_alt: float | None = None
        self.messages_out = 0
        self.would_send: Counter[str] = Counter()
        self.keep_targets = keep_targets
        self.targets: list[tuple[float, float, float]] = []
        self._stats = DriverStats()

    def stats(self) -> DriverStats:
        return self._stats

    # --- messages ---------------------------------------------------------------------------------------
    def _deliver(self, msg: MAVLinkMessage) -> list[MAVLinkMessage]:
        self.messages_out += 1
        self.would_send[msg.get_type()] += 1
        return [] if self.send is None else self.send(msg)

    def _ack(self, msg: MAVLinkMessage) -> int | None:
        """Send a command; the COMMAND_ACK result (None: no answer). Dry mode: ACCEPTED."""
        replies = self._deliver(msg)
        if self.send is None:
            return int(mav.MAV_RESULT_ACCEPTED)
        cmd = int(msg.command)
        for r in replies:
            if r.get_msgId() == mav.MAVLINK_MSG_ID_COMMAND_ACK and int(r.command) == cmd:
                self._stats.acks[result_name(int(r.result))] += 1
                return int(r.result)
        self._stats.acks["NO_ACK"] += 1
        return None

    # --- plan and fixes ---------------------------------------------------------------------------------
    def update_plan(self, path: PlannedPath, t_s: float) -> None:
        self.path = path

    def on_fix(self, t_s: float) -> None:
        if t_s - self.last_sent_s >= 1.0 / self.settings.max_hz:
            self._send_guidance(t_s)

    def tick(self, t_s: float) -> None:
        """Engagement (every ``ENGAGE_POLL_S``) and the ``stream_hz`` timer, at vehicle time ``t_s``."""
        if t_s >= self.next_engage_s:
            self._engage(t_s)
        if t_s - self.last_sent_s >= 1.0 / self.settings.stream_hz - 1e-9:
            self._send_guidance(t_s)

    # --- guidance ---------------------------------------------------------------------------------------
    def _streaming(self) -> bool:
        return self.engaged or self.priming_since is not None

    def _send_guidance(self, now_s: float) -> bool:
        path, kind = self.path, self.kind
        if path is None or kind is None or not self._streaming():
            return False
        relay = self.fleet.get(self.relay_sysid)
        cls = relay.vehicle_class if relay is not None else "other"
        s = self.settings
        target = target_on_path(path, now_s, cls, s.carrot_s)
        boot_ms = int(max(0.0, now_s) * 1000.0)
        if kind == "setpoint":
            self._deliver(self.enc.setpoint(boot_ms, target))
        elif kind == "reposition":
            self._ack(self.enc.reposition(target, speed_mps=target.speed_mps))
        else:
            self._deliver(self.enc.mission_item(target))
        if kind != "setpoint" and self.last_alt != target.up_m:
            self._deliver(self.enc.altitude_only(boot_ms, target.up_m))
            self.last_alt = target.up_m
        self._speed(now_s, cls, target)
        self.last_sent_s = now_s
        self._stats.setpoints_sent += 1
        if self.keep_targets:
            self.targets.append((now_s, target.x_m, target.y_m))
        return True

    def _speed(self, now_s: float, cls: str, target: Target) -> None:
        speed = target.speed_mps
        last = self.last_speed
        if cls == "fixed_wing" and (
            last is None or abs(speed - last) > 0.05 or now_s - self.last_speed_s > 10.0
        ):
            self._ack(self.enc.change_speed(speed))
            self._stats.speed_commands += 1
            self.last_speed, self.last_speed_s = speed, now_s

    # --- engagement -------------------------------------------------------------------------------------
    def _engage(self, now: float) -> None:
        st, s = self._stats, self.settings
        self.next_engage_s = now + ENGAGE_POLL_S
        relay = self.fleet.get(self.relay_sysid)
        if relay is None or not relay.discovered:
            st.state = "waiting"
            return
        if self.kind is None:
            self.kind = choose_guidance(relay.family, relay.vehicle_class, s.guidance)
            self.request = guided_mode(relay.family, relay.vehicle_class)
            st.guidance, st.mode = self.kind, self.request.name if self.request else "-"
            what = f"{relay.family} {relay.vehicle_class}"
            self.event(f"Relay {self.relay_sysid}: {what}, guidance {self.kind}", mav.MAV_SEVERITY_INFO)
        req = self.request
        if self.send is None:  # dry: the mode change would have been accepted once there is a plan
            if self.path is not None:
                self._set_engaged(True, "dry run", now)
            return
        if req is None or mode_matches(relay.family, req, relay.custom_mode):
            self.mismatch_since = None
            self._set_engaged(True, "mode confirmed by HEARTBEAT", now)
            self.backoff = 1.0
            return
        if self.engaged:
            if self.mismatch_since is None:
                self.mismatch_since = now
            if now - self.mismatch_since < MODE_LOST_S:
                return  # a HEARTBEAT from before the mode change may still be the latest
            self.mismatch_since = None
            st.mode_lost += 1
            self._set_engaged(False, "", now)
            self.event(f"Relay {self.relay_sysid} left {req.name}", mav.MAV_SEVERITY_WARNING)
        if relay.family == "px4":
            if self.path is None:
                return
            if self.priming_since is None:
                self.priming_since = now
                st.state = "priming"
                self._send_guidance(now)
            if now < self.priming_since + s.prime_s - 1e-9:
                self.next_engage_s = self.priming_since + s.prime_s
                return
        st.state = "requesting"
        st.mode_requests += 1
        result = self._ack(self.enc.set_mode(req))
        if result == mav.MAV_RESULT_ACCEPTED:
            self._set_engaged(True, "mode change accepted", now)
            self.backoff = 1.0
            return
        st.mode_failures += 1
        st.state = "refused" if result is not None else "no-ack"
        self.event(f"Relay {self.relay_sysid}: {req.name} {result_name(result)}", mav.MAV_SEVERITY_WARNING)
        self.next_engage_s = now + s.retry_interval_s * self.backoff
        self.backoff = min(self.backoff * 2.0, 8.0)

    def _set_engaged(self, engaged: bool, why: str, now: float) -> None:
        if engaged and not self.engaged:
            self._stats.engagements += 1
            self.event(f"Relay {self.relay_sysid} engaged: {why}", mav.MAV_SEVERITY_INFO)
            self.engaged = True
            self.priming_since = None
            self._send_guidance(now)
        elif not engaged:
            self.engaged = False
        self._stats.state = "engaged" if self.engaged else self._stats.state
