"""One Kalman filter per vehicle (:class:`~companion.core.estimator.TrackerFilter`), made at a vehicle's
first measurement, with decimation to an update period, per-vehicle and total outcome counters, and the
predicted states of the whole bank at one time (the planner's input).

The filter itself (model, noise, gate, recovery) is :mod:`companion.core.estimator`.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Hashable, Sequence
from dataclasses import dataclass, field

import numpy as np

from companion.core.estimator import (
    REJECTED_NONFINITE,
    REJECTED_OLD,
    EstimatorConfig,
    FloatArray,
    TrackerFilter,
    UpdateResult,
    Vec2,
)
from companion.errors import ParameterError

VehicleId = Hashable

_DECIMATED = UpdateResult(False, "decimated")
_INITIALISED = UpdateResult(True, "initialised")


@dataclass(frozen=True)
class BankPrediction:
    """Predicted states of every vehicle of an :class:`EstimatorBank` at one time ``t_s``.

    ``ids`` in the bank's order (first seen first); ``pos_m (N, 2)``, ``vel_mps (N, 2)``, ``cov (N, 4, 4)``
    and ``last_update_s (N,)`` (time of each vehicle's last accepted measurement).
    """

    t_s: float
    ids: tuple[VehicleId, ...]
    pos_m: FloatArray
    vel_mps: FloatArray
    cov: FloatArray
    last_update_s: FloatArray


@dataclass
class _Slot:
    filt: TrackerFilter
    last_s: float
    counts: Counter[str] = field(default_factory=Counter)
    last_clock_s: float = math.nan  # the vehicle's own clock at the last accepted measurement


def _gap_s(slot: _Slot, t_s: float, clock_s: float) -> float:
    """Time since the slot's last accepted measurement: on the vehicle's clock when both times are known
    and it did not go back (a reboot resets the slot first), else on service time."""
    gap = clock_s - slot.last_clock_s
    return gap if gap >= 0.0 else t_s - slot.last_s  # NaN (a clock unknown) is not >= 0


class EstimatorBank:
    """One :class:`TrackerFilter` per vehicle id (int or str), created at a vehicle's first measurement.

    ``update_period_s`` decimates: after an accepted measurement, later ones less than ``update_period_s``
    seconds newer are dropped as ``decimated`` before touching the filter (the bench refreshes every
    30 s; 0 = use every message). Newer on the vehicle's own clock when the caller gives it (``clock_s``:
    MAVLink's ``time_boot_ms``): the same messages then keep the same measurements whatever the jitter of
    their mapping onto service time - live, or a tlog replayed (a stamp-derived offset a millisecond off
    otherwise moves a measurement 30.0 s after the last one to 29.999 s, and the next one is kept).
    Counters of every outcome are kept per vehicle and in total.
    """

    def __init__(self, config: EstimatorConfig | None = None, update_period_s: float = 0.0) -> None:
        if not (math.isfinite(update_period_s) and update_period_s >= 0):
            raise ParameterError("update_period_s", f"must be finite and >= 0 s, got {update_period_s!r}")
        self.config = config or EstimatorConfig()
        self.update_period_s = float(update_period_s)
        # accept when t - last >= period - eps, so a grid of exactly `period` is not decimated by rounding
        self._min_gap_s = self.update_period_s * (1.0 - 1e-9)
        self._slots: dict[VehicleId, _Slot] = {}
        self.counts: Counter[str] = Counter()

    def __contains__(self, vid: object) -> bool:
        return vid in self._slots

    def __len__(self) -> int:
        return len(self._slots)

    @property
    def ids(self) -> tuple[VehicleId, ...]:
        return tuple(self._slots)

    def filter(self, vid: VehicleId) -> TrackerFilter:
        try:
            return self._slots[vid].filt
        except KeyError:
            raise ParameterError("vehicle", f"no estimate for vehicle {vid!r}") from None

    def update(
        self, vid: VehicleId, t_s: float, pos: Vec2, vel: Vec2, clock_s: float = math.nan
    ) -> UpdateResult:
        """Feed one measurement of vehicle ``vid`` (``clock_s``: its time on the vehicle's own clock, NaN
        unknown: the decimation counts service time); returns what became of it."""
        slot = self._slots.get(vid)
        if slot is None:
            try:
                filt = TrackerFilter.from_measurement(self.config, t_s, pos, vel)
            except ParameterError:
                res = REJECTED_NONFINITE
            else:
                self._slots[vid] = _Slot(filt, float(t_s), last_clock_s=float(clock_s))
                res = _INITIALISED
            self.counts[res.reason] += 1
            if res.accepted:
                self._slots[vid].counts[res.reason] += 1
            return res
        if not (
            math.isfinite(t_s)
            and math.isfinite(pos[0])
            and math.isfinite(pos[1])
            and math.isfinite(vel[0])
            and math.isfinite(vel[1])
        ):
            res = REJECTED_NONFINITE
        elif not t_s > slot.last_s:
            res = REJECTED_OLD
        elif _gap_s(slot, t_s, clock_s) < self._min_gap_s:
            res = _DECIMATED
        else:
            res = slot.filt.update(t_s, pos, vel)
            if res.accepted:
                slot.last_s, slot.last_clock_s = slot.filt.t_s, float(clock_s)
        slot.counts[res.reason] += 1
        self.counts[res.reason] += 1
        return res

    def adopt(self, vid: VehicleId, filt: TrackerFilter) -> None:
        """Use ``filt`` for ``vid`` (e.g. initialised from a state guess as (5.1)), replacing any other."""
        self._slots[vid] = _Slot(filt, filt.t_s)

    def reset(self, vid: VehicleId) -> None:
        """Forget vehicle ``vid``: its next measurement initialises a fresh filter."""
        self._slots.pop(vid, None)

    def last_update_s(self, vid: VehicleId) -> float | None:
        """Time of the last accepted measurement of ``vid`` (None if unknown)."""
        slot = self._slots.get(vid)
        return None if slot is None else slot.last_s

    def stale_ids(self, now_s: float, stale_after_s: float) -> tuple[VehicleId, ...]:
        """Vehicles whose last accepted measurement is more than ``stale_after_s`` before ``now_s``."""
        return tuple(v for v, s in self._slots.items() if now_s - s.last_s > stale_after_s)

    def counts_for(self, vid: VehicleId) -> dict[str, int]:
        slot = self._slots.get(vid)
        return {} if slot is None else dict(slot.counts)

    def predict_all(self, t_s: float, ids: Sequence[VehicleId] | None = None) -> BankPrediction:
        """Predicted position, velocity and covariance of ``ids`` (default: all) at ``t_s``; no mutation."""
        chosen = tuple(self._slots) if ids is None else tuple(ids)
        n = len(chosen)
        pos = np.empty((n, 2))
        vel = np.empty((n, 2))
        cov = np.empty((n, 4, 4))
        last = np.empty(n)
        for k, vid in enumerate(chosen):
            x, P = self.filter(vid).predict_state(t_s)
            pos[k], vel[k], cov[k] = x[:2], x[2:], P
            last[k] = self._slots[vid].last_s
        return BankPrediction(float(t_s), chosen, pos, vel, cov, last)
