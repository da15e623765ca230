"""The part every MAVLink relay driver shares: the engagement machine fed from the fleet, and the guidance
stream (what is sent to the relay at each guidance time).

:class:`MachineDriver` holds the :class:`~companion.core.engagement.EngagementMachine`. Its adapters (the
live :class:`~companion.service.drivers.pymavlink.PymavlinkDriver`, the synchronous
:class:`~companion.service.drivers.replay.ReplayRelayDriver`) only say how a mode request is sent and
answered; what counts as a takeover, a hand-back, a retry, and what is sent while engaged, is here once.

Guidance at time ``t`` (:class:`GuidanceStream`): the point on the planned path (multirotor) or the carrot
``carrot_s`` ahead (fixed-wing) as a setpoint, a DO_REPOSITION or a MISSION_ITEM_INT (by the family's
guidance kind); an altitude-only setpoint when the altitude changes (ArduPlane takes only the altitude
from it); DO_CHANGE_SPEED for a fixed-wing when the planned speed changes by more than
``SPEED_CHANGE_MPS`` or ``SPEED_REFRESH_S`` passed.
"""

from __future__ import annotations

from collections.abc import Callable

from companion.core.engagement import (
    Action,
    Discovered,
    EngagementConfig,
    EngagementMachine,
    Event,
    GuidanceNow,
    Heartbeat,
    Notice,
    OperatorCommand,
    OperatorRequest,
    PlanReady,
    RequestMode,
    Tick,
)
from companion.core.frames import LocalFrame
from companion.mavlink.dialect import MAVLinkMessage
from companion.mavlink.dialect import mavlink as mav
from companion.service.drivers.autopilots import (
    GuidanceKind,
    ModeRequest,
    choose_guidance,
    guided_mode,
    mode_matches,
    rules,
)
from companion.service.drivers.base import DriverSettings, DriverStats
from companion.service.drivers.guidance import GuidanceEncoder, PlannedPath, Target, target_on_path
from companion.service.drivers.operator import operator_intent
from companion.service.fleet import Fleet, FleetVehicle

SPEED_CHANGE_MPS = 0.05  # a planned speed change above this is sent as DO_CHANGE_SPEED
SPEED_REFRESH_S = 10.0  # ... and the speed is sent again at least this often (a lost command heals)
ENGAGE_POLL_S = 0.5  # vehicle s between engagement ticks (backoff and priming deadlines)
_SEVERITY = {
    "info": mav.MAV_SEVERITY_INFO, "notice": mav.MAV_SEVERITY_NOTICE, "warning": mav.MAV_SEVERITY_WARNING,
}  # fmt: skip

Deliver = Callable[[MAVLinkMessage], bool]


class GuidanceStream:
    """What goes to the relay at one guidance time (module docstring); ``deliver`` sends a message,
    ``fire`` sends a command whose COMMAND_ACK nobody waits for."""

    def __init__(
        self, enc: GuidanceEncoder, settings: DriverSettings, deliver: Deliver, fire: Deliver
    ) -> None:
        self.enc, self.settings, self.deliver, self.fire = enc, settings, deliver, fire
        self.last_sent_s = -float("inf")
        self.last_speed: float | None = None
        self.last_speed_s = -float("inf")
        self.last_alt: float | None = None

    def send(self, now_s: float, boot_ms: int, kind: GuidanceKind, cls: str, path: PlannedPath) -> Target:
        target = target_on_path(path, now_s, cls, self.settings.carrot_s)  # type: ignore[arg-type]
        enc = self.enc
        if kind == "setpoint":
            self.ok = self.deliver(enc.setpoint(boot_ms, target))
        elif kind == "reposition":
            self.ok = self.fire(enc.reposition(target, speed_mps=target.speed_mps))
        else:
            self.ok = self.deliver(enc.mission_item(target))
        if kind != "setpoint" and self.last_alt != target.up_m:
            self.deliver(enc.altitude_only(boot_ms, target.up_m))
            self.last_alt = target.up_m
        self.speed_sent = False
        speed = target.speed_mps
        if cls == "fixed_wing" and (
            self.last_speed is None
            or abs(speed - self.last_speed) > SPEED_CHANGE_MPS
            or now_s - self.last_speed_s > SPEED_REFRESH_S
        ):
            self.fire(enc.change_speed(speed))
            self.speed_sent = True
            self.last_speed, self.last_speed_s = speed, now_s
        self.last_sent_s = now_s
        return target

    ok: bool = False
    speed_sent: bool = False


class MachineDriver:
    """The engagement machine and guidance stream of one relay; subclasses implement ``_request_mode``."""

    name = "machine"

    def __init__(self) -> None:
        self.machine = EngagementMachine()  # replaced, configured, by _setup at start
        self._stats = DriverStats()
        self.path: PlannedPath | None = None  # a plan may arrive while the driver is still starting
        self.kind: GuidanceKind | None = None
        self.request: ModeRequest | None = None

    def _setup(self, settings: DriverSettings, frame: LocalFrame, fleet: Fleet, relay_sysid: int,
               event: Callable[[str, int], None], deliver: Deliver, fire: Deliver) -> None:  # fmt: skip
        self.settings = settings
        self.fleet = fleet
        self.relay_sysid = relay_sysid
        self._event = event
        self.enc = GuidanceEncoder(frame, relay_sysid, 1)
        self.stream = GuidanceStream(self.enc, settings, deliver, fire)
        self.machine = EngagementMachine(
            EngagementConfig(on_start=settings.on_start, prime_s=settings.prime_s,
                             retry_interval_s=settings.retry_interval_s),
            label=f"Relay {relay_sysid}",
        )  # fmt: skip
        self._hb_seen_s: float | None = None
        self._stats = DriverStats()

    # --- to be provided by the adapter ------------------------------------------------------------------
    def _request_mode(self, now_s: float) -> None:
        raise NotImplementedError

    def _boot_ms(self, now_s: float) -> int:
        return int(max(0.0, now_s) * 1000.0)

    # --- events into the machine ------------------------------------------------------------------------
    def stats(self) -> DriverStats:
        st, c = self._stats, self.machine.counts
        st.state = self.machine.state
        st.mode_requests, st.mode_failures = c["mode_requests"], c["mode_failures"]
        st.engagements, st.mode_lost = c["engagements"], c["mode_lost"]
        st.pauses, st.resumes = c["pauses"], c["resumes"]
        return st

    def _relay(self) -> FleetVehicle | None:
        return self.fleet.get(self.relay_sysid)

    def sync(self, now_s: float) -> None:
        """Feed the machine what the fleet learnt since the last call (discovery, a new HEARTBEAT)."""
        relay = self._relay()
        if relay is None or not relay.discovered:
            return
        if self.kind is None:
            self.kind = choose_guidance(relay.family, relay.vehicle_class, self.settings.guidance)
            self.request = guided_mode(relay.family, relay.vehicle_class)
            st = self._stats
            st.guidance, st.mode = self.kind, self.request.name if self.request else "-"
            what = f"{relay.family} {relay.vehicle_class}, guidance {self.kind}"
            self._event(f"Relay {self.relay_sysid}: {what}" + (f", mode {st.mode}" if self.request else ""),
                        mav.MAV_SEVERITY_INFO)  # fmt: skip
            needs = self.request is not None
            priming = needs and rules(relay.family).needs_priming
            label = self.request.name if self.request else "mode"
            self.apply(Discovered(now_s, needs, priming, f"Relay {relay.sysid}", label))
            if self.path is not None:
                self.apply(PlanReady(now_s))
        if relay.last_heartbeat_s != self._hb_seen_s:
            self._hb_seen_s = relay.last_heartbeat_s
            req = self.request
            in_mode = req is None or mode_matches(relay.family, req, relay.custom_mode)
            self.apply(Heartbeat(now_s, in_mode, relay.mode_name()))

    def identity_changed(self) -> None:
        """The relay is another source now: forget what the old one showed and engage afresh (a machine in
        the start state; the next sync() rediscovers it). A pause the operator holds is kept."""
        if not hasattr(self, "stream") or self.machine.paused:
            return
        old = self.machine
        self.machine = EngagementMachine(old.config, label=old.label, counts=old.counts)
        self.kind, self.request, self._hb_seen_s = None, None, None
        self._event(f"Relay {self.relay_sysid}: its source changed, engagement starts again",
                    mav.MAV_SEVERITY_NOTICE)  # fmt: skip

    def tick(self, now_s: float) -> None:
        self.sync(now_s)
        self.apply(Tick(now_s))

    def update_plan(self, path: PlannedPath, t_s: float) -> None:
        first = self.path is None
        self.path = path
        if first and hasattr(self, "stream"):  # started: else sync() announces the plan at discovery
            self.apply(PlanReady(t_s))

    def operator_command_at(self, msg: MAVLinkMessage, now_s: float) -> None:
        relay = self._relay()
        if relay is None or not relay.discovered:
            return
        intent = operator_intent(msg, relay.family, relay.vehicle_class)
        if intent is not None:
            self.sync(now_s)
            self.apply(OperatorCommand(now_s, intent[0], intent[1]))

    def operator_request_at(self, action: str, source: str, now_s: float) -> tuple[bool, str]:
        """An explicit pause / resume: (accepted, what happened)."""
        if action not in ("pause", "resume"):
            return False, f"unknown operator action {action!r} (pause or resume)"
        if self.machine.state in ("waiting", "stopped"):
            return False, f"Relay {self.relay_sysid}: {self.machine.state}, nothing to {action}"
        self.sync(now_s)
        req = OperatorRequest(now_s, "pause" if action == "pause" else "resume", source)
        notes = [a for a in self.apply(req) if isinstance(a, Notice)]
        ignored = any(n.kind == "ignored" for n in notes)
        return not ignored, notes[0].text if notes else f"Relay {self.relay_sysid}: {action} under way"

    # --- actions out ------------------------------------------------------------------------------------
    def apply(self, ev: Event) -> list[Action]:
        actions = self.machine.handle(ev)
        for a in actions:
            if isinstance(a, Notice):
                self._event(a.text, _SEVERITY[a.severity])
            elif isinstance(a, GuidanceNow):
                self.send_guidance(a.t_s)
            elif isinstance(a, RequestMode):
                self._request_mode(a.t_s)
        return actions

    def send_guidance(self, now_s: float) -> bool:
        """Guidance now, if the machine allows it and there is a path; counted when sent."""
        self.sync(now_s)  # a HEARTBEAT just in may have taken the relay away
        if not self.machine.streaming or self.path is None or self.kind is None:
            return False
        relay = self._relay()
        cls = relay.vehicle_class if relay is not None else "other"
        self.last_target = self.stream.send(now_s, self._boot_ms(now_s), self.kind, cls, self.path)
        if self.stream.speed_sent:
            self._stats.speed_commands += 1
        if self.stream.ok:
            self._stats.setpoints_sent += 1
        return self.stream.ok

    last_target: Target | None = None
