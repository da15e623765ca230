"""Is the service keeping up? Lag behind vehicle time, missed plan slots, estimator re-initialisations,
and vehicle clocks running at another speed-up than the service was told (pure: times are passed in).

:meth:`Health.update` runs at every status tick with what the host measured since the last one:

* ``late_s`` - the largest lateness of the scheduler's slots (vehicle s): how far the event loop ran
  behind vehicle time; ``missed`` plan slots and estimator ``reinits`` (counter totals); ``guidance_hz`` -
  the guidance rate to an engaged relay over the tick (vehicle time), which must stay above
  ``min_guidance_hz`` (PX4 leaves OFFBOARD under 2 Hz).
* An *episode* starts when the lag passes ``lag_warn_s`` (and ``lag_warn_wall_s`` of wall time, so a
  large speed-up does not turn a scheduling hiccup into an alarm) or ``missed_warn`` slots are missed in one
  tick; it ends after ``clear_ticks`` calm ticks spanning ``clear_wall_s`` of wall time. Each episode gives
  one warning at its start and one notice at its end (how long, the largest lag, slots missed), and the host
  sheds load meanwhile.
* :meth:`Health.clock_rate` compares each vehicle's ``time_boot_ms`` rate against the wall clock with the
  told speed-up; a mismatch is said once.
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

Say = Callable[[str, str], None]  # (text, "warning" | "notice")
MAX_EPISODES = 100


@dataclass(frozen=True)
class HealthConfig:
    lag_warn_s: float = 2.0  # vehicle s
    lag_warn_wall_s: float = 0.5  # wall s: below this a lag is a hiccup, whatever the speed-up
    lag_clear_s: float = 0.5
    missed_warn: int = 2  # plan slots missed in one status tick
    min_guidance_hz: float = 2.0
    clear_ticks: int = 5
    clear_wall_s: float = 5.0  # ... and calm for this much wall time: a flapping loop is one episode
    clock_window_wall_s: float = 5.0
    clock_tolerance: float = 0.25  # a vehicle clock rate within +-25 % of the told speed-up is fine


@dataclass
class Episode:
    start_s: float
    end_s: float | None = None
    max_lag_s: float = 0.0
    missed: int = 0
    reinits: int = 0

    def as_dict(self) -> dict[str, Any]:
        end = None if self.end_s is None else round(self.end_s, 3)
        return {"start_s": round(self.start_s, 3), "end_s": end,
                "max_lag_s": round(self.max_lag_s, 3), "plan_slots_missed": self.missed,
                "estimator_reinits": self.reinits}  # fmt: skip


@dataclass
class Health:
    speedup: float
    say: Say
    shed: Callable[[bool], None] = lambda _on: None
    config: HealthConfig = field(default_factory=HealthConfig)
    episodes: list[Episode] = field(default_factory=list)
    max_lag_s: float = 0.0
    _calm: int = 0
    _calm_since_s: float = 0.0
    _missed0: int = 0
    _reinits0: int = 0
    _clocks: dict[int, tuple[float, float]] = field(default_factory=dict)  # sysid -> (wall, boot) first seen
    clock_mismatch: float | None = None  # the vehicles' median clock rate, when it did not match
    min_guidance_hz: float = math.inf  # the lowest guidance rate over a tick while the relay was engaged
    dropped_episodes: int = 0

    @property
    def behind(self) -> bool:
        return bool(self.episodes) and self.episodes[-1].end_s is None

    def update(self, t_s: float, late_s: float, missed_total: int, reinits_total: int,
               guidance_hz: float | None = None) -> None:  # fmt: skip
        c = self.config
        missed, reinits = missed_total - self._missed0, reinits_total - self._reinits0
        self._missed0, self._reinits0 = missed_total, reinits_total
        self.max_lag_s = max(self.max_lag_s, late_s)
        starved = guidance_hz is not None and guidance_hz < c.min_guidance_hz
        self.min_guidance_hz = min(self.min_guidance_hz, guidance_hz if guidance_hz is not None else math.inf)
        lagging = late_s > max(c.lag_warn_s, c.lag_warn_wall_s * self.speedup) or starved
        if not self.behind:
            if lagging or missed >= c.missed_warn:
                ep = Episode(t_s, max_lag_s=late_s, missed=missed, reinits=reinits)
                if len(self.episodes) >= MAX_EPISODES:  # bounded: the first ones and the latest
                    del self.episodes[MAX_EPISODES // 2]
                    self.dropped_episodes += 1
                self.episodes.append(ep)
                self._calm = 0
                self.shed(True)
                rate = f", guidance {guidance_hz:.1f} Hz" if starved and guidance_hz is not None else ""
                self.say(f"Falling behind: {late_s:.1f} s of vehicle time late, {missed} plan slots missed"
                         f"{rate}; strategic planning paused until it catches up", "warning")  # fmt: skip
            return
        ep = self.episodes[-1]
        ep.max_lag_s = max(ep.max_lag_s, late_s)
        ep.missed, ep.reinits = ep.missed + missed, ep.reinits + reinits
        calm = late_s < max(c.lag_clear_s, 0.1 * c.lag_warn_wall_s * self.speedup) and missed == 0
        calm = calm and not starved
        if calm and self._calm == 0:
            self._calm_since_s = t_s
        self._calm = self._calm + 1 if calm else 0
        if self._calm >= c.clear_ticks and t_s - self._calm_since_s >= c.clear_wall_s * self.speedup:
            ep.end_s = t_s
            self.shed(False)
            self.say(f"Caught up after {t_s - ep.start_s:.0f} s: up to {ep.max_lag_s:.1f} s late, "
                     f"{ep.missed} plan slots missed, {ep.reinits} estimator re-initialisations",
                     "notice")  # fmt: skip

    def clock_rate(self, wall_s: float, boots: dict[int, float]) -> None:
        """``boots``: each vehicle's newest ``time_boot_ms`` in s. Says once if their clocks run at a
        speed-up other than the service's (the two-terminal mistake: a sim at x90, a service at x1)."""
        rates = []
        for sysid, boot_s in boots.items():
            first = self._clocks.get(sysid)
            if first is None or boot_s < first[1]:  # new, or rebooted: start again
                self._clocks[sysid] = (wall_s, boot_s)
                continue
            dw = wall_s - first[0]
            if dw >= self.config.clock_window_wall_s:
                rates.append((boot_s - first[1]) / dw)
        if not rates or self.clock_mismatch is not None:
            return
        rate = statistics.median(rates)
        if abs(rate / self.speedup - 1.0) > self.config.clock_tolerance:
            self.clock_mismatch = rate
            told = f"x{self.speedup:g}"
            self.say(f"The vehicles' clocks run x{rate:.3g} of wall time, the service was told {told}: "
                     f"restart it with --speedup {rate:.3g} (timeouts, plans and the score assume {told})",
                     "warning")  # fmt: skip

    def as_dict(self) -> dict[str, Any]:
        return {"behind": self.behind, "max_lag_s": round(self.max_lag_s, 3),
                "episodes": [e.as_dict() for e in self.episodes[:50]],
                "episode_count": len(self.episodes) + self.dropped_episodes,
                "clock_rate_mismatch": self.clock_mismatch,
                "min_guidance_hz": None if math.isinf(self.min_guidance_hz)
                else round(self.min_guidance_hz, 2)}  # fmt: skip
