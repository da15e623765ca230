"""Scoring a run on the truth: the sim's true trajectories, scored as ``companion bench relay`` scores.

* :func:`load_truth` - a sim truth CSV (``t_s,vehicle,x_m,y_m,...,sysid,role,...``) as :class:`Truth`;
* :func:`score_truth` - on the truth grid (the sim writes every ``truth_period_s``, 2 s), each step counts
  as connected when the network is connected at its start (single-hop: every tracker within R of the
  relay; multi-hop: the trackers + relay graph is connected); ``ideal_s`` counts the steps where some
  relay position connects the network; ``ratio = connected_s / ideal_s``. With k >= 2 relays: the
  k-relay network (:mod:`companion.core.multirelay.network`) against the ideal k-relay bound
  (``ideal_s``: its upper side, exact for k = 2; ``ideal_lower_s`` the certified side), and
  ``ideal_one_s`` / ``ratio_one`` against the single-relay ideal, as the k-relay bench reports;
* :func:`estimator_error` - RMSE of the recorded estimates against the truth (interpolated).
"""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from companion.core.ideal import ideal_series
from companion.core.multirelay.ideal import ideal_k_series
from companion.core.multirelay.network import connected_series_k
from companion.core.planner.scoring import connected_series
from companion.errors import InputError


class Recorded(Protocol):
    """What :func:`estimator_error` reads of a :class:`companion.service.report.Recorder`: its estimate
    samples (a :class:`companion.service.series.KeyedSeries` of ``(t_s, vid, x_m, y_m)``)."""

    estimates: Any


@dataclass(frozen=True)
class Truth:
    """True positions on a uniform grid: ``t_s (T,)``, ``pos_m`` {sysid: (T, 2)}, ``roles`` {sysid: role}."""

    t_s: np.ndarray
    pos_m: dict[int, np.ndarray]
    roles: dict[int, str]

    def with_role(self, role: str) -> list[int]:
        return sorted(s for s, r in self.roles.items() if r == role)


def load_truth(path: str | Path) -> Truth:
    """Read a sim truth CSV (``t_s,vehicle,x_m,y_m,...,sysid,role,...``); rows of the last, partial time
    step (a run stopped mid-write) are dropped so every vehicle has the same grid; an empty file is an empty
    :class:`Truth`."""
    p = Path(path)
    rows: dict[int, list[tuple[float, float, float]]] = {}
    roles: dict[int, str] = {}
    try:
        with p.open(newline="", encoding="utf-8") as fh:
            reader = csv.reader(fh)  # by column index: DictReader costs seconds on a long run's truth
            header = next(reader, None)
            if header is None:  # empty: a sim stopped before it wrote anything
                return Truth(np.zeros(0), {}, {})
            col = {name: i for i, name in enumerate(header)}
            try:
                i_s, i_t, i_x, i_y = col["sysid"], col["t_s"], col["x_m"], col["y_m"]
            except KeyError as exc:
                raise InputError(f"{p}:1: not a truth header (no {exc})") from None
            i_role = col.get("role")
            for line, rec in enumerate(reader, start=2):
                try:
                    sysid = int(rec[i_s])
                    rows.setdefault(sysid, []).append((float(rec[i_t]), float(rec[i_x]), float(rec[i_y])))
                except (IndexError, TypeError, ValueError) as exc:
                    raise InputError(f"{p}:{line}: not a truth row ({exc})") from exc
                if sysid not in roles:
                    roles[sysid] = (
                        rec[i_role] if i_role is not None and i_role < len(rec) else ""
                    ) or "unknown"
    except OSError as exc:
        raise InputError(f"{p}: cannot read truth CSV: {exc.strerror or exc}") from exc
    if not rows:
        return Truth(np.zeros(0), {}, {})
    n = min(len(r) for r in rows.values())
    first = next(iter(rows.values()))
    t = np.array([r[0] for r in first[:n]])
    pos = {s: np.array([(r[1], r[2]) for r in rs[:n]]) for s, rs in rows.items()}
    return Truth(t, pos, roles)


def score_truth(
    truth: Truth,
    range_m: float,
    mode: str,
    *,
    trackers: Sequence[int] | None = None,
    relay: int | None = None,
    relays: Sequence[int] | None = None,
    t_from_s: float = -math.inf,
    t_to_s: float = math.inf,
) -> dict[str, Any]:
    """Connected / ideal seconds on the truth grid (bench rules, module docstring). ``relays`` (two or
    more): the k-relay network and its ideal, as ``companion bench relay --relays K`` scores."""
    trk = list(trackers) if trackers is not None else truth.with_role("tracker")
    if relays:
        rels = list(relays)
    else:
        rel = relay if relay is not None else next(iter(truth.with_role("relay")), None)
        rels = [] if rel is None else [rel]
    sel = (truth.t_s >= t_from_s) & (truth.t_s <= t_to_s)
    t = truth.t_s[sel]
    out: dict[str, Any] = {"connected_s": None, "ideal_s": None, "ratio": None, "scored_steps": 0}
    if t.size < 2 or not trk or not rels or any(s not in truth.pos_m for s in [*trk, *rels]):
        return out
    dt = float(np.median(np.diff(t)))
    pos = np.stack([truth.pos_m[s][sel] for s in trk])  # (N, T, 2)
    scored = slice(0, t.size - 1)
    out["scored_steps"] = t.size - 1
    out["step_s"] = dt
    if len(rels) == 1:
        conn = connected_series(pos, truth.pos_m[rels[0]][sel], range_m, mode)  # type: ignore[arg-type]
        ideal = ideal_series(pos, range_m, mode)  # type: ignore[arg-type]
    else:
        conn, ideal, lower, one = score_k(pos, np.stack([truth.pos_m[s][sel] for s in rels]), range_m, mode)
        out["relays"] = len(rels)
        out["ideal_lower_s"] = float(np.count_nonzero(lower[scored])) * dt
        out["ideal_one_s"] = float(np.count_nonzero(one[scored])) * dt
    out["connected_s"] = float(np.count_nonzero(conn[scored])) * dt
    out["ideal_s"] = float(np.count_nonzero(ideal[scored])) * dt
    out["ratio"] = out["connected_s"] / out["ideal_s"] if out["ideal_s"] > 0 else None
    if len(rels) > 1:
        one_s = out["ideal_one_s"]
        out["ratio_one"] = out["connected_s"] / one_s if one_s > 0 else None
    return out


def score_k(
    pos_m: np.ndarray, relays_m: np.ndarray, range_m: float, mode: str
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """k relays (k, T, 2) with trackers (N, T, 2): the connected flags of the k-relay network, the ideal
    k-relay bound's upper side (exact for k = 2), its certified side (also every instant these relays
    connected: they are a placement) and the single-relay ideal - the bench's series
    (:mod:`companion.bench.multirelay`)."""
    k = relays_m.shape[0]
    key = (pos_m.shape, relays_m.shape, float(range_m), mode, hash(pos_m.tobytes()), hash(relays_m.tobytes()))
    if _K_CACHE and _K_CACHE[0][0] == key:  # the report and its plot score the same run
        return _K_CACHE[0][1]
    conn = connected_series_k(pos_m, relays_m, range_m, mode)
    ik = ideal_k_series(pos_m, [range_m], mode, k).ranges[0]  # type: ignore[arg-type]
    one = ideal_series(pos_m, range_m, mode)  # type: ignore[arg-type]
    res = (conn, ik.upper, ik.lower | conn, one)
    _K_CACHE[:] = [(key, res)]
    return res


_K_CACHE: list[tuple[Any, tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]] = []


def estimator_error(recorder: Recorded, truth: Truth) -> dict[str, Any]:
    """Position RMSE (m) of the recorded estimates against the interpolated truth, per vehicle and overall."""
    by_vid: dict[str, np.ndarray] = {}
    if truth.t_s.size >= 2:
        t0, t1 = truth.t_s[0], truth.t_s[-1]
        for vid, txy in recorder.estimates.by_key().items():
            if isinstance(vid, int | str) and str(vid).isdigit() and int(vid) in truth.pos_m:
                sel = txy[(t0 <= txy[:, 0]) & (txy[:, 0] <= t1)]
                by_vid[str(vid)] = np.vstack([by_vid[str(vid)], sel]) if str(vid) in by_vid else sel
    per: dict[str, np.ndarray] = {}
    for vid, a in by_vid.items():  # one vectorised interpolation per vehicle
        tr = truth.pos_m[int(vid)]
        tx, ty = np.interp(a[:, 0], truth.t_s, tr[:, 0]), np.interp(a[:, 0], truth.t_s, tr[:, 1])
        per[vid] = (a[:, 1] - tx) ** 2 + (a[:, 2] - ty) ** 2
    rmse = {k: math.sqrt(float(v.mean())) for k, v in per.items() if v.size}
    every = np.concatenate(list(per.values())) if per else np.zeros(0)
    return {"rmse_m": math.sqrt(float(every.mean())) if every.size else None, "per_vehicle_rmse_m": rmse}
