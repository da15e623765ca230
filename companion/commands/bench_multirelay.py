"""``companion bench relay --relays K --trackers N``: the k-relay, N-tracker bench (tables and JSON).

Reached from :mod:`companion.commands.bench_relay` when ``--relays`` is not 1 or ``--trackers`` is given;
the other options mean what they mean there (``--algorithm`` names k-relay planners when K >= 2).
"""

from __future__ import annotations

import argparse
import math
import os
import time
from pathlib import Path
from typing import Any

from companion.errors import ParameterError

MAX_TRACKERS = 12
#: Seconds between the partial JSONs a running sweep writes (``complete: false``).
CHECKPOINT_S = 60.0


def check_fleet(args: argparse.Namespace) -> tuple[int, int | None]:
    """``--relays`` in 1..3 and ``--trackers`` in 1..12 (or None: 3, or the --tracks file's count)."""
    from companion.core.multirelay import MAX_RELAYS, check_target_margin

    k = args.relays
    if not (isinstance(k, int) and 1 <= k <= MAX_RELAYS):
        raise ParameterError("--relays", f"the bench flies 1..{MAX_RELAYS} relays, got {k}")
    n = args.trackers
    if n is not None and not 1 <= n <= MAX_TRACKERS:
        raise ParameterError(
            "--trackers", f"the scenario generator makes 1..{MAX_TRACKERS} trackers, got {n}"
        )
    if args.clairvoyant and k != 1:
        raise ParameterError("--clairvoyant", f"the clairvoyant relay is one relay; got --relays {k}")
    if args.compare:
        raise ParameterError("--relays/--trackers", "--compare is for the single-relay bench")
    check_target_margin(args.joint_target_margin, "--joint-target-margin")
    return k, n


def run_multi(args: argparse.Namespace) -> int:
    from rich.console import Console

    from companion.bench import executor
    from companion.bench.multirelay import DEFAULT_MULTI, KTask, aggregate_k, run_k_tasks
    from companion.bench.relay import RunSpec, run_specs
    from companion.commands.bench_relay_settings import bench_settings, write_json
    from companion.core.multirelay.planner import MULTI_PLANNERS

    k, n = check_fleet(args)
    if args.from_json:
        from companion.commands.bench_multirelay_report import report_files

        return report_files(args, k, n)
    chosen = args.algorithm
    if k >= 2:
        for a in chosen or []:
            if a not in MULTI_PLANNERS:
                raise ParameterError(
                    "--algorithm",
                    f"unknown k-relay algorithm {a!r}; expected one of {', '.join(MULTI_PLANNERS)}",
                )
        args.algorithm = None  # the single-relay names are checked by bench_settings
    settings, scenarios, ranges, modes, algorithms, horizons = bench_settings(args)
    args.algorithm = chosen
    if settings.tracks_path is not None:
        from companion.tracks_io import load_tracks_csv

        in_file = len(load_tracks_csv(settings.tracks_path).names)
        if n is not None and n != in_file:
            raise ParameterError("--trackers", f"{args.tracks} has {in_file} trackers, not {n}")
        n = in_file
    n = 3 if n is None else n
    if k >= 2:
        names = list(dict.fromkeys(chosen or DEFAULT_MULTI))
        specs = {
            m: tuple(RunSpec(a, settings.lookahead_horizon if a != "kmeans" else 0) for a in names)
            for m in modes
        }
    else:
        specs = {m: run_specs(algorithms[m], horizons, settings.lookahead_horizon) for m in modes}
    execution = executor.from_args(args, args.workers or os.cpu_count() or 1)
    tasks = [
        KTask(sc, rng, mode, k, n, specs[mode], settings, clairvoyant=args.clairvoyant,
              joint_programme=args.joint_programme, joint_pair_far=args.joint_pair_far,
              joint_target_margin=args.joint_target_margin)
        for sc in scenarios
        for mode in modes
        for rng in ranges
    ]
    console = Console() if Console().is_terminal else Console(width=160)
    n_runs = sum(len(t.runs) + t.clairvoyant for t in tasks)
    console.print(
        f"bench relay: {k} relay(s), {n} trackers, {len(scenarios)} scenario(s) x {len(ranges)} "
        f"range(s) x modes {modes}: {n_runs} runs"
    )
    saved = {
        "relays": k,
        "trackers": n,
        "scenarios": scenarios,
        "ranges_km": ranges,
        "modes": modes,
        "algorithms": {m: [s.algorithm for s in specs[m]] for m in modes},
        "clairvoyant": args.clairvoyant,
        "lookahead_horizon": settings.lookahead_horizon,
        "lookahead_s": settings.lookahead.lookahead_s,
        "lookahead_far_s": settings.lookahead.far_s,
        "joint_programme": args.joint_programme,
        "joint_pair_far": args.joint_pair_far,
        "joint_target_margin": args.joint_target_margin,
        "step_s": settings.control_set.step_s,
        "speeds_mps": list(settings.control_set.speeds_mps),
        "heading_changes_deg": [math.degrees(a) for a in settings.control_set.yaw_changes_rad],
        "tracks": settings.tracks_path,
        "duration_s": settings.duration_s,
        "noise_run": settings.measurement_run,
        "relay_start": "every relay at the trackers' true centroid at t0, yaws 2 pi r / k, middle speed",
    }
    write_json(Path(args.json), {"settings": saved, "complete": False, "runs": []})
    t0 = time.perf_counter()
    finished: list[dict[str, Any]] = []
    last = [time.monotonic()]

    def done(task: KTask, runs: list[dict[str, Any]]) -> None:
        console.print(
            f"  scenario {task.scenario} {task.mode} {task.range_km:g} km: "
            + ", ".join(f"{r['algorithm']} {100 * (r['ratio'] or 0):.1f} %" for r in runs)
        )
        finished.extend(runs)
        if time.monotonic() - last[0] >= CHECKPOINT_S:  # a sweep stopped midway keeps its finished runs
            last[0] = time.monotonic()
            write_json(Path(args.json), {"settings": saved, "complete": False, "runs": finished})

    runs, record = run_k_tasks(tasks, execution, done)
    wall = time.perf_counter() - t0
    aggregates = aggregate_k(runs)
    from companion.commands.bench_multirelay_report import print_tables

    print_tables(console, aggregates, k, n, len(scenarios))
    cpu = sum(r["cpu_s"] for r in runs)
    console.print(f"wall {wall:.1f} s on {record['n_workers']} worker(s); CPU sum of the runs {cpu:.1f} s")
    doc = {
        "settings": saved,
        "complete": True,
        "execution": record,
        "timing": {"wall_s": wall, "cpu_s_sum": cpu},
        "runs": runs,
        "aggregates": aggregates,
    }
    write_json(Path(args.json), doc)
    console.print(f"wrote {args.json}")
    return 0
