"""``companion bench planner``: per-cycle planning latency (median, p99) for 3, 6 and 10 trackers."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

from companion.errors import ParameterError

HELP = ("Planning latency per cycle (p50, p99) for 3, 6 and 10 trackers, single and multi-hop, thesis "
        "planners at F = 0 and 4 and the lookahead, on closed-loop realistic configurations")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--trackers", metavar="LIST", default="3,6,10", help="fleet sizes (default 3,6,10)")
    parser.add_argument("--mode", choices=("single", "multi"), default=None, help="default both")
    parser.add_argument("--algorithm", metavar="NAME", action="append", default=None,
                        help="only these planners (repeatable)")
    parser.add_argument("--cycles", metavar="N", type=int, default=600,
                        help="timed cycles per case (default 600)")
    parser.add_argument("--start", metavar="S", type=float, default=2400.0,
                        help="flight time at which timing starts, s (default 2400: trackers spread out)")
    parser.add_argument("--seed", metavar="N", type=int, default=0, help="scenario seed (default 0)")
    parser.add_argument("--relays", metavar="K", type=int, default=1,
                        help="relays planned together, 1..3 (default 1; K >= 2 times the k-relay planners)")
    parser.add_argument("--json", metavar="OUT", default="out/bench_planner.json", help="results JSON")


def run(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.table import Table

    from companion.bench.planner import default_cases, run_cases
    from companion.bench.relay import parse_numbers
    from companion.core.planner import PLANNERS

    try:
        sizes = tuple(int(x) for x in parse_numbers([args.trackers], integer=True))
    except ValueError as exc:
        raise ParameterError("--trackers", str(exc)) from None
    if not sizes or any(not 1 <= n <= 12 for n in sizes):
        raise ParameterError("--trackers", f"fleet sizes must be in [1, 12], got {args.trackers!r}")
    if args.cycles < 1:
        raise ParameterError("--cycles", f"must be >= 1, got {args.cycles}")
    if not (math.isfinite(args.start) and args.start >= 0):
        raise ParameterError("--start", f"must be finite and >= 0, got {args.start!r}")
    if args.seed < 0:
        raise ParameterError("--seed", f"must be >= 0, got {args.seed}")
    from companion.bench.planner import multi_cases
    from companion.core.multirelay import MAX_RELAYS
    from companion.core.multirelay.planner import MULTI_PLANNERS

    if not 1 <= args.relays <= MAX_RELAYS:
        raise ParameterError("--relays", f"the planners fly 1..{MAX_RELAYS} relays, got {args.relays}")
    known = PLANNERS if args.relays == 1 else MULTI_PLANNERS
    for a in args.algorithm or []:
        if a not in known:
            raise ParameterError("--algorithm", f"unknown algorithm {a!r} for {args.relays} relay(s); "
                                                f"expected one of {', '.join(known)}")
    all_cases = default_cases(sizes) if args.relays == 1 else multi_cases(sizes, args.relays)
    cases = [c for c in all_cases
             if (args.mode is None or c.mode == args.mode)
             and (not args.algorithm or c.algorithm in args.algorithm)]
    console = Console()
    console.print(f"bench planner: {len(cases)} cases x {args.cycles} cycles (one core, closed loop)")

    def done(case: Any, res: dict[str, Any]) -> None:
        console.print(f"  N={case.n_trackers} {case.mode:6} {case.algorithm:14} F{case.horizon_steps}: "
                      f"p50 {res['p50_ms']:.2f} ms, p99 {res['p99_ms']:.2f} ms"
                      + (f" (CPU p50 {res['cpu_p50_ms']:.2f} ms, p99 {res['cpu_p99_ms']:.2f} ms)"
                         if "cpu_p50_ms" in res else ""))

    results = run_cases(cases, args.cycles, args.start, args.seed, done)
    table = Table(title="Planning latency per cycle (ms): p50 / p99")
    table.add_column("planner")
    table.add_column("mode")
    for n in sizes:
        table.add_column(f"N = {n}", justify="right")
    keys = list(dict.fromkeys((r["algorithm"], r["horizon_steps"], r["mode"]) for r in results))
    for alg, h, mode in keys:
        cells = []
        for n in sizes:
            r = next((x for x in results if (x["algorithm"], x["horizon_steps"], x["mode"], x["n_trackers"])
                      == (alg, h, mode, n)), None)
            cells.append("" if r is None else f"{r['p50_ms']:.2f} / {r['p99_ms']:.2f}")
        table.add_row(f"{alg} F{h}", mode, *cells)
    console.print(table)
    out = Path(args.json)
    out.parent.mkdir(parents=True, exist_ok=True)
    settings = {"trackers": list(sizes), "relays": args.relays, "cycles": args.cycles, "start_s": args.start,
                "seed": args.seed}
    doc = {"settings": settings, "results": results}
    try:
        out.write_text(json.dumps(doc, indent=1))
    except OSError as exc:
        raise ParameterError("--json", f"cannot write {out}: {exc.strerror or exc}") from exc
    console.print(f"wrote {out}")
    return 0
