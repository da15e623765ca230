"""The estimator Monte Carlo of thesis section 5.1: RMSE of the per-tracker Kalman filters over time.

Each run draws fresh measurement noise from ``measurement_rng(seed, run)`` (3 m GPS, 0.3 m/s velocity by
default), initialises every filter as (5.1) -- ``x_hat(0) = x(0) + w(0)`` with ``w(0) ~ N(0, R)`` and the
filter's own R (5.4) -- and feeds the samples ``k >= 1`` to an :class:`EstimatorBank` (decimated to
``update_period_s``; 0 = every sample, as section 5.1). At every sample time the relay's estimate (the
posterior, or the prediction between decimated updates) is compared with the truth.

``RMSE(t)`` per tracker and axis is the root mean square over the runs at each sample (Figures 5.6-5.7);
the summary gives mean, median and p95 over time of the horizontal RMSE ``sqrt(E|e_x|^2 + E|e_y|^2)``,
the same for the raw measurements (the last one the relay used, dead-reckoned by its own velocity to the
sample time: the raw GPS error itself when every sample is used), the mean NEES (``e^T P^-1 e`` over the
4 states: 4 when P is consistent) and the counts of accepted and rejected measurements.

Optional position glitches (``outlier_prob`` per measurement, ``outlier_m`` metres in a random direction)
measure what the Mahalanobis gate buys.
"""

from __future__ import annotations

import math
import os
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from functools import partial
from typing import Any

import numpy as np
from numpy.typing import NDArray

from companion.bench.executor import Execution, map_chunks
from companion.core.estimator import EstimatorConfig, TrackerFilter
from companion.core.estimator_bank import EstimatorBank
from companion.core.scenario import measurement_rng, scenario_measurements
from companion.core.tracks import Tracks
from companion.errors import ParameterError

FloatArray = NDArray[np.float64]
SERIES_KEYS = ("pos_x_rmse_m", "pos_y_rmse_m", "vel_x_rmse_mps", "vel_y_rmse_mps")


@dataclass(frozen=True)
class EstimatorBenchSpec:
    """What to run: ``runs`` noise draws of one set of tracks with one filter configuration."""

    runs: int = 100
    seed: int = 0
    update_period_s: float = 0.0
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)
    gps_sigma_m: float = 3.0
    vel_sigma_mps: float = 0.3
    outlier_prob: float = 0.0
    outlier_m: float = 200.0

    def __post_init__(self) -> None:
        if not 0.0 <= self.outlier_prob <= 1.0:
            raise ParameterError("--outliers", f"must be a probability in [0, 1], got {self.outlier_prob}")
        if not (math.isfinite(self.outlier_m) and self.outlier_m >= 0):
            raise ParameterError("--outlier-m", f"must be >= 0 m, got {self.outlier_m}")
        if self.runs < 1:
            raise ParameterError("--runs", f"must be >= 1, got {self.runs}")
        if self.seed < 0:
            raise ParameterError("--seed", f"must be >= 0, got {self.seed}")
        if not (math.isfinite(self.update_period_s) and self.update_period_s >= 0):
            raise ParameterError("--update-period", f"must be >= 0 s, got {self.update_period_s}")


@dataclass
class Accumulator:
    """Sums over runs: squared errors (N, T, 4) of estimate and raw measurement, NEES (N, T), counts."""

    sq_est: FloatArray
    sq_raw: FloatArray
    nees: FloatArray
    runs: int = 0
    counts: list[Counter[str]] = field(default_factory=list)

    @classmethod
    def empty(cls, n: int, t: int) -> Accumulator:
        counts: list[Counter[str]] = [Counter() for _ in range(n)]
        return cls(np.zeros((n, t, 4)), np.zeros((n, t, 4)), np.zeros((n, t)), 0, counts)

    def add(self, other: Accumulator) -> None:
        self.sq_est += other.sq_est
        self.sq_raw += other.sq_raw
        self.nees += other.nees
        self.runs += other.runs
        for mine, theirs in zip(self.counts, other.counts, strict=True):
            mine.update(theirs)


def run_one(tracks: Tracks, spec: EstimatorBenchSpec, run: int) -> Accumulator:
    """One Monte Carlo run; returns its squared errors (an :class:`Accumulator` of one run)."""
    cfg = spec.estimator
    rng = measurement_rng(spec.seed, run)
    n, t_count = tracks.n, tracks.n_samples
    truth = np.concatenate([tracks.pos_m, tracks.vel_mps], axis=-1)  # (N, T, 4)
    w0 = rng.standard_normal((n, 4)) * np.sqrt(np.diag(cfg.R))
    meas = scenario_measurements(tracks, rng, spec.gps_sigma_m, spec.vel_sigma_mps)
    z = np.concatenate([meas.pos_m, meas.vel_mps], axis=-1)
    if spec.outlier_prob > 0:  # position glitches of outlier_m metres in a random direction
        hit = rng.random((n, t_count)) < spec.outlier_prob
        hit[:, 0] = False
        ang = rng.uniform(0.0, 2.0 * math.pi, (n, t_count))
        z[..., 0] += np.where(hit, spec.outlier_m * np.cos(ang), 0.0)
        z[..., 1] += np.where(hit, spec.outlier_m * np.sin(ang), 0.0)
    bank = EstimatorBank(cfg, spec.update_period_s)
    est = np.empty((n, t_count, 4))
    cov = np.empty((n, t_count, 4, 4))
    # baseline without a filter: the last raw measurement the relay used, dead-reckoned by its velocity
    raw = np.empty((n, t_count, 4))
    t_s = tracks.t_s
    for i in range(n):
        bank.adopt(i, TrackerFilter.from_state(cfg, float(t_s[0]), truth[i, 0] + w0[i]))
        filt = bank.filter(i)
        est[i, 0], cov[i, 0] = filt.x, filt.P
        raw[i, 0] = z[i, 0]
    zl = z.tolist()
    used = 0  # the raw baseline refreshes on the same schedule as the bank, regardless of the gate
    min_gap = spec.update_period_s * (1.0 - 1e-9)
    for k in range(1, t_count):
        tk = float(t_s[k])
        if tk - t_s[used] >= min_gap:
            used = k
        dt_raw = tk - t_s[used]
        for i in range(n):
            zk = zl[i][k]
            bank.update(i, tk, zk[:2], zk[2:])
            est[i, k], cov[i, k] = bank.filter(i).predict_state(tk)
            zu = z[i, used]
            raw[i, k, :2] = zu[:2] + zu[2:] * dt_raw
            raw[i, k, 2:] = zu[2:]
    err = est - truth
    nees = np.einsum("ntj,ntj->nt", err, np.linalg.solve(cov, err[..., None])[..., 0])
    counts = [Counter(bank.counts_for(i)) for i in range(n)]
    acc = Accumulator(err**2, (raw - truth) ** 2, nees, 1, counts)
    for i in range(n):
        acc.counts[i]["reinit_count"] = bank.filter(i).reinit_count
    return acc


def run_batch(tracks: Tracks, spec: EstimatorBenchSpec, runs: list[int]) -> Accumulator:
    acc = Accumulator.empty(tracks.n, tracks.n_samples)
    for r in runs:
        acc.add(run_one(tracks, spec, r))
    return acc


#: Runs per task: fixed (not a function of the cluster), so the sums are added in the same order anywhere.
BATCH_RUNS = 8


def run_monte_carlo(
    tracks: Tracks,
    spec: EstimatorBenchSpec,
    workers: int | Execution = 1,
    on_progress: Callable[[int], None] | None = None,
) -> Accumulator:
    """All ``spec.runs`` runs (:func:`monte_carlo`) on ``workers`` local processes (1 = in this process) or
    the cluster an :class:`~companion.bench.executor.Execution` describes."""
    return monte_carlo(tracks, spec, workers, on_progress)[0]


def monte_carlo(
    tracks: Tracks,
    spec: EstimatorBenchSpec,
    workers: int | Execution = 1,
    on_progress: Callable[[int], None] | None = None,
) -> tuple[Accumulator, dict[str, Any]]:
    """All runs in batches of :data:`BATCH_RUNS` on the cluster (:mod:`companion.bench.executor`), the
    batches summed in run order (identical sums whatever the cluster); calls ``on_progress(k)`` after every
    batch of ``k`` runs. Returns the sums and the execution record."""
    ex = workers if isinstance(workers, Execution) else Execution(workers=workers)
    if ex.workers < 1:
        raise ParameterError("--workers", f"must be >= 1, got {ex.workers}")
    runs = list(range(spec.runs))
    batches = [runs[i : i + BATCH_RUNS] for i in range(0, len(runs), BATCH_RUNS)]

    def done(i: int, _acc: Accumulator) -> None:
        if on_progress:
            on_progress(len(batches[i]))

    parts, record = map_chunks(partial(run_batch, tracks, spec), batches, ex, done, max_chunk=1)
    total = Accumulator.empty(tracks.n, tracks.n_samples)
    for part in parts:
        total.add(part)
    return total, record


def _stats(x: FloatArray) -> dict[str, float]:
    return {
        "mean": float(np.mean(x)),
        "median": float(np.median(x)),
        "p95": float(np.percentile(x, 95)),
        "max": float(np.max(x)),
    }


def summarize(tracks: Tracks, spec: EstimatorBenchSpec, acc: Accumulator) -> dict[str, Any]:
    """The JSON-able result of one configuration: per-tracker summary and RMSE(t) series."""
    rmse = np.sqrt(acc.sq_est / acc.runs)  # (N, T, 4): x, y, vx, vy
    raw = np.sqrt(acc.sq_raw / acc.runs)
    pos_h = np.sqrt(rmse[..., 0] ** 2 + rmse[..., 1] ** 2)
    vel_h = np.sqrt(rmse[..., 2] ** 2 + rmse[..., 3] ** 2)
    raw_pos_h = np.sqrt(raw[..., 0] ** 2 + raw[..., 1] ** 2)
    raw_vel_h = np.sqrt(raw[..., 2] ** 2 + raw[..., 3] ** 2)
    nees = acc.nees / acc.runs
    trackers = []
    for i, name in enumerate(tracks.names):
        counts = dict(acc.counts[i])
        trackers.append(
            {
                "name": name,
                "pos_rmse_m": _stats(pos_h[i]),
                "vel_rmse_mps": _stats(vel_h[i]),
                "pos_axis_rmse_m": [float(np.sqrt(np.mean(rmse[i, :, a] ** 2))) for a in (0, 1)],
                "vel_axis_rmse_mps": [float(np.sqrt(np.mean(rmse[i, :, a] ** 2))) for a in (2, 3)],
                "raw_pos_rmse_m": float(np.sqrt(np.mean(raw_pos_h[i] ** 2))),
                "raw_vel_rmse_mps": float(np.sqrt(np.mean(raw_vel_h[i] ** 2))),
                "nees_mean": float(np.mean(nees[i, 1:])),
                "counts": counts,
            }
        )
    series = {
        "t_s": tracks.t_s.tolist(),
        "trackers": [
            {
                "name": name,
                **{
                    key: np.round(rmse[i, :, a], 5).tolist()
                    for a, key in enumerate(SERIES_KEYS)
                },
            }
            for i, name in enumerate(tracks.names)
        ],
    }
    return {
        "noise_scale": spec.estimator.noise_scale,
        "estimator": asdict(spec.estimator),
        "trackers": trackers,
        "series": series,
    }


def time_updates(config: EstimatorConfig, n: int = 20000, rate_hz: float = 5.0) -> dict[str, float]:
    """Single-core CPU cost of the estimator on a straight 30 m/s track measured at ``rate_hz``.

    ``filter_us_per_update``: one :meth:`EstimatorBank.update` that runs the Kalman filter (period 0);
    ``decimated_us_per_msg``: the mean cost per message of a bank decimating to 30 s (what the service does
    with the profile's default); ``msgs_per_s_*``: the implied capacity of one core.
    """
    rng = np.random.default_rng(12345)
    dt = 1.0 / rate_hz
    t = np.round(np.arange(n) * dt, 3)  # whole milliseconds, like time_boot_ms
    pos = np.stack([30.0 * t, 0.0 * t], axis=1) + 3.0 * rng.standard_normal((n, 2))
    vel = np.tile([30.0, 0.0], (n, 1)) + 0.3 * rng.standard_normal((n, 2))
    rows = [(float(t[k]), (float(pos[k, 0]), float(pos[k, 1])), (float(vel[k, 0]), float(vel[k, 1])))
            for k in range(n)]
    out: dict[str, float] = {}
    for label, period in (("filter_us_per_update", 0.0), ("decimated_us_per_msg", 30.0)):
        bank = EstimatorBank(config, period)
        update = bank.update
        start = time.process_time()  # CPU time: robust to other processes on a shared machine
        for tk, p, v in rows:
            update(1, tk, p, v)
        out[label] = (time.process_time() - start) / n * 1e6
    out["msgs_per_s_filter"] = 1e6 / out["filter_us_per_update"]
    out["msgs_per_s_decimated"] = 1e6 / out["decimated_us_per_msg"]
    return out


def default_workers() -> int:
    return max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1))


def with_noise_scale(spec: EstimatorBenchSpec, scale: float) -> EstimatorBenchSpec:
    return replace(spec, estimator=replace(spec.estimator, noise_scale=scale))


def plot_results(tracks: Tracks, results: list[dict[str, Any]], out_dir: str) -> list[str]:
    """PNG plots (matplotlib, Agg): the trajectories (Figure 5.1) and, per configuration, the Monte Carlo
    RMSE of position and velocity per tracker and axis over time (Figures 5.6-5.7). Returns the paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    try:
        os.makedirs(out_dir, exist_ok=True)
    except OSError as exc:
        raise ParameterError("--plots", f"cannot create {out_dir}: {exc.strerror or exc}") from exc
    paths: list[str] = []
    fig, ax = plt.subplots(figsize=(7, 6))
    marks = np.arange(0, tracks.n_samples, max(1, round(1800 / max(tracks.step_s, 1e-9))))
    for i, name in enumerate(tracks.names):
        xy = tracks.pos_m[i] / 1e3
        (line,) = ax.plot(xy[:, 0], xy[:, 1], lw=1.2, label=name)
        ax.plot(xy[marks, 0], xy[marks, 1], "o", ms=4, color=line.get_color())
    ax.set(xlabel="east (km)", ylabel="north (km)", title="Tracker trajectories (marks every 30 min)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    ax.legend()
    paths.append(os.path.join(out_dir, "estimator_tracks.png"))
    fig.savefig(paths[-1], dpi=110, bbox_inches="tight")
    plt.close(fig)

    t_min = tracks.t_s / 60.0
    for res in results:
        n = len(res["trackers"])
        fig, axes = plt.subplots(n, 2, figsize=(11, 2.6 * n), sharex=True, squeeze=False)
        for i, tr in enumerate(res["series"]["trackers"]):
            a_pos, a_vel = axes[i]
            a_pos.plot(t_min, tr["pos_x_rmse_m"], lw=0.8, label="x")
            a_pos.plot(t_min, tr["pos_y_rmse_m"], lw=0.8, label="y")
            a_pos.axhline(res["trackers"][i]["raw_pos_rmse_m"] / math.sqrt(2), ls="--", c="k", lw=0.8,
                          label="raw GPS (per axis)")
            a_vel.plot(t_min, tr["vel_x_rmse_mps"], lw=0.8, label="vx")
            a_vel.plot(t_min, tr["vel_y_rmse_mps"], lw=0.8, label="vy")
            a_vel.axhline(res["trackers"][i]["raw_vel_rmse_mps"] / math.sqrt(2), ls="--", c="k", lw=0.8,
                          label="raw velocity (per axis)")
            a_pos.set_ylabel(f"{tr['name']}\nposition RMSE (m)")
            a_vel.set_ylabel("velocity RMSE (m/s)")
            for a in (a_pos, a_vel):
                a.grid(alpha=0.3)
                a.legend(fontsize=7, loc="upper right")
        axes[-1][0].set_xlabel("time (min)")
        axes[-1][1].set_xlabel("time (min)")
        fig.suptitle(f"Monte Carlo RMSE, noise_scale {res['noise_scale']:g}")
        fig.tight_layout()
        paths.append(os.path.join(out_dir, f"estimator_rmse_ns{res['noise_scale']:g}.png"))
        fig.savefig(paths[-1], dpi=110)
        plt.close(fig)
    return paths
