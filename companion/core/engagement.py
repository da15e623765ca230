"""Who flies the relay, the companion or a person: the relay-engagement state machine (pure, no I/O).

Events in (each with its vehicle time ``t_s``), actions out. The live pymavlink driver, the MAVSDK driver
and the replay driver are adapters: they turn HEARTBEATs, COMMAND_ACKs, operator commands seen on a GCS
link and timer ticks into events, and carry out the actions (a mode request, guidance now, a notice). The
adapters send guidance only while :attr:`EngagementMachine.streaming` is true.

States (:data:`State`):

============  =========================================================================================
waiting       no HEARTBEAT from the relay yet
standby       discovered with ``on_start="wait"``: the companion waits for the operator (GUIDED/OFFBOARD
              set on the relay, or an explicit resume)
need_plan     the autopilot needs a live setpoint stream before the mode change (PX4) and there is no plan
priming       streaming setpoints for ``prime_s`` before the mode request
requesting    the mode request is out, its answer pending
backoff       the request was refused or unanswered; the next try at ``next_attempt_s`` (retry interval
              doubling up to ``BACKOFF_CAP`` times)
engaged       guidance streams
paused        the operator has the relay: no guidance and no mode request until it is handed back
stopped       the driver stopped
============  =========================================================================================

Operator rules (pinned by the state-machine tests):

1. A takeover - the relay's HEARTBEAT shows another mode while the companion holds it (after a request was
   accepted, HEARTBEATs still showing the old mode are ignored for ``confirm_s``, they were in flight), an
   operator's command to the relay seen on a GCS link, or an explicit pause - moves to ``paused`` at once:
   no guidance and no mode request from then on.
2. Only a hand-back leaves ``paused``: the relay's HEARTBEAT showing the guided mode after it showed another
   one (the operator switched it back), an operator's own command for the guided mode (PX4 needs the
   companion's stream for OFFBOARD, so the companion then primes and requests it), or an explicit resume.
3. The companion requests the guided mode only at start-up (``on_start="engage"``), after a hand-back or
   resume, and as retries of such an attempt; an answer arriving after a takeover is ignored.

Every pause and every resume gives exactly one :class:`Notice`.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from typing import Literal

State = Literal[
    "waiting", "standby", "need_plan", "priming", "requesting", "backoff", "engaged", "paused", "stopped"
]
OnStart = Literal["engage", "wait"]
Severity = Literal["info", "notice", "warning"]
ON_START_CHOICES: tuple[str, ...] = ("engage", "wait")

#: the retry interval doubles after each refused attempt, up to this many times the configured interval
BACKOFF_CAP = 8.0


@dataclass(frozen=True, slots=True)
class EngagementConfig:
    """Timing and start-up policy; periods in vehicle seconds."""

    on_start: OnStart = "engage"
    prime_s: float = 1.0
    retry_interval_s: float = 5.0
    confirm_s: float = 2.5


# --- events ---------------------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class Discovered:
    """The relay's first autopilot HEARTBEAT: whether a mode must be requested, and primed first."""

    t_s: float
    needs_mode: bool
    needs_priming: bool
    label: str = "relay"
    mode_label: str = "mode request"  # e.g. GUIDED, OFFBOARD (for notices)


@dataclass(frozen=True, slots=True)
class Heartbeat:
    """A relay HEARTBEAT: is it in the companion's guided mode, and which mode it shows (for notices)."""

    t_s: float
    in_mode: bool
    mode_name: str = "?"


@dataclass(frozen=True, slots=True)
class PlanReady:
    t_s: float


@dataclass(frozen=True, slots=True)
class ModeAnswer:
    """The answer to the companion's mode request (COMMAND_ACK, or no answer after the retries)."""

    t_s: float
    accepted: bool
    result: str = "ACCEPTED"


@dataclass(frozen=True, slots=True)
class Tick:
    t_s: float


@dataclass(frozen=True, slots=True)
class OperatorCommand:
    """A command to the relay from a ground station: ``to_guided`` if it asks for the guided mode."""

    t_s: float
    to_guided: bool
    what: str = "command"


@dataclass(frozen=True, slots=True)
class OperatorRequest:
    """An explicit pause or resume addressed to the companion (MAVLink command, web page, API)."""

    t_s: float
    action: Literal["pause", "resume"]
    source: str = "operator"


@dataclass(frozen=True, slots=True)
class Stop:
    t_s: float


Event = Discovered | Heartbeat | PlanReady | ModeAnswer | Tick | OperatorCommand | OperatorRequest | Stop


# --- actions --------------------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class RequestMode:
    """Send the guided-mode request now and answer with :class:`ModeAnswer`."""

    t_s: float


@dataclass(frozen=True, slots=True)
class GuidanceNow:
    """Streaming just started: send guidance at once instead of waiting for the stream timer."""

    t_s: float


@dataclass(frozen=True, slots=True)
class Notice:
    """One line for the operator: STATUSTEXT, an MQTT event and a console line."""

    kind: str  # engaged, paused, resumed, refused, standby, ignored
    text: str
    severity: Severity = "info"


Action = RequestMode | GuidanceNow | Notice


@dataclass
class EngagementMachine:
    """See the module docstring. ``handle(event)`` -> the actions to carry out, in order."""

    config: EngagementConfig = field(default_factory=EngagementConfig)
    state: State = "waiting"
    label: str = "relay"
    mode_label: str = "mode request"
    needs_mode: bool = True
    needs_priming: bool = False
    have_plan: bool = False
    confirmed: bool = False  # a HEARTBEAT has shown the guided mode since the last engagement
    confirm_until_s: float = float("-inf")
    prime_until_s: float = float("inf")
    next_attempt_s: float = float("inf")
    backoff: float = 1.0
    seen_other_mode: bool = False  # while paused: the relay showed a mode other than the guided one
    handback: bool = False  # while paused: the operator asked for the guided mode
    pause_reason: str = ""
    resuming: bool = False  # the engagement under way is a hand-back: its notice says "resumed"
    counts: Counter[str] = field(default_factory=Counter)

    @property
    def streaming(self) -> bool:
        """May guidance be sent now? (engaged, or priming the stream a mode change needs)."""
        if self.state in ("engaged", "priming"):
            return True
        return self.state == "requesting" and self.needs_priming

    @property
    def paused(self) -> bool:
        return self.state == "paused"

    def handle(self, ev: Event) -> list[Action]:
        if self.state == "stopped":
            return []
        if isinstance(ev, Stop):
            self.state = "stopped"
            return []
        if isinstance(ev, Discovered):
            return self._discovered(ev)
        if self.state == "waiting":
            return []  # nothing is known about the relay yet
        if isinstance(ev, Heartbeat):
            return self._heartbeat(ev)
        if isinstance(ev, PlanReady):
            self.have_plan = True
            return self._attempt(ev.t_s) if self.state == "need_plan" else []
        if isinstance(ev, ModeAnswer):
            return self._answer(ev)
        if isinstance(ev, Tick):
            return self._tick(ev.t_s)
        if isinstance(ev, OperatorCommand):
            return self._operator_command(ev)
        return self._operator_request(ev)

    # --- transitions ------------------------------------------------------------------------------------
    def _discovered(self, ev: Discovered) -> list[Action]:
        if self.state != "waiting":
            return []
        self.label, self.needs_mode, self.needs_priming = ev.label, ev.needs_mode, ev.needs_priming
        self.mode_label = ev.mode_label
        if not self.needs_mode:
            return self._engage(ev.t_s, "no mode to request", confirmed=True)
        if self.config.on_start == "wait":
            self.state = "standby"
            text = f"{self.label}: waiting for the operator to hand it over (GUIDED/OFFBOARD or resume)"
            return [Notice("standby", text, "notice")]
        return self._attempt(ev.t_s)

    def _attempt(self, t_s: float) -> list[Action]:
        """Start (or retry) getting the guided mode: prime first where the autopilot needs a stream."""
        if self.needs_priming:
            if not self.have_plan:
                self.state = "need_plan"
                return []
            if self.state != "priming":
                self.state = "priming"
                self.prime_until_s = t_s + self.config.prime_s
                return [GuidanceNow(t_s)] + (self._request(t_s) if self.config.prime_s <= 0 else [])
            return []
        return self._request(t_s)

    def _request(self, t_s: float) -> list[Action]:
        self.state = "requesting"
        self.counts["mode_requests"] += 1
        return [RequestMode(t_s)]

    def _engage(self, t_s: float, why: str, *, confirmed: bool) -> list[Action]:
        kind = "resumed" if self.resuming else "engaged"
        if self.resuming:
            self.counts["resumes"] += 1
        self.resuming = False
        self.state = "engaged"
        self.confirmed = confirmed
        self.confirm_until_s = t_s + self.config.confirm_s
        self.backoff = 1.0
        self.counts["engagements"] += 1
        return [Notice(kind, f"{self.label} {kind}: {why}", "notice"), GuidanceNow(t_s)]

    def _pause(self, t_s: float, reason: str) -> list[Action]:
        self.state = "paused"
        self.resuming = False
        self.seen_other_mode = False
        self.handback = False
        self.pause_reason = reason
        self.counts["pauses"] += 1
        text = f"{self.label} paused: {reason}; no guidance until GUIDED/OFFBOARD is set again or resume"
        return [Notice("paused", text, "warning")]

    def _heartbeat(self, ev: Heartbeat) -> list[Action]:
        st = self.state
        if st == "paused":
            if not ev.in_mode:
                self.seen_other_mode = True
                return []
            if self.seen_other_mode or self.handback:
                self.resuming = True
                return self._engage(ev.t_s, f"operator set {ev.mode_name}", confirmed=True)
            return []  # a HEARTBEAT from before the takeover
        if st == "engaged":
            if ev.in_mode:
                self.confirmed = True
                return []
            if not self.confirmed and ev.t_s < self.confirm_until_s:
                return []  # sent before the mode change took effect
            self.counts["mode_lost"] += 1
            out = self._pause(ev.t_s, f"relay switched to {ev.mode_name}")
            self.seen_other_mode = True
            return out
        if ev.in_mode and st in ("standby", "need_plan", "priming", "requesting", "backoff"):
            return self._engage(ev.t_s, f"{ev.mode_name} shown by HEARTBEAT", confirmed=True)
        return []

    def _answer(self, ev: ModeAnswer) -> list[Action]:
        if self.state != "requesting":
            return []  # late: a takeover or a HEARTBEAT decided meanwhile
        if ev.accepted:
            return self._engage(ev.t_s, "mode change accepted", confirmed=False)
        self.counts["mode_failures"] += 1
        self.state = "backoff"
        wait_s = self.config.retry_interval_s * self.backoff
        self.next_attempt_s = ev.t_s + wait_s
        self.backoff = min(self.backoff * 2.0, BACKOFF_CAP)
        text = f"{self.label}: {self.mode_label} {ev.result}, next try in {wait_s:g} s"
        return [Notice("refused", text, "warning")]

    def _tick(self, t_s: float) -> list[Action]:
        if self.state == "priming" and t_s >= self.prime_until_s - 1e-9:
            return self._request(t_s)
        if self.state == "backoff" and t_s >= self.next_attempt_s - 1e-9:
            return self._attempt(t_s)
        return []

    def _operator_command(self, ev: OperatorCommand) -> list[Action]:
        st = self.state
        if st == "paused":
            if ev.to_guided:
                self.handback = True
                if self.needs_priming:  # PX4 refuses OFFBOARD without a stream: the companion provides it
                    self.resuming = True
                    return self._attempt(ev.t_s)
            else:
                self.handback = False
            return []
        if ev.to_guided:
            if st in ("standby", "backoff"):
                return self._attempt(ev.t_s)
            return []
        return self._pause(ev.t_s, f"operator {ev.what}")

    def _operator_request(self, ev: OperatorRequest) -> list[Action]:
        if ev.action == "pause":
            if self.state == "paused":
                return [Notice("ignored", f"{self.label} already paused ({self.pause_reason})")]
            return self._pause(ev.t_s, f"pause from {ev.source}")
        if self.state == "engaged":
            return [Notice("ignored", f"{self.label} already engaged")]
        if self.state in ("priming", "requesting", "need_plan"):
            return [Notice("ignored", f"{self.label}: engagement already under way ({self.state})")]
        self.resuming = self.state == "paused"
        return self._attempt(ev.t_s)
