"""The receive path: bytes from an endpoint -> validated messages -> fleet, estimator hooks, ACKs, forwarding.

Called synchronously by the endpoints for every datagram (no queue: the endpoint's socket buffer is the
only buffer, and the kernel drops the newest when it is full). Per datagram: one ``perf_counter()``, one
parse (one :class:`~companion.mavlink.codec.MavCodec` per (link, peer); datagram links use
``decode_datagram``, whose one-frame fast path skips pymavlink's byte-stream parser), one ``clock.now_s()``;
per message: tlog, router, forward (only when a GCS/attach link exists), dispatch by message id. A
datagram that is exactly one frame is logged and forwarded as the received bytes (no copy).

What is rejected, each with a counter in :attr:`Ingest.counts` (and a rate-limited log line):

=======================  =========================================================================
``bad_data``...          garbage, bad CRCs, unknown ids, bad signatures: counted by the codecs
                         (``codec_totals()``), logged by the service's supervisor once per second
``sysid_conflict``       a second address claiming a (system, component) the router holds: the holder
                         keeps it; the claimant's messages go to :mod:`~companion.service.identity` only
``identity_conflict``    a claimant's message for a fleet vehicle (another address or component); the
                         conflict is reported once per claimant, the identity moves only on evidence
                         (``route_moved``)
``undiscovered``         position from a system no HEARTBEAT announced yet (dropped)
``bad_position``         lat/lon out of range or INT32_MAX (unknown), non-finite altitude
``implausible_<reason>`` a fix that failed a plausibility gate (:mod:`companion.core.plausibility`:
                         null_island, altitude, velocity, heading, jump); it never reaches the estimator
``time_backwards``       ``time_boot_ms`` older than the newest one (late, reordered, duplicate: dropped)
``reboot_pending``       ``time_boot_ms`` far back: a reboot candidate, dropped until confirmed (also
                         counted in ``time_backwards``)
``reboot``               ``time_boot_ms`` reset, confirmed (see :mod:`~companion.service.timebase`): the
                         vehicle is re-initialised
``nonfinite``            NaN / inf in a float field used (VFR_HUD speeds, ...)
``shed_datagrams``       malformed datagrams (not whole frames back to back) from an address no fleet
                         vehicle speaks from, dropped unparsed once 10 ms of wall time per 50 ms went to
                         parsing such garbage, or over 16 KiB (``shed_bytes``; see
                         :mod:`~companion.service.receive_budget`); stream chunks (TCP, serial) too
``rate_limited``         a datagram / chunk from an untrusted source over its per-source rate budget,
                         or the fleet links' strangers over theirs: dropped unparsed (``_bytes``)
=======================  =========================================================================

The handlers of a discovered vehicle's messages (positions, stamps, ACKs, ...) are in
:mod:`~companion.service.vehicle_messages`.
"""

from __future__ import annotations

import logging
import math
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass

from companion.clock import Clock
from companion.core.frames import FastLocalFrame, LocalFrame
from companion.mavlink.base import Address, Endpoint
from companion.mavlink.codec import CodecStats, PeerCodecs
from companion.mavlink.dialect import MAVLinkMessage
from companion.mavlink.dialect import mavlink as mav
from companion.mavlink.tlog import TlogWriter
from companion.mavlink.units import lat_lon_from_e7
from companion.service.acks import CommandTracker
from companion.service.drivers.operator import OPERATOR_MESSAGE_IDS
from companion.service.fleet import Fix, Fleet, FleetEvent, FleetVehicle, is_vehicle_heartbeat
from companion.service.identity import Claims
from companion.service.links import Links
from companion.service.receive_budget import ReceiveBudget, one_frame, whole_frames
from companion.service.vehicle_messages import VehicleMessages

log = logging.getLogger("companion.service")

_GPI = mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
_HB = mav.MAVLINK_MSG_ID_HEARTBEAT
_DATAGRAM_KINDS = frozenset({"udpin", "udpout", "memory"})
_LOG_EVERY_S = 5.0  # wall seconds between log lines of one kind


@dataclass
class IngestHooks:
    """What the service does with what ingest found (all called synchronously)."""

    on_event: Callable[[FleetEvent], None]
    on_fix: Callable[[FleetVehicle, Fix, float], None]  # (vehicle, fix, perf_counter at arrival)
    on_operator: Callable[[int, MAVLinkMessage], None]  # (target system, message) from a GCS link
    on_statustext: Callable[[int, str, int], None]  # (sysid, text, severity)


class Ingest:
    """See the module docstring. ``own`` = the companion's (system, component) ids."""

    #: set by the service (issue 11): ``admit(msg, kind)`` -> '' or why a GCS-link message is dropped
    #: (counted as ``gcs_<why>``: signing, allow-list); ``component(msg, endpoint, peer)`` -> True when
    #: the companion's component handler answered it
    admit: Callable[[MAVLinkMessage, str], str] | None = None
    component: Callable[[MAVLinkMessage, Endpoint, Address], bool] | None = None

    def __init__(
        self,
        *,
        clock: Clock,
        frame: LocalFrame,
        fleet: Fleet,
        links: Links,
        acks: CommandTracker,
        hooks: IngestHooks,
        own: tuple[int, int],
        tlog: TlogWriter | None = None,
        wall_time: Callable[[], float] = time.time,
        claims: Claims | None = None,
    ) -> None:
        self.clock = clock
        self.frame = frame
        self.fleet = fleet
        self.links = links
        self.router = links.router
        self.acks = acks
        self.hooks = hooks
        self.own = own
        self.tlog = tlog
        self._wall = wall_time
        self.codecs = PeerCodecs(own[0], own[1])
        self.claims = claims if claims is not None else Claims(silent_s=fleet.stale_after_s)
        # a verified signature moves an identity only when the codecs check signatures (a signing key)
        self.signed_evidence = False
        self.counts: Counter[str] = Counter()
        self.by_type: Counter[str] = Counter()
        self._logged: dict[str, float] = {}
        # plain-float geodesy for the common frame (same results as to_enu, without numpy scalars)
        self._enu: Callable[[float, float, float], tuple[float, float, float]] = (
            frame.enu_floats if isinstance(frame, FastLocalFrame) else self._enu_any
        )
        self.budget = ReceiveBudget(self.counts, self._warn)
        # what a discovered vehicle's message does, by message id (HEARTBEAT is handled before)
        self.messages = VehicleMessages(
            fleet=fleet,
            acks=acks,
            on_event=hooks.on_event,
            on_fix=hooks.on_fix,
            on_statustext=hooks.on_statustext,
            own_sysid=own[0],
            counts=self.counts,
            warn=self._warn,
            enu=self._enu,
        )
        self._handlers = self.messages.handlers

    # --- logging ----------------------------------------------------------------------------------------
    def _warn(self, key: str, text: str, *args: object) -> None:
        """Log once per ``_LOG_EVERY_S`` per ``key`` (the counter carries the total)."""
        now = time.monotonic()
        if now - self._logged.get(key, -math.inf) >= _LOG_EVERY_S:
            self._logged[key] = now
            log.warning(text + " (%d so far)", *args, self.counts[key])

    def codec_totals(self) -> CodecStats:
        return self.codecs.totals()

    # --- entry point ------------------------------------------------------------------------------------
    def sink_for(self, endpoint: Endpoint) -> Callable[[bytes, Address], None]:
        """The endpoint sink: ``lambda data, peer`` bound to ``endpoint``."""

        def sink(data: bytes, peer: Address) -> None:
            self.receive(endpoint, data, peer)

        return sink

    def receive(self, endpoint: Endpoint, data: bytes, peer: Address) -> None:
        t_in = time.perf_counter()
        source = (id(endpoint), peer)
        budget = self.budget
        trusted = source in budget.trusted_sources
        if not trusted and budget.rates is not None and endpoint.spec.kind != "memory":
            why = budget.take(source, t_in, len(data), self.links.kind_of(endpoint) == "fleet")
            if why:
                self._warn(
                    "rate_limited", "%s: over its rate budget (%s): dropped", self._where(endpoint, peer), why
                )
                return
        codec = self.codecs.codec(source)
        datagram = endpoint.spec.kind in _DATAGRAM_KINDS
        if datagram and not one_frame(data):  # the byte-stream parser (several frames, or garbage)
            trusted = trusted or whole_frames(data)
            if trusted:
                msgs = codec.decode_datagram(data)
            elif budget.admit(t_in, len(data)):
                msgs = budget.parse_charged(codec, data, t_in, datagram=True)[0]
            else:
                budget.shed(len(data))
                return
        elif datagram:  # a frame never spans datagrams: a truncated one must not swallow the next datagram
            msgs = codec.decode_datagram(data)
        elif trusted or whole_frames(data):
            msgs = codec.decode(data)
        else:  # a stream chunk from a stranger, not whole frames: in pieces, under the budget
            msgs = budget.parse_stream(codec, data, t_in)
        if not msgs:
            return
        counts = self.counts
        counts["messages_in"] += len(msgs)
        now = self.clock.now_s()
        kind = self.links.kind_of(endpoint)
        tlog = self.tlog
        wall = self._wall() if tlog is not None else 0.0
        observers = bool(self.links.observers)
        observe = self.router.observe
        # the datagram is exactly the one frame decoded: log and forward it as is
        whole = datagram and len(msgs) == 1 and len(msgs[0].get_msgbuf()) == len(data)
        for msg in msgs:
            header = msg.get_header()
            frame = data if whole else None
            if tlog is not None:
                frame = frame or bytes(msg.get_msgbuf())
                tlog.write(frame, wall)
            if observe(header.srcSystem, header.srcComponent, endpoint, peer) is not None:
                counts["sysid_conflict"] += 1
                self._warn(
                    "sysid_conflict",
                    "dropped a message from %s claiming system %d, already heard elsewhere",
                    self._where(endpoint, peer),
                    header.srcSystem,
                )
                v = self.fleet.get(header.srcSystem)
                if kind == "fleet" and v is not None and v.discovered:
                    self._claimant(v, msg, header.msgId, header.srcComponent, endpoint, peer, now)
                continue
            if kind == "fleet":
                if observers and not self._for_companion(msg):
                    self.links.forward_to_observers(frame or bytes(msg.get_msgbuf()))
                self._dispatch(
                    msg, header.msgId, header.srcSystem, now, t_in, header.srcComponent, endpoint, peer
                )
            else:
                self._from_observer(msg, endpoint, peer, kind, now, t_in)

    @staticmethod
    def _where(endpoint: Endpoint, peer: Address) -> str:
        return f"{endpoint.spec.url} {peer}"

    def _for_companion(self, msg: MAVLinkMessage) -> bool:
        ts = getattr(msg, "target_system", 0)
        return ts == self.own[0] and getattr(msg, "target_component", 0) == self.own[1]

    def _from_observer(
        self, msg: MAVLinkMessage, endpoint: Endpoint, peer: Address, kind: str, now: float, t_in: float
    ) -> None:
        self.counts[f"from_{kind}"] += 1
        if self.admit is not None:
            why = self.admit(msg, kind)
            if why:
                self.counts[f"gcs_{why}"] += 1
                where = self._where(endpoint, peer)
                self._warn(f"gcs_{why}", "dropped %s from %s: %s", msg.get_type(), where, why)
                return
        answered = self.component is not None and self.component(msg, endpoint, peer)
        if self._for_companion(msg):
            if not answered:
                self.counts["for_companion_ignored"] += 1
            return  # addressed to us alone; broadcasts the component answered still go on to the fleet
        self.links.forward_from_observer(msg, endpoint, peer)
        if kind == "gcs" and msg.get_msgId() in OPERATOR_MESSAGE_IDS:  # the relay driver says what it means
            self.hooks.on_operator(int(getattr(msg, "target_system", 0)), msg)

    # --- dispatch ---------------------------------------------------------------------------------------
    def _dispatch(
        self,
        msg: MAVLinkMessage,
        mid: int,
        sysid: int,
        now: float,
        t_in: float,
        compid: int = 1,
        endpoint: Endpoint | None = None,
        peer: Address = "",
    ) -> None:
        self.by_type[msg.get_type()] += 1
        v = self.fleet.get(sysid)
        if v is not None and v.discovered and compid != v.compid:  # not the vehicle's autopilot
            if mid in (_HB, _GPI) and endpoint is not None:
                self._claimant(v, msg, mid, compid, endpoint, peer, now)
            else:
                self.counts["other_component"] += 1
            return
        if v is not None and v.expected and endpoint is not None:
            self.budget.trust(sysid, (id(endpoint), peer))
        if mid == _HB:
            self._heartbeat(msg, sysid, now, compid)
            return
        if v is None or not v.discovered:
            if mid == _GPI:
                self.counts["undiscovered"] += 1
                self._warn("undiscovered", "position from system %d before its HEARTBEAT (dropped)", sysid)
            return
        ev = self.fleet.touch(v, now)
        if ev is not None:
            self.hooks.on_event(ev)
        handler = self._handlers.get(mid)
        if handler is not None:
            handler(v, msg, now, t_in)

    def _heartbeat(self, msg: MAVLinkMessage, sysid: int, now: float, compid: int = 1) -> None:
        if not is_vehicle_heartbeat(int(msg.type), int(msg.autopilot)):
            self.counts["heartbeat_not_vehicle"] += 1
            return
        ev = self.fleet.heartbeat(
            sysid,
            int(msg.type),
            int(msg.autopilot),
            int(msg.base_mode),
            int(msg.custom_mode),
            int(msg.system_status),
            now,
            compid,
        )
        if not self.fleet.is_expected(sysid):
            self.router.quiet.add(sysid)  # listed, not answered (bounded: system ids are 8 bits)
        if ev is not None:
            if ev.kind in ("discovered", "unexpected"):
                self.router.bind(sysid, compid)  # commands go to the autopilot, not to a claimant
            self.hooks.on_event(ev)
        v = self.fleet.get(sysid)
        if v is not None:
            v.timebase.heartbeat(now)

    # --- identity -----------------------------------------------------------------------------------------
    def _claimant(
        self,
        v: FleetVehicle,
        msg: MAVLinkMessage,
        mid: int,
        compid: int,
        endpoint: Endpoint,
        peer: Address,
        now: float,
    ) -> None:
        """A message for ``v`` from another component or address: evidence for :class:`Claims`, never data."""
        self.counts["identity_conflict"] += 1
        position: tuple[float, float, float, float, float, float, float, float] | None = None
        boot_ms: int | None = None
        if mid == _GPI:
            try:
                lat, lon = lat_lon_from_e7(int(msg.lat), int(msg.lon))
            except ValueError:
                lat = lon = 0.0
            alt = msg.alt / 1000.0
            e, n, _ = self._enu(lat, lon, alt) if (lat, lon) != (0.0, 0.0) else (0.0, 0.0, 0.0)
            position = (lat, lon, alt, msg.vx / 100.0, msg.vy / 100.0, msg.vz / 100.0, e, n)
            boot_ms = int(msg.time_boot_ms)
        heartbeat = mid == _HB and is_vehicle_heartbeat(int(msg.type), int(msg.autopilot))
        signed = self.signed_evidence and bool(getattr(msg, "_signed", False))
        key = (v.sysid, compid, id(endpoint), peer)
        autopilot = compid == mav.MAV_COMP_ID_AUTOPILOT1 != v.compid  # the autopilot's own component
        verdict = self.claims.observe(
            v,
            key,
            now,
            signed=signed,
            heartbeat=heartbeat,
            autopilot=autopilot,
            position=position,
            boot_ms=boot_ms,
        )
        if verdict.report:
            where = f"component {compid} at {self._where(endpoint, peer)}"
            self.hooks.on_event(FleetEvent("conflict", v, now, where))
        if verdict.move is not None and self.router.move(v.sysid, compid, endpoint, peer):
            self.router.bind(v.sysid, compid)
            self.counts["route_moved"] += 1
            where = f"component {compid} at {self._where(endpoint, peer)} ({verdict.move})"
            self.hooks.on_event(self.fleet.rebind(v, compid, now, where))

    def _enu_any(self, lat_deg: float, lon_deg: float, alt_m: float) -> tuple[float, float, float]:
        e, n, u = self.frame.to_enu(lat_deg, lon_deg, alt_m)
        return float(e), float(n), float(u)
