"""``companion bench relay``: the thesis's Chapter 5 experiment (or --tracks), tables, JSON and plots."""

from __future__ import annotations

import argparse
import json
import math
import os
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from companion.bench.executor import add_arguments as add_execution_arguments
from companion.commands.bench_relay_settings import DEFAULT_RANGES, bench_settings, write_json
from companion.core.multirelay import TARGET_MARGIN
from companion.errors import ParameterError

if TYPE_CHECKING:
    from companion.bench.relay import BenchSettings
    from companion.core.planner import Mode

HELP = ("Relay planners on the Chapter 5 scenarios (or --tracks): connected time vs the ideal relay, per "
        "scenario, range, mode, algorithm and horizon")

def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--tracks", metavar="FILE.csv",
                        help="replay these tracker trajectories (t_s,vehicle,x_m,y_m) instead of generated "
                             "ones; --scenarios then selects measurement-noise seeds (default 0)")
    parser.add_argument("--scenarios", metavar="LIST", default=None,
                        help="scenario seeds, ranges and lists like 0-4,7 (default 0-19)")
    parser.add_argument("--ranges", metavar="KM", action="append", default=None,
                        help=f"radio ranges in km, comma list, repeatable (default {DEFAULT_RANGES})")
    parser.add_argument("--mode", choices=("single", "multi"), default=None,
                        help="single- or multi-hop (default both)")
    parser.add_argument("--algorithm", metavar="NAME", action="append", default=None,
                        help="planner, repeatable (default every one that applies to the mode)")
    parser.add_argument("--horizon", metavar="STEPS", action="append", default=None,
                        help="horizon F of the thesis planners, repeatable or a comma list (default 0,4)")
    parser.add_argument("--lookahead-horizon", metavar="STEPS", type=int, default=4,
                        help="tactical horizon of the lookahead planner (default 4)")
    parser.add_argument("--lookahead-s", metavar="S", type=float, default=600.0,
                        help="how far the lookahead planner looks ahead, seconds (default 600)")
    parser.add_argument("--lookahead-endgame", action=argparse.BooleanOptionalAction, default=True,
                        help="the lookahead's end game (multi-hop: its programme drops the weakest-link "
                             "hedge once the whole network is predicted to run out; see "
                             "LookaheadSettings.endgame; default on)")
    parser.add_argument("--joint-programme", action=argparse.BooleanOptionalAction, default=True,
                        help="--relays 2-3, multi-hop: the joint planner refines its targets by each relay's "
                             "own lookahead programme (MultiPlannerConfig.programme; default on)")
    parser.add_argument("--joint-pair-far", action=argparse.BooleanOptionalAction, default=True,
                        help="--relays 2, multi-hop: the joint planner's pick of targets also counts the "
                             "pair's joint programme past the window (MultiPlannerConfig.pair_far; "
                             "default on)")
    parser.add_argument("--joint-target-margin", metavar="M", type=float, default=TARGET_MARGIN,
                        help="--relays 2-3: the fraction of the range the joint planner's targets keep in "
                             "hand beyond the lookahead's uncertainty (MultiPlannerConfig.target_margin, "
                             f"[0, 1); default {TARGET_MARGIN})")
    parser.add_argument("--lookahead-far", metavar="S", type=float, default=1200.0,
                        help="how far past --lookahead-s the lookahead's far programme looks, seconds "
                             "(a coarse grid of 2 minute steps; 0: off; default 1200)")
    parser.add_argument("--speeds", metavar="MPS", default="20,30,40",
                        help="relay speeds per step, m/s (default 20,30,40)")
    parser.add_argument("--heading-changes", metavar="DEG", default="-30,0,30",
                        help="relay heading changes per step, degrees (default -30,0,30)")
    parser.add_argument("--step", metavar="S", type=float, default=2.0, help="planning step, s (default 2)")
    parser.add_argument("--update-period", metavar="S", type=float, default=30.0,
                        help="estimate refresh period, s (default 30)")
    parser.add_argument("--duration", metavar="S", type=float, default=None,
                        help="scenario length in seconds (default the thesis's 10260 = 171 min; a shorter "
                             "run is the first S seconds of the full one, noise included)")
    parser.add_argument("--noise-run", metavar="N", type=int, default=0,
                        help="the measurement-noise draw of every scenario (default 0, the published "
                             "tables'); other draws of the same tracks, to average a planner change over")
    parser.add_argument("--json", metavar="OUT", default="out/bench_relay.json", help="results JSON")
    parser.add_argument("--plots", metavar="DIR", default="out/plots", help="directory for the PNG plots")
    parser.add_argument("--no-plots", action="store_true", help="do not draw plots")
    parser.add_argument("--workers", metavar="N", type=int, default=None,
                        help="local worker processes of the Dask LocalCluster (default every core; 1 = in "
                             "this process); ignored with --scheduler")
    add_execution_arguments(parser)
    parser.add_argument("--compare", metavar=("A", "B"), nargs=2, action="append", default=None,
                        help="paired comparison of two planners on the same scenarios, e.g. --compare "
                             "lookahead hybrid:4 (repeatable)")
    parser.add_argument("--bootstrap", metavar="N", type=int, default=2000,
                        help="bootstrap resamples over scenarios for the 95 %% intervals (default 2000)")
    parser.add_argument("--ci-seed", metavar="SEED", type=int, default=0,
                        help="seed of the bootstrap resamples (default 0)")
    parser.add_argument("--markdown", metavar="FILE.md", default=None,
                        help="also write the ratio tables (with intervals) and comparisons as Markdown")
    parser.add_argument("--from-json", metavar="FILE", action="append", default=None,
                        help="do not run: report (tables, intervals, comparisons) the runs of these JSON "
                             "results of earlier bench relay runs, merged (repeatable; k-relay files: "
                             "tables, pooled over the files' scenarios and noise draws)")
    parser.add_argument("--relays", metavar="K", type=int, default=1,
                        help="relays flown together, 1..3 (default 1; K >= 2 runs the k-relay planners: "
                             "joint, independent, kmeans)")
    parser.add_argument("--trackers", metavar="N", type=int, default=None,
                        help="trackers of the generated scenarios, 1..12 (default 3, the thesis's)")
    parser.add_argument("--clairvoyant", action="store_true",
                        help="one relay: also fly the clairvoyant relay, the best path on a 60 s grid of a "
                             "relay that knows the trackers' true future and flies at most the fastest "
                             "speed (how much of the ideal the speed limit leaves)")


def _pairs(args: argparse.Namespace, algorithms: dict[str, list[str]] | None
           ) -> list[tuple[tuple[str, int | None], tuple[str, int | None]]]:
    from companion.bench.stats import parse_label

    if args.bootstrap < 100:
        raise ParameterError("--bootstrap", f"must be >= 100 resamples, got {args.bootstrap}")
    pairs = []
    for a, b in args.compare or []:
        try:
            la, lb = parse_label(a), parse_label(b)
        except ValueError as exc:
            raise ParameterError("--compare", str(exc)) from None
        for alg, _ in (la, lb):
            if algorithms is not None and not any(alg in algs for algs in algorithms.values()):
                ran = ", ".join(sorted({x for v in algorithms.values() for x in v}))
                raise ParameterError("--compare", f"{alg!r} is not among the algorithms run ({ran})")
        pairs.append((la, lb))
    return pairs


#: Settings that must agree between pooled single-relay files (absent in both is agreement).
SAME_K1 = ("duration_s", "tracks", "step_s", "lookahead_s", "lookahead_far_s", "lookahead_horizon",
           "lookahead_endgame", "update_period_s", "speeds_mps", "heading_changes_deg")


def _load(paths: list[str]) -> tuple[dict[str, Any], list[dict[str, Any]], list[Any]]:
    """Settings of the first file, the runs of all (merged, one per key and noise draw; a scenario's draws
    pooled into one run, :func:`_pool_draws`), their execution records."""
    settings: dict[str, Any] = {}
    runs: dict[tuple[Any, ...], dict[str, Any]] = {}
    records = []
    for p in paths:
        try:
            doc = json.loads(Path(p).read_text())
            file_runs, saved = doc["runs"], doc.get("settings", {})
            draw = int(saved.get("noise_run", 0) or 0)
        except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
            raise ParameterError("--from-json", f"{p}: not a bench relay JSON ({exc})") from None
        if not settings:
            settings = saved
        for name in SAME_K1:
            if saved.get(name) != settings.get(name):
                raise ParameterError("--from-json", f"{p}: {name} {saved.get(name)!r}, an earlier file "
                                                    f"{settings.get(name)!r}")  # fmt: skip
        records.append({"file": p, "complete": doc.get("complete", True), "execution": doc.get("execution"),
                        "timing": doc.get("timing"), "noise_run": draw})
        for r in file_runs:
            key = (draw, r["scenario"], r["range_km"], r["mode"], r["algorithm"], r["horizon_steps"])
            old = runs.setdefault(key, r)
            if old["connected_s"] != r["connected_s"]:
                raise ParameterError("--from-json", f"{p}: run {key[1:]} (noise draw {draw}) differs from "
                                                    "an earlier file's")  # fmt: skip
    # a partial file (a sweep stopped midway) may hold some of a scenario's tasks: keep whole scenarios
    per: dict[tuple[int, int], int] = {}
    for draw, sc, *_ in runs:
        per[(draw, sc)] = per.get((draw, sc), 0) + 1
    full = max(per.values(), default=0)
    dropped = sorted(g for g, n in per.items() if n < full)
    kept = {k: r for k, r in runs.items() if k[:2] not in dropped}
    records.append({"dropped_incomplete_scenarios": [{"noise_run": d, "scenario": s} for d, s in dropped]})
    pooled = _pool_draws(kept)
    return settings, sorted(pooled, key=lambda r: (r["scenario"], r["mode"], r["range_km"])), records


def _pool_draws(runs: dict[tuple[Any, ...], dict[str, Any]]) -> list[dict[str, Any]]:
    """One run per scenario and cell: its noise draws' connected and ideal seconds summed (``noise_runs``
    lists them). A scenario's draws share its tracks, so the scenario stays the bootstrap's unit and the
    paired comparison's (the pooled ratio is the same either way)."""
    out: dict[tuple[Any, ...], dict[str, Any]] = {}
    for (draw, *cell), r in sorted(runs.items(), key=lambda kv: kv[0]):
        have = out.get(tuple(cell))
        if have is None:
            out[tuple(cell)] = {**r, "noise_runs": [draw]}
            continue
        have["connected_s"] += r["connected_s"]
        have["ideal_s"] += r["ideal_s"]
        have["noise_runs"].append(draw)
        have["ratio"] = have["connected_s"] / have["ideal_s"] if have["ideal_s"] > 0 else None
    return list(out.values())


def run(args: argparse.Namespace) -> int:
    from companion.commands.bench_multirelay_report import k_relay_files

    if args.relays != 1 or args.trackers is not None or args.clairvoyant or (
        args.from_json and k_relay_files(args.from_json)
    ):
        from companion.commands.bench_multirelay import run_multi

        return run_multi(args)
    from rich.console import Console

    from companion.bench.relay import aggregate, tracker_trajectories
    from companion.bench.relay_report import comparison_table, minutes_tables, ratio_tables, save_plots
    from companion.bench.stats import add_intervals, compare

    console = Console()
    if not console.is_terminal:  # files and pipes get whole tables, not 80 columns
        console = Console(width=160)
    t0 = time.perf_counter()
    if args.from_json:
        pairs = _pairs(args, None)
        saved, runs, sources = _load(args.from_json)
        doc: dict[str, Any] = {"settings": {**saved, "scenarios": sorted({r["scenario"] for r in runs})},
                               "sources": sources}
        settings = None
    else:
        settings, scenarios, ranges, modes, algorithms, horizons = bench_settings(args)
        pairs = _pairs(args, algorithms)
        write_json(Path(args.json), {"settings": "running"})  # an unwritable --json fails now, not after runs
        runs, doc = _execute(args, console, settings, scenarios, ranges, modes, algorithms, horizons)
        write_json(Path(args.json), {**doc, "runs": runs})  # the runs are safe before any reporting
    wall = time.perf_counter() - t0
    aggregates = add_intervals(aggregate(runs), runs, n_boot=args.bootstrap, seed=args.ci_seed)
    comparisons = []
    for a, b in pairs:
        try:
            comparisons += compare(runs, a, b, n_boot=args.bootstrap, seed=args.ci_seed)
        except ValueError as exc:
            raise ParameterError("--compare", str(exc)) from None
    n_scenarios = len({r["scenario"] for r in runs})
    if n_scenarios <= MAX_MINUTES_ROWS:
        for table in minutes_tables(runs):
            console.print(table)
    else:
        console.print(f"(connected-minutes tables skipped for {n_scenarios} > {MAX_MINUTES_ROWS} scenarios; "
                      "the JSON has every run)")
    for table in ratio_tables(aggregates):
        console.print(table)
    if comparisons:
        console.print(comparison_table(comparisons))
    bad = [r for r in runs if r["connected_s"] > r["ideal_s"]]
    if bad:  # impossible by construction; shout rather than hide it
        console.print(f"[red]{len(bad)} run(s) score above the ideal bound[/red]")
    if "timing" in doc:
        doc["timing"]["wall_s"] = wall
        _print_timing(console, doc["timing"], doc["execution"])
    plots: list[str] = []
    if not args.no_plots:
        trackers = tracker_trajectories(min(r["scenario"] for r in runs), settings) if settings else None
        plots = [str(p) for p in save_plots(runs, aggregates, trackers, args.plots)]
    out = Path(args.json)
    doc.update({"runs": runs, "aggregates": aggregates, "comparisons": comparisons,
                "intervals": {"method": "percentile bootstrap over scenarios of the pooled ratio",
                              "level": 0.95, "resamples": args.bootstrap, "seed": args.ci_seed},
                "plots": plots})
    write_json(out, doc)
    if args.markdown:
        from companion.bench.relay_report import markdown

        try:
            Path(args.markdown).write_text(markdown(aggregates, comparisons))
        except OSError as exc:
            raise ParameterError("--markdown", f"cannot write {args.markdown}: {exc.strerror}") from exc
    console.print(f"wrote {out}" + (f" and {len(plots)} plots in {args.plots}" if plots else ""))
    return 0


MAX_MINUTES_ROWS = 30
#: Seconds between the partial JSONs a running sweep writes (``complete: false``).
CHECKPOINT_S = 60.0


def _execute(args: argparse.Namespace, console: Any, settings: BenchSettings, scenarios: list[int],
             ranges: list[float], modes: list[Mode], algorithms: dict[str, list[str]],
             horizons: list[int]) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from companion.bench import executor
    from companion.bench.relay import Task, run_specs, run_tasks

    execution = executor.from_args(args, args.workers or os.cpu_count() or 1)
    specs = {mode: run_specs(algorithms[mode], horizons, settings.lookahead_horizon) for mode in modes}
    # scenario-major: a worker makes a scenario's estimator views once (cached) for all its tasks
    tasks = [Task(sc, rng, mode, specs[mode], settings, keep_trajectory=(sc == scenarios[0]))
             for sc in scenarios for mode in modes for rng in ranges]
    n_runs = sum(len(t.runs) for t in tasks)
    where = execution.scheduler or f"{execution.workers} local worker(s)"
    console.print(f"bench relay: {len(scenarios)} scenario(s) x {len(ranges)} range(s) x modes {modes}: "
                  f"{n_runs} runs on {where}")
    saved: dict[str, Any] = {
        "scenarios": scenarios, "ranges_km": ranges, "modes": modes, "algorithms": algorithms,
        "horizons": horizons, "lookahead_horizon": settings.lookahead_horizon,
        "lookahead_s": settings.lookahead.lookahead_s, "lookahead_endgame": settings.lookahead.endgame,
        "lookahead_far_s": settings.lookahead.far_s,
        "update_period_s": settings.update_period_s,
        "speeds_mps": list(settings.control_set.speeds_mps),
        "heading_changes_deg": [math.degrees(a) for a in settings.control_set.yaw_changes_rad],
        "step_s": settings.control_set.step_s, "tracks": settings.tracks_path,
        "duration_s": settings.duration_s, "noise_run": settings.measurement_run,
        "relay_start": "centroid of the trackers' true positions at t0, yaw 0 (east), middle speed",
    }
    finished: list[dict[str, Any]] = []
    last = [time.monotonic()]
    t0 = time.perf_counter()
    with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                  console=console, transient=False) as progress:
        bar = progress.add_task("runs", total=n_runs)

        def done(task: Task, runs: list[dict[str, Any]]) -> None:
            progress.update(bar, advance=len(runs),
                            description=f"scenario {task.scenario} {task.mode} {task.range_km:g} km")
            finished.extend(runs)
            if time.monotonic() - last[0] >= CHECKPOINT_S:  # a sweep stopped midway keeps its finished runs
                last[0] = time.monotonic()
                write_json(Path(args.json), {"settings": saved, "complete": False, "runs": finished})

        runs, record = run_tasks(tasks, execution, done)
    wall = time.perf_counter() - t0
    run_sum = sum(r["runtime_s"] for r in runs)
    cpu = sum(r["cpu_s"] for r in runs)
    timing: dict[str, Any] = {"wall_s": wall, "run_wall_s": wall, "workers": record["n_workers"],
                              "runs": len(runs), "run_s_sum": run_sum, "cpu_s_sum": cpu}
    for alg in sorted({r["algorithm"] for r in runs}):
        for h in sorted({r["horizon_steps"] for r in runs if r["algorithm"] == alg}):
            sel = [r["cpu_s"] for r in runs if r["algorithm"] == alg and r["horizon_steps"] == h]
            timing[f"cpu_s_mean_{alg}_F{h}"] = sum(sel) / len(sel)
    doc: dict[str, Any] = {"settings": saved, "execution": record, "timing": timing, "complete": True}
    return runs, doc


def _print_timing(console: Any, timing: dict[str, Any], record: dict[str, Any]) -> None:
    per_run = ", ".join(f"{k[11:]} {v:.2f}" for k, v in timing.items() if k.startswith("cpu_s_mean_"))
    used = len({(w["host"], w["pid"]) for w in record["workers"]})
    console.print(f"wall {timing['run_wall_s']:.1f} s (cluster ready in {record['startup_s']:.1f} s) on "
                  f"{record['n_workers']} worker(s) of {record['scheduler']} ({used} ran chunks; "
                  f"{record['chunks']} chunks of <= "
                  f"{record['chunk_size']} scenario(s)); runs' wall sum {timing['run_s_sum']:.1f} s, CPU sum "
                  f"{timing['cpu_s_sum']:.1f} s (planning loops; estimator views once per scenario); "
                  f"CPU s/run: {per_run}")
