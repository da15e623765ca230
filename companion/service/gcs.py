"""What the companion itself says on MAVLink: its HEARTBEAT, STATUSTEXT on events, NAMED_VALUE_FLOATs.

The companion is an onboard controller (``MAV_TYPE_ONBOARD_CONTROLLER``, ``MAV_AUTOPILOT_INVALID``,
component 191 = ``MAV_COMP_ID_ONBOARD_COMPUTER``) on the relay's system id by default. Its HEARTBEAT goes
to every link; STATUSTEXT and NAMED_VALUE_FLOAT to the GCS links (``--gcs``), next to the forwarded fleet
traffic (vehicles do not need them, and at a large speed-up they would only crowd their receive buffers).

NAMED_VALUE_FLOAT names (<= 10 characters), sent every ``status_period_s`` of vehicle time:

============  =========================================================================
``conn_prob`` the planner's connection probability for the next step (0..1)
``connected`` 1 when the estimated network (trackers' estimates + relay fix, hard range) is connected
``plan_ms``   the last planning cycle's latency, milliseconds of wall time
``trackers``  trackers with a live (not stale) estimate
============  =========================================================================

STATUSTEXT is MAVLink 2's: texts longer than 50 characters go out in chunks sharing one ``id``.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable

from companion.mavlink.dialect import MAVLinkMessage
from companion.mavlink.dialect import mavlink as mav

log = logging.getLogger("companion.service")

CHUNK = 50
#: MAV_SEVERITY_NOTICE on the console: normal but significant (engaged, paused, resumed); shown by default
NOTICE = 25
logging.addLevelName(NOTICE, "NOTICE")
_LOG_LEVEL = {
    mav.MAV_SEVERITY_EMERGENCY: logging.CRITICAL,
    mav.MAV_SEVERITY_ALERT: logging.CRITICAL,
    mav.MAV_SEVERITY_CRITICAL: logging.CRITICAL,
    mav.MAV_SEVERITY_ERROR: logging.ERROR,
    mav.MAV_SEVERITY_WARNING: logging.WARNING,
    mav.MAV_SEVERITY_NOTICE: NOTICE,
    mav.MAV_SEVERITY_INFO: logging.INFO,
    mav.MAV_SEVERITY_DEBUG: logging.DEBUG,
}


def severity_name(severity: int) -> str:
    entry = mav.enums["MAV_SEVERITY"].get(severity)
    return entry.name.removeprefix("MAV_SEVERITY_") if entry is not None else str(severity)


def heartbeat() -> MAVLinkMessage:
    return mav.MAVLink_heartbeat_message(
        mav.MAV_TYPE_ONBOARD_CONTROLLER, mav.MAV_AUTOPILOT_INVALID, 0, 0, mav.MAV_STATE_ACTIVE, 3
    )


def statustext(text: str, severity: int, text_id: int) -> list[MAVLinkMessage]:
    """STATUSTEXT message(s) for ``text`` (chunked above 50 characters, ``id`` = ``text_id``)."""
    raw = text.encode("utf-8", errors="replace")
    if len(raw) <= CHUNK:
        return [mav.MAVLink_statustext_message(severity, raw, 0, 0)]
    chunks = [raw[i : i + CHUNK] for i in range(0, len(raw), CHUNK)][:255]
    return [mav.MAVLink_statustext_message(severity, c, text_id & 0xFFFF, k) for k, c in enumerate(chunks)]


def system_time(unix_s: float, time_boot_ms: int) -> MAVLinkMessage:
    """SYSTEM_TIME: wall-clock time (us since the epoch) and the companion's service time (ms)."""
    return mav.MAVLink_system_time_message(int(unix_s * 1e6), time_boot_ms & 0xFFFFFFFF)


def named_value(time_boot_ms: int, name: str, value: float) -> MAVLinkMessage:
    return mav.MAVLink_named_value_float_message(time_boot_ms & 0xFFFFFFFF, name[:10].encode(), float(value))


class Announcer:
    """Events -> log + STATUSTEXT (+ the bus via ``publish``); values -> NAMED_VALUE_FLOAT; both sent with
    ``broadcast`` (the service: GCS links only). HEARTBEAT with ``heartbeat_send`` (service: every link),
    followed by SYSTEM_TIME on ``broadcast``: wall time and service time read together, so a tlog of the
    run carries the service's clock (``companion replay --tlog`` replays on it)."""

    def __init__(
        self,
        broadcast: Callable[[MAVLinkMessage], bool],
        boot_ms: Callable[[], int],
        publish: Callable[[str, int], None] | None = None,
        heartbeat_send: Callable[[MAVLinkMessage], bool] | None = None,
        wall_s: Callable[[], float] = time.time,
    ) -> None:
        self._broadcast = broadcast
        self._boot_ms = boot_ms
        self._publish = publish
        self._heartbeat_send = heartbeat_send or broadcast
        self._wall_s = wall_s
        self._text_id = 0
        self.events = 0
        self.values_sent = 0

    def event(self, text: str, severity: int = mav.MAV_SEVERITY_INFO) -> None:
        log.log(_LOG_LEVEL.get(severity, logging.INFO), "%s", text)
        self.events += 1
        self._text_id = (self._text_id % 0xFFFF) + 1
        for msg in statustext(text, severity, self._text_id):
            self._broadcast(msg)
        if self._publish is not None:
            self._publish(text, severity)

    def values(self, values: dict[str, float]) -> None:
        t = self._boot_ms()
        for name, value in values.items():
            self._broadcast(named_value(t, name, value))
            self.values_sent += 1

    def heartbeat(self) -> None:
        self._heartbeat_send(heartbeat())
        self._broadcast(system_time(self._wall_s(), self._boot_ms()))
