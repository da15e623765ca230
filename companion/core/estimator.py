"""Per-tracker Kalman filters (thesis 4.1-4.21, initialisation 5.1-5.4) on filterpy.

State ``x = [x, y, vx, vy]`` (ENU metres, m/s), constant-velocity model ``F = [[I, dt I], [0, I]]``,
measurement of position and velocity with ``H = I`` (4.20), on *irregular* time steps: every accepted
measurement predicts from the last accepted time by its own ``dt``.

Noise (thesis 5.1-5.4, with its "hat" scaling): the filter uses ``sigma_hat = noise_scale * sigma`` for the
acceleration, GPS and velocity noise, so ``R = diag(sigma_gps_hat^2 I, sigma_vel_hat^2 I)``. Scaling all
three by the same factor leaves the steady-state gain unchanged (only P and the gate scale), so the factor
decides how tolerant the gate is of manoeuvres the constant-velocity model does not know, against how
small a glitch it still rejects. Default 5 (the thesis uses 10), from ``companion bench estimator``
(20 runs; scenario 0 at 2 s, scenarios 0-2 at the 30 s refresh): position RMSE 1.76-1.81 m and velocity
RMSE 0.33-0.34 m/s for every factor >= 2 at 2 s (raw GPS 4.24 m, 0.42 m/s); factor 1 falsely rejects
~2000 turn measurements per tracker (RMSE 2.2-2.6 m), and at the 30 s refresh 2 and 3 still reject turns
(6-550 per tracker) while 5 and 10 reject none. With 1 % position glitches of 100 m, 3 and 5 reject every
glitch (RMSE unchanged) while 10 takes them in (RMSE 3.5 m, p95 6.0 m). P is conservative (NEES ~0.2
instead of 4); nothing downstream relies on its absolute size.

Process noise: the thesis's (4.15) drops the ``dt^3/2`` cross terms of ``G G^T sigma^2`` and (5.3) writes
a diagonal form; both are wrong for the model. Two exact forms for the actual ``dt`` are offered:

* ``process_noise="cwna"`` (default): continuous white-noise acceleration of spectral density
  ``q = sigma_acc_hat^2`` (m^2/s^3) integrated over ``dt`` (filterpy's ``Q_continuous_white_noise``)::

      Q = q [[dt^3/3 I, dt^2/2 I], [dt^2/2 I, dt I]]

  It is additive over split intervals (``Q(a+b) = F(b) Q(a) F(b)^T + Q(b)``), so the filter does not depend
  on how the MAVLink messages happen to be spaced, and it is full rank.
* ``process_noise="dwna"``: the thesis's model with the cross terms kept, acceleration constant over each
  step, ``Q = G G^T sigma_acc_hat^2`` with ``G = [dt^2/2 I, dt I]^T`` (filterpy's
  ``Q_discrete_white_noise``)::

      Q = sigma_acc_hat^2 [[dt^4/4 I, dt^3/2 I], [dt^3/2 I, dt^2 I]]

  It is rank 2 (position and velocity noise perfectly correlated, ``dp = dv dt/2``): over the bench's 30 s
  refresh it cannot explain a turn early in the interval, so its gate rejects turns that cwna accepts
  (at factor 3: 80-400 per tracker against 6-57), and its 30 s RMSE is ~10 % worse (12.2-13.9 m against
  11.1-12.8 m; p95 37-47 m against 23-36 m). At 2 s the two agree in position (1.8 m); cwna's velocity
  RMSE is 7 % lower (0.338 against 0.363 m/s at the thesis's factor 10).

Initialisation: the first measurement (or an explicit state, as (5.1) in the bench) with
``P0 = p0_pos_sigma_m^2 diag(I, p0_vel_ratio I)`` (5.2: 4^2 diag(I, 0.1 I)), not scaled.

Rejection (the state is never touched by a rejected measurement):

* ``nonfinite``: any NaN / inf in the time, position or velocity;
* ``old``: a time not strictly newer than the last accepted measurement;
* ``gate``: squared Mahalanobis distance of the innovation ``y^T S^-1 y`` above ``gate_sigma^2``
  (chi-square with 4 degrees of freedom; gate 5 rejects a consistent measurement with probability 5e-5).

Recovery rule: gate rejections are kept as a *pending* chain while each one agrees with the previous
rejected one (the same chi-square gate on ``z_k - F z_{k-1}`` with covariance ``F R F^T + R + Q``). When
``reinit_after`` (default 5: one second of a 5 Hz stream; rejected messages are not decimated, so the next
one is tried at once) mutually consistent measurements have been rejected in a row, the vehicle really
moved (a reset, a jump of its position source): the filter restarts from the first of them with ``P0``
and runs the others through, and the update reports ``reinitialised``. An accepted measurement or an
inconsistent one clears the chain, so isolated outliers never move the estimate. (With 3, runs of 1 %
random 100 m glitches produced a chain of three "consistent" glitches about once in 10^5 samples.)
A filter that only coasts also grows P until a measurement passes the gate again.

One filter per vehicle, with decimation and outcome counters: :mod:`companion.core.estimator_bank`.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal, NamedTuple

import numpy as np
from filterpy.kalman import KalmanFilter
from numpy.typing import ArrayLike, NDArray

from companion.errors import ParameterError

FloatArray = NDArray[np.float64]
#: A horizontal vector (x, y): any indexable pair of floats (tuple, list, numpy array).
Vec2 = Sequence[float] | NDArray[np.floating[Any]]

Reason = Literal["initialised", "accepted", "reinitialised", "nonfinite", "old", "gate", "decimated"]
REJECT_REASONS: tuple[Reason, ...] = ("nonfinite", "old", "gate", "decimated")

_I2 = np.eye(2)
_I4 = np.eye(4)


class UpdateResult(NamedTuple):
    """What became of one measurement. ``mahalanobis_sq`` is ``y^T S^-1 y`` when the gate was evaluated."""

    accepted: bool
    reason: Reason
    mahalanobis_sq: float = math.nan


#: Rejections decided before the filter is touched (shared with :mod:`companion.core.estimator_bank`).
REJECTED_NONFINITE = UpdateResult(False, "nonfinite")
REJECTED_OLD = UpdateResult(False, "old")


@dataclass(frozen=True)
class EstimatorConfig:
    """Filter parameters (thesis section 5.1 values by default). Sigmas are per axis, before scaling."""

    sigma_acc_mps2: float = 0.3
    sigma_gps_m: float = 3.0
    sigma_vel_mps: float = 0.3
    noise_scale: float = 5.0
    gate_sigma: float = 5.0
    p0_pos_sigma_m: float = 4.0
    p0_vel_ratio: float = 0.1
    process_noise: Literal["dwna", "cwna"] = "cwna"
    reinit_after: int = 5

    def __post_init__(self) -> None:
        for name in ("sigma_acc_mps2", "sigma_gps_m", "sigma_vel_mps", "noise_scale", "gate_sigma",
                     "p0_pos_sigma_m", "p0_vel_ratio"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ParameterError(name, f"must be a finite number > 0, got {v!r}")
        if self.process_noise not in ("dwna", "cwna"):
            raise ParameterError("process_noise", f"must be 'dwna' or 'cwna', got {self.process_noise!r}")
        if self.reinit_after < 1:
            raise ParameterError("reinit_after", f"must be >= 1, got {self.reinit_after}")

    @property
    def acc_var(self) -> float:
        """``sigma_acc_hat^2`` in (m/s^2)^2 (dwna) or m^2/s^3 (cwna)."""
        return (self.noise_scale * self.sigma_acc_mps2) ** 2

    @property
    def R(self) -> FloatArray:
        """Measurement covariance (5.4), 4x4, m^2 and (m/s)^2."""
        g = (self.noise_scale * self.sigma_gps_m) ** 2
        v = (self.noise_scale * self.sigma_vel_mps) ** 2
        return np.diag([g, g, v, v])

    @property
    def P0(self) -> FloatArray:
        """Initial covariance (5.2), 4x4."""
        s2 = self.p0_pos_sigma_m**2
        return np.diag([s2, s2, s2 * self.p0_vel_ratio, s2 * self.p0_vel_ratio])

    @property
    def gate_sq(self) -> float:
        return self.gate_sigma**2


def transition(dt_s: float) -> FloatArray:
    """Constant-velocity transition ``F(dt)`` (4.17), 4x4."""
    f = np.eye(4)
    f[0, 2] = f[1, 3] = dt_s
    return f


def process_noise(dt_s: float, var: float, model: str = "cwna") -> FloatArray:
    """Process-noise covariance for a step of ``|dt_s|`` seconds (see the module docstring), 4x4."""
    dt = abs(dt_s)
    if model == "dwna":
        a, b, c = dt**4 / 4.0, dt**3 / 2.0, dt**2
    else:
        a, b, c = dt**3 / 3.0, dt**2 / 2.0, dt
    q = np.empty((4, 4))
    q[:2, :2] = a * _I2
    q[:2, 2:] = q[2:, :2] = b * _I2
    q[2:, 2:] = c * _I2
    return q * var


@functools.lru_cache(maxsize=512)
def _fq_cached(dt_s: float, var: float, model: str) -> tuple[FloatArray, FloatArray]:
    """``(F, Q)`` for one step, read-only and shared: MAVLink times are whole milliseconds, so the same
    ``dt`` recurs and the cache saves most of the matrix building per update."""
    f, q = transition(dt_s), process_noise(dt_s, var, model)
    f.setflags(write=False)
    q.setflags(write=False)
    return f, q


def _process_noise_many(dt_s: FloatArray, var: float, model: str) -> FloatArray:
    dt = np.abs(dt_s)[:, None, None]
    if model == "dwna":
        a, b, c = dt**4 / 4.0, dt**3 / 2.0, dt**2
    else:
        a, b, c = dt**3 / 3.0, dt**2 / 2.0, dt
    q: FloatArray = np.block([[a * _I2, b * _I2], [b * _I2, c * _I2]]) * var  # numpy 2.4's stubs: Any
    return q


class TrackerFilter:
    """The Kalman filter of one tracker, on filterpy's :class:`~filterpy.kalman.KalmanFilter`.

    Build with :meth:`from_measurement` (the live case) or :meth:`from_state` (the bench's (5.1)).
    """

    def __init__(self, config: EstimatorConfig, t_s: float, x: ArrayLike, P: ArrayLike) -> None:
        x0 = np.array(x, dtype=float).reshape(4)
        p0 = np.array(P, dtype=float).reshape(4, 4)
        if not (math.isfinite(t_s) and np.all(np.isfinite(x0)) and np.all(np.isfinite(p0))):
            raise ParameterError("x", "initial time, state and covariance must be finite")
        self.config = config
        self._gate_sq = config.gate_sq
        self._var = config.acc_var
        self._model = config.process_noise
        kf = KalmanFilter(dim_x=4, dim_z=4)
        kf.H = np.eye(4)
        kf.R = config.R
        kf.x = x0
        kf.P = p0
        self._kf = kf
        self._t = float(t_s)
        self._pending: list[tuple[float, FloatArray]] = []
        self.reinit_count = 0

    @classmethod
    def from_measurement(
        cls, config: EstimatorConfig, t_s: float, pos: Vec2, vel: Vec2
    ) -> TrackerFilter:
        """Initialise at the measurement itself with ``P0`` (5.2)."""
        return cls(config, t_s, [pos[0], pos[1], vel[0], vel[1]], config.P0)

    @classmethod
    def from_state(
        cls, config: EstimatorConfig, t_s: float, x: ArrayLike, P: ArrayLike | None = None
    ) -> TrackerFilter:
        """Initialise at an explicit state guess (5.1) with ``P`` (default ``P0``)."""
        return cls(config, t_s, x, config.P0 if P is None else P)

    # --- state ------------------------------------------------------------------------------------------
    @property
    def t_s(self) -> float:
        """Time of the last accepted measurement (or of the initial state), seconds."""
        return self._t

    @property
    def x(self) -> FloatArray:
        """Posterior state ``[x, y, vx, vy]`` at :attr:`t_s` (a copy)."""
        return np.array(self._kf.x, dtype=float)

    @property
    def P(self) -> FloatArray:
        """Posterior covariance at :attr:`t_s` (a copy)."""
        return np.array(self._kf.P, dtype=float)

    @property
    def pending(self) -> int:
        """Number of mutually consistent gate rejections in a row (the recovery chain)."""
        return len(self._pending)

    def _fq(self, dt: float) -> tuple[FloatArray, FloatArray]:
        # dt quantised to 1 us (MAVLink's finest time unit) so that recurring steps hit the cache
        return _fq_cached(round(dt, 6), self._var, self._model)

    # --- prediction (never mutates) ----------------------------------------------------------------------
    def predict_state(self, t_s: float) -> tuple[FloatArray, FloatArray]:
        """Prior ``(x (4,), P (4,4))`` at ``t_s`` without changing the filter.

        Before :attr:`t_s` the state is extrapolated backwards and P still grows by ``Q(|dt|)``.
        """
        F, Q = self._fq(float(t_s) - self._t)
        return F @ self._kf.x, F @ self._kf.P @ F.T + Q

    def predict_states(self, times_s: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Vectorised :meth:`predict_state`: ``x (M, 4)`` and ``P (M, 4, 4)`` for ``M`` times."""
        dt = np.asarray(times_s, dtype=float).reshape(-1) - self._t
        F = np.broadcast_to(np.eye(4), (dt.size, 4, 4)).copy()
        F[:, 0, 2] = F[:, 1, 3] = dt
        x = F @ self._kf.x
        P = F @ self._kf.P @ F.transpose(0, 2, 1) + _process_noise_many(dt, self._var, self._model)
        return x, P

    def predict_positions(self, times_s: ArrayLike) -> FloatArray:
        """Predicted positions ``(M, 2)`` in metres at ``M`` times (constant velocity from the estimate)."""
        dt = np.asarray(times_s, dtype=float).reshape(-1) - self._t
        x: FloatArray = self._kf.x
        out: FloatArray = x[:2][None, :] + dt[:, None] * x[2:][None, :]
        return out

    # --- update -----------------------------------------------------------------------------------------
    def update(self, t_s: float, pos: Vec2, vel: Vec2) -> UpdateResult:
        """Feed one measurement (time s, position m (2,), velocity m/s (2,)); see the module docstring."""
        px, py, vx, vy = float(pos[0]), float(pos[1]), float(vel[0]), float(vel[1])
        isfinite = math.isfinite
        if not (isfinite(t_s) and isfinite(px) and isfinite(py) and isfinite(vx) and isfinite(vy)):
            return REJECTED_NONFINITE
        z = np.array((px, py, vx, vy))
        dt = t_s - self._t
        if not dt > 0.0:
            return REJECTED_OLD
        kf = self._kf
        x_old, p_old = kf.x, kf.P
        F, Q = self._fq(dt)
        kf.predict(F=F, Q=Q)
        kf.update(z)
        y = kf.y
        d2 = float(y @ kf.SI @ y)
        if d2 <= self._gate_sq:
            self._t = float(t_s)
            self._pending.clear()
            return UpdateResult(True, "accepted", d2)
        kf.x, kf.P = x_old, p_old  # filterpy rebinds x and P, so the saved arrays are the old state
        if self._chain(float(t_s), z):
            return UpdateResult(True, "reinitialised", d2)
        return UpdateResult(False, "gate", d2)

    def _chain(self, t_s: float, z: FloatArray) -> bool:
        """Record a gate rejection; restart the filter when the chain is long enough. True if restarted."""
        if self._pending:
            t_p, z_p = self._pending[-1]
            F, Q = self._fq(t_s - t_p)
            R = self._kf.R
            r = z - F @ z_p
            S = F @ R @ F.T + R + Q
            if float(r @ np.linalg.solve(S, r)) > self._gate_sq:
                self._pending.clear()
        self._pending.append((t_s, z))
        if len(self._pending) < self.config.reinit_after:
            return False
        chain, self._pending = self._pending, []
        kf = self._kf
        t0, z0 = chain[0]
        kf.x, kf.P = z0.copy(), self.config.P0
        self._t = t0
        for t_k, z_k in chain[1:]:
            F, Q = self._fq(t_k - self._t)
            kf.predict(F=F, Q=Q)
            kf.update(z_k)
            self._t = t_k
        self.reinit_count += 1
        return True
