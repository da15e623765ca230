"""The page's state: the latest payload of every Bus topic, folded into one bounded JSON-ready snapshot.

:class:`LiveState` is fed ``(topic, payload)`` from a Bus subscription (the same topics the MQTT publisher
mirrors, see :mod:`companion.service.bus`, plus the page's own from :mod:`companion.web.extras`) and keeps

* the latest ``service/status``, ``network``, ``network/links``, ``relay/plan``, ``ilp/assignment``,
  ``service/health`` and ``truth/score`` (latest wins: an older payload is simply replaced),
* per vehicle: its retained ``state``, its latest ``estimate`` and a short trail (at most
  ``trail_points`` positions, one every ``trail_period_s`` of service time),
* timelines (service time): the planner's connection probability and the estimated connected flag from
  ``network``, and from ``truth/score`` the true connected flag, the ideal-relay flag and the running
  ratio connected / ideal. Each timeline holds at most ``timeline_points`` rows: when full it is thinned
  by two and its sampling stride doubles (the whole run stays visible, at a coarser step),
* the last ``max_events`` ``service/event`` lines.

Memory is bounded whatever the run's length or the number of messages; :meth:`snapshot` is O(size).
Pure: no I/O, no clock (``wall_s`` is passed in).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Any

Payload = dict[str, Any]

LATEST_TOPICS = {
    "service/status": "status",
    "network": "network",
    "network/links": "links",
    "relay/plan": "plan",
    "ilp/assignment": "ilp",
    "service/health": "health",
    "truth/score": "truth",
}


class Timeline:
    """Rows of equal length, at most ``max_points`` (thinned by two and stride doubled when full)."""

    def __init__(self, names: tuple[str, ...], max_points: int) -> None:
        self.names = names
        self.max_points = max(16, int(max_points))
        self.rows: list[tuple[Any, ...]] = []
        self.stride = 1
        self._calls = 0

    def add(self, row: tuple[Any, ...]) -> None:
        self._calls += 1
        if (self._calls - 1) % self.stride:
            return
        self.rows.append(row)
        if len(self.rows) >= self.max_points:
            self.rows = self.rows[::2]
            self.stride *= 2

    def columns(self) -> dict[str, list[Any]]:
        return {n: [r[i] for r in self.rows] for i, n in enumerate(self.names)}


@dataclass
class VehicleView:
    sysid: int
    state: Payload = field(default_factory=dict)
    estimate: Payload = field(default_factory=dict)
    trail: deque[tuple[float, float]] = field(default_factory=deque)
    trail_t_s: float = -math.inf


def _num(v: Any) -> float | None:
    """A finite float, or None (the page never sees NaN: JSON has none)."""
    if isinstance(v, bool) or not isinstance(v, int | float):
        return None
    f = float(v)
    return f if math.isfinite(f) else None


class LiveState:
    """See the module docstring. ``feed`` from the pump, ``snapshot`` for the page."""

    def __init__(
        self,
        *,
        trail_points: int = 60,
        trail_period_s: float = 10.0,
        timeline_points: int = 600,
        max_events: int = 15,
        max_vehicles: int = 255,
    ) -> None:
        self.trail_points = trail_points
        self.trail_period_s = trail_period_s
        self.max_vehicles = max_vehicles
        self.latest: dict[str, Payload] = {}
        self.vehicles: dict[int, VehicleView] = {}
        self.events: deque[Payload] = deque(maxlen=max_events)
        self.est_line = Timeline(("t_s", "probability", "connected"), timeline_points)
        self.truth_line = Timeline(("t_s", "connected", "ideal", "ratio"), timeline_points)
        self.version = 0  # bumped at every accepted message (the pusher sends only when it moved)
        self.messages = 0
        self.ignored = 0
        self.info: Payload = {}  # static facts for the page: profile, range, origin, controls

    # --- input ------------------------------------------------------------------------------------------
    def feed(self, topic: str, payload: Payload) -> None:
        self.messages += 1
        key = LATEST_TOPICS.get(topic)
        if key is not None:
            self.latest[key] = payload
            if topic == "network":
                self.est_line.add(
                    (payload.get("t_s"), _num(payload.get("probability")), payload.get("connected"))
                )
            elif topic == "truth/score" and payload.get("t_s") is not None:
                self.truth_line.add(
                    (
                        payload.get("t_s"),
                        payload.get("connected"),
                        payload.get("ideal"),
                        _num(payload.get("ratio")),
                    )
                )
        elif topic == "service/event":
            self.events.append(payload)
        elif topic == "web/estimates":
            for est in payload.get("estimates") or []:
                self._vehicle(f"vehicle/{est.get('sysid')}/estimate", est)
        elif topic.startswith("vehicle/"):
            if not self._vehicle(topic, payload):
                self.ignored += 1
                return
        else:
            self.ignored += 1
            return
        self.version += 1

    def _vehicle(self, topic: str, payload: Payload) -> bool:
        parts = topic.split("/")
        if len(parts) != 3 or not parts[1].isdigit():
            return False
        sysid = int(parts[1])
        v = self.vehicles.get(sysid)
        if v is None:
            if len(self.vehicles) >= self.max_vehicles:
                return False
            v = self.vehicles[sysid] = VehicleView(sysid, trail=deque(maxlen=self.trail_points))
        if parts[2] == "state":
            v.state = payload
        elif parts[2] == "estimate":
            v.estimate = payload
            t, x, y = _num(payload.get("t_s")), _num(payload.get("x_m")), _num(payload.get("y_m"))
            if t is not None and x is not None and y is not None and t - v.trail_t_s >= self.trail_period_s:
                v.trail.append((round(x, 1), round(y, 1)))
                v.trail_t_s = t
        else:
            return False
        return True

    # --- output -----------------------------------------------------------------------------------------
    def snapshot(self, wall_s: float) -> Payload:
        """Everything the page draws, JSON-ready (see the module docstring)."""
        vehicles = []
        ages = (self.latest.get("health") or {}).get("ages_s") or {}
        for sysid in sorted(self.vehicles):
            v = self.vehicles[sysid]
            role = v.state.get("role") or v.estimate.get("role") or "other"
            vehicles.append(
                {
                    "sysid": sysid,
                    "role": role,
                    "state": v.state,
                    "estimate": v.estimate,
                    "trail": list(v.trail),
                    "age_s": _num(ages.get(str(sysid))),
                }
            )
        return {
            "wall_s": wall_s,
            "version": self.version,
            "info": self.info,
            **{k: self.latest.get(k) for k in LATEST_TOPICS.values()},
            "vehicles": vehicles,
            "events": list(self.events),
            "timeline": {"estimated": self.est_line.columns(), "truth": self.truth_line.columns()},
        }
