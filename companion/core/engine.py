"""The relay engine: tracker estimates in, a relay plan out. One engine, three drivers.

:class:`RelayEngine` is what the offline bench (``companion bench relay``), the replay and the live
service all drive, so they plan identically:

* ``observe(vid, t_s, pos_m, vel_mps)`` feeds one tracker measurement (ENU metres, m/s, vehicle time s)
  to the :class:`~companion.core.estimator_bank.EstimatorBank`, which decimates to one accepted
  measurement per ``update_period_s`` per tracker (the thesis refreshes its estimates every 30 s) and
  rejects NaN, old and outlying measurements. Each accepted one bumps the estimate ``version``.
* ``plan(t_s, relay) -> RelayPlan`` predicts every tracker to ``t_s`` (constant-velocity Kalman mean;
  after a refresh the bank is asked once, later plans extrapolate the same mean exactly), builds the
  planner's :class:`TrackerView` and returns the first control, the planned positions over the horizon,
  the connection probability and the planning latency.
* Timing: plans are meant every ``step_s`` of vehicle time (``plan_due``); the planner's step k is
  compared with the trackers at ``t_s + k * step_s``.

Uncertainty radius (4.31): ``r_i = k_s |v_i|`` while the estimate is fresh, growing by ``|v_i|`` per
second once it is older than ``update_period_s`` (a silent tracker coasts with growing uncertainty).
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Hashable, Sequence
from dataclasses import dataclass, field

import numpy as np

from companion.core.estimator import EstimatorConfig, UpdateResult
from companion.core.estimator_bank import EstimatorBank
from companion.core.kinematics import wrap_angle
from companion.core.link import DEFAULT_UNCERTAINTY_K_S, uncertainty_radius_m
from companion.core.planner import (
    Planner,
    PlannerConfig,
    RelayState,
    TrackerView,
    make_planner,
)
from companion.core.planner.base import FloatArray
from companion.errors import ParameterError


@dataclass(frozen=True)
class EngineConfig:
    """Everything a :class:`RelayEngine` needs. ``update_period_s`` is the estimate refresh (decimation)."""

    planner: PlannerConfig
    algorithm: str = "lookahead"
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)
    update_period_s: float = 30.0
    uncertainty_k_s: float = DEFAULT_UNCERTAINTY_K_S

    def __post_init__(self) -> None:
        if not (math.isfinite(self.update_period_s) and self.update_period_s >= 0):
            raise ParameterError("update_period_s",
                                 f"must be finite and >= 0 s, got {self.update_period_s!r}")
        if not (math.isfinite(self.uncertainty_k_s) and self.uncertainty_k_s >= 0):
            raise ParameterError("uncertainty_k_s",
                                 f"must be finite and >= 0 s, got {self.uncertainty_k_s!r}")

@dataclass(frozen=True)
class RelayPlan:
    """One planning cycle's result.

    Attributes:
        t_s: vehicle time of the plan, s.
        algorithm: the planner's name.
        speed_mps, yaw_change_rad: the first control; ``yaw_rad`` the commanded yaw after it (ENU, wrapped).
        times_s: (D,) times ``t_s + k * step_s`` of the planned positions.
        positions_m: (D, 2) planned relay positions (ENU m); ``target_m`` is the first.
        probability: the mode's connection probability at ``t_s + step_s`` with the first control.
        latency_s: wall-clock seconds the planning took (prediction + planner).
        tracker_ids: the trackers planned for, in the estimator's order.
    """

    t_s: float
    algorithm: str
    speed_mps: float
    yaw_change_rad: float
    yaw_rad: float
    times_s: FloatArray
    positions_m: FloatArray
    probability: float
    latency_s: float
    tracker_ids: tuple[Hashable, ...]

    @property
    def target_m(self) -> FloatArray:
        out: FloatArray = self.positions_m[0]
        return out

    def apply(self, relay: RelayState, dt_s: float) -> RelayState:
        """The relay after flying the first control for ``dt_s`` s with the thesis kinematics (4.22)-(4.25)
        (:func:`~companion.core.kinematics.unicycle_step`, written out for scalars)."""
        yaw = relay.yaw_rad + self.yaw_change_rad
        dist = self.speed_mps * dt_s
        return RelayState(relay.x_m + dist * math.cos(yaw), relay.y_m + dist * math.sin(yaw), wrap_angle(yaw),
                          self.speed_mps)


@dataclass(frozen=True)
class _Anchor:
    """The bank's prediction at ``t_s`` for estimate ``version``; later views extrapolate it exactly."""

    version: int
    t_s: float
    ids: tuple[Hashable, ...]
    pos_m: FloatArray
    vel_mps: FloatArray
    last_update_s: FloatArray
    speed_mps: FloatArray
    radius_m: FloatArray
    oldest_s: float


class RelayEngine:
    """An :class:`EstimatorBank` + a planner + the decimation and timing rules (module docstring)."""

    def __init__(self, config: EngineConfig, planner: Planner | None = None) -> None:
        self.config = config
        self.bank = EstimatorBank(config.estimator, update_period_s=config.update_period_s)
        self.planner: Planner = planner if planner is not None else make_planner(config.algorithm,
                                                                                 config.planner)
        self.version = 0
        self._anchor: _Anchor | None = None
        self.last_plan_s: float | None = None
        self.plans = 0

    @property
    def step_s(self) -> float:
        return self.config.planner.step_s

    def shed_load(self, on: bool) -> bool:
        """Drop (``on``) or restore the planner's strategic programme, the first thing shed when the host
        falls behind; the tactical search goes on. False if this planner has none."""
        if not hasattr(self.planner, "strategic_paused"):
            return False
        self.planner.strategic_paused = on
        return True

    def reconfigure(self, *, range_m: float | None = None, mode: str | None = None,
                    algorithm: str | None = None, horizon_steps: int | None = None) -> None:
        """New radio range / mode / algorithm / horizon from the next plan on (a live parameter change):
        a fresh planner on the new config; the estimates stay. ParameterError if a value is invalid."""
        changes: dict[str, object] = {}
        if range_m is not None:
            changes["range_m"] = float(range_m)
        if mode is not None:
            changes["mode"] = mode
        if horizon_steps is not None:
            changes["horizon_steps"] = int(horizon_steps)
        planner_cfg = dataclasses.replace(self.config.planner, **changes)  # type: ignore[arg-type]
        config = dataclasses.replace(self.config, planner=planner_cfg,
                                     algorithm=algorithm or self.config.algorithm)
        self.planner = make_planner(config.algorithm, planner_cfg)
        self.config = config

    # --- estimates ---------------------------------------------------------------------------------------
    def observe(self, vid: Hashable, t_s: float, pos_m: Sequence[float],
                vel_mps: Sequence[float], clock_s: float = math.nan) -> UpdateResult:  # fmt: skip
        """Feed one tracker measurement (``clock_s``: on the vehicle's own clock, for the decimation, see
        :class:`~companion.core.estimator_bank.EstimatorBank`); returns the bank's verdict (``accepted``,
        ``decimated``, ...)."""
        res = self.bank.update(vid, t_s, pos_m, vel_mps, clock_s)
        if res.accepted:
            self.version += 1
        return res

    def view(self, t_s: float, ids: Sequence[Hashable] | None = None, *, peek: bool = False) -> TrackerView:
        """The trackers predicted to ``t_s`` as the planner sees them (all known trackers by default).

        The prediction is made once per estimate update, at the first view after it, and moved on from there
        (the cached anchor). ``peek`` (status, pages, the recorder): the anchor if there is one, else a
        prediction made for this call only - so only the planner's views choose the anchor's time, and the
        planner's view of an update is the same whenever anything else looked (live, or a tlog replayed
        with its plans at the live service's marks)."""
        anchor = self._anchor
        if anchor is None or anchor.version != self.version or ids is not None:
            pred = self.bank.predict_all(t_s, ids)
            speed = np.hypot(pred.vel_mps[:, 0], pred.vel_mps[:, 1])
            anchor = _Anchor(self.version, float(t_s), pred.ids, pred.pos_m, pred.vel_mps, pred.last_update_s,
                             speed, uncertainty_radius_m(speed, self.config.uncertainty_k_s),
                             float(pred.last_update_s.min()) if len(pred.ids) else math.inf)
            if ids is None and not peek:
                self._anchor = anchor
        pos = anchor.pos_m + anchor.vel_mps * (t_s - anchor.t_s)
        radius = anchor.radius_m
        fresh_for = self.config.update_period_s + self.step_s
        if t_s - anchor.oldest_s > fresh_for:
            radius = radius + anchor.speed_mps * np.maximum(0.0, (t_s - anchor.last_update_s) - fresh_for)
        return TrackerView(float(t_s), anchor.ids, pos, anchor.vel_mps, radius, self.version)

    # --- planning ----------------------------------------------------------------------------------------
    def plan_due(self, t_s: float) -> bool:
        """True when at least one planning step has passed since the last plan (or none was made)."""
        return self.last_plan_s is None or t_s - self.last_plan_s >= self.step_s * (1.0 - 1e-9)

    def plan(self, t_s: float, relay: RelayState, ids: Sequence[Hashable] | None = None) -> RelayPlan:
        """Plan from ``relay`` at vehicle time ``t_s`` against the trackers ``ids`` (default: all known)."""
        t0 = time.perf_counter()
        return self._plan(self.view(t_s, ids), relay, t0)

    def plan_view(self, view: TrackerView, relay: RelayState) -> RelayPlan:
        """Plan from ``relay`` against a view made earlier by :meth:`view` (of this engine or of one fed
        the same measurements: the estimator is deterministic, so the view is the same). The offline bench
        predicts once per scenario and plans every algorithm from the same views; ``latency_s`` then
        counts the planner alone."""
        return self._plan(view, relay, time.perf_counter())

    def _plan(self, view: TrackerView, relay: RelayState, t0: float) -> RelayPlan:
        t_s = view.t_s
        d = self.planner.plan(view, relay)
        latency = time.perf_counter() - t0
        self.last_plan_s = float(t_s)
        self.plans += 1
        times = t_s + self.step_s * np.arange(1, d.positions_m.shape[0] + 1, dtype=np.float64)
        return RelayPlan(
            t_s=float(t_s),
            algorithm=self.planner.name,
            speed_mps=d.speed_mps,
            yaw_change_rad=d.yaw_change_rad,
            yaw_rad=wrap_angle(relay.yaw_rad + d.yaw_change_rad),
            times_s=times,
            positions_m=d.positions_m,
            probability=d.probability,
            latency_s=latency,
            tracker_ids=view.ids,
        )
