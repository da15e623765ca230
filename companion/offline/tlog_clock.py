"""One pre-scan of a tlog for its clocks (:func:`scan_clock`): the recording service's own SYSTEM_TIME and
the vehicles' time_boot_ms against the log's wall stamps (``companion replay --tlog``,
:mod:`companion.offline.tlog`)."""

from __future__ import annotations

import statistics
from dataclasses import dataclass
from pathlib import Path

from companion.mavlink.dialect import mavlink as mav
from companion.mavlink.tlog import read_tlog
from companion.service.marks import read_mark

_GPI = mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
_SYSTIME = mav.MAVLINK_MSG_ID_SYSTEM_TIME
_DEBUG_VECT = mav.MAVLINK_MSG_ID_DEBUG_VECT


@dataclass(frozen=True, slots=True)
class LogClock:
    """What one pre-scan of a log says about its time: ``anchor`` = (unix s, service s) of the recording
    service's first own SYSTEM_TIME (None if it sent none), ``own_speedup`` from its first to last one
    (None under 0.2 s of wall time or 1 s of service time), ``vehicle_speedup`` = Δtime_boot_ms / Δwall of
    GLOBAL_POSITION_INT, median over vehicles (None if too short); ``records`` read and the system ids that
    sent GLOBAL_POSITION_INT (``positions_from``), whether it ends inside a record, and the recording
    service's loop marks (``marks``, :mod:`companion.service.marks`)."""

    anchor: tuple[float, float] | None
    own_speedup: float | None
    vehicle_speedup: float | None
    records: int = 0
    positions_from: frozenset[int] = frozenset()
    truncated: bool = False
    marks: int = 0


def scan_clock(path: str | Path, own: tuple[int, int]) -> LogClock:
    """One pass over the log for :class:`LogClock`."""
    first: dict[int, tuple[float, float]] = {}
    last: dict[int, tuple[float, float]] = {}
    own_first: tuple[float, float] | None = None
    own_last: tuple[float, float] | None = None
    records = marks = 0
    reader = read_tlog(path)
    for t_unix, msg in reader:
        records += 1
        mid = msg.get_msgId()
        if mid == _GPI:
            s = msg.get_srcSystem()
            first.setdefault(s, (t_unix, msg.time_boot_ms / 1000.0))
            last[s] = (t_unix, msg.time_boot_ms / 1000.0)
        elif mid == _SYSTIME and (msg.get_srcSystem(), msg.get_srcComponent()) == own:
            own_last = (msg.time_unix_usec / 1e6, msg.time_boot_ms / 1000.0)
            own_first = own_first or own_last
        elif mid == _DEBUG_VECT and (msg.get_srcSystem(), msg.get_srcComponent()) == own and read_mark(msg):
            marks += 1
    ratios = []
    for s, (w0, b0) in first.items():
        w1, b1 = last[s]
        if w1 - w0 > 0.2 and b1 - b0 > 1.0:
            ratios.append((b1 - b0) / (w1 - w0))
    own_rate = None
    if own_first is not None and own_last is not None:
        span = own_last[0] - own_first[0]
        # SYSTEM_TIME carries both clocks to the microsecond and millisecond: a fifth of a wall second and
        # a vehicle second of them give the speed-up well (a short test run has no more)
        if span >= 0.2 and own_last[1] - own_first[1] >= 1.0:
            own_rate = (own_last[1] - own_first[1]) / span
    vehicle_rate = statistics.median(ratios) if ratios else None
    return LogClock(own_first, own_rate, vehicle_rate, records, frozenset(first), reader.stats.truncated,
                    marks)
