"""The relay driver of ``companion replay``: the engagement machine stepped synchronously.

The live :class:`~companion.service.drivers.pymavlink.PymavlinkDriver` runs as asyncio tasks on a clock;
the replay has no loop, so this adapter is *called*: :meth:`ReplayRelayDriver.tick` at every replay step and
:meth:`ReplayRelayDriver.on_fix` at every relay fix, at the vehicle time of the step. The decisions - who
flies the relay, priming, retries, what guidance is sent - are the same code as live
(:class:`~companion.service.drivers.engage.MachineDriver`).

``send(msg)`` delivers one message to the relay and returns its replies (the sim autopilot answers at
once, so a COMMAND_ACK is known when ``send`` returns). ``send=None`` is the *dry* mode of the tlog replay:
nothing is delivered, every message is only counted (``would_send``), and a mode request is taken as
accepted (the report says what guidance *would* have been sent).
"""

from __future__ import annotations

import dataclasses
import math
from collections import Counter
from collections.abc import Callable

from companion.core.engagement import ModeAnswer
from companion.core.frames import LocalFrame
from companion.mavlink.dialect import MAVLinkMessage
from companion.mavlink.dialect import mavlink as mav
from companion.service.acks import result_name
from companion.service.drivers.base import DriverSettings
from companion.service.drivers.engage import ENGAGE_POLL_S, MachineDriver
from companion.service.fleet import Fleet

Send = Callable[[MAVLinkMessage], list[MAVLinkMessage]]
Event = Callable[[str, int], None]


class ReplayRelayDriver(MachineDriver):
    """See the module docstring. ``targets`` keeps (t_s, x_m, y_m) of every guidance target sent."""

    name = "replay"

    def __init__(
        self, settings: DriverSettings, frame: LocalFrame, fleet: Fleet, relay_sysid: int, send: Send | None,
        event: Event, *, keep_targets: bool = False,
    ) -> None:  # fmt: skip
        super().__init__()
        self.send = send
        self.messages_out = 0
        self.would_send: Counter[str] = Counter()
        self.keep_targets = keep_targets
        self.targets: list[tuple[float, float, float]] = []
        self.next_tick_s = -math.inf
        self._setup(settings, frame, fleet, relay_sysid, event, self._deliver_ok, self._fire)
        if send is None:
            # dry: the request is "accepted" at once, the recorded relay shows GUIDED when the live request
            # took effect; until a HEARTBEAT first confirms it, the old mode is the live run's wait, not a
            # takeover (after that, a recorded mode change pauses the replay as it paused the live run)
            self.machine.config = dataclasses.replace(self.machine.config, confirm_s=math.inf)

    # --- messages ---------------------------------------------------------------------------------------
    def _deliver(self, msg: MAVLinkMessage) -> list[MAVLinkMessage]:
        self.messages_out += 1
        self.would_send[msg.get_type()] += 1
        return [] if self.send is None else self.send(msg)

    def _deliver_ok(self, msg: MAVLinkMessage) -> bool:
        self._deliver(msg)
        return True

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

    def _fire(self, msg: MAVLinkMessage) -> bool:
        self._ack(msg)
        return True

    def _request_mode(self, now_s: float) -> None:
        assert self.request is not None
        result = self._ack(self.enc.set_mode(self.request))
        self.apply(ModeAnswer(now_s, result == mav.MAV_RESULT_ACCEPTED, result_name(result)))

    # --- plan and fixes ---------------------------------------------------------------------------------
    def on_relay_fix(self, t_s: float, t_in_perf: float | None = None) -> None:
        if t_s - self.stream.last_sent_s >= 1.0 / self.settings.max_hz:
            self.send_guidance(t_s)

    def tick(self, t_s: float) -> None:
        """Engagement (every ``ENGAGE_POLL_S``) and the ``stream_hz`` timer, at vehicle time ``t_s``."""
        if t_s >= self.next_tick_s:
            self.next_tick_s = t_s + ENGAGE_POLL_S
            super().tick(t_s)
        if t_s - self.stream.last_sent_s >= 1.0 / self.settings.stream_hz - 1e-9:
            self.send_guidance(t_s)

    def send_guidance(self, now_s: float) -> bool:
        ok = super().send_guidance(now_s)
        if ok and self.keep_targets and self.last_target is not None:
            self.targets.append((now_s, self.last_target.x_m, self.last_target.y_m))
        return ok
