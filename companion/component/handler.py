"""The companion as a MAVLink component: what it answers when a ground station talks to it.

I/O-free: :meth:`Component.handle` takes one received message and returns a :class:`Reply` (messages for
the sender, STATUSTEXTs for the operators); the service sends them. Nothing here raises on bad input: every
malformed or refused request is answered (COMMAND_ACK / PARAM_VALUE) or counted in :attr:`Component.counts`.

Addressing (:meth:`Component.wants`), as ArduPilot components do:

* PING (a request: ``target_system`` 0, or addressed to us), TIMESYNC requests (``tc1`` = 0),
  PARAM_REQUEST_LIST to our system with component 0 (all) or ours: answered.
* PARAM_REQUEST_READ / PARAM_SET to component 0: answered only for our parameters (the autopilot answers
  for its own); to our component: always (an unknown name gets a STATUSTEXT and is counted).
* COMMAND_LONG / COMMAND_INT only when addressed to our component: every one gets a COMMAND_ACK
  (``UNSUPPORTED`` for what the companion does not do), so a broadcast never gets two ACKs.

Commands: ``MAV_CMD_REQUEST_MESSAGE`` (HEARTBEAT, SYSTEM_TIME, AUTOPILOT_VERSION, PROTOCOL_VERSION; others
UNSUPPORTED; COMPONENT_INFORMATION / COMPONENT_METADATA too: there is no MAVLink FTP), the legacy
``REQUEST_AUTOPILOT_CAPABILITIES`` and ``REQUEST_PROTOCOL_VERSION``, and ``MAV_CMD_DO_PAUSE_CONTINUE``
(param1 0 = pause the relay guidance, 1 = continue = resume / engage) through the operator hook.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field

from companion.component.params import VALID_TYPES, ParamTable
from companion.component.protocol_version import protocol_version_message
from companion.mavlink.dialect import MAVLinkMessage
from companion.mavlink.dialect import mavlink as mav

_ACCEPTED = mav.MAV_RESULT_ACCEPTED
_DENIED = mav.MAV_RESULT_DENIED
_UNSUPPORTED = mav.MAV_RESULT_UNSUPPORTED
_WARN = mav.MAV_SEVERITY_WARNING

PROTOCOL_VERSION_ID = 300
CAPABILITIES = (
    mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | mav.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mav.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
)
_COMMANDS = (mav.MAVLINK_MSG_ID_COMMAND_LONG, mav.MAVLINK_MSG_ID_COMMAND_INT)
HANDLED_IDS = frozenset(
    {
        mav.MAVLINK_MSG_ID_PING,
        mav.MAVLINK_MSG_ID_TIMESYNC,
        mav.MAVLINK_MSG_ID_PARAM_REQUEST_LIST,
        mav.MAVLINK_MSG_ID_PARAM_REQUEST_READ,
        mav.MAVLINK_MSG_ID_PARAM_SET,
        *_COMMANDS,
    }
)

#: operator(action, source) -> (accepted, what happened); action "pause" or "resume"
OperatorHook = Callable[[str, str], tuple[bool, str]]


@dataclass
class Reply:
    """What the service sends: ``messages`` to the sender, ``texts`` (text, severity) as STATUSTEXT."""

    messages: list[MAVLinkMessage] = field(default_factory=list)
    texts: list[tuple[str, int]] = field(default_factory=list)


def _name(raw: object) -> str:
    text = raw.decode("ascii", errors="replace") if isinstance(raw, bytes | bytearray) else str(raw)
    return text.split("\x00", 1)[0]


class Component:
    """See the module docstring. ``own`` = (system, component); ``heartbeat`` builds our HEARTBEAT."""

    def __init__(
        self,
        own: tuple[int, int],
        params: ParamTable,
        *,
        operator: OperatorHook,
        heartbeat: Callable[[], MAVLinkMessage],
        boot_us: Callable[[], int],
        wall_s: Callable[[], float],
        uid: int = 0,
        version: tuple[int, int, int] = (0, 1, 0),
    ) -> None:
        self.own = own
        self.params = params
        self._operator = operator
        self._heartbeat = heartbeat
        self._boot_us = boot_us
        self._wall_s = wall_s
        self.uid = uid & 0xFFFFFFFFFFFFFFFF
        major, minor, patch = version
        self.sw_version = (
            (major << 24) | (minor << 16) | (patch << 8) | 0xFF
        )  # FIRMWARE_VERSION_TYPE_OFFICIAL
        self.counts: Counter[str] = Counter()

    # --- addressing -------------------------------------------------------------------------------------
    def wants(self, msg: MAVLinkMessage) -> bool:
        """True when ``msg`` is a request this component answers (module docstring)."""
        mid = msg.get_msgId()
        if mid not in HANDLED_IDS:
            return False
        sysid, comp = self.own
        ts = int(getattr(msg, "target_system", 0))
        tc = int(getattr(msg, "target_component", 0))
        if mid == mav.MAVLINK_MSG_ID_TIMESYNC:
            return int(msg.tc1) == 0  # a request; replies to others' requests are not ours
        if ts not in (0, sysid) or tc not in (0, comp):
            return False
        if mid == mav.MAVLINK_MSG_ID_PING:
            return ts == 0 or (ts == sysid and tc == comp)
        if mid in _COMMANDS:
            return tc == comp
        if mid in (mav.MAVLINK_MSG_ID_PARAM_REQUEST_READ, mav.MAVLINK_MSG_ID_PARAM_SET) and tc == 0:
            return self._names_ours(msg)
        return ts == sysid

    def _names_ours(self, msg: MAVLinkMessage) -> bool:
        return _name(msg.param_id) in self.params  # by index to component 0 is the autopilot's

    # --- entry point ------------------------------------------------------------------------------------
    def handle(self, msg: MAVLinkMessage) -> Reply:
        """Answer one request (call only when :meth:`wants` said so); never raises on its content."""
        mid = msg.get_msgId()
        self.counts["requests"] += 1
        if mid == mav.MAVLINK_MSG_ID_PING:
            return self._ping(msg)
        if mid == mav.MAVLINK_MSG_ID_TIMESYNC:
            self.counts["timesync"] += 1
            return Reply([mav.MAVLink_timesync_message(self._boot_us() * 1000, int(msg.ts1))])
        if mid == mav.MAVLINK_MSG_ID_PARAM_REQUEST_LIST:
            self.counts["param_list"] += 1
            return Reply([self.params.param_value(s.name) for s in self.params.specs])
        if mid == mav.MAVLINK_MSG_ID_PARAM_REQUEST_READ:
            return self._param_read(msg)
        if mid == mav.MAVLINK_MSG_ID_PARAM_SET:
            return self._param_set(msg)
        return self._command(msg)

    def _ping(self, msg: MAVLinkMessage) -> Reply:
        self.counts["ping"] += 1
        h = msg.get_header()
        return Reply(
            [mav.MAVLink_ping_message(int(msg.time_usec), int(msg.seq), h.srcSystem, h.srcComponent)]
        )

    # --- parameters -------------------------------------------------------------------------------------
    def _param_read(self, msg: MAVLinkMessage) -> Reply:
        name = _name(msg.param_id)
        idx = int(msg.param_index)
        spec = self.params.spec(idx) if idx >= 0 else self.params.spec(name)
        if spec is None:
            self.counts["param_unknown"] += 1
            what = f"index {idx}" if idx >= 0 else repr(name)
            return Reply(texts=[(f"Companion: no parameter {what} ({len(self.params)} parameters)", _WARN)])
        self.counts["param_read"] += 1
        return Reply([self.params.param_value(spec.name)])

    def _param_set(self, msg: MAVLinkMessage) -> Reply:
        name = _name(msg.param_id)
        spec = self.params.spec(name)
        if spec is None:
            self.counts["param_unknown"] += 1
            return Reply(texts=[(f"Companion: no parameter {name!r}", _WARN)])
        value = float(msg.param_value)
        ptype = int(msg.param_type)
        why = (
            f"{name}: unknown MAV_PARAM_TYPE {ptype}"
            if ptype not in VALID_TYPES
            else self.params.set(name, value)
        )
        if why:
            self.counts["param_refused"] += 1
            return Reply([self.params.param_value(name)], [(f"Companion: refused {why}", _WARN)])
        self.counts["param_set"] += 1
        text = f"Companion: {name} = {spec.describe(self.params.get(name))}"
        return Reply([self.params.param_value(name)], [(text, mav.MAV_SEVERITY_INFO)])

    # --- commands ---------------------------------------------------------------------------------------
    def _command(self, msg: MAVLinkMessage) -> Reply:
        cmd = int(msg.command)
        h = msg.get_header()
        p = (float(msg.param1), float(msg.param2), float(msg.param3), float(msg.param4))
        self.counts["commands"] += 1
        result, out, texts = self._run(cmd, p, f"MAVLink {h.srcSystem}:{h.srcComponent}")
        self.counts[f"ack_{mav.enums['MAV_RESULT'][result].name.removeprefix('MAV_RESULT_').lower()}"] += 1
        ack = mav.MAVLink_command_ack_message(cmd, result, 0, 0, h.srcSystem, h.srcComponent)
        return Reply([ack, *out], texts)

    def _run(
        self, cmd: int, p: tuple[float, float, float, float], source: str
    ) -> tuple[int, list[MAVLinkMessage], list[tuple[str, int]]]:
        if cmd == mav.MAV_CMD_REQUEST_MESSAGE:
            return self._request_message(p[0])
        if cmd == mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            return (_ACCEPTED, [self.autopilot_version()] if p[0] == 1.0 else [], [])
        if cmd == mav.MAV_CMD_REQUEST_PROTOCOL_VERSION:
            return _ACCEPTED, [protocol_version_message()], []
        if cmd == mav.MAV_CMD_DO_PAUSE_CONTINUE:
            if p[0] not in (0.0, 1.0):
                return _DENIED, [], [(f"Companion: DO_PAUSE_CONTINUE param1 {p[0]:g}: 0 or 1", _WARN)]
            action = "pause" if p[0] == 0.0 else "resume"
            ok, text = self._operator(action, source)
            if ok:
                return _ACCEPTED, [], []
            return _DENIED, [], [(f"Companion: {action} refused: {text}", _WARN)]
        self.counts["unsupported"] += 1
        return _UNSUPPORTED, [], []

    def _request_message(self, raw: float) -> tuple[int, list[MAVLinkMessage], list[tuple[str, int]]]:
        if not (math.isfinite(raw) and raw >= 0 and raw == math.floor(raw) and raw < 2**24):
            return _DENIED, [], [(f"Companion: REQUEST_MESSAGE: bad message id {raw!r}", _WARN)]
        mid = int(raw)
        if mid == mav.MAVLINK_MSG_ID_HEARTBEAT:
            return _ACCEPTED, [self._heartbeat()], []
        if mid == mav.MAVLINK_MSG_ID_SYSTEM_TIME:
            msg = mav.MAVLink_system_time_message(
                int(self._wall_s() * 1e6), (self._boot_us() // 1000) & 0xFFFFFFFF
            )
            return _ACCEPTED, [msg], []
        if mid == mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return _ACCEPTED, [self.autopilot_version()], []
        if mid == PROTOCOL_VERSION_ID:
            return _ACCEPTED, [protocol_version_message()], []
        return _UNSUPPORTED, [], []

    def autopilot_version(self) -> MAVLinkMessage:
        """AUTOPILOT_VERSION: capabilities (MAVLink 2, COMMAND_INT, C-cast parameters) and our version."""
        z8 = [0] * 8
        return mav.MAVLink_autopilot_version_message(
            CAPABILITIES, self.sw_version, 0, 0, 0, z8, z8, z8, 0, 0, self.uid, [0] * 18
        )
