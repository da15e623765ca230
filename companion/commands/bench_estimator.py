"""``companion bench estimator``: thesis 5.1's Monte Carlo RMSE study, printed, saved and plotted."""

from __future__ import annotations

import argparse
import json
import math
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

from companion.bench.executor import add_arguments as add_execution_arguments
from companion.errors import ParameterError

HELP = ("Monte Carlo RMSE of the tracker Kalman filters (thesis 5.1): position and velocity RMSE per "
        "tracker over time, against the raw GPS error")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--runs", metavar="N", type=int, default=100, help="Monte Carlo runs (default 100)")
    parser.add_argument("--scenario", metavar="K", type=int, default=0,
                        help="Chapter 5 scenario seed of the true tracks (default 0)")
    parser.add_argument("--tracks", metavar="FILE.csv", default=None,
                        help="use these tracks (t_s,vehicle,x_m,y_m) instead of a generated scenario")
    parser.add_argument("--seed", metavar="S", type=int, default=0,
                        help="measurement-noise seed; run r uses the stream (S, r) (default 0)")
    parser.add_argument("--duration", metavar="S", type=float, default=10260.0,
                        help="scenario length in seconds (default 10260 = 171 min)")
    parser.add_argument("--update-period", metavar="S", type=float, default=0.0,
                        help="accept at most one measurement per S seconds (default 0: every 2 s sample, as "
                             "section 5.1; the relay bench uses 30)")
    parser.add_argument("--noise-scale", metavar="LIST", default=None,
                        help="the thesis's 'hat' factor on every sigma; a comma list runs each (default the "
                             "estimator's 5; the thesis used 10)")
    parser.add_argument("--process-noise", choices=("cwna", "dwna"), default="cwna",
                        help="process-noise model (default cwna; dwna is the thesis's G G^T form)")
    parser.add_argument("--outliers", metavar="P", type=float, default=0.0,
                        help="probability of a position glitch per measurement (default 0)")
    parser.add_argument("--outlier-m", metavar="M", type=float, default=200.0,
                        help="size of a position glitch in metres (default 200)")
    parser.add_argument("--json", metavar="OUT", default="out/bench_estimator.json", help="results JSON")
    parser.add_argument("--plots", metavar="DIR", default="out/plots", help="directory for the PNG plots")
    parser.add_argument("--no-plots", action="store_true", help="do not draw plots")
    parser.add_argument("--workers", metavar="N", type=int, default=None,
                        help="local worker processes of the Dask LocalCluster (default every core; 1 = in "
                             "this process); ignored with --scheduler")
    add_execution_arguments(parser)


def _scales(text: str | None) -> list[float]:
    from companion.core.estimator import EstimatorConfig

    if text is None:
        return [EstimatorConfig().noise_scale]
    out: list[float] = []
    for part in text.split(","):
        try:
            v = float(part)
        except ValueError:
            raise ParameterError("--noise-scale", f"not a number: {part.strip()!r}") from None
        if not (math.isfinite(v) and v > 0):
            raise ParameterError("--noise-scale", f"must be finite and > 0, got {part.strip()}")
        out.append(v)
    return out


def _table(results: list[dict[str, Any]]) -> Any:
    from rich.table import Table

    t = Table(title="Estimator Monte Carlo: horizontal RMSE over time (mean / median / p95)")
    for col in ("scale", "tracker", "position (m)", "raw GPS (m)", "velocity (m/s)", "raw vel (m/s)", "NEES",
                "gate rej.", "re-init"):
        t.add_column(col, justify="right")
    for res in results:
        for tr in res["trackers"]:
            p, v, c = tr["pos_rmse_m"], tr["vel_rmse_mps"], tr["counts"]
            t.add_row(
                f"{res['noise_scale']:g}", tr["name"],
                f"{p['mean']:.2f} / {p['median']:.2f} / {p['p95']:.2f}", f"{tr['raw_pos_rmse_m']:.2f}",
                f"{v['mean']:.3f} / {v['median']:.3f} / {v['p95']:.3f}", f"{tr['raw_vel_rmse_mps']:.3f}",
                f"{tr['nees_mean']:.2f}", str(c.get("gate", 0)), str(c.get("reinit_count", 0)),
            )
    return t


def run(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TaskID, TextColumn, TimeElapsedColumn

    from companion.bench.estimator import (
        EstimatorBenchSpec,
        default_workers,
        monte_carlo,
        plot_results,
        summarize,
        time_updates,
        with_noise_scale,
    )
    from companion.bench.executor import from_args
    from companion.core.estimator import EstimatorConfig
    from companion.core.scenario import chapter5_scenario

    if args.scenario < 0:
        raise ParameterError("--scenario", f"must be >= 0, got {args.scenario}")
    execution = from_args(args, default_workers() if args.workers is None else args.workers)
    workers = execution.workers
    scales = _scales(args.noise_scale)
    base = EstimatorBenchSpec(
        runs=args.runs, seed=args.seed, update_period_s=args.update_period,
        estimator=EstimatorConfig(process_noise=args.process_noise),
        outlier_prob=args.outliers, outlier_m=args.outlier_m,
    )
    if args.tracks:
        from companion.tracks_io import load_tracks_csv

        tracks = load_tracks_csv(args.tracks)
        source = args.tracks
    else:
        if not (math.isfinite(args.duration) and args.duration >= 2.0):
            raise ParameterError("--duration", f"must be >= 2 s, got {args.duration}")
        tracks = chapter5_scenario(args.scenario, duration_s=args.duration)
        source = f"scenario {args.scenario}"
    json_path = Path(args.json)
    try:
        json_path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ParameterError("--json", f"cannot create {json_path.parent}: {exc.strerror or exc}") from exc

    console = Console(stderr=True)
    console.print(f"bench estimator: {source}, {tracks.n} trackers x {tracks.n_samples} samples, {args.runs} "
                  f"runs x noise scale {', '.join(f'{s:g}' for s in scales)}, update period "
                  f"{args.update_period:g} s, on {execution.scheduler or f'{workers} local worker(s)'}")
    start = time.perf_counter()
    results = []
    records = []
    with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                  console=console, transient=False) as progress:
        for scale in scales:
            spec = with_noise_scale(base, scale)
            task = progress.add_task(f"noise scale {scale:g}", total=spec.runs)

            def advance(k: int, task: TaskID = task) -> None:
                progress.advance(task, k)

            acc, record = monte_carlo(tracks, spec, execution, advance)
            records.append(record)
            results.append(summarize(tracks, spec, acc))
    wall_s = time.perf_counter() - start
    timing = time_updates(with_noise_scale(base, scales[0]).estimator)

    out = Console()
    if not out.is_terminal:  # files and pipes get the whole table, not 80 columns
        out = Console(width=140)
    out.print(_table(results))
    out.print(f"per update, one core: Kalman update {timing['filter_us_per_update']:.1f} us "
              f"({timing['msgs_per_s_filter']:,.0f} msg/s); decimated to 30 s at 5 Hz "
              f"{timing['decimated_us_per_msg']:.2f} us/msg ({timing['msgs_per_s_decimated']:,.0f} msg/s)")
    doc = {
        "bench": "estimator",
        "source": source,
        "scenario": None if args.tracks else args.scenario,
        "runs": args.runs,
        "seed": args.seed,
        "update_period_s": args.update_period,
        "step_s": tracks.step_s,
        "duration_s": tracks.duration_s,
        "gps_sigma_m": base.gps_sigma_m,
        "vel_sigma_mps": base.vel_sigma_mps,
        "outlier_prob": base.outlier_prob,
        "outlier_m": base.outlier_m,
        "workers": records[0]["n_workers"],
        "wall_s": wall_s,
        "execution": records[0] if len(records) == 1 else records,
        "timing": timing,
        "default_estimator": asdict(EstimatorConfig()),
        "results": results,
    }
    try:
        json_path.write_text(json.dumps(doc, indent=1) + "\n", encoding="utf-8")
    except OSError as exc:
        raise ParameterError("--json", f"cannot write {json_path}: {exc.strerror or exc}") from exc
    out.print(f"wrote {json_path} ({wall_s:.1f} s)")
    if not args.no_plots:
        for p in plot_results(tracks, results, args.plots):
            out.print(f"wrote {p}")
    return 0
