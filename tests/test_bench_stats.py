"""The bootstrap intervals and paired comparisons of the relay bench (companion.bench.stats)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from companion.bench.relay import aggregate
from companion.bench.stats import (
    add_intervals,
    compare,
    paired_diff_ci,
    parse_label,
    pooled_ci,
    pooled_ratio,
    resamples,
    sign_test_p,
)


def _scenarios(n: int, seed: int, p: float = 0.9) -> tuple[np.ndarray, np.ndarray]:
    """Per-scenario ideal times (varying) and connected times ~ Binomial(ideal steps, p)."""
    rng = np.random.default_rng(seed)
    ideal = rng.integers(200, 5000, size=n).astype(float)
    conn = rng.binomial(ideal.astype(int), p).astype(float)
    return conn, ideal


def test_interval_contains_the_estimate_and_narrows_with_more_scenarios() -> None:
    widths = {}
    for n in (20, 200):
        conn, ideal = _scenarios(n, seed=n)
        ci = pooled_ci(conn, ideal, n_boot=2000, seed=0)
        assert ci is not None
        point = pooled_ratio(conn, ideal)
        assert point is not None and ci[0] < point < ci[1]
        widths[n] = ci[1] - ci[0]
    assert widths[200] < 0.6 * widths[20]


def test_interval_is_deterministic_and_seeded() -> None:
    conn, ideal = _scenarios(50, seed=1, p=0.7)
    assert pooled_ci(conn, ideal, seed=3) == pooled_ci(conn, ideal, seed=3)
    assert pooled_ci(conn, ideal, seed=3) != pooled_ci(conn, ideal, seed=4)
    np.testing.assert_array_equal(resamples(50, 100, 3), resamples(50, 100, 3))


def test_95_percent_intervals_cover_the_true_ratio_about_95_percent_of_the_time() -> None:
    # scenario-level heterogeneity: each scenario's own p varies around 0.8, the pooled truth is 0.8
    hits = 0
    reps = 300
    for rep in range(reps):
        rng = np.random.default_rng(1000 + rep)
        ideal = rng.integers(500, 1500, size=40).astype(float)
        p = np.clip(rng.normal(0.8, 0.08, size=40), 0, 1)
        conn = rng.binomial(ideal.astype(int), p).astype(float)
        ci = pooled_ci(conn, ideal, n_boot=500, seed=rep)
        assert ci is not None
        hits += ci[0] <= 0.8 <= ci[1]
    assert 0.88 <= hits / reps <= 0.99


def test_degenerate_cells() -> None:
    assert pooled_ci([], []) is None
    assert pooled_ci([0.0, 0.0], [0.0, 0.0]) is None
    assert pooled_ci([5.0, 5.0, 5.0], [10.0, 10.0, 10.0]) == (0.5, 0.5)


def test_paired_interval_of_identical_inputs_is_exactly_zero() -> None:
    conn, ideal = _scenarios(30, seed=2)
    assert paired_diff_ci(conn, conn, ideal) == (0.0, 0.0)


def test_paired_interval_sees_a_consistent_small_gain_the_unpaired_ones_miss() -> None:
    conn, ideal = _scenarios(40, seed=5, p=0.85)
    better = np.minimum(conn + 0.001 * ideal, ideal)  # +0.1 point on every scenario
    a, b = pooled_ci(better, ideal), pooled_ci(conn, ideal)
    assert a is not None and b is not None and a[0] < b[1]  # the two intervals overlap...
    diff = paired_diff_ci(better, conn, ideal)
    assert diff is not None and diff[0] > 0  # ...but the paired difference is clearly positive


def test_sign_test() -> None:
    assert sign_test_p(0, 0) == 1.0
    assert sign_test_p(5, 5) == 1.0
    assert sign_test_p(10, 0) == pytest.approx(2 / 1024)
    assert sign_test_p(0, 10) == sign_test_p(10, 0)
    assert sign_test_p(8, 2) == pytest.approx(2 * (1 + 10 + 45) / 1024)


def _runs(n: int) -> list[dict[str, Any]]:
    conn, ideal = _scenarios(n, seed=9)
    out = []
    for s in range(n):
        for alg, h, c in (("lookahead", 4, conn[s]), ("hybrid", 4, max(conn[s] - 10, 0)),
                          ("hybrid", 0, conn[s])):
            out.append({"scenario": s, "range_km": 50.0, "mode": "multi", "algorithm": alg,
                        "horizon_steps": h, "connected_s": float(c), "ideal_s": float(ideal[s]),
                        "ratio": c / ideal[s]})
    return out


def test_intervals_and_comparisons_of_bench_runs() -> None:
    runs = _runs(12)
    aggs = add_intervals(aggregate(runs), runs, n_boot=500)
    for agg in aggs:
        lo, hi = agg["ratio_ci95"]
        assert lo <= agg["ratio"] <= hi
    # order of the runs does not matter (scenarios are sorted before resampling)
    again = add_intervals(aggregate(runs[::-1]), runs[::-1], n_boot=500)
    assert [a["ratio_ci95"] for a in again] == [a["ratio_ci95"] for a in aggs]
    (row,) = compare(runs, ("lookahead", None), ("hybrid", 4), n_boot=500)
    assert row["scenarios"] == 12 and row["diff"] > 0 and row["diff_ci95"][0] > 0
    assert row["wins_a"] + row["ties"] + row["wins_b"] == 12 and row["wins_b"] == 0
    (same,) = compare(runs, ("lookahead", 4), ("hybrid", 0), n_boot=500)
    assert same["diff"] == 0 and same["diff_ci95"] == [0.0, 0.0] and same["ties"] == 12
    with pytest.raises(ValueError, match="horizons"):
        compare(runs, ("lookahead", None), ("hybrid", None))
    with pytest.raises(ValueError, match="did not run"):
        compare(runs, ("lookahead", None), ("mid_point", None))


def test_labels() -> None:
    assert parse_label("lookahead") == ("lookahead", None)
    assert parse_label("hybrid:4") == ("hybrid", 4)
    assert parse_label("hybrid F4") == ("hybrid", 4)
    assert parse_label("nearest_point_F2") == ("nearest_point", 2)
    with pytest.raises(ValueError):
        parse_label("hybrid:x")


def test_markdown_tables_carry_the_intervals() -> None:
    from companion.bench.relay_report import markdown

    runs = _runs(12)
    aggs = add_intervals(aggregate(runs), runs, n_boot=500)
    rows = compare(runs, ("lookahead", None), ("hybrid", 4), n_boot=500)
    md = markdown(aggs, rows).splitlines()
    look = next(ln for ln in md if ln.startswith("| lookahead |"))
    agg = next(a for a in aggs if a["algorithm"] == "lookahead")
    lo, hi = agg["ratio_ci95"]
    assert f"{100 * agg['ratio']:.2f} [{100 * lo:.2f}, {100 * hi:.2f}]" in look
    cmp_line = next(ln for ln in md if ln.startswith("| lookahead - hybrid F4 | multi |"))
    assert f"{100 * rows[0]['diff']:+.2f}" in cmp_line and "/0 |" in cmp_line
