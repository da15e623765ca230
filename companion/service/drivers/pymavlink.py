"""The live relay driver over the service's own MAVLink links: an async adapter of the engagement machine.

Tasks (under the service's TaskGroup, vehicle time on the service clock):

* ``relay-engage``: every ``ENGAGE_POLL_S`` feeds the machine the relay's HEARTBEAT state and a tick
  (priming and retry deadlines). A mode request is a DO_SET_MODE with COMMAND_ACK checked,
  ``mode_retries`` retransmissions ``ack_timeout_s`` apart (:class:`~companion.service.acks.CommandTracker`);
  its result goes back to the machine as a ``ModeAnswer``.
* ``relay-stream``: guidance at ``stream_hz`` when no relay fix triggered it. A relay fix sends guidance at
  once (at most ``max_hz``), and every send first checks for a new HEARTBEAT, so a mode change by
  someone else stops guidance at the first HEARTBEAT that shows it.

What is sent, and when the companion pauses or resumes, is decided by the machine
(:mod:`companion.core.engagement`) and the shared stream (:mod:`companion.service.drivers.engage`).
"""

from __future__ import annotations

import asyncio
import time
from dataclasses import replace

from companion.core.engagement import ModeAnswer, Stop
from companion.mavlink.dialect import MAVLinkMessage
from companion.service.acks import result_name
from companion.service.drivers.base import DriverContext
from companion.service.drivers.engage import ENGAGE_POLL_S, MachineDriver


class PymavlinkDriver(MachineDriver):
    """Guidance over the service's own MAVLink links (see the module docstring)."""

    name = "pymavlink"

    def __init__(self, relay_sysid: int | None = None, guidance: str | None = None) -> None:
        """``relay_sysid``: the relay this driver flies (None: the context's ``relay_sysid``); with several
        relays each has its own driver on the service's one context (companion.service.drivers.multi) and
        its own ``guidance`` kind (None: the context's settings)."""
        super().__init__()
        self._guidance = guidance
        self._ctx: DriverContext | None = None
        self._stopped = asyncio.Event()
        self._relay_override = relay_sysid
        self._task_prefix = "relay" if relay_sysid is None else f"relay-{relay_sysid}"

    async def start(self, ctx: DriverContext) -> None:
        self._ctx = ctx
        sysid = ctx.relay_sysid if self._relay_override is None else self._relay_override

        def deliver(msg: MAVLinkMessage) -> bool:
            return ctx.send(msg, sysid)

        def fire(msg: MAVLinkMessage) -> bool:
            return ctx.acks.fire(msg, sysid)

        settings = ctx.settings if self._guidance is None else replace(ctx.settings, guidance=self._guidance)
        self._setup(settings, ctx.frame, ctx.fleet, sysid, ctx.event, deliver, fire)
        ctx.spawn(self._engage_loop(), f"{self._task_prefix}-engage")
        ctx.spawn(self._stream_loop(), f"{self._task_prefix}-stream")

    def _boot_ms(self, now_s: float) -> int:
        return self._ctx.boot_ms() if self._ctx is not None else super()._boot_ms(now_s)

    def on_relay_fix(self, t_s: float, t_in_perf: float | None = None) -> None:
        if self._ctx is None or t_s - self.stream.last_sent_s < 1.0 / self.settings.max_hz:
            return
        if self.send_guidance(t_s) and t_in_perf is not None:
            self._stats.latencies_s.append(time.perf_counter() - t_in_perf)

    def operator_command(self, msg: MAVLinkMessage) -> None:
        if self._ctx is not None:
            self.operator_command_at(msg, self._ctx.clock.now_s())

    def operator_request(self, action: str, source: str) -> tuple[bool, str]:
        if self._ctx is None:
            return False, "the relay driver has not started"
        return self.operator_request_at(action, source, self._ctx.clock.now_s())

    async def stop(self) -> None:
        self._stopped.set()
        if self._ctx is not None:
            self.apply(Stop(self._ctx.clock.now_s()))

    # --- loops ------------------------------------------------------------------------------------------
    def _request_mode(self, now_s: float) -> None:
        ctx = self._ctx
        assert ctx is not None and self.request is not None
        ctx.spawn(self._mode_exchange(ctx), f"{self._task_prefix}-mode-request")

    async def _mode_exchange(self, ctx: DriverContext) -> None:
        assert self.request is not None
        s = ctx.settings
        msg = self.enc.set_mode(self.request)
        res = await ctx.acks.command(msg, self.relay_sysid, timeout_s=s.ack_timeout_s, retries=s.mode_retries)
        self._stats.acks[result_name(res.result)] += 1
        if not self._stopped.is_set():
            self.apply(ModeAnswer(ctx.clock.now_s(), res.accepted, result_name(res.result)))

    async def _engage_loop(self) -> None:
        ctx = self._ctx
        assert ctx is not None
        while not self._stopped.is_set():
            self.tick(ctx.clock.now_s())
            await ctx.clock.sleep(ENGAGE_POLL_S)

    async def _stream_loop(self) -> None:
        ctx = self._ctx
        assert ctx is not None
        while not self._stopped.is_set():
            period = 1.0 / ctx.settings.stream_hz  # read each time: RLY_SP_RATE_HZ may change it
            now = ctx.clock.now_s()
            due = self.stream.last_sent_s + period
            if now >= due - 1e-9:
                self.send_guidance(now)
                due = now + period
            await ctx.clock.sleep_until(min(due, now + period))
