"""One service timebase for vehicles that each count their own ``time_boot_ms``.

The service runs on *service time* ``t_s``: a :class:`~companion.clock.ScaledClock` started with the
service, in vehicle seconds (``--speedup K`` makes it run K times faster than the wall clock). Every vehicle
stamps its messages with its own ``time_boot_ms`` (booted at different moments, possibly rebooting), so
each vehicle gets a :class:`VehicleTimebase` that maps its boot time onto service time::

    t_service = boot_s + offset_s,   offset_s = min over a window of (service_now_s - boot_s)

The windowed minimum is the offset seen by the least-delayed message (transport and event-loop latency only
ever add), so measurement times are not smeared by queueing; the window (``window_s`` of service time)
lets the offset follow a slow drift between the vehicle's clock and ours (a mis-stated speed-up).

Events of :meth:`VehicleTimebase.observe` (each counted in :attr:`VehicleTimebase.counts`):

* ``first``    - the first stamped message: the offset is initialised.
* ``ok``       - a normal, newer message.
* ``backwards``- older than the newest stamp (late, reordered, duplicated) or not a time at all: dropped.
  A late message is never a reason to reset anything.
* ``pending``  - more than ``reboot_backstep_s`` older than the newest stamp: a possible reboot (or a very
  late message), dropped until confirmed.
* ``reboot``   - confirmed only when the reset *replaces* the old clock: ``confirm_messages`` increasing
  stamps of the new epoch, consistent with each other (their offsets within ``resync_s``), a HEARTBEAT
  (:meth:`VehicleTimebase.heartbeat`) since the first of them, at least ``confirm_s`` of service time
  between the first and the last, and no message of the old epoch (a stamp newer than the newest) in
  between - jitter and reordering keep delivering those, a rebooted vehicle does not. The offset restarts
  at the new epoch; the caller re-initialises the vehicle's estimate.
* ``jump``     - the stamp ran ahead of service time by more than ``resync_s`` (after a long silence, or a
  vehicle clock set forward): the offset is re-initialised from this message.
"""

from __future__ import annotations

import math
from collections import Counter, deque
from dataclasses import dataclass
from typing import Literal

Event = Literal["first", "ok", "backwards", "pending", "reboot", "jump"]
USABLE: frozenset[Event] = frozenset({"first", "ok", "reboot", "jump"})


@dataclass(frozen=True, slots=True)
class Stamp:
    """A mapped time: ``t_s`` on the service timebase (NaN when the message is not usable) and the event."""

    t_s: float
    event: Event

    @property
    def usable(self) -> bool:
        return self.event in USABLE


class VehicleTimebase:
    """``time_boot_ms`` of one vehicle -> service seconds (see the module docstring)."""

    def __init__(
        self,
        *,
        window_s: float = 30.0,
        reboot_backstep_s: float = 1.0,
        resync_s: float = 5.0,
        confirm_messages: int = 3,
        confirm_s: float = 0.0,
    ) -> None:
        for name, v in (
            ("window_s", window_s),
            ("reboot_backstep_s", reboot_backstep_s),
            ("resync_s", resync_s),
        ):
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be finite and > 0, got {v!r}")
        if confirm_messages < 2 or not (math.isfinite(confirm_s) and confirm_s >= 0):
            raise ValueError(
                f"need confirm_messages >= 2 and confirm_s >= 0, got {confirm_messages}, {confirm_s}"
            )
        self.window_s = window_s
        self.reboot_backstep_s = reboot_backstep_s
        self.resync_s = resync_s
        self.confirm_messages = confirm_messages
        self.confirm_s = confirm_s
        self.counts: Counter[str] = Counter()
        self.boots = 0
        self._last_boot_s: float | None = None
        self._cand: _Candidate | None = None
        # monotonic deque of (service_now_s, offset_s) with increasing offsets: front = window minimum
        self._window: deque[tuple[float, float]] = deque()

    @property
    def offset_s(self) -> float | None:
        """Current offset (service - vehicle) in seconds, None before the first message."""
        return self._window[0][1] if self._window else None

    @property
    def last_boot_s(self) -> float | None:
        """The newest accepted ``time_boot_ms``, in seconds."""
        return self._last_boot_s

    def to_service(self, boot_s: float) -> float:
        """Map a vehicle boot time to service time with the current offset (NaN before the first message)."""
        off = self.offset_s
        return math.nan if off is None else boot_s + off

    def heartbeat(self, now_s: float) -> None:
        """The vehicle's HEARTBEAT arrived (one of the signs a reboot candidate needs)."""
        if self._cand is not None:
            self._cand.heartbeat = True

    def _restart(self, boot_s: float, now_s: float, offset_s: float | None = None) -> None:
        self._window.clear()
        self._window.append((now_s, now_s - boot_s if offset_s is None else offset_s))
        self._last_boot_s = boot_s
        self._cand = None

    def _add(self, boot_s: float, now_s: float) -> None:
        off = now_s - boot_s
        w = self._window
        while w and w[-1][1] >= off:
            w.pop()
        w.append((now_s, off))
        horizon = now_s - self.window_s
        while len(w) > 1 and w[0][0] < horizon:
            w.popleft()
        self._last_boot_s = boot_s

    def observe(self, time_boot_ms: int | float, now_s: float) -> Stamp:
        """Map a message stamped ``time_boot_ms`` received at service time ``now_s``."""
        boot_s = float(time_boot_ms) / 1000.0
        ev = self._classify(boot_s, now_s)
        self.counts[ev] += 1
        if ev in USABLE:
            return Stamp(boot_s + self._window[0][1], ev)
        return Stamp(math.nan, ev)

    def _classify(self, boot_s: float, now_s: float) -> Event:
        if not math.isfinite(boot_s) or boot_s < 0:
            return "backwards"
        last = self._last_boot_s
        if last is None:
            self._restart(boot_s, now_s)
            return "first"
        if boot_s < last - self.reboot_backstep_s:
            return self._candidate(boot_s, now_s)
        if boot_s < last:
            return "backwards"
        self._cand = None  # the old clock goes on: whatever looked like a reset was late messages
        predicted = boot_s + self._window[0][1]
        if predicted > now_s + self.resync_s:
            self._restart(boot_s, now_s)
            return "jump"
        self._add(boot_s, now_s)
        return "ok"

    def _candidate(self, boot_s: float, now_s: float) -> Event:
        off = now_s - boot_s
        c = self._cand
        if c is None or abs(off - c.min_offset_s) > self.resync_s:
            self._cand = _Candidate(now_s, boot_s, off)
            return "pending"
        if boot_s <= c.last_boot_s:  # the new epoch's own stamps, reordered: not counted, not a reset
            c.min_offset_s = min(c.min_offset_s, off)
            return "pending"
        c.n += 1
        c.last_boot_s = boot_s
        c.min_offset_s = min(c.min_offset_s, off)
        if c.n >= self.confirm_messages and c.heartbeat and now_s - c.first_now_s >= self.confirm_s:
            self.boots += 1
            self._restart(boot_s, now_s, c.min_offset_s)
            return "reboot"
        return "pending"


@dataclass(slots=True)
class _Candidate:
    """A possible new boot epoch: when it started, its newest stamp, its best offset, how many, heartbeat."""

    first_now_s: float
    last_boot_s: float
    min_offset_s: float
    n: int = 1
    heartbeat: bool = False
