"""The k-relay engine: tracker measurements in, one plan per relay out (what a live service drives).

:class:`MultiRelayEngine` keeps one :class:`~companion.core.engine.RelayEngine` for its estimator bank,
decimation and tracker views (the same estimates the single-relay engine makes), and a k-relay planner
(:mod:`companion.core.multirelay.planner`) instead of the single-relay one:

* ``observe(vid, t_s, pos_m, vel_mps)``: one tracker measurement (ENU m, m/s, vehicle time s);
* ``plan(t_s, relays) -> tuple[RelayPlan, ...]``: ``relays`` are the k relays' states in a fixed order
  (one per relay vehicle); plan r is relay r's (first control, planned positions, the joint connection
  probability at the first step as relay r's search saw it, and the cycle's latency, shared by all).
  Each plan's ``apply(relay, dt_s)`` flies it, as for one relay.
"""

from __future__ import annotations

import math
import time
from collections.abc import Hashable, Sequence

import numpy as np

from companion.core.engine import EngineConfig, RelayEngine, RelayPlan
from companion.core.estimator import UpdateResult
from companion.core.kinematics import wrap_angle
from companion.core.multirelay.planner import MultiPlanner, MultiPlannerConfig, make_multi_planner
from companion.core.planner import RelayState, TrackerView
from companion.core.planner.thesis import CenterOfMassPlanner


class MultiRelayEngine:
    """Estimator views (a :class:`RelayEngine`'s) + a k-relay planner (module docstring)."""

    def __init__(self, config: EngineConfig, relays: int, algorithm: str = "joint") -> None:
        self.config = config
        self.multi = MultiPlannerConfig(config.planner, relays)
        # the single-relay engine's planner is never called here; a cheap one keeps its constructor happy
        self.estimates = RelayEngine(config, planner=CenterOfMassPlanner(config.planner))
        self.planner: MultiPlanner = make_multi_planner(algorithm, self.multi)
        self.plans = 0

    @property
    def relays(self) -> int:
        return self.multi.relays

    def observe(
        self, vid: Hashable, t_s: float, pos_m: Sequence[float], vel_mps: Sequence[float],
        clock_s: float = math.nan,
    ) -> UpdateResult:  # fmt: skip
        return self.estimates.observe(vid, t_s, pos_m, vel_mps, clock_s)

    def view(self, t_s: float, *, peek: bool = False) -> TrackerView:
        return self.estimates.view(t_s, peek=peek)

    def plan(self, t_s: float, relays: Sequence[RelayState]) -> tuple[RelayPlan, ...]:
        """One cycle for all k relays (module docstring); ``latency_s`` counts prediction + planning."""
        t0 = time.perf_counter()
        view = self.view(t_s)
        return self._plans(view, relays, t0)

    def plan_view(self, view: TrackerView, relays: Sequence[RelayState]) -> tuple[RelayPlan, ...]:
        """:meth:`plan` from a view made earlier (the bench shares views between runs)."""
        return self._plans(view, relays, time.perf_counter())

    def _plans(self, view: TrackerView, relays: Sequence[RelayState], t0: float) -> tuple[RelayPlan, ...]:
        decisions = self.planner.plan(view, relays)
        latency = time.perf_counter() - t0
        self.plans += 1
        step = self.config.planner.step_s
        name = self.planner.name
        out = []
        for rel, d in zip(relays, decisions, strict=True):
            times = view.t_s + step * np.arange(1, d.positions_m.shape[0] + 1, dtype=np.float64)
            out.append(
                RelayPlan(
                    t_s=float(view.t_s),
                    algorithm=name,
                    speed_mps=d.speed_mps,
                    yaw_change_rad=d.yaw_change_rad,
                    yaw_rad=wrap_angle(rel.yaw_rad + d.yaw_change_rad),
                    times_s=times,
                    positions_m=d.positions_m,
                    probability=d.probability,
                    latency_s=latency,
                    tracker_ids=view.ids,
                )
            )
        return tuple(out)
