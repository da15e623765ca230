"""Injected time. Every period in the project is in *vehicle time* (seconds), never wall time.

:class:`ScaledClock` runs ``speedup`` times faster than the wall's monotonic clock, so a 50x sim flies 50 s
of vehicle time per wall second and ``await clock.sleep(1.0)`` waits 20 ms of wall time. Offline drivers
(bench, replay) do not use a clock at all: they step the models on a time grid.
"""

from __future__ import annotations

import asyncio
import time
from typing import Protocol


class Clock(Protocol):
    """Vehicle time in seconds, and asyncio sleeps measured in vehicle time."""

    @property
    def speedup(self) -> float: ...

    def now_s(self) -> float: ...

    async def sleep(self, dt_s: float) -> None: ...

    async def sleep_until(self, t_s: float) -> None: ...


class ScaledClock:
    """Vehicle time = ``start_s + speedup * (monotonic() - monotonic_at_creation)``.

    ``speedup`` must be finite and > 0 (1.0 for hardware-like runs).
    """

    def __init__(self, speedup: float = 1.0, start_s: float = 0.0) -> None:
        if not (speedup > 0.0 and speedup < float("inf")):
            raise ValueError(f"speedup must be a finite number > 0, got {speedup!r}")
        self._speedup = float(speedup)
        self._start_s = float(start_s)
        self._wall0 = time.monotonic()

    @property
    def speedup(self) -> float:
        return self._speedup

    def now_s(self) -> float:
        return self._start_s + (time.monotonic() - self._wall0) * self._speedup

    def wall_s_until(self, t_s: float) -> float:
        """Wall-clock seconds until vehicle time ``t_s`` (<= 0 if already past)."""
        return (t_s - self.now_s()) / self._speedup

    async def sleep(self, dt_s: float) -> None:
        await asyncio.sleep(max(0.0, dt_s) / self._speedup)

    async def sleep_until(self, t_s: float) -> None:
        delay = self.wall_s_until(t_s)
        if delay > 0:
            await asyncio.sleep(delay)


class ManualClock:
    """A clock the test advances by hand; ``sleep`` yields to the loop until time has been advanced."""

    def __init__(self, start_s: float = 0.0, speedup: float = 1.0) -> None:
        self._now = float(start_s)
        self._speedup = speedup
        self._changed = asyncio.Event()

    @property
    def speedup(self) -> float:
        return self._speedup

    def now_s(self) -> float:
        return self._now

    def advance(self, dt_s: float) -> None:
        if dt_s < 0:
            raise ValueError("time cannot go backwards")
        self._now += dt_s
        self._changed.set()
        self._changed = asyncio.Event()

    def set(self, t_s: float) -> None:
        """Move to ``t_s`` (an offline driver's time: the tlog replay's record times); never backwards."""
        if t_s > self._now:
            self.advance(t_s - self._now)

    @property
    def t(self) -> float:
        return self._now

    async def sleep(self, dt_s: float) -> None:
        await self.sleep_until(self._now + dt_s)

    async def sleep_until(self, t_s: float) -> None:
        while self._now < t_s:
            await self._changed.wait()
