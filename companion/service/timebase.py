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
* ``backwards``- older than the newest stamp by at most ``reboot_backstep_s``, or a lone message far in
  the past that the next message contradicts: the message is dropped (its time is not trusted).
* ``reboot``   - the stamp jumped back by more than ``reboot_backstep_s`` and the next message confirmed
  it (two consistent stamps): the vehicle rebooted. The offset restarts; the caller re-initialises the
  vehicle's estimate. The first of the two is reported as ``pending`` (dropped, not yet trusted).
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
        self, *, window_s: float = 30.0, reboot_backstep_s: float = 1.0, resync_s: float = 5.0
    ) -> None:
        for name, v in (
            ("window_s", window_s),
            ("reboot_backstep_s", reboot_backstep_s),
            ("resync_s", resync_s),
        ):
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be finite and > 0, got {v!r}")
        self.window_s = window_s
        self.reboot_backstep_s = reboot_backstep_s
        self.resync_s = resync_s
        self.counts: Counter[str] = Counter()
        self.boots = 0
        self._last_boot_s: float | None = None
        self._pending_boot_s: float | None = None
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

    def _restart(self, boot_s: float, now_s: float) -> None:
        self._window.clear()
        self._window.append((now_s, now_s - boot_s))
        self._last_boot_s = boot_s
        self._pending_boot_s = None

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
            pending = self._pending_boot_s
            if pending is not None and pending <= boot_s < last:
                self.boots += 1
                self._restart(boot_s, now_s)
                return "reboot"
            self._pending_boot_s = boot_s
            return "pending"
        self._pending_boot_s = None
        if boot_s < last:
            return "backwards"
        predicted = boot_s + self._window[0][1]
        if predicted > now_s + self.resync_s:
            self._restart(boot_s, now_s)
            return "jump"
        self._add(boot_s, now_s)
        return "ok"
