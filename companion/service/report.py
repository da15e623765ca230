"""The end-of-run report, shared by ``companion run`` / ``demo`` and ``companion replay``.

Pieces (use them in this order):

* :class:`Recorder` - bounded time series of what the service believed during the run (relay position,
  tracker estimates, estimated connected flag, connection probability) plus plan latencies, in
  preallocated arrays (:mod:`companion.service.series`): past ``max_samples`` a series is thinned by two
  and its sampling stride doubles.
* :func:`load_truth` / :func:`score_truth` / :func:`estimator_error` - scoring on TRUE positions, exactly
  as ``companion bench relay`` scores, one relay or k (:mod:`companion.service.truth_score`, re-exported).
* :func:`build_report` -> a JSON-ready dict with at least ``connected_s``, ``ideal_s``, ``ratio`` (None
  without truth), ``setpoints_sent``, ``messages_in``; :func:`write_report`, :func:`save_plots`,
  :func:`report_table`.
"""

from __future__ import annotations

import json
import math
from collections.abc import Hashable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from companion.errors import InputError
from companion.service.series import KeyedSeries, Series, p50_p99_max
from companion.service.truth_score import Truth, estimator_error, load_truth, score_k, score_truth

__all__ = [
    "Recorder", "Truth", "build_report", "estimator_error", "load_truth", "report_table", "save_plots",
    "score_truth", "write_report",
]  # fmt: skip


@dataclass
class Recorder:
    """What the service believed, sampled every ``record_period_s`` (see the module docstring)."""

    max_samples: int = 20_000
    samples: Series = field(init=False)  # t_s, relay x_m, y_m, connected (1/0/nan), probability
    estimates: KeyedSeries = field(init=False)  # t_s (truth clock), vehicle id, x_m, y_m
    latencies_s: Series = field(init=False)
    connected_est_s: float = 0.0
    recorded_s: float = 0.0
    plans: int = 0

    def __post_init__(self) -> None:
        self.samples = Series(self.max_samples, 5)
        self.estimates = KeyedSeries(self.max_samples * 4)
        self.latencies_s = Series(self.max_samples, 1)

    def sample(
        self,
        t_s: float,
        relay_xy: tuple[float, float] | None,
        estimates: Mapping[Hashable, tuple[float, float]],
        connected_est: bool | None,
        probability: float,
        dt_s: float,
        t_truth_s: float | None = None,
    ) -> None:
        """One sample at service time ``t_s`` (``t_truth_s``: the same instant on the truth's clock)."""
        rx, ry = relay_xy if relay_xy is not None else (math.nan, math.nan)
        conn = math.nan if connected_est is None else float(connected_est)
        self.samples.add(t_s, rx, ry, conn, probability)
        tt = t_s if t_truth_s is None else t_truth_s
        for vid, (x, y) in estimates.items():
            self.estimates.add_keyed(tt, vid, x, y)
        if connected_est is not None:
            self.recorded_s += dt_s
            if connected_est:
                self.connected_est_s += dt_s

    def plan(self, latency_s: float) -> None:
        self.plans += 1
        self.latencies_s.add(latency_s)

    def latency_ms(self) -> dict[str, float | None]:
        return p50_p99_max(self.latencies_s.array[:, 0] * 1e3)


def build_report(
    *,
    profile: str,
    settings: Mapping[str, Any],
    duration_s: float,
    wall_s: float,
    recorder: Recorder,
    setpoints_sent: int,
    messages_in: int,
    messages_out: int,
    score: Mapping[str, Any] | None = None,
    estimator: Mapping[str, Any] | None = None,
    counters: Mapping[str, Any] | None = None,
    files: Mapping[str, str] | None = None,
) -> dict[str, Any]:
    """The report dict (``connected_s``/``ideal_s``/``ratio`` None when no truth was available)."""
    sc = dict(score or {})
    out = {
        "profile": profile,
        **dict(settings),
        "duration_s": duration_s,
        "wall_s": wall_s,
        "connected_s": sc.get("connected_s"),
        "ideal_s": sc.get("ideal_s"),
        "ratio": sc.get("ratio"),
        "truth_known": sc.get("connected_s") is not None,
        "connected_estimated_s": recorder.connected_est_s,
        "recorded_s": recorder.recorded_s,
        "setpoints_sent": setpoints_sent,
        "messages_in": messages_in,
        "messages_out": messages_out,
        "plans": recorder.plans,
        "plan_latency_ms": recorder.latency_ms(),
        "estimator": dict(estimator or {}),
        "counters": dict(counters or {}),
        "files": dict(files or {}),
    }
    for key in ("relays", "ideal_lower_s", "ideal_one_s", "ratio_one"):  # k >= 2 relays (truth_score)
        if key in sc:
            out[key] = sc[key]
    per = ((counters or {}).get("driver") or {}).get("relays")
    if per:  # each relay's own engagement and guidance (companion.service.drivers.multi)
        keep = ("state", "guidance", "mode", "setpoints_sent", "engagements", "pauses", "resumes",
                "mode_lost")  # fmt: skip
        out["per_relay"] = {sid: {k: st.get(k) for k in keep} for sid, st in per.items()}
    return out


def _json_default(o: object) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


def write_report(report: Mapping[str, Any], path: str | Path) -> Path:
    p = Path(path)
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(json.dumps(report, indent=2, default=_json_default) + "\n", encoding="utf-8")
    except OSError as exc:
        raise InputError(f"{p}: cannot write report: {exc.strerror or exc}") from exc
    return p


def save_plots(
    recorder: Recorder,
    truth: Truth | None,
    stem: str | Path,
    *,
    title: str = "",
    range_m: float | None = None,
    mode: str = "single",
    truth_offset_s: float = 0.0,
) -> list[str]:
    """Trajectory plot (true paths when known - lines, end points as dots - with the service's tracker
    estimates as crosses) and a connectivity timeline (planner probability, estimated connected flag and,
    with the truth and ``range_m``, the true connected flag, the ideal-relay flag and the running ratio
    connected / ideal, the run's score as it accrues). ``truth_offset_s``: truth time - service time.
    Legends sit outside the axes so they never cover data."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    stem = Path(stem)
    stem.parent.mkdir(parents=True, exist_ok=True)
    out = []
    fig, ax = plt.subplots(figsize=(10, 7.5))
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    color: dict[str, str] = {}

    def col(vid: Any) -> str:
        return color.setdefault(str(vid), colors[len(color) % len(colors)])

    targets_labelled = False
    if truth is not None and truth.t_s.size:
        for sysid, xy in sorted(truth.pos_m.items()):
            role = truth.roles.get(sysid, "?")
            shade = "k" if sysid == min(truth.with_role("relay")) else "0.35"  # relays: black, then grey
            c = shade if role == "relay" else "0.6" if role == "target" else col(sysid)
            style = ":" if role == "target" else "-"
            label = f"{role} {sysid} (truth)" if role != "target" else None
            if role == "target" and not targets_labelled:
                label, targets_labelled = "targets (truth)", True
            ax.plot(xy[:, 0] / 1e3, xy[:, 1] / 1e3, style, color=c, lw=1.6 if role == "relay" else 1.0,
                    label=label)  # fmt: skip
            ax.plot(xy[-1, 0] / 1e3, xy[-1, 1] / 1e3, "o", color=c, ms=4)
    for k, (vid, txy) in enumerate(recorder.estimates.by_key().items()):
        a = txy[:, 1:]
        ax.plot(a[::5, 0] / 1e3, a[::5, 1] / 1e3, "+", color=col(vid), ms=3, alpha=0.5,
                label="service estimates (+)" if k == 0 else None)  # fmt: skip
    if len(recorder.samples) and (truth is None or not truth.with_role("relay")):
        a = recorder.samples.array[:, 1:3]
        ax.plot(a[:, 0] / 1e3, a[:, 1] / 1e3, "k-", lw=1.5, label="relay (reported)")
    ax.set_xlabel("east of the origin (km)")
    ax.set_ylabel("north of the origin (km)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, lw=0.3, alpha=0.5)
    ax.set_title(f"{title or 'run'}: trajectories", fontsize=10, wrap=True)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0)
    path = stem.with_name(stem.name + "_trajectory.png")
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    out.append(str(path))
    if len(recorder.samples):
        rows = recorder.samples.array
        fig, ax = plt.subplots(figsize=(12, 4.2))
        t = rows[:, 0] / 60.0
        ax.plot(t, rows[:, 4], lw=0.8, color="tab:blue", label="connection probability (planner)")
        ax.step(t, np.where(rows[:, 3] == 1.0, 0.95, 0.0), where="post", lw=0.8, color="tab:green",
                alpha=0.7, label="connected (estimated)")  # fmt: skip
        trk = truth.with_role("tracker") if truth is not None else []
        rel = truth.with_role("relay") if truth is not None else []
        if truth is not None and range_m and trk and rel and truth.t_s.size >= 2:
            from companion.core.ideal import ideal_series
            from companion.core.planner.scoring import connected_series

            pos = np.stack([truth.pos_m[s] for s in trk])
            if len(rel) > 1:  # the k-relay network and its ideal (the report's score, cached)
                conn, ideal, _, _ = score_k(pos, np.stack([truth.pos_m[s] for s in rel]), range_m, mode)
            else:
                conn = connected_series(pos, truth.pos_m[rel[0]], range_m, mode)  # type: ignore[arg-type]
                ideal = ideal_series(pos, range_m, mode)  # type: ignore[arg-type]
            tt = (truth.t_s - truth_offset_s) / 60.0
            ax.step(tt, np.where(ideal, 1.04, np.nan), where="post", lw=2.5, color="0.7",
                    label=f"ideal {'relays' if len(rel) > 1 else 'relay'} could connect (truth)")  # fmt: skip
            ax.step(tt, np.where(conn, 1.0, 0.0) * 0.98, where="post", lw=0.8, color="tab:red", alpha=0.7,
                    label="connected (truth)")  # fmt: skip
            dt = np.diff(truth.t_s, append=truth.t_s[-1])
            ideal_s = np.cumsum(np.where(ideal, dt, 0.0))
            conn_s = np.cumsum(np.where(conn, dt, 0.0))
            with np.errstate(invalid="ignore", divide="ignore"):
                ratio = np.where(ideal_s > 0, conn_s / ideal_s, np.nan)
            ax.plot(tt, ratio, lw=2.0, color="k", label="ratio connected / ideal so far (truth)")
        ax.set_xlabel("service time (min)")
        ax.set_ylabel("probability, connected (0/1), ratio")  # the 0/1 flags drawn a little apart
        ax.set_ylim(-0.05, 1.1)
        ax.grid(True, lw=0.3, alpha=0.5)
        ax.set_title(f"{title or 'run'}: connectivity", fontsize=10, wrap=True)
        ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.17), ncol=3, frameon=False)
        path = stem.with_name(stem.name + "_connectivity.png")
        fig.savefig(path, dpi=110, bbox_inches="tight")
        plt.close(fig)
        out.append(str(path))
    return out


def report_table(report: Mapping[str, Any]) -> Any:
    """A rich table of the headline figures."""
    from rich.table import Table

    def fmt(v: Any, unit: str = "") -> str:
        if v is None:
            return "-"
        if isinstance(v, float):
            return f"{v:,.1f}{unit}"
        return f"{v}{unit}"

    t = Table(title=f"companion run report: {report.get('profile', '')}", show_header=False)
    ratio = report.get("ratio")
    rows = [
        ("connected (truth)", fmt(report.get("connected_s"), " s")),
        (f"ideal {k} relays (truth)" if isinstance(k := report.get("relays"), int) and k > 1
         else "ideal relay (truth)", fmt(report.get("ideal_s"), " s")),
        ("ratio", f"{100 * ratio:.2f} %" if isinstance(ratio, float) else "-"),
        *_k_rows(report),
        ("connected (estimated)", fmt(report.get("connected_estimated_s"), " s")),
        ("connected (reported fixes)", fmt((report.get("on_fixes") or {}).get("connected_s"), " s")),
        (
            "duration (vehicle) / wall",
            f"{fmt(report.get('duration_s'), ' s')} / {fmt(report.get('wall_s'), ' s')}",
        ),
        ("setpoints sent", fmt(report.get("setpoints_sent"))),
        ("messages in / out", f"{report.get('messages_in')} / {report.get('messages_out')}"),
        (
            "plans, latency p50/p99",
            f"{report.get('plans')}, {fmt((report.get('plan_latency_ms') or {}).get('p50'))}"
            f" / {fmt((report.get('plan_latency_ms') or {}).get('p99'))} ms",
        ),
        ("estimator RMSE", fmt((report.get("estimator") or {}).get("rmse_m"), " m")),
    ]
    tasking = (report.get("counters") or {}).get("tasking") or {}
    if tasking.get("solves"):
        solves = int(tasking["solves"])
        mean = tasking.get("targets_watched", 0) / solves
        rows.append(("ILP updates, targets watched", f"{solves}, {mean:.2f} per update (planned)"))
    health = report.get("health") or {}
    if health.get("episode_count"):
        n, lag = health["episode_count"], health["max_lag_s"]
        rows.append(("FELL BEHIND", f"{n} time(s), up to {lag:.1f} s late (vehicle time); see report health"))
    if health.get("clock_rate_mismatch"):
        rows.append(
            (
                "VEHICLE CLOCK",
                f"x{health['clock_rate_mismatch']:.3g} of wall time, "
                f"the service ran at x{report.get('speedup')}",
            )
        )
    if not report.get("messages_in"):
        rows.append(("NO INPUT", "no MAVLink message arrived: is the fleet sending to this endpoint?"))
    for k, v in rows:
        t.add_row(k, v)
    return t


def _k_rows(report: Mapping[str, Any]) -> list[tuple[str, str]]:
    """Rows of a k-relay run: the ideal's sides, the single-relay ideal, each relay's engagement."""
    rows: list[tuple[str, str]] = []
    k = report.get("relays")
    if isinstance(k, int) and k > 1:
        one, r1 = report.get("ideal_one_s"), report.get("ratio_one")
        rows.append((f"ideal {k} relays: certified side", f"{report.get('ideal_lower_s') or 0:,.1f} s"))
        rows.append(("ideal one relay, ratio over it",
                     f"{one or 0:,.1f} s, " + (f"{100 * r1:.2f} %" if isinstance(r1, float) else "-")))
    for sid, st in (report.get("per_relay") or {}).items():
        rows.append((f"relay {sid}", f"{st.get('state')}, {st.get('guidance')}: {st.get('setpoints_sent')} "
                     f"setpoints, {st.get('engagements')} engagements, {st.get('pauses')} pauses"))
    return rows
