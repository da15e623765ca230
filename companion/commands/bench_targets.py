"""`companion bench targets`: thesis section 3.3.2 (Table 3.4), targets tracked per update and on average."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from statistics import mean, median, pstdev
from typing import Any

from companion.bench.executor import add_arguments as add_execution_arguments
from companion.errors import ParameterError

HELP = "target-tracking ILP every 10 min for 8 h (thesis 3.3.2): targets tracked, solve times, plots"
THESIS_AVG = 8.62


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--seed", type=int, default=0, help="first seed (default 0)")
    p.add_argument(
        "--seeds", type=int, default=5, help="number of seeds averaged: seed, seed+1, ... (default 5)"
    )
    p.add_argument("--hours", type=float, default=8.0, help="simulated hours (default 8)")
    p.add_argument(
        "--mode",
        choices=("fly", "teleport", "both"),
        default="both",
        help="fly: reach rule + real flight (default runs both)",
    )
    p.add_argument("--hops", type=int, default=3, help="hop limit between any two trackers (default 3)")
    p.add_argument("--solver", choices=("cbc", "highs"), default="cbc")
    p.add_argument("--time-limit-s", type=float, default=60.0, help="per solve (default 60)")
    p.add_argument("--out", type=Path, default=Path("out/bench_targets"), help="directory for PNG/JSON")
    p.add_argument("--json", type=Path, help="results JSON (default OUT/targets.json)")
    p.add_argument("--no-plots", action="store_true")
    p.add_argument("--workers", metavar="N", type=int, default=1,
                   help="local worker processes of a Dask LocalCluster, one (mode, seed) run each at a time "
                        "(default 1: in this process, solve times undisturbed); ignored with --scheduler")
    add_execution_arguments(p)


def _check(args: argparse.Namespace) -> None:
    if args.seeds < 1:
        raise ParameterError("--seeds", f"must be >= 1, got {args.seeds}")
    if not (math.isfinite(args.hours) and args.hours > 0):
        raise ParameterError("--hours", f"must be > 0, got {args.hours:g}")
    if args.hops < 1:
        raise ParameterError("--hops", f"the hop limit must be >= 1, got {args.hops}")
    if not (math.isfinite(args.time_limit_s) and args.time_limit_s > 0):
        raise ParameterError("--time-limit-s", f"must be > 0, got {args.time_limit_s:g}")


def run(args: argparse.Namespace) -> int:
    from functools import partial

    from rich.console import Console
    from rich.progress import Progress

    from companion.bench.executor import from_args, map_chunks
    from companion.bench.targets import TargetsBench, run_item
    from companion.ilp.solve import SolverOptions, make_solver

    _check(args)
    execution = from_args(args, args.workers)
    solver = SolverOptions(args.solver, args.time_limit_s)
    make_solver(solver)
    bench = TargetsBench(hours=args.hours, hops=args.hops)
    modes = ("fly", "teleport") if args.mode == "both" else (args.mode,)
    seeds = [args.seed + i for i in range(args.seeds)]
    console = Console()
    items = [(mode, s) for mode in modes for s in seeds]
    with Progress(console=console, transient=True) as progress:
        task = progress.add_task(f"tracking ({bench.n_updates} updates per run)", total=len(items))

        def done(i: int, _run: dict[str, Any]) -> None:
            progress.update(task, advance=1, description=f"{items[i][0]:8s} seed {items[i][1]} done")

        runs, record = map_chunks(partial(run_item, bench, solver), items, execution, done, max_chunk=1)
    summary = _summary(runs, modes, seeds)
    primary = runs[0]
    _print(console, primary, runs, summary)
    if not args.no_plots:
        summary["png"] = _plots(bench, primary, args.out)
    out = args.json or args.out / "targets.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    payload = {
        "seed": primary["seed"],
        "mode": primary["mode"],
        "avg_targets_tracked": primary["avg_targets_tracked"],
        "updates": primary["updates"],
        "summary": summary,
        "runs": runs,
        "execution": record,
    }
    out.write_text(json.dumps(payload, indent=2, default=float))
    console.print(f"results: {out}")
    return 0


def _summary(runs: list[dict[str, Any]], modes: tuple[str, ...], seeds: list[int]) -> dict[str, Any]:
    out: dict[str, Any] = {"thesis_avg_targets_tracked": THESIS_AVG, "seeds": seeds}
    for mode in modes:
        rs = [r for r in runs if r["mode"] == mode]
        avgs = [r["avg_targets_tracked"] for r in rs]
        times = [u["solve_s"] for r in rs for u in r["updates"] if not (mode == "teleport" and u["k"] == 0)]
        out[mode] = {
            "avg_targets_tracked_first_seed": avgs[0],
            "avg_targets_tracked_mean": mean(avgs),
            "avg_targets_tracked_sd": pstdev(avgs),
            "median_update_solve_s": median(times) if times else None,
            "max_update_solve_s": max(times) if times else None,
            "fraction_optimal": mean(1.0 if u["optimal"] else 0.0 for r in rs for u in r["updates"]),
        }
        if mode == "fly":
            out[mode]["time_avg_targets_tracked_mean"] = mean(r["time_avg_targets_tracked"] for r in rs)
            out[mode]["connected_fraction_mean"] = mean(r["connected_fraction"] for r in rs)
            out[mode]["reach_relaxed_updates"] = sum(r["n_reach_relaxed"] for r in rs)
    return out


def _print(
    console: Any, primary: dict[str, Any], runs: list[dict[str, Any]], summary: dict[str, Any]
) -> None:
    from rich.table import Table

    t = Table(title=f"updates, seed {primary['seed']}, mode {primary['mode']}")
    for c in ("k", "t (min)", "tracked", "planned", "solve s", "optimal", "cells"):
        t.add_column(c, justify="right")
    for u in primary["updates"]:
        t.add_row(
            str(u["k"]),
            f"{u['t_s'] / 60:.0f}",
            str(u["targets_tracked"]),
            str(u["planned_targets"]),
            f"{u['solve_s']:.2f}",
            str(u["optimal"]),
            " ".join(map(str, u["cells"])),
        )
    console.print(t)
    t = Table(title="runs")
    for c in (
        "mode",
        "seed",
        "avg tracked",
        "time-avg",
        "connected",
        "median solve s",
        "max solve s",
        "all optimal",
    ):
        t.add_column(c, justify="right")
    for r in runs:
        ta = r.get("time_avg_targets_tracked")
        cf = r.get("connected_fraction")
        t.add_row(
            r["mode"],
            str(r["seed"]),
            f"{r['avg_targets_tracked']:.2f}",
            "-" if ta is None else f"{ta:.2f}",
            "-" if cf is None else f"{100 * cf:.0f} %",
            f"{r['median_solve_s']:.2f}",
            f"{r['max_solve_s']:.2f}",
            str(r["all_optimal"]),
        )
    console.print(t)
    for mode in ("teleport", "fly"):
        if mode in summary:
            m = summary[mode]
            console.print(
                f"{mode}: avg targets tracked {m['avg_targets_tracked_first_seed']:.2f} "
                f"(seed {summary['seeds'][0]}), "
                f"{m['avg_targets_tracked_mean']:.2f} +- {m['avg_targets_tracked_sd']:.2f} over "
                f"{len(summary['seeds'])} seeds; thesis {THESIS_AVG} of 10; median update solve "
                f"{m['median_update_solve_s']:.2f} s"
            )


def _plots(bench: Any, run: dict[str, Any], out: Path) -> list[str]:
    import numpy as np

    from companion.bench.coverage_plots import plot_snapshots, plot_target_tracks
    from companion.ilp.problem import CoverageProblem
    from companion.ilp.solve import SolverOptions
    from companion.ilp.tracking import TargetTasker

    tracks = bench.target_tracks(run["seed"])
    files = [
        str(
            plot_target_tracks(
                tracks.pos_m,
                bench.width_km * 1e3,
                bench.length_km * 1e3,
                out / f"targets_seed{run['seed']}.png",
            )
        )
    ]
    geometry = TargetTasker(bench.tasker_config(SolverOptions(), teleport=True)).geometry
    problem = CoverageProblem(geometry, bench.trackers, bench.hops)
    per = round(bench.period_s / bench.sample_s)
    frames = []
    for hour in range(int(bench.hours) + 1):
        k = min(round(hour * 3600 / bench.period_s), len(run["updates"]) - 1)
        u = run["updates"][k]
        frames.append(
            {
                "cells": u["cells"],
                "drones_xy_m": np.array(run["tracker_positions_km"][k]) * 1e3,
                "targets_xy_m": tracks.pos_m[:, min(k * per, tracks.n_samples - 1)],
                "title": f"t = {u['t_s'] / 3600:.0f} h: {u['targets_tracked']} tracked ({run['mode']})",
            }
        )
    files.append(str(plot_snapshots(problem, frames, out / f"hourly_{run['mode']}_seed{run['seed']}.png")))
    return files
