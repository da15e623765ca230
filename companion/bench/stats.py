"""Confidence intervals for the relay bench: a bootstrap over scenarios, and paired comparisons.

The statistic of a cell (algorithm x range x mode) is the pooled ratio ``sum connected / sum ideal`` over
its scenarios (thesis Figs 5.26-5.27). Scenarios are the independent units, so the interval is a percentile
bootstrap over scenarios: ``n_boot`` resamples of the scenario list with replacement, each giving a pooled
ratio, and the 2.5 / 97.5 percentiles of those (95 %). The resamples depend only on ``seed`` and the number
of scenarios (scenarios sorted by seed first), so the intervals are deterministic, and every cell of the
same size draws the *same* resamples.

A paired comparison A - B of two algorithms uses the scenarios both ran (same tracks, same noise, same ideal
time): the difference of the pooled ratios and its bootstrap interval with the same resample for A and B
(so identical inputs give exactly [0, 0]), and the per-scenario wins / ties / losses with the two-sided
exact sign test (ties dropped).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

DEFAULT_BOOT = 2000
LEVEL = 0.95
Key = tuple[str, str, int, float]  # mode, algorithm, horizon, range_km


def resamples(n: int, n_boot: int = DEFAULT_BOOT, seed: int = 0) -> NDArray[np.int64]:
    """``(n_boot, n)`` scenario indices drawn with replacement; a function of (n, n_boot, seed) only."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, n]))
    return rng.integers(0, n, size=(n_boot, n))


def _percentiles(values: FloatArray, level: float) -> tuple[float, float] | None:
    ok = values[np.isfinite(values)]
    if ok.size == 0:
        return None
    a = 100.0 * (1.0 - level) / 2.0
    lo, hi = np.percentile(ok, [a, 100.0 - a])
    return float(lo), float(hi)


def pooled_ratio(connected_s: ArrayLike, ideal_s: ArrayLike) -> float | None:
    ideal = float(np.sum(ideal_s))
    return float(np.sum(connected_s)) / ideal if ideal > 0 else None


def pooled_ci(connected_s: ArrayLike, ideal_s: ArrayLike, *, n_boot: int = DEFAULT_BOOT,
              seed: int = 0, level: float = LEVEL) -> tuple[float, float] | None:
    """Percentile-bootstrap interval of ``sum connected / sum ideal`` over scenarios (None if no ideal)."""
    c = np.asarray(connected_s, dtype=float)
    i = np.asarray(ideal_s, dtype=float)
    if c.size == 0 or not i.sum() > 0:
        return None
    idx = resamples(c.size, n_boot, seed)
    den = i[idx].sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        boot = np.where(den > 0, c[idx].sum(axis=1) / np.where(den > 0, den, 1.0), np.nan)
    return _percentiles(boot, level)


def paired_diff_ci(conn_a: ArrayLike, conn_b: ArrayLike, ideal_s: ArrayLike, *,
                   n_boot: int = DEFAULT_BOOT, seed: int = 0,
                   level: float = LEVEL) -> tuple[float, float] | None:
    """Interval of pooled(A) - pooled(B) over the same scenarios (the same resample for both)."""
    a = np.asarray(conn_a, dtype=float)
    b = np.asarray(conn_b, dtype=float)
    i = np.asarray(ideal_s, dtype=float)
    if a.size == 0 or not i.sum() > 0:
        return None
    idx = resamples(a.size, n_boot, seed)
    den = i[idx].sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        boot = np.where(den > 0, (a - b)[idx].sum(axis=1) / np.where(den > 0, den, 1.0), np.nan)
    return _percentiles(boot, level)


def sign_test_p(wins: int, losses: int) -> float:
    """Two-sided exact binomial (p = 1/2) test of wins vs losses, ties already dropped."""
    n = wins + losses
    if n == 0:
        return 1.0
    k = min(wins, losses)
    tail = sum(math.comb(n, j) for j in range(k + 1)) / 2.0**n
    return min(1.0, 2.0 * tail)


def _cells(runs: Sequence[dict[str, Any]]) -> dict[Key, list[dict[str, Any]]]:
    cells: dict[Key, list[dict[str, Any]]] = {}
    for r in runs:
        cells.setdefault((r["mode"], r["algorithm"], r["horizon_steps"], r["range_km"]), []).append(r)
    for rs in cells.values():
        rs.sort(key=lambda r: r["scenario"])
    return cells


def add_intervals(aggregates: list[dict[str, Any]], runs: Sequence[dict[str, Any]], *,
                  n_boot: int = DEFAULT_BOOT, seed: int = 0) -> list[dict[str, Any]]:
    """Each aggregate (from :func:`companion.bench.relay.aggregate`) with ``ratio_ci95`` [lo, hi] or None."""
    cells = _cells(runs)
    for agg in aggregates:
        rs = cells.get((agg["mode"], agg["algorithm"], agg["horizon_steps"], agg["range_km"]), [])
        ci = pooled_ci([r["connected_s"] for r in rs], [r["ideal_s"] for r in rs], n_boot=n_boot, seed=seed)
        agg["ratio_ci95"] = list(ci) if ci is not None else None
    return aggregates


def parse_label(text: str) -> tuple[str, int | None]:
    """``lookahead`` / ``hybrid:4`` / ``hybrid F4`` / ``hybrid_F4`` -> (algorithm, horizon or None)."""
    t = text.strip()
    for sep in (":", " F", "_F", "@"):
        if sep in t:
            alg, h = t.rsplit(sep, 1)
            h = h.strip().removeprefix("F")
            if not h.isdigit():
                raise ValueError(f"bad horizon in {text!r} (expected e.g. hybrid:4)")
            return alg.strip(), int(h)
    return t, None


def _match(runs: Sequence[dict[str, Any]], alg: str, horizon: int | None) -> list[int]:
    hs = sorted({r["horizon_steps"] for r in runs if r["algorithm"] == alg})
    if horizon is None:
        return hs
    return [horizon] if horizon in hs else []


def compare(runs: Sequence[dict[str, Any]], a: tuple[str, int | None], b: tuple[str, int | None], *,
            n_boot: int = DEFAULT_BOOT, seed: int = 0) -> list[dict[str, Any]]:
    """Paired A - B per (mode, range) on the scenarios both ran. A horizon of None means the algorithm's
    only horizon (ValueError when it ran at several, or did not run)."""
    picked = []
    for alg, h in (a, b):
        hs = _match(runs, alg, h)
        if len(hs) != 1:
            what = "did not run" if not hs else f"ran at horizons {hs}; name one, e.g. {alg}:{hs[-1]}"
            raise ValueError(f"{alg}{'' if h is None else f':{h}'} {what}")
        picked.append((alg, hs[0]))
    (alg_a, h_a), (alg_b, h_b) = picked
    cells = _cells(runs)
    out = []
    for mode, rng in sorted({(k[0], k[3]) for k in cells}):
        ra = {r["scenario"]: r for r in cells.get((mode, alg_a, h_a, rng), [])}
        rb = {r["scenario"]: r for r in cells.get((mode, alg_b, h_b, rng), [])}
        common = sorted(set(ra) & set(rb))
        if not common:
            continue
        ca = [ra[s]["connected_s"] for s in common]
        cb = [rb[s]["connected_s"] for s in common]
        ideal = [ra[s]["ideal_s"] for s in common]
        pa, pb = pooled_ratio(ca, ideal), pooled_ratio(cb, ideal)
        ci = paired_diff_ci(ca, cb, ideal, n_boot=n_boot, seed=seed)
        wins = sum(1 for x, y in zip(ca, cb, strict=True) if x > y)
        losses = sum(1 for x, y in zip(ca, cb, strict=True) if x < y)
        out.append({
            "mode": mode, "range_km": rng, "a": {"algorithm": alg_a, "horizon_steps": h_a},
            "b": {"algorithm": alg_b, "horizon_steps": h_b}, "scenarios": len(common),
            "ratio_a": pa, "ratio_b": pb,
            "diff": None if pa is None or pb is None else pa - pb,
            "diff_ci95": list(ci) if ci is not None else None,
            "wins_a": wins, "wins_b": losses, "ties": len(common) - wins - losses,
            "sign_test_p": sign_test_p(wins, losses),
        })
    return out
