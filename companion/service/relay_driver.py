"""Relay drivers: what turns the planner's path into commands the relay's autopilot flies.

Seam for other drivers (``--relay-driver pymavlink|mavsdk``): a driver implements :class:`RelayDriver`
and is built by :func:`make_driver`. It gets a :class:`DriverContext` from the service (clock, frame, the
fleet record of the relay, a routed ``send``, the :class:`~companion.service.acks.CommandTracker`, an
``event`` sink for STATUSTEXT, ``spawn`` to run tasks under the service's TaskGroup, and ``attach`` to open
an extra MAVLink endpoint bridged to the fleet - what a MAVSDK driver connects ``mavsdk_server`` to).

* ``await start(ctx)`` - begin (spawn the driver's tasks); returns at once.
* ``update_plan(path, t_s)`` - a new :class:`~companion.service.guidance.PlannedPath` (non-blocking).
* ``on_relay_fix(t_s, t_in_perf)`` - the relay's position just arrived (at ``time.perf_counter()`` =
  ``t_in_perf``): the pymavlink driver sends the next setpoint now (rate-limited to ``max_hz``), so
  position-in to setpoint-out is one pass through the event loop; a timer keeps the stream at
  ``stream_hz`` if positions stop.
* ``await stop()`` - stop commanding. Nothing is sent on stop: ArduPilot GUIDED loiters at the last
  target and PX4 leaves OFFBOARD for HOLD by itself when the stream stops.
* ``stats()`` - :class:`DriverStats`.

:class:`PymavlinkDriver` engagement: wait for the relay's HEARTBEAT -> pick guidance and mode from it
(:mod:`companion.service.guidance`) -> PX4: stream setpoints for ``prime_s`` first -> DO_SET_MODE with
COMMAND_ACK checked, ``mode_retries`` retransmissions ``ack_timeout_s`` apart -> if refused or never
acknowledged: a STATUSTEXT, a counter, and another attempt after ``retry_interval_s`` (doubling, capped at
8x) - the service keeps running. Engaged when the ACK says ACCEPTED or the HEARTBEAT shows the mode. If
the relay leaves the mode, the driver re-engages (``reengage``), except after an operator's mode command
seen from the GCS link (:meth:`PymavlinkDriver.operator_override`): then it waits until the relay is back
in the guided mode.
"""

from __future__ import annotations

import asyncio
import time
from collections import Counter, deque
from collections.abc import Awaitable, Callable, Coroutine
from dataclasses import dataclass, field
from typing import Any, Protocol

from companion.clock import Clock
from companion.core.frames import LocalFrame
from companion.mavlink.dialect import MAVLinkMessage
from companion.mavlink.dialect import mavlink as mav
from companion.service.acks import CommandTracker, result_name
from companion.service.fleet import Fleet
from companion.service.guidance import (
    GuidanceEncoder,
    GuidanceKind,
    ModeRequest,
    PlannedPath,
    choose_guidance,
    guided_mode,
    mode_matches,
    target_on_path,
)

Event = Callable[[str, int], None]  # (text, MAV_SEVERITY)
MODE_LOST_S = 2.5  # vehicle seconds of HEARTBEATs showing another mode before the mode counts as lost


@dataclass(frozen=True)
class DriverSettings:
    """Relay driver settings (profile ``relay_driver``); periods in vehicle seconds."""

    kind: str = "pymavlink"
    guidance: str = "auto"
    stream_hz: float = 4.0
    max_hz: float = 10.0
    carrot_s: float = 60.0
    ack_timeout_s: float = 1.0
    mode_retries: int = 3
    retry_interval_s: float = 5.0
    prime_s: float = 1.0
    reengage: bool = True
    altitude_m: float = 1000.0


@dataclass
class DriverStats:
    state: str = "waiting"
    guidance: str = "-"
    mode: str = "-"
    setpoints_sent: int = 0
    mode_requests: int = 0
    mode_failures: int = 0
    engagements: int = 0
    mode_lost: int = 0
    speed_commands: int = 0
    acks: Counter[str] = field(default_factory=Counter)
    latencies_s: deque[float] = field(default_factory=lambda: deque(maxlen=20_000))  # bounded: the last 20k

    def as_dict(self) -> dict[str, Any]:
        return {
            "state": self.state,
            "guidance": self.guidance,
            "mode": self.mode,
            "setpoints_sent": self.setpoints_sent,
            "mode_requests": self.mode_requests,
            "mode_failures": self.mode_failures,
            "engagements": self.engagements,
            "mode_lost": self.mode_lost,
            "speed_commands": self.speed_commands,
            "acks": dict(self.acks),
        }


@dataclass
class DriverContext:
    clock: Clock
    frame: LocalFrame
    relay_sysid: int
    fleet: Fleet
    send: Callable[[MAVLinkMessage, int], bool]
    acks: CommandTracker
    event: Event
    spawn: Callable[[Coroutine[Any, Any, None], str], None]
    attach: Callable[[str], Awaitable[Any]]
    boot_ms: Callable[[], int]
    settings: DriverSettings


class RelayDriver(Protocol):
    name: str

    async def start(self, ctx: DriverContext) -> None: ...

    def update_plan(self, path: PlannedPath, t_s: float) -> None: ...

    def on_relay_fix(self, t_s: float, t_in_perf: float | None = None) -> None: ...

    def operator_override(self) -> None: ...

    async def stop(self) -> None: ...

    def stats(self) -> DriverStats: ...


class PymavlinkDriver:
    """Guidance over the service's own MAVLink links (see the module docstring)."""

    name = "pymavlink"

    def __init__(self) -> None:
        self._ctx: DriverContext | None = None
        self._stats = DriverStats()
        self._path: PlannedPath | None = None
        self._kind: GuidanceKind | None = None
        self._request: ModeRequest | None = None
        self._enc: GuidanceEncoder | None = None
        self._engaged = False
        self._priming_since: float | None = None
        self._operator = False
        self._stopped = asyncio.Event()
        self._last_sent_s = -float("inf")
        self._last_speed: float | None = None
        self._last_speed_s = -float("inf")
        self._last_alt: float | None = None
        self._mismatch_since: float | None = None

    # --- RelayDriver ------------------------------------------------------------------------------------
    async def start(self, ctx: DriverContext) -> None:
        self._ctx = ctx
        self._enc = GuidanceEncoder(ctx.frame, ctx.relay_sysid, 1)
        ctx.spawn(self._engage_loop(), "relay-engage")
        ctx.spawn(self._stream_loop(), "relay-stream")

    def update_plan(self, path: PlannedPath, t_s: float) -> None:
        self._path = path

    def on_relay_fix(self, t_s: float, t_in_perf: float | None = None) -> None:
        ctx = self._ctx
        if ctx is None or t_s - self._last_sent_s < 1.0 / ctx.settings.max_hz:
            return
        if self._send_guidance(t_s) and t_in_perf is not None:
            self._stats.latencies_s.append(time.perf_counter() - t_in_perf)

    def operator_override(self) -> None:
        if not self._operator:
            self._operator = True
            if self._ctx is not None:
                self._ctx.event("Relay: operator changed mode, guidance paused", mav.MAV_SEVERITY_NOTICE)

    async def stop(self) -> None:
        self._stopped.set()
        self._stats.state = "stopped"

    def stats(self) -> DriverStats:
        return self._stats

    # --- streaming --------------------------------------------------------------------------------------
    def _streaming(self) -> bool:
        return not self._operator and (self._engaged or self._priming_since is not None)

    def _send_guidance(self, now_s: float) -> bool:
        ctx, enc, path, kind = self._ctx, self._enc, self._path, self._kind
        if ctx is None or enc is None or path is None or kind is None or not self._streaming():
            return False
        relay = ctx.fleet.get(ctx.relay_sysid)
        cls = relay.vehicle_class if relay is not None else "other"
        s = ctx.settings
        target = target_on_path(path, now_s, cls, s.carrot_s)
        sysid = ctx.relay_sysid
        if kind == "setpoint":
            ok = ctx.send(enc.setpoint(ctx.boot_ms(), target), sysid)
        elif kind == "reposition":
            ok = ctx.acks.fire(enc.reposition(target, speed_mps=target.speed_mps), sysid)
        else:
            ok = ctx.acks.fire(enc.mission_item(target), sysid)
        if kind != "setpoint" and self._last_alt != target.up_m:
            ctx.send(enc.altitude_only(ctx.boot_ms(), target.up_m), sysid)
            self._last_alt = target.up_m
        speed = target.speed_mps
        if cls == "fixed_wing" and (
            self._last_speed is None
            or abs(speed - self._last_speed) > 0.05
            or now_s - self._last_speed_s > 10.0
        ):
            ctx.acks.fire(enc.change_speed(speed), sysid)
            self._stats.speed_commands += 1
            self._last_speed, self._last_speed_s = speed, now_s
        self._last_sent_s = now_s
        if ok:
            self._stats.setpoints_sent += 1
        return ok

    async def _stream_loop(self) -> None:
        ctx = self._ctx
        assert ctx is not None
        period = 1.0 / ctx.settings.stream_hz
        while not self._stopped.is_set():
            now = ctx.clock.now_s()
            due = self._last_sent_s + period
            if now >= due - 1e-9:
                self._send_guidance(now)
                due = now + period
            await ctx.clock.sleep_until(min(due, now + period))

    # --- engagement -------------------------------------------------------------------------------------
    async def _engage_loop(self) -> None:
        ctx = self._ctx
        assert ctx is not None and self._enc is not None
        s = ctx.settings
        backoff = 1.0
        while not self._stopped.is_set():
            relay = ctx.fleet.get(ctx.relay_sysid)
            if relay is None or not relay.discovered:
                self._stats.state = "waiting"
                await ctx.clock.sleep(0.5)
                continue
            if self._kind is None:
                self._kind = choose_guidance(relay.family, relay.vehicle_class, s.guidance)
                self._request = guided_mode(relay.family, relay.vehicle_class)
                self._stats.guidance = self._kind
                self._stats.mode = self._request.name if self._request else "-"
                ctx.event(
                    f"Relay {ctx.relay_sysid}: {relay.family} {relay.vehicle_class}, guidance {self._kind}"
                    + (f", mode {self._request.name}" if self._request else ""),
                    mav.MAV_SEVERITY_INFO,
                )
            req = self._request
            in_mode = req is None or mode_matches(relay.family, req, relay.custom_mode)
            if self._operator:
                self._stats.state = "operator"
                if in_mode:
                    self._operator = False
                    self._set_engaged(True, "back in guided mode after operator")
                await ctx.clock.sleep(0.5)
                continue
            if in_mode:
                self._mismatch_since = None
                self._set_engaged(True, "mode confirmed by HEARTBEAT")
                backoff = 1.0
                await ctx.clock.sleep(0.5)
                continue
            if self._engaged:
                # a HEARTBEAT sent before the mode change may still be in flight: the mode counts as lost
                # only when the HEARTBEATs disagree for MODE_LOST_S of vehicle time
                now = ctx.clock.now_s()
                if self._mismatch_since is None:
                    self._mismatch_since = now
                if now - self._mismatch_since < MODE_LOST_S:
                    await ctx.clock.sleep(0.5)
                    continue
                self._mismatch_since = None
                self._stats.mode_lost += 1
                self._set_engaged(False, "")
                ctx.event(
                    f"Relay {ctx.relay_sysid} left {req.name if req else '-'}", mav.MAV_SEVERITY_WARNING
                )
                if not s.reengage:
                    self._operator = True
                    continue
            assert req is not None
            if relay.family == "px4" and self._path is not None:
                if self._priming_since is None:
                    self._priming_since = ctx.clock.now_s()
                    self._stats.state = "priming"
                    self._send_guidance(self._priming_since)
                wait = self._priming_since + s.prime_s - ctx.clock.now_s()
                if wait > 0:
                    await ctx.clock.sleep(wait)
                    continue
            elif relay.family == "px4":
                await ctx.clock.sleep(0.5)  # PX4: no path yet, nothing to stream before OFFBOARD
                continue
            self._stats.state = "requesting"
            self._stats.mode_requests += 1
            res = await ctx.acks.command(
                self._enc.set_mode(req), ctx.relay_sysid, timeout_s=s.ack_timeout_s, retries=s.mode_retries
            )
            self._stats.acks[result_name(res.result)] += 1
            if res.accepted:
                self._set_engaged(True, "mode change accepted")
                backoff = 1.0
                continue
            self._stats.mode_failures += 1
            self._stats.state = "refused" if res.result is not None else "no-ack"
            ctx.event(
                f"Relay {ctx.relay_sysid}: {req.name} {result_name(res.result)} after {res.attempts} tries",
                mav.MAV_SEVERITY_WARNING,
            )
            await ctx.clock.sleep(s.retry_interval_s * backoff)
            backoff = min(backoff * 2.0, 8.0)

    def _set_engaged(self, engaged: bool, why: str) -> None:
        ctx = self._ctx
        if engaged and not self._engaged and ctx is not None:
            self._stats.engagements += 1
            ctx.event(f"Relay {ctx.relay_sysid} engaged: {why}", mav.MAV_SEVERITY_INFO)
            self._engaged = True
            self._priming_since = None
            self._send_guidance(ctx.clock.now_s())
        elif not engaged:
            self._engaged = False
        self._stats.state = "engaged" if self._engaged else self._stats.state


def make_driver(kind: str) -> RelayDriver:
    """The driver called ``kind`` (``pymavlink``; ``mavsdk`` from :mod:`companion.service.mavsdk_driver`)."""
    if kind == "pymavlink":
        return PymavlinkDriver()
    if kind == "mavsdk":
        from companion.errors import ParameterError

        try:
            from companion.service import mavsdk_driver  # type: ignore[attr-defined,unused-ignore]
        except ImportError as exc:
            raise ParameterError("relay-driver", f"the MAVSDK driver is not available: {exc}") from exc
        driver: RelayDriver = mavsdk_driver.MavsdkDriver()
        return driver
    from companion.errors import ParameterError

    raise ParameterError("relay-driver", f"unknown relay driver {kind!r}; expected pymavlink or mavsdk")
