"""Tables (rich) and plots (matplotlib, Agg) of ``companion bench relay`` results.

* :func:`minutes_tables` - connected minutes per scenario and algorithm, one table per mode and range, with
  the ideal-relay minutes first (the layout of thesis Tables 5.1-5.3).
* :func:`ratio_tables` - sum connected / sum ideal in percent per algorithm and range (Tables 5.4-5.5,
  Figures 5.26-5.27), with the 95 % bootstrap interval when the aggregates carry one.
* :func:`comparison_table` - paired comparisons of two algorithms on the same scenarios.
* :func:`save_plots` - the trajectories of one scenario (Figure 5.14), ratio bars per range, and the box
  plot of the per-scenario ratios (Figure 5.28).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from rich.table import Table


def label(algorithm: str, horizon: int) -> str:
    """Column label of one algorithm and horizon, e.g. ``hybrid F4``; the baseline and lookahead bare."""
    if algorithm in ("center_of_mass", "lookahead"):
        return algorithm
    return f"{algorithm} F{horizon}"


def _labels(runs: Sequence[dict[str, Any]], mode: str) -> list[tuple[str, int]]:
    order = ("center_of_mass", "single_hop", "nearest_point", "mid_point", "hybrid", "lookahead")
    keys = {(r["algorithm"], r["horizon_steps"]) for r in runs if r["mode"] == mode}
    return sorted(keys, key=lambda k: (order.index(k[0]) if k[0] in order else 99, k[0], k[1]))


def _ranges(runs: Sequence[dict[str, Any]], mode: str) -> list[float]:
    return sorted({r["range_km"] for r in runs if r["mode"] == mode})


def _modes(runs: Sequence[dict[str, Any]]) -> list[str]:
    return [m for m in ("single", "multi") if any(r["mode"] == m for r in runs)]


def _km(x: float) -> str:
    return f"{x:g} km"


def minutes_tables(runs: Sequence[dict[str, Any]]) -> list[Table]:
    """One rich table per (mode, range): rows = scenarios, columns = ideal then each algorithm (minutes)."""
    tables = []
    for mode in _modes(runs):
        labels = _labels(runs, mode)
        for rng in _ranges(runs, mode):
            sel = [r for r in runs if r["mode"] == mode and r["range_km"] == rng]
            t = Table(title=f"Connected minutes, {mode}-hop, R = {_km(rng)}")
            t.add_column("scenario", justify="right")
            t.add_column("ideal", justify="right")
            for a, h in labels:
                t.add_column(label(a, h), justify="right")
            for sc in sorted({r["scenario"] for r in sel}):
                row = {(r["algorithm"], r["horizon_steps"]): r for r in sel if r["scenario"] == sc}
                ideal = next(iter(row.values()))["ideal_s"] / 60.0
                cells = [f"{row[k]['connected_s'] / 60.0:.1f}" if k in row else "" for k in labels]
                t.add_row(str(sc), f"{ideal:.1f}", *cells)
            tables.append(t)
    return tables


def ratio_tables(aggregates: Sequence[dict[str, Any]]) -> list[Table]:
    """Per mode: percent of the ideal-relay time (sum connected / sum ideal) per algorithm and range."""
    tables = []
    for mode in _modes(aggregates):
        sel = [a for a in aggregates if a["mode"] == mode]
        ranges = _ranges(sel, mode)
        with_ci = any(a.get("ratio_ci95") for a in sel)
        t = Table(title=f"Connected / ideal (%), {mode}-hop: sum over scenarios "
                        + ("[95 % CI, bootstrap over scenarios]" if with_ci else "(min per scenario)"))
        t.add_column("algorithm")
        for rng in ranges:
            t.add_column(_km(rng), justify="right")
        for a, h in _labels(sel, mode):
            cells = []
            for rng in ranges:
                agg = next((x for x in sel if x["algorithm"] == a and x["horizon_steps"] == h
                            and x["range_km"] == rng), None)
                if agg is None or agg["ratio"] is None:
                    cells.append("")
                else:
                    ci = agg.get("ratio_ci95")
                    cells.append(f"{100 * agg['ratio']:.2f} [{100 * ci[0]:.2f}, {100 * ci[1]:.2f}]" if ci
                                 else f"{100 * agg['ratio']:.2f} ({100 * agg['ratio_min']:.1f})")
            t.add_row(label(a, h), *cells)
        tables.append(t)
    return tables


def comparison_table(rows: Sequence[dict[str, Any]]) -> Table:
    """Paired comparisons (:func:`companion.bench.stats.compare`): difference of pooled ratios in points of
    percent with its 95 % CI, per-scenario wins / ties / losses and the sign test."""
    t = Table(title="Paired comparison on the same scenarios: A - B in points of % [95 % bootstrap CI]; "
                    "scenarios A wins / ties / B wins, sign test p")
    for name in ("A vs B", "mode", "range", "n", "A %", "B %", "A - B", "95 % CI", "W/T/L", "p"):
        t.add_column(name, justify="left" if name in ("A vs B", "mode") else "right")
    for r in rows:
        ci = r["diff_ci95"]
        t.add_row(f"{label(r['a']['algorithm'], r['a']['horizon_steps'])} vs "
                  f"{label(r['b']['algorithm'], r['b']['horizon_steps'])}", r["mode"], _km(r["range_km"]),
                  str(r["scenarios"]), _pct(r["ratio_a"]), _pct(r["ratio_b"]),
                  "" if r["diff"] is None else f"{100 * r['diff']:+.2f}",
                  f"[{100 * ci[0]:+.2f}, {100 * ci[1]:+.2f}]" if ci else "",
                  f"{r['wins_a']}/{r['ties']}/{r['wins_b']}", f"{r['sign_test_p']:.2g}")
    return t


def markdown(aggregates: Sequence[dict[str, Any]], comparisons: Sequence[dict[str, Any]]) -> str:
    """The ratio tables (pooled %, [95 % CI]) and the paired comparisons as Markdown, for the README."""
    lines: list[str] = []
    for mode in _modes(aggregates):
        sel = [a for a in aggregates if a["mode"] == mode]
        ranges = _ranges(sel, mode)
        n = max(a["scenarios"] for a in sel)
        lines += [f"| {mode}-hop, {n} scenarios | " + " | ".join(_km(r) for r in ranges) + " |",
                  "| --- |" + " ---: |" * len(ranges)]
        for a, h in _labels(sel, mode):
            cells = []
            for rng in ranges:
                agg = next((x for x in sel if x["algorithm"] == a and x["horizon_steps"] == h
                            and x["range_km"] == rng), None)
                ci = agg.get("ratio_ci95") if agg else None
                cells.append("" if agg is None or agg["ratio"] is None else
                             f"{100 * agg['ratio']:.2f} [{100 * ci[0]:.2f}, {100 * ci[1]:.2f}]" if ci else
                             f"{100 * agg['ratio']:.2f}")
            lines.append(f"| {label(a, h)} | " + " | ".join(cells) + " |")
        lines.append("")
    if comparisons:
        lines += ["| A - B (points) | mode | " + " | ".join(_km(r) for r in
                                                      sorted({c["range_km"] for c in comparisons})) + " |"]
        rngs = sorted({c["range_km"] for c in comparisons})
        lines.append("| --- | --- |" + " ---: |" * len(rngs))
        pairs = dict.fromkeys((label(c["a"]["algorithm"], c["a"]["horizon_steps"]),
                               label(c["b"]["algorithm"], c["b"]["horizon_steps"]), c["mode"])
                              for c in comparisons)
        for a, b, mode in pairs:
            cells = []
            for rng in rngs:
                c = next((c for c in comparisons if c["mode"] == mode and c["range_km"] == rng
                          and label(c["a"]["algorithm"], c["a"]["horizon_steps"]) == a
                          and label(c["b"]["algorithm"], c["b"]["horizon_steps"]) == b), None)
                ci = c["diff_ci95"] if c else None
                cells.append("" if c is None or c["diff"] is None or ci is None else
                             f"{100 * c['diff']:+.2f} [{100 * ci[0]:+.2f}, {100 * ci[1]:+.2f}] "
                             f"{c['wins_a']}/{c['ties']}/{c['wins_b']}")
            lines.append(f"| {a} - {b} | {mode} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _pct(x: float | None) -> str:
    return "" if x is None else f"{100 * x:.2f}"


def save_plots(runs: Sequence[dict[str, Any]], aggregates: Sequence[dict[str, Any]],
               trackers: dict[str, list[list[float]]] | None, out_dir: str | Path) -> list[Path]:
    """Write the PNGs into ``out_dir`` (created); returns their paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths: list[Path] = []
    for mode in _modes(runs):
        labels = _labels(runs, mode)
        ranges = _ranges(runs, mode)
        names = [label(a, h) for a, h in labels]
        # trajectories of the one scenario whose relay paths were kept (Figure 5.14)
        kept = [r for r in runs if r["mode"] == mode and "trajectory_m" in r]
        if kept and trackers:
            cols = min(len(ranges), 2)
            rows = (len(ranges) + cols - 1) // cols
            fig, axes = plt.subplots(rows, cols, figsize=(6.5 * cols, 5.5 * rows), squeeze=False)
            for ax, rng in zip(axes.ravel(), ranges, strict=False):
                for name, xy in trackers.items():
                    a = np.asarray(xy) / 1000.0
                    ax.plot(a[:, 0], a[:, 1], color="0.6", lw=1.0)
                    ax.plot(a[-1, 0], a[-1, 1], "o", color="0.4", ms=3)
                    ax.annotate(name, a[-1], fontsize=7, color="0.3")
                for r in kept:
                    if r["range_km"] != rng:
                        continue
                    a = np.asarray(r["trajectory_m"]) / 1000.0
                    name = label(r["algorithm"], r["horizon_steps"])
                    ax.plot(a[:, 0], a[:, 1], lw=1.2, label=f"{name} ({100 * (r['ratio'] or 0):.1f} %)")
                ax.set_title(f"scenario {kept[0]['scenario']}, {mode}-hop, R = {_km(rng)}")
                ax.set_xlabel("east (km)")
                ax.set_ylabel("north (km)")
                ax.set_aspect("equal", adjustable="datalim")
                ax.legend(fontsize=7)
            for ax in axes.ravel()[len(ranges):]:
                ax.set_visible(False)
            fig.tight_layout()
            p = out / f"trajectories_{mode}.png"
            fig.savefig(p, dpi=110)
            plt.close(fig)
            paths.append(p)
        # ratio bars per range (Figures 5.26-5.27)
        sel = [a for a in aggregates if a["mode"] == mode]
        fig, ax = plt.subplots(figsize=(1.6 + 1.4 * len(ranges) * max(1, len(labels)) / 3, 4.5))
        width = 0.8 / max(1, len(labels))
        for i, (alg, h) in enumerate(labels):
            vals = []
            for rng in ranges:
                agg = next((x for x in sel if x["algorithm"] == alg and x["horizon_steps"] == h
                            and x["range_km"] == rng), None)
                vals.append(100 * agg["ratio"] if agg and agg["ratio"] is not None else 0.0)
            ax.bar(np.arange(len(ranges)) + (i - (len(labels) - 1) / 2) * width, vals, width, label=names[i])
        ax.set_xticks(np.arange(len(ranges)), [_km(r) for r in ranges])
        ax.set_ylabel("connected / ideal (%)")
        lo = min((100 * a["ratio"] for a in sel if a["ratio"] is not None), default=0.0)
        ax.set_ylim(max(0.0, lo - 5.0), 100.5)
        ax.set_title(f"{mode}-hop: sum of connected time over sum of ideal-relay time")
        ax.legend(fontsize=7, ncol=2)
        fig.tight_layout()
        p = out / f"ratios_{mode}.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        paths.append(p)
        # box plot of per-scenario ratios (Figure 5.28)
        fig, axes = plt.subplots(1, len(ranges), figsize=(3.2 * len(ranges) + 1, 4.5), squeeze=False)
        for ax, rng in zip(axes[0], ranges, strict=True):
            data = []
            for alg, h in labels:
                key = (mode, rng, alg, h)
                data.append([100 * r["ratio"] for r in runs if r["ratio"] is not None
                             and (r["mode"], r["range_km"], r["algorithm"], r["horizon_steps"]) == key])
            ax.boxplot(data, tick_labels=names)
            ax.set_title(f"R = {_km(rng)}")
            ax.tick_params(axis="x", labelrotation=60, labelsize=7)
            ax.set_ylabel("per-scenario connected / ideal (%)")
        fig.suptitle(f"{mode}-hop: per-scenario ratios")
        fig.tight_layout()
        p = out / f"boxplot_{mode}.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        paths.append(p)
    return paths
