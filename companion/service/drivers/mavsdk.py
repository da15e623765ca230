"""``--relay-driver mavsdk``: the relay flown through MAVSDK's offboard API, the way PX4 users drive PX4.

Connection design - one MAVLink connection to the vehicle, owned by the service. MAVSDK (the ``mavsdk``
4.x package: a ctypes binding of the C++ library, no ``mavsdk_server``) runs in-process on a ``raw://``
connection: :class:`MavsdkBridge` is an :class:`~companion.mavlink.base.Endpoint` whose ``send`` feeds
bytes to ``Mavsdk.pass_received_raw_bytes`` and whose sink receives what MAVSDK wants to send
(``subscribe_raw_bytes_to_be_sent``). The driver hands it to the service with ``ctx.attach`` as an
``attach`` link, so the service routes it like a GCS forward: fleet traffic is forwarded to MAVSDK (the
router remembers MAVSDK's (system, component) on the bridge, so COMMAND_ACKs addressed to it come back),
and MAVSDK's commands and setpoints go out through the router to the relay, logged in the tlog like every
message out. No socket, no port to pick, no second address the vehicle sees. ``bridge="udp"`` instead
attaches a private loopback ``udpin:127.0.0.1:PORT`` link that MAVSDK reaches with ``udpout://`` (for a
service whose ``attach`` takes URLs only, or to watch the bridge with a sniffer).

Identity: MAVSDK is its own component, ``component_id`` 192 (MAV_COMP_ID_ONBOARD_COMPUTER2; the service is
191) of ``system_id`` (default: the relay's, as a companion computer shares its autopilot's system id;
MAVSDK accepts an autopilot with its own system id). It sends its own HEARTBEAT.

Engagement (as the MAVSDK offboard examples do it): wait for the relay's system in MAVSDK and a plan ->
arm if disarmed (``Action.arm``) -> ``Offboard.set_position_global`` (MAVSDK then re-sends the last
setpoint at 20 Hz of wall time by itself) -> after ``prime_s`` -> ``Offboard.start`` (DO_SET_MODE
OFFBOARD, ACK checked by MAVSDK) -> engaged when the result is SUCCESS; a failure (COMMAND_DENIED,
TIMEOUT, ...) is a STATUSTEXT event and a counter, and another attempt after ``retry_interval_s``
(doubling, capped at 8x). If the relay leaves OFFBOARD (failsafe, operator), the driver re-engages unless
the operator changed the mode or ``reengage`` is off. ``stop()`` calls ``Offboard.stop`` (PX4 goes to
HOLD), then destroys MAVSDK.

Guidance: ``set_position_global`` (altitude relative to home) at ``stream_hz`` of vehicle time and on every
relay fix (at most ``max_hz``): a fixed-wing gets the carrot ``carrot_s`` ahead on the planned path (PX4
fixed-wing offboard flies to a position and loiters there), a multirotor the point ``multirotor_lead_s``
ahead (position-only setpoints: the lead removes the lag of PX4's position controller); a fixed-wing also
gets ``Action.set_current_speed`` (DO_CHANGE_SPEED) when the planned speed changes. MAVSDK's telemetry
gives the flight mode and armed state; values are used only once MAVSDK has decoded them (a new
telemetry plugin reads NaN / UNKNOWN until its first message arrives).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import socket
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

from mavsdk import Configuration, Mavsdk, log_subscribe
from mavsdk.logging import LogLevel
from mavsdk.plugins.action import Action
from mavsdk.plugins.offboard import Offboard, OffboardResult, PositionGlobalYaw
from mavsdk.plugins.telemetry import FlightMode, Telemetry

from companion.core.engagement import ModeAnswer
from companion.errors import EndpointError
from companion.mavlink.base import Address, EndpointSpec, Sink
from companion.mavlink.dialect import mavlink as mav
from companion.mavlink.endpoints import create_endpoint
from companion.mavlink.memory import InProcessEndpoint
from companion.service.drivers.autopilots import rules
from companion.service.drivers.base import DriverContext
from companion.service.drivers.engage import SPEED_CHANGE_MPS, SPEED_REFRESH_S
from companion.service.drivers.gate import FrameGate, GatedEndpoint
from companion.service.drivers.guidance import Target, target_on_path
from companion.service.drivers.pymavlink import PymavlinkDriver

ARMED_KNOWN_WALL_S = 5.0  # the longest an engagement waits for MAVSDK's first armed state (then it arms)
log = logging.getLogger("companion.mavsdk")
_LEVELS = {LogLevel.DEBUG: logging.DEBUG, LogLevel.INFO: logging.INFO, LogLevel.WARN: logging.WARNING,
           LogLevel.ERROR: logging.ERROR}  # fmt: skip
MAVSDK_COMPONENT_ID = 192  # MAV_COMP_ID_ONBOARD_COMPUTER2 (the service itself is 191)
BRIDGE_PEER = "mavsdk"


def route_mavsdk_logs() -> None:
    """MAVSDK's own log lines go to the ``companion.mavsdk`` logger instead of stdout (process-wide)."""

    def _on_log(level: LogLevel, message: str, file: str | None, line: int) -> bool:
        log.log(_LEVELS.get(level, logging.INFO), "%s", message)
        return True  # suppress MAVSDK's default printing

    log_subscribe(_on_log)


class MavsdkBridge(InProcessEndpoint):
    """An Endpoint over MAVSDK's ``raw://`` connection (see the module docstring). One peer: ``"mavsdk"``."""

    def __init__(self, sdk: Mavsdk, gate: FrameGate | None = None) -> None:
        super().__init__(EndpointSpec(url="memory:mavsdk-raw", kind="memory", device=BRIDGE_PEER))
        self._sdk = sdk
        self.gate = gate
        self._handle: Any = None

    async def start(self, sink: Sink) -> None:
        await super().start(sink)
        self._handle = self._sdk.subscribe_raw_bytes_to_be_sent(self._from_mavsdk)

    def _from_mavsdk(self, data: bytes) -> None:
        """MAVSDK wants to send ``data`` (called on a MAVSDK thread, or on ours): hop onto the loop."""
        loop = self._loop
        if self._closed or loop is None:
            return
        try:
            loop.call_soon_threadsafe(self._deliver, data)
        except RuntimeError:  # the loop closed under a late MAVSDK callback
            self._dropped()

    def _deliver(self, data: bytes) -> None:
        if self._closed or self._sink is None:
            return
        if self.gate is not None:
            data = self.gate.filter(data)
            if not data:
                return
        self._to_sink(data, BRIDGE_PEER)

    def send(self, data: bytes, peer: Address | None = None) -> bool:
        if self._closed:
            return self._dropped()
        self._sdk.pass_received_raw_bytes(data)
        return self._sent(data)

    def peers(self) -> list[Address]:
        return [BRIDGE_PEER]

    async def close(self) -> None:
        if not self._closed:
            self._closed = True
            if self._handle is not None:
                self._sdk.unsubscribe_raw_bytes_to_be_sent(self._handle)


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass(frozen=True)
class MavsdkOptions:
    """MAVSDK-specific options (the common ones are the profile's ``relay_driver`` settings)."""

    bridge: Literal["raw", "udp"] = "raw"
    system_id: int | None = None  # None: the relay's
    component_id: int = MAVSDK_COMPONENT_ID
    multirotor_lead_s: float = 2.0
    arm: bool = True  # arm a disarmed relay before OFFBOARD, as MAVSDK's offboard examples do
    stop_timeout_wall_s: float = 1.0


class MavsdkDriver(PymavlinkDriver):
    """The engagement machine through MAVSDK's offboard API (module docstring).

    Who flies the relay is decided by the same machine as the pymavlink driver's; only a mode request
    (``Offboard.start``, arming first if needed) and the guidance (``set_position_global``) go through
    MAVSDK. An autopilot that MAVSDK's offboard cannot steer (ArduPilot: ArduPlane ignores setpoint
    positions) falls back, with a warning, to the pymavlink driver's guidance for its family.
    """

    name = "mavsdk"

    def __init__(self, options: MavsdkOptions | None = None) -> None:
        super().__init__()
        self.options = options or MavsdkOptions()
        self._sdk: Mavsdk | None = None
        self._bridge: Any = None
        self._offboard: Offboard | None = None
        self._action: Action | None = None
        self._telemetry: Telemetry | None = None
        self._flight_mode = FlightMode.UNKNOWN
        self._armed: bool | None = None
        self._armed_known = asyncio.Event()  # MAVSDK has decoded the armed state once
        self._offboard_started = False
        self._stopping_ours = False
        self.gate = FrameGate(lambda: self.machine.streaming or self._stopping_ours)
        self.fallback: bool | None = None  # None until the relay's family is known
        self._last_speed: float | None = None
        self._last_speed_s = -math.inf
        self.counts: dict[str, int] = {"setpoint_errors": 0, "arm_requests": 0, "arm_failures": 0}

    # --- RelayDriver ------------------------------------------------------------------------------------
    async def start(self, ctx: DriverContext) -> None:
        await super().start(ctx)
        route_mavsdk_logs()
        o = self.options
        sysid = o.system_id if o.system_id is not None else ctx.relay_sysid
        self._sdk = sdk = Mavsdk(Configuration.create_manual(sysid, o.component_id, True))
        try:
            if o.bridge == "raw":
                sdk.add_any_connection_with_handle("raw://")
                self._bridge = MavsdkBridge(sdk, self.gate)
                await ctx.attach(self._bridge)  # the service's attach opens an Endpoint as well as a URL
            else:
                port = _free_udp_port()
                self._bridge = GatedEndpoint(create_endpoint(f"udpin:127.0.0.1:{port}"), self.gate)
                await ctx.attach(self._bridge)
                sdk.add_any_connection_with_handle(f"udpout://127.0.0.1:{port}")
        except BaseException as exc:
            self._sdk = None
            sdk.destroy()
            if isinstance(exc, OSError):  # MAVSDK's ConnectionError: the bridge could not be opened
                raise EndpointError(f"MAVSDK {o.bridge} bridge: {exc}") from exc
            raise
        ctx.spawn(self._discover(ctx), "relay-mavsdk-discover")

    async def stop(self) -> None:
        if self._stopped.is_set():
            return
        ours = self.machine.state == "engaged" and not self.fallback  # not paused: the relay is still ours
        off = self._offboard
        if off is not None and self._offboard_started and ours:
            # still ours: leave OFFBOARD the MAVSDK way (PX4 HOLD); never over an operator's mode
            self._stopping_ours = True
            res = await self._call_async(off.stop_async, self.options.stop_timeout_wall_s)
            self._stats.acks[f"stop:{getattr(res, 'name', 'NO_ANSWER')}"] += 1  # None: no answer in time
        await super().stop()
        self._stopping_ours = False
        self._stats.acks["gated"] = self.gate.dropped
        sdk, self._sdk = self._sdk, None
        self._offboard = self._action = self._telemetry = None
        if isinstance(self._bridge, MavsdkBridge):
            await self._bridge.close()
        if sdk is not None:
            sdk.destroy()  # stops MAVSDK's own 20 Hz setpoint stream and its threads

    # --- the family decides: MAVSDK offboard, or the fallback ---------------------------------------------
    def sync(self, now_s: float) -> None:
        if self.fallback is None and self._ctx is not None:
            relay = self._relay()
            if relay is not None and relay.discovered:
                self.fallback = "mavsdk" not in rules(relay.family).steered_by
                if self.fallback:
                    self._ctx.event(
                        f"Relay {self.relay_sysid}: MAVSDK offboard cannot steer {relay.family} "
                        f"{relay.vehicle_class} (it ignores setpoint positions); guidance falls back to "
                        "the pymavlink driver's",
                        mav.MAV_SEVERITY_WARNING,
                    )
                    self._stats.guidance = "fallback"
        super().sync(now_s)

    def _request_mode(self, now_s: float) -> None:
        if self.fallback or self._ctx is None:
            super()._request_mode(now_s)
            return
        self._ctx.spawn(self._start_offboard(self._ctx), "relay-mavsdk-start")

    def send_guidance(self, now_s: float) -> bool:
        if self.fallback:
            return super().send_guidance(now_s)
        self.sync(now_s)
        if not self.machine.streaming or self.path is None:
            return False
        return self._send_setpoint(now_s)

    # --- MAVSDK helpers -----------------------------------------------------------------------------------
    async def _call_async(self, fn: Callable[..., None], timeout_wall_s: float, *args: Any) -> Any:
        """Call a MAVSDK ``*_async(…, callback)`` and await its result on the loop (None on timeout)."""
        loop = asyncio.get_running_loop()
        fut: asyncio.Future[Any] = loop.create_future()

        def done(result: Any, _user_data: Any) -> None:
            def _set() -> None:
                if not fut.done():
                    fut.set_result(result)

            with contextlib.suppress(RuntimeError):  # the loop closed under a late MAVSDK callback
                loop.call_soon_threadsafe(_set)

        fn(*args, done)
        try:
            return await asyncio.wait_for(fut, timeout_wall_s)
        except TimeoutError:
            return None

    def _on_flight_mode(self, mode: FlightMode) -> None:
        self._flight_mode = mode

    def _on_armed(self, armed: bool) -> None:
        self._armed = bool(armed)
        self._armed_known.set()

    async def _discover(self, ctx: DriverContext) -> None:
        """Wait for the relay's system in MAVSDK, then create the plugins (not for a fallback relay)."""
        while not self._stopped.is_set() and self._sdk is not None and not self.fallback:
            relay = [s for s in self._sdk.get_systems() if s.get_system_id() == ctx.relay_sysid]
            if relay and relay[0].has_autopilot():
                self._bind(ctx, relay[0])
                return
            await asyncio.sleep(0.1)  # MAVSDK discovers on wall time

    def _bind(self, ctx: DriverContext, system: Any) -> None:
        hop = asyncio.get_running_loop().call_soon_threadsafe  # telemetry callbacks run on MAVSDK's thread
        self._telemetry = Telemetry(system)
        self._offboard = Offboard(system)
        self._action = Action(system)
        self._telemetry.subscribe_flight_mode(lambda m, _u: hop(self._on_flight_mode, m))
        self._telemetry.subscribe_armed(lambda a, _u: hop(self._on_armed, a))
        what = f"{system.autopilot_type().name} {system.vehicle_type().name}"
        ctx.event(
            f"Relay {ctx.relay_sysid}: MAVSDK sees a {what}, guidance by MAVSDK offboard",
            mav.MAV_SEVERITY_INFO,
        )

    # --- streaming --------------------------------------------------------------------------------------
    def _target(self, now_s: float) -> Target | None:
        ctx, path = self._ctx, self.path
        if ctx is None or path is None:
            return None
        relay = ctx.fleet.get(ctx.relay_sysid)
        cls = relay.vehicle_class if relay is not None else "other"
        if cls == "fixed_wing":
            return target_on_path(path, now_s, cls, ctx.settings.carrot_s)
        return target_on_path(path, now_s + self.options.multirotor_lead_s, cls, 0.0)

    def _send_setpoint(self, now_s: float) -> bool:
        ctx, off = self._ctx, self._offboard
        t = self._target(now_s)
        if ctx is None or off is None or t is None:
            return False
        lat, lon, _ = ctx.frame.to_geodetic(t.x_m, t.y_m, 0.0)
        yaw_deg = math.degrees(math.atan2(t.vx_mps, t.vy_mps)) % 360.0 if t.speed_mps > 0.1 else 0.0
        rel_home = PositionGlobalYaw.AltitudeType.REL_HOME
        sp = PositionGlobalYaw(float(lat), float(lon), float(t.up_m), yaw_deg, rel_home)
        try:
            off.set_position_global(sp)
        except Exception as exc:  # OffboardError (NO_SYSTEM, CONNECTION_ERROR...): counted, keep streaming
            self.counts["setpoint_errors"] += 1
            why = getattr(getattr(exc, "result", None), "name", type(exc).__name__)
            self._stats.acks[f"setpoint:{why}"] += 1
            return False
        self.stream.last_sent_s = now_s
        self._stats.setpoints_sent += 1
        relay = ctx.fleet.get(ctx.relay_sysid)
        if relay is not None and relay.vehicle_class == "fixed_wing" and self._action is not None:
            speed = t.speed_mps
            last = self._last_speed
            stale = now_s - self._last_speed_s > SPEED_REFRESH_S
            if last is None or abs(speed - last) > SPEED_CHANGE_MPS or stale:
                self._action.set_current_speed_async(speed, lambda _r, _u: None)
                self._stats.speed_commands += 1
                self._last_speed, self._last_speed_s = speed, now_s
        return True

    # --- a mode request the MAVSDK way ------------------------------------------------------------------
    async def _arm(self, ctx: DriverContext) -> bool:
        assert self._action is not None
        self.counts["arm_requests"] += 1
        res = await self._call_async(self._action.arm_async, 5.0)
        name = getattr(res, "name", "NO_ANSWER")
        self._stats.acks[f"arm:{name}"] += 1
        if name == "SUCCESS":
            self._armed = True
            return True
        self.counts["arm_failures"] += 1
        ctx.event(f"Relay {ctx.relay_sysid}: MAVSDK arm {name}", mav.MAV_SEVERITY_WARNING)
        return False

    async def _start_offboard(self, ctx: DriverContext) -> None:
        """Arm if needed, then ``Offboard.start``; the result goes to the machine as a ModeAnswer."""
        name = "NO_SYSTEM"
        if self._offboard is not None:
            if self._armed is None and self.options.arm:  # a busy machine: telemetry not decoded yet
                with contextlib.suppress(TimeoutError):  # PX4 takes OFFBOARD disarmed: never guess armed
                    await asyncio.wait_for(self._armed_known.wait(), ARMED_KNOWN_WALL_S)
            if self._armed is not True and self.options.arm and not await self._arm(ctx):
                name = "ARM_FAILED"
            else:
                self._send_setpoint(ctx.clock.now_s())  # a fresh setpoint just before the mode change
                res = await self._call_async(self._offboard.start_async, 10.0)
                name = res.name if isinstance(res, OffboardResult) else "NO_ANSWER"
                if res == OffboardResult.SUCCESS:
                    self._offboard_started = True
                    self._flight_mode = FlightMode.OFFBOARD  # MAVSDK saw the ACK; the HEARTBEAT follows
        self._stats.acks[f"start:{name}"] += 1
        if not self._stopped.is_set():
            self.apply(ModeAnswer(ctx.clock.now_s(), name == "SUCCESS", name))
