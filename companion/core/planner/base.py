"""What every relay planner consumes and returns (pure data, SI units).

* :class:`RelayState` - the relay now: ENU position (m), yaw (rad, ENU: 0 = east, counter-clockwise) and
  ground speed (m/s).
* :class:`TrackerView` - the trackers as the planner sees them at plan time ``t_s``: the estimator's
  positions and velocities, their uncertainty radii ``r_i = k |v_i|`` (thesis 4.31) and a ``version`` that
  changes whenever an estimate was refreshed. Predictions ahead are the Kalman filter's constant-velocity
  mean, ``pos + vel * dt`` (exactly what :meth:`TrackerFilter.predict_state` returns for the mean).
* :class:`PlannerConfig` - radio range and mode, horizon, control set and the lookahead's settings.
* :class:`Decision` - the chosen first control, the planned positions over the horizon and the
  connection probability at the first step.
"""

from __future__ import annotations

import math
from collections.abc import Hashable
from dataclasses import dataclass, field
from typing import Literal, Protocol, overload

import numpy as np
from numpy.typing import NDArray

from companion.core.kinematics import ControlSet
from companion.errors import ParameterError

FloatArray = NDArray[np.float64]
Mode = Literal["single", "multi"]
MODES: tuple[Mode, ...] = ("single", "multi")

#: Weight of the Mayer distance terms (4.33), (4.39), (4.43) per metre. The Lagrange term is a sum of
#: probabilities in [0, 1]; over one planning tree the relay's end points differ by at most
#: 2 * F * step * V_max (640 m at F = 4), so the Mayer term spreads by at most 6.4e-4 over a tree: it only
#: decides between sequences whose connection probabilities agree to better than that (in particular when
#: every link of the tree is certain, which is most of the time), and never outweighs a real change of
#: probability. It is still far above float rounding (1e-16 relative).
EPS_PER_M = 1e-6


@dataclass(frozen=True, slots=True)
class RelayState:
    """The relay's planar state: ENU metres, yaw radians (ENU), ground speed m/s."""

    x_m: float
    y_m: float
    yaw_rad: float
    speed_mps: float = 30.0

    def __post_init__(self) -> None:
        for name in ("x_m", "y_m", "yaw_rad", "speed_mps"):
            if not math.isfinite(getattr(self, name)):
                raise ParameterError(f"relay.{name}", f"must be finite, got {getattr(self, name)!r}")

    @property
    def xy(self) -> FloatArray:
        return np.array([self.x_m, self.y_m])


@dataclass(frozen=True)
class TrackerView:
    """Tracker estimates at ``t_s`` (s): ``pos_m (N, 2)``, ``vel_mps (N, 2)``, ``radius_m (N,)``.

    ``version`` is an integer that changes whenever any estimate was refreshed (planners may cache work
    done on one version, e.g. the lookahead's strategic programme).
    """

    t_s: float
    ids: tuple[Hashable, ...]
    pos_m: FloatArray
    vel_mps: FloatArray
    radius_m: FloatArray
    version: int = 0

    def __post_init__(self) -> None:
        n = len(self.ids)
        for name, shape in (("pos_m", (n, 2)), ("vel_mps", (n, 2)), ("radius_m", (n,))):
            a = getattr(self, name)
            if a.shape != shape:
                raise ParameterError(f"trackers.{name}", f"expected shape {shape}, got {a.shape}")
            # one reduction: NaN and +-inf propagate through a sum (checked on every planning cycle)
            if not math.isfinite(float(a.sum())):
                raise ParameterError(f"trackers.{name}", "must be finite")

    @property
    def n(self) -> int:
        return len(self.ids)

    def at(self, dt_s: float) -> FloatArray:
        """Predicted positions (N, 2) at ``t_s + dt_s`` (constant velocity, the Kalman mean)."""
        out: FloatArray = self.pos_m + self.vel_mps * dt_s
        return out


class Predictions(Protocol):
    """What the lookahead's programme reads of the nodes it must connect: their predicted positions
    ``at(dt_s)`` (N, 2) and velocities (N, 2) at ``t_s`` (a :class:`TrackerView`; the joint planner adds the
    other relays on their targets)."""

    @property
    def t_s(self) -> float: ...

    @property
    def vel_mps(self) -> FloatArray: ...

    def at(self, dt_s: float) -> FloatArray: ...


@dataclass(frozen=True)
class LookaheadSettings:
    """The lookahead planner's strategic layer (see :mod:`companion.core.planner.lookahead`).

    Attributes:
        lookahead_s: how far ahead the strategic programme looks, s.
        coarse_step_s: its time step, s.
        cell_m: its grid cell, m (the relay reaches ``V_max * coarse_step_s / cell_m`` cells per step).
        margin0_m: position uncertainty of the trackers at lead 0, m.
        margin_rate_mps: growth of that uncertainty with lead time, m per s of lead.
        discount: per coarse step.
        shaping: weight of the margin itself (per range) in the reward, guides the relay when nothing is
            feasible within reach.
        robust_weight: multi-hop only: weight, beside the network's own margin, of its margin should the
            trackers' weakest link fail, in the shaping term and the tactical tie-break (connected
            positions only). Where the network's margin is flat (trackers connected on their own) the
            relay holds the position that bridges their next break instead of idling beside a tracker.
        risk_horizon_s: ``robust_weight`` applies while the trackers' weakest link may break within this
            long (its length now or this far ahead at the estimated velocities, plus the uncertainty
            ``margin0 + margin_rate * risk_horizon_s``, exceeds R); 0: always.
        safe_robust_weight: the weight otherwise: small, so the robust margin still settles plateaus (the
            trackers connected on their own) but no longer pulls the relay to the far tip of a region
            that is about to shrink away for a link (e.g. of two trackers closing in) that is not at risk.
        recompute_s: re-solve at least this often even if no estimate changed, s.
        min_resolve_s: re-solve at most this often when estimates change (trackers whose refreshes are
            not simultaneous would otherwise trigger one solve each), s.
        steps_per_cycle: coarse steps of the programme computed per planning cycle (0: all at once). A
            solve then spreads over a few cycles, the previous value function serving meanwhile, which
            bounds the worst cycle's latency.
        endgame: multi-hop only: once the whole network is predicted to run out of slack within
            ``risk_horizon_s`` (no relay position connects it at some lead,
            :func:`~companion.core.planner.margin.network_runs_out`), the strategic programme uses
            ``safe_robust_weight`` in place of ``robust_weight``, so it steers the relay to a shrinking
            region's centre instead of the side the weakest-link hedge holds it on; the tactical tie-break
            keeps the hedge, in case the predicted end does not come. Demo replay 99.09 -> 99.86 % (seed 7),
            bench scenarios 100-139 at 100 km multi-hop 98.84 -> 99.23 % (README, "Honest under load").
        far_s: multi-hop only: how far past ``lookahead_s`` the far programme looks (coarse grid,
            :func:`~companion.core.planner.strategic.far_value`), s; 0: not at all.
        far_step_s: its time step, s (its cell is ``V_max * far_step_s / 2``).
    """

    lookahead_s: float = 600.0
    coarse_step_s: float = 30.0
    cell_m: float = 600.0
    margin0_m: float = 300.0
    margin_rate_mps: float = 5.0
    discount: float = 0.95
    shaping: float = 0.05
    robust_weight: float = 4.0
    risk_horizon_s: float = 1800.0
    safe_robust_weight: float = 0.05
    recompute_s: float = 30.0
    min_resolve_s: float = 10.0
    steps_per_cycle: int = 0
    endgame: bool = True
    far_s: float = 1200.0
    far_step_s: float = 120.0

    def __post_init__(self) -> None:
        for name in ("lookahead_s", "coarse_step_s", "cell_m", "margin0_m", "recompute_s", "min_resolve_s",
                     "far_step_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ParameterError(f"lookahead.{name}", f"must be finite and > 0, got {v!r}")
        for name in ("margin_rate_mps", "shaping", "robust_weight", "risk_horizon_s",
                     "safe_robust_weight", "far_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ParameterError(f"lookahead.{name}", f"must be finite and >= 0, got {v!r}")
        if not (isinstance(self.steps_per_cycle, int) and self.steps_per_cycle >= 0):
            raise ParameterError("lookahead.steps_per_cycle",
                                 f"must be an integer >= 0, got {self.steps_per_cycle!r}")
        if not 0 < self.discount <= 1:
            raise ParameterError("lookahead.discount", f"must be in (0, 1], got {self.discount!r}")

    @property
    def n_window_steps(self) -> int:
        """Coarse steps in the window: ``lookahead_s / coarse_step_s`` rounded up, at least 1."""
        return max(1, math.ceil(self.lookahead_s / self.coarse_step_s - 1e-9))

    @property
    def n_far_steps(self) -> int:
        """Far steps past the window: ``far_s / far_step_s`` rounded up, at least 1."""
        return max(1, math.ceil(self.far_s / self.far_step_s - 1e-9))

    @overload
    def uncertainty_m(self, lead_s: float) -> float: ...
    @overload
    def uncertainty_m(self, lead_s: NDArray[np.float64]) -> NDArray[np.float64]: ...

    def uncertainty_m(self, lead_s: float | NDArray[np.float64]) -> float | NDArray[np.float64]:
        """The trackers' prediction uncertainty ``u = margin0 + margin_rate * lead`` at ``lead_s``, m."""
        return self.margin0_m + self.margin_rate_mps * lead_s


@dataclass(frozen=True)
class PlannerConfig:
    """Settings shared by every planner.

    Attributes:
        range_m: radio range R, metres (> 0).
        mode: ``single`` (every tracker talks to the relay) or ``multi`` (any connected network).
        horizon_steps: F; the tree has ``max(1, F)`` levels (F = 0 is greedy: one step).
        control_set: the relay's speeds and heading changes per step (4.22)-(4.25).
        eps_per_m: weight of the Mayer distance terms (see :data:`EPS_PER_M`).
        lookahead: the lookahead planner's strategic settings.
    """

    range_m: float
    mode: Mode = "multi"
    horizon_steps: int = 4
    control_set: ControlSet = field(default_factory=ControlSet)
    eps_per_m: float = EPS_PER_M
    lookahead: LookaheadSettings = field(default_factory=LookaheadSettings)

    def __post_init__(self) -> None:
        if not (isinstance(self.range_m, int | float) and math.isfinite(self.range_m) and self.range_m > 0):
            raise ParameterError("range_km",
                                 f"the radio range must be finite and > 0, got {self.range_m!r} m")
        if self.mode not in MODES:
            raise ParameterError("mode", f"must be 'single' or 'multi', got {self.mode!r}")
        if not (isinstance(self.horizon_steps, int) and 0 <= self.horizon_steps <= 8):
            raise ParameterError("horizon_steps", f"must be an integer in [0, 8], got {self.horizon_steps!r}")
        if not (math.isfinite(self.eps_per_m) and self.eps_per_m > 0):
            raise ParameterError("eps_per_m", f"must be finite and > 0, got {self.eps_per_m!r}")

    @property
    def depth(self) -> int:
        """Levels of the control tree: ``max(1, F)``."""
        return max(1, self.horizon_steps)

    @property
    def step_s(self) -> float:
        return self.control_set.step_s


@dataclass(frozen=True)
class Decision:
    """A planner's choice for the next step.

    Attributes:
        control_index: index into :meth:`ControlSet.controls` of the first control.
        speed_mps, yaw_change_rad: that control.
        positions_m: (D, 2) planned relay positions at ``t + k * step``, k = 1..D.
        yaws_rad: (D,) planned yaws there.
        probability: connection probability (the mode's rho) at ``t + step`` for the first control.
        objective: the value of the planner's objective for the chosen sequence.
    """

    control_index: int
    speed_mps: float
    yaw_change_rad: float
    positions_m: FloatArray
    yaws_rad: FloatArray
    probability: float
    objective: float


class Planner(Protocol):
    """A relay planner: ``plan(view, relay) -> Decision``. Deterministic for given inputs and history."""

    name: str
    config: PlannerConfig

    def plan(self, view: TrackerView, relay: RelayState) -> Decision: ...
