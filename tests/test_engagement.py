"""The relay-engagement state machine: the operator rules as unit tests and as hypothesis invariants."""

from __future__ import annotations

import hypothesis.strategies as st
from hypothesis import settings
from hypothesis.stateful import RuleBasedStateMachine, initialize, invariant, precondition, rule

from companion.core.engagement import (
    BACKOFF_CAP,
    Action,
    Discovered,
    EngagementConfig,
    EngagementMachine,
    Event,
    GuidanceNow,
    Heartbeat,
    ModeAnswer,
    Notice,
    OperatorCommand,
    OperatorRequest,
    PlanReady,
    RequestMode,
    Stop,
    Tick,
)


def kinds(actions: list[Action]) -> list[str]:
    return [a.kind if isinstance(a, Notice) else type(a).__name__ for a in actions]


def engaged_ardupilot(cfg: EngagementConfig | None = None) -> EngagementMachine:
    m = EngagementMachine(cfg or EngagementConfig())
    assert kinds(m.handle(Discovered(0.0, needs_mode=True, needs_priming=False))) == ["RequestMode"]
    assert kinds(m.handle(ModeAnswer(0.1, accepted=True))) == ["engaged", "GuidanceNow"]
    m.handle(Heartbeat(1.0, in_mode=True, mode_name="GUIDED"))
    assert m.state == "engaged" and m.confirmed
    return m


def test_start_up_requests_the_mode_and_engages_on_accept() -> None:
    m = engaged_ardupilot()
    assert m.streaming and m.counts["mode_requests"] == 1 and m.counts["engagements"] == 1


def test_operator_mode_change_pauses_at_once_and_nothing_is_requested_after() -> None:
    m = engaged_ardupilot()
    out = m.handle(Heartbeat(2.0, in_mode=False, mode_name="LOITER"))
    assert kinds(out) == ["paused"] and m.paused and not m.streaming
    for t in range(3, 400):  # 400 s of ticks, stale answers and more LOITER heartbeats: nothing
        assert m.handle(Tick(float(t))) == []
        assert m.handle(ModeAnswer(t + 0.1, accepted=True)) == []
        assert m.handle(Heartbeat(t + 0.2, in_mode=False, mode_name="LOITER")) == []
    assert m.paused and m.counts["mode_requests"] == 1


def test_operator_setting_guided_again_resumes_with_one_notice() -> None:
    m = engaged_ardupilot()
    m.handle(Heartbeat(2.0, in_mode=False, mode_name="RTL"))
    out = m.handle(Heartbeat(50.0, in_mode=True, mode_name="GUIDED"))
    assert kinds(out) == ["resumed", "GuidanceNow"] and m.streaming
    assert m.counts["resumes"] == 1 and m.counts["mode_requests"] == 1  # the operator set it, not us


def test_stale_guided_heartbeat_after_an_operator_command_does_not_resume() -> None:
    m = engaged_ardupilot()
    assert kinds(m.handle(OperatorCommand(2.0, to_guided=False, what="DO_SET_MODE LOITER"))) == ["paused"]
    assert m.handle(Heartbeat(2.1, in_mode=True, mode_name="GUIDED")) == []  # sent before the switch
    assert m.paused


def test_operator_reposition_in_guided_pauses_until_a_hand_back() -> None:
    m = engaged_ardupilot()
    m.handle(OperatorCommand(2.0, to_guided=False, what="DO_REPOSITION"))
    for t in range(3, 30):
        assert m.handle(Heartbeat(float(t), in_mode=True, mode_name="GUIDED")) == []
    m.handle(OperatorCommand(30.0, to_guided=True, what="DO_SET_MODE GUIDED"))
    assert kinds(m.handle(Heartbeat(31.0, in_mode=True, mode_name="GUIDED"))) == ["resumed", "GuidanceNow"]


def test_heartbeats_in_flight_after_an_accepted_request_are_ignored_for_confirm_s() -> None:
    m = EngagementMachine(EngagementConfig(confirm_s=2.5))
    m.handle(Discovered(0.0, needs_mode=True, needs_priming=False))
    m.handle(ModeAnswer(0.1, accepted=True))
    assert m.handle(Heartbeat(1.0, in_mode=False, mode_name="MANUAL")) == []
    assert m.state == "engaged"
    assert kinds(m.handle(Heartbeat(3.0, in_mode=False, mode_name="MANUAL"))) == ["paused"]


def test_refused_requests_back_off_doubling_to_the_cap() -> None:
    cfg = EngagementConfig(retry_interval_s=5.0)
    m = EngagementMachine(cfg)
    m.handle(Discovered(0.0, needs_mode=True, needs_priming=False))
    t, waits = 0.0, []
    for _ in range(6):
        out = m.handle(ModeAnswer(t, accepted=False, result="DENIED"))
        assert kinds(out) == ["refused"] and m.state == "backoff"
        waits.append(m.next_attempt_s - t)
        assert m.handle(Tick(m.next_attempt_s - 0.01)) == []
        t = m.next_attempt_s
        assert kinds(m.handle(Tick(t))) == ["RequestMode"]
    assert waits == [5.0, 10.0, 20.0, 40.0, 40.0, 40.0] and BACKOFF_CAP == 8.0


def test_px4_primes_before_requesting_and_needs_a_plan() -> None:
    m = EngagementMachine(EngagementConfig(prime_s=1.0))
    assert m.handle(Discovered(0.0, needs_mode=True, needs_priming=True)) == []
    assert m.state == "need_plan" and not m.streaming
    assert kinds(m.handle(PlanReady(2.0))) == ["GuidanceNow"] and m.state == "priming" and m.streaming
    assert m.handle(Tick(2.5)) == []
    assert kinds(m.handle(Tick(3.0))) == ["RequestMode"] and m.streaming  # the stream goes on meanwhile
    assert kinds(m.handle(ModeAnswer(3.1, accepted=True))) == ["engaged", "GuidanceNow"]


def test_px4_operator_offboard_request_while_paused_primes_and_requests() -> None:
    m = EngagementMachine(EngagementConfig(prime_s=1.0))
    m.handle(Discovered(0.0, needs_mode=True, needs_priming=True))
    m.handle(PlanReady(0.0))
    m.handle(Tick(1.0))
    m.handle(ModeAnswer(1.1, accepted=True))
    m.handle(Heartbeat(2.0, in_mode=True, mode_name="OFFBOARD"))
    assert kinds(m.handle(Heartbeat(3.0, in_mode=False, mode_name="HOLD"))) == ["paused"]
    assert not m.streaming
    assert kinds(m.handle(OperatorCommand(10.0, to_guided=True, what="OFFBOARD"))) == ["GuidanceNow"]
    assert kinds(m.handle(Tick(11.0))) == ["RequestMode"]
    assert kinds(m.handle(ModeAnswer(11.1, accepted=True))) == ["resumed", "GuidanceNow"]


def test_wait_on_start_does_nothing_until_the_operator_hands_over() -> None:
    m = EngagementMachine(EngagementConfig(on_start="wait"))
    assert kinds(m.handle(Discovered(0.0, needs_mode=True, needs_priming=False))) == ["standby"]
    for t in range(1, 100):
        assert m.handle(Tick(float(t))) == [] and m.handle(Heartbeat(t + 0.5, in_mode=False)) == []
    assert kinds(m.handle(OperatorRequest(100.0, "resume", "gcs"))) == ["RequestMode"]


def test_explicit_pause_and_resume() -> None:
    m = engaged_ardupilot()
    assert kinds(m.handle(OperatorRequest(5.0, "pause", "web"))) == ["paused"]
    assert kinds(m.handle(OperatorRequest(6.0, "pause", "web"))) == ["ignored"]
    assert kinds(m.handle(OperatorRequest(7.0, "resume", "web"))) == ["RequestMode"]
    assert kinds(m.handle(ModeAnswer(7.1, accepted=True))) == ["resumed", "GuidanceNow"]
    assert kinds(m.handle(OperatorRequest(8.0, "resume", "web"))) == ["ignored"]


def test_a_relay_without_a_mode_engages_at_once_and_stop_is_final() -> None:
    m = EngagementMachine()
    out = m.handle(Discovered(0.0, needs_mode=False, needs_priming=False))
    assert kinds(out) == ["engaged", "GuidanceNow"]
    m.handle(Stop(1.0))
    assert m.state == "stopped" and not m.streaming
    assert m.handle(OperatorRequest(2.0, "resume")) == [] and m.handle(Tick(3.0)) == []


# --- random event sequences: the operator rules as invariants -----------------------------------------
MODES = st.sampled_from(["GUIDED", "LOITER", "RTL", "AUTO"])


class OperatorRules(RuleBasedStateMachine):
    """An oracle of who may fly the relay, kept from the events alone, checked against every action."""

    @initialize(on_start=st.sampled_from(["engage", "wait"]), priming=st.booleans())
    def start(self, on_start: str, priming: bool) -> None:
        self.m = EngagementMachine(EngagementConfig(on_start=on_start, prime_s=1.0))  # type: ignore[arg-type]
        self.t = 0.0
        self.priming = priming
        self.may_seek = on_start == "engage"  # may the companion ask for the mode now?
        self.operator_has = False
        self.seen_other = False
        self.handback = False
        self.pauses = 0
        self.resume_notices = 0
        self.feed(Discovered(self.t, needs_mode=True, needs_priming=priming))

    def feed(self, ev: Event) -> list[Action]:
        before = self.m.state
        out = self.m.handle(ev)
        ks = kinds(out)
        self.pauses += ks.count("paused")
        self.resume_notices += ks.count("resumed")
        assert ks.count("paused") <= 1 and ks.count("resumed") <= 1
        if "paused" in ks:
            assert self.m.paused and not self.m.streaming
            self.operator_has, self.may_seek, self.seen_other, self.handback = True, False, False, False
        if any(isinstance(a, RequestMode) for a in out):
            assert self.may_seek, f"mode requested without permission after {ev}"
            assert before != "requesting", "two mode requests outstanding"
        if self.operator_has and before == "paused":
            moved = any(isinstance(a, RequestMode | GuidanceNow) for a in out) or self.m.streaming
            if moved:
                assert self.handback_event(ev), f"left the pause on {ev}"
                self.operator_has = False
        return out

    def handback_event(self, ev: Event) -> bool:
        if isinstance(ev, OperatorRequest):
            return ev.action == "resume"
        if isinstance(ev, OperatorCommand):
            return ev.to_guided
        if isinstance(ev, Heartbeat):
            return ev.in_mode and (self.seen_other or self.handback)
        return isinstance(ev, Tick) and self.handback  # PX4 priming started by the operator's request

    def advance(self, dt: float) -> float:
        self.t += dt
        return self.t

    @rule(dt=st.floats(0.0, 3.0), mode=MODES)
    def heartbeat(self, dt: float, mode: str) -> None:
        in_mode = mode == "GUIDED"
        self.feed(Heartbeat(self.advance(dt), in_mode=in_mode, mode_name=mode))
        if self.operator_has and not in_mode:
            self.seen_other = True
        if not self.operator_has and in_mode:
            self.may_seek = True  # in the mode: a later loss is a takeover, retries are the companion's

    @rule(dt=st.floats(0.0, 3.0), accepted=st.booleans())
    def answer(self, dt: float, accepted: bool) -> None:
        result = "ACCEPTED" if accepted else "DENIED"
        self.feed(ModeAnswer(self.advance(dt), accepted=accepted, result=result))

    @rule(dt=st.floats(0.0, 20.0))
    def tick(self, dt: float) -> None:
        self.feed(Tick(self.advance(dt)))

    @rule(dt=st.floats(0.0, 3.0))
    def plan(self, dt: float) -> None:
        self.feed(PlanReady(self.advance(dt)))

    @rule(dt=st.floats(0.0, 3.0), to_guided=st.booleans())
    def operator_command(self, dt: float, to_guided: bool) -> None:
        if to_guided:
            self.may_seek = True
        self.handback = self.operator_has and to_guided
        self.feed(OperatorCommand(self.advance(dt), to_guided=to_guided, what="mode"))

    @rule(dt=st.floats(0.0, 3.0), action=st.sampled_from(["pause", "resume"]))
    def request(self, dt: float, action: str) -> None:
        if action == "resume":
            self.may_seek = True
            self.handback = self.operator_has
        self.feed(OperatorRequest(self.advance(dt), action, "test"))  # type: ignore[arg-type]

    @precondition(lambda self: self.m.state != "stopped")
    @invariant()
    def paused_means_silent(self) -> None:
        if self.m.paused:
            assert not self.m.streaming
        assert self.resume_notices <= self.pauses


TestOperatorRules = OperatorRules.TestCase
TestOperatorRules.settings = settings(max_examples=300, stateful_step_count=40, deadline=None)


# --- the MAVSDK gate: nothing steering passes while the machine holds guidance back ------------------
def test_frame_gate_drops_only_steering_frames_while_closed() -> None:
    from companion.mavlink.codec import MavCodec
    from companion.mavlink.dialect import mavlink as mav
    from companion.service.drivers.gate import FrameGate, split_frames

    codec = MavCodec(1, 192)
    hb = codec.encode(mav.MAVLink_heartbeat_message(18, 8, 0, 0, 0, 3))
    sp = codec.encode(mav.MAVLink_set_position_target_global_int_message(0, 1, 1, 6, 0, 1, 2, 3.0,
                                                                         0, 0, 0, 0, 0, 0, 0, 0))  # fmt: skip
    cmd = codec.encode(mav.MAVLink_command_long_message(1, 1, mav.MAV_CMD_DO_SET_MODE, 0, 1, 4, 3, 0, 0, 0, 0))  # noqa: E501
    assert [i for i, _ in split_frames(hb + sp + cmd)] == [0, 86, 76]
    allowed = [False]
    gate = FrameGate(lambda: allowed[0])
    assert gate.filter(hb + sp + cmd) == hb and gate.dropped == 2
    allowed[0] = True
    assert gate.filter(hb + sp + cmd) == hb + sp + cmd
    assert split_frames(sp[:7]) == [(-1, sp[:7])]  # a truncated frame passes as one (counted downstream)


def test_a_relay_whose_source_changes_engages_again_unless_the_operator_has_it() -> None:
    from companion.service.drivers.engage import MachineDriver
    from companion.service.fleet import Fleet

    class _Driver(MachineDriver):
        def __init__(self) -> None:
            super().__init__()
            self.requests = 0
            self.stream = object()  # type: ignore[assignment]  # "started"
            self.relay_sysid, self._event = 1, lambda _t, _s: None
            self.fleet = Fleet({1: "relay"})  # no HEARTBEAT: guidance has nothing to go on
        def _request_mode(self, now_s: float) -> None:
            self.requests += 1

    d = _Driver()
    d.apply(Discovered(0.0, needs_mode=True, needs_priming=False))
    d.apply(ModeAnswer(0.1, accepted=True))  # "engaged" on what a spoofer showed
    d.identity_changed()
    assert d.machine.state == "waiting" and d.machine.counts["engagements"] == 1  # counts kept
    d.apply(Discovered(1.0, needs_mode=True, needs_priming=False))
    assert d.requests == 2  # the real relay is asked for the mode
    d.apply(OperatorRequest(2.0, "pause", "gcs"))
    d.identity_changed()
    assert d.machine.paused  # a pause the operator holds survives a source change
