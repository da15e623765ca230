"""``companion bench sim``: the speed-up ceiling of the sim vehicles on one core.

For each fleet size (default 4 and 20 fixed-wing vehicles, GLOBAL_POSITION_INT at 5 Hz of vehicle time
plus the default streams), raise the speed-up K through ``--speedups`` and fly ``--seconds`` of wall
time per trial into a real UDP socket on 127.0.0.1 (bound, never read: the kernel drops what does not
fit, as a slow consumer would). A trial *keeps up* when the vehicle time processed per wall second is at
least 98 % of K and the backlog at the end is under 50 ms of wall time. The ceiling is the largest K
whose median over ``--repeats`` trials keeps up; the search stops at the first K that does not.

On a shared machine a trial can fall behind only because the process was not scheduled; the CPU time it
used says what it *needed*. So every step also reports ``cpu_ceiling`` = K / (CPU seconds per wall
second): the speed-up at which this process would use one whole core. The fleet's ``cpu_ceiling_speedup``
is taken from the fastest step that kept up (fixed per-wake costs make slower steps underestimate it).
On a quiet machine the two ceilings agree within a step.
Results (medians and every trial) are printed and saved as JSON.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import socket
import statistics
import time
from pathlib import Path
from typing import Any

from companion.errors import InputError, ParameterError

HELP = "speed-up ceiling of the sim vehicles (4 and 20 vehicles at 5 Hz) on one core"

KEEP_UP_RATIO = 0.98
KEEP_UP_LAG_WALL_S = 0.05


def _int_list(text: str) -> list[int]:
    try:
        values = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}") from None
    if not values or any(v <= 0 for v in values):
        raise argparse.ArgumentTypeError(f"expected integers > 0, got {text!r}")
    return values


def _float_list(text: str) -> list[float]:
    try:
        values = sorted(float(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from None
    if not values or any(not v > 0 for v in values):
        raise argparse.ArgumentTypeError(f"expected numbers > 0, got {text!r}")
    return values


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--vehicles", type=_int_list, default=[4, 20], help="fleet sizes (default 4,20)")
    parser.add_argument(
        "--speedups",
        type=_float_list,
        default=[25, 50, 100, 150, 200, 300, 400, 600, 800],
        help="speed-ups to try, ascending (default 25,...,800)",
    )
    parser.add_argument("--seconds", type=float, default=3.0, help="wall seconds per trial (default 3)")
    parser.add_argument("--repeats", type=int, default=3, help="trials per speed-up (median; default 3)")
    parser.add_argument("--rate-hz", type=float, default=5.0, help="GLOBAL_POSITION_INT rate (default 5)")
    parser.add_argument(
        "--out", default="out/bench_sim.json", help="JSON results (default out/bench_sim.json)"
    )


def _profile(n: int, rate_hz: float) -> Any:
    from companion.profiles import parse_profile

    vehicles = [
        {
            "sysid": i + 1,
            "role": "relay" if i == 0 else "tracker",
            "start": {"x_m": 3000.0 * (i % 5), "y_m": 3000.0 * (i // 5), "alt_m": 1000.0},
        }
        for i in range(n)
    ]
    return parse_profile(
        {
            "name": f"bench_sim_{n}",
            "origin": {"lat_deg": 39.9, "lon_deg": 32.8},
            "vehicles": vehicles,
            "sim": {"stream_hz": rate_hz},
        },
        "<bench sim>",
    )


async def _trial(n: int, speedup: float, seconds: float, rate_hz: float) -> dict[str, float]:
    from sim_vehicles.fleet import build_fleet
    from sim_vehicles.runner import SimRunner

    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    try:
        fleet = build_fleet(_profile(n, rate_hz), seed=0)
        runner = SimRunner(fleet, f"udpout:127.0.0.1:{sink.getsockname()[1]}", speedup=speedup)
        cpu0 = time.process_time()
        async with runner:
            stats = await runner.run(duration_s=speedup * seconds)
        cpu = time.process_time() - cpu0
    finally:
        sink.close()
    gpi = stats.by_type.get("GLOBAL_POSITION_INT", 0)
    return {
        "achieved_speedup": stats.achieved_speedup,
        "ratio": stats.achieved_speedup / speedup,
        "final_lag_wall_s": stats.final_lag_s / speedup,
        "max_lag_wall_s": stats.max_lag_s / speedup,
        "messages_per_wall_s": stats.messages_out / stats.wall_s,
        "gpi_per_wall_s": gpi / stats.wall_s,
        "cpu_fraction": cpu / stats.wall_s,
        "cpu_ceiling": speedup * stats.wall_s / cpu if cpu > 0 else float("inf"),
        "wall_s": stats.wall_s,
    }


def _keeps_up(trial: dict[str, float]) -> bool:
    return trial["ratio"] >= KEEP_UP_RATIO and trial["final_lag_wall_s"] <= KEEP_UP_LAG_WALL_S


def run(args: argparse.Namespace) -> int:
    if not (args.seconds > 0 and args.repeats >= 1 and args.rate_hz > 0):
        raise ParameterError("--seconds/--repeats/--rate-hz", "must be > 0 (repeats >= 1)")
    results: dict[str, Any] = {
        "bench": "sim",
        "seconds_per_trial": args.seconds,
        "repeats": args.repeats,
        "rate_hz": args.rate_hz,
        "criteria": {"min_ratio": KEEP_UP_RATIO, "max_final_lag_wall_s": KEEP_UP_LAG_WALL_S},
        "fleets": [],
    }
    print(
        f"{'vehicles':>8} {'speedup':>8} {'achieved':>9} {'ratio':>6} {'lag ms':>7} {'msg/s':>8} "
        f"{'GPI/s':>7} {'cpu':>5} {'cpu ceil':>8}  keeps up"
    )
    for n in args.vehicles:
        ceiling = 0.0
        rows = []
        for k in args.speedups:
            trials = [asyncio.run(_trial(n, k, args.seconds, args.rate_hz)) for _ in range(args.repeats)]
            med = {key: statistics.median(t[key] for t in trials) for key in trials[0]}
            ok = _keeps_up(med)
            rows.append({"speedup": k, "median": med, "keeps_up": ok, "trials": trials})
            print(
                f"{n:>8} {k:>8g} {med['achieved_speedup']:>9.1f} {med['ratio']:>6.3f} "
                f"{1000 * med['final_lag_wall_s']:>7.1f} {med['messages_per_wall_s']:>8.0f} "
                f"{med['gpi_per_wall_s']:>7.0f} {med['cpu_fraction']:>5.2f} {med['cpu_ceiling']:>8.0f}"
                f"  {'yes' if ok else 'NO'}"
            )
            if not ok:
                break
            ceiling = k
        basis = ([r for r in rows if r["keeps_up"]] or rows)[-1]  # fixed costs weigh least at the top
        cpu_ceiling = basis["median"]["cpu_ceiling"]
        results["fleets"].append(
            {"vehicles": n, "ceiling_speedup": ceiling, "cpu_ceiling_speedup": cpu_ceiling, "steps": rows}
        )
        print(
            f"ceiling for {n} vehicles: x{ceiling:g}"
            + ("" if ceiling else " (none of the speed-ups kept up)")
            + f"; CPU-bound estimate x{cpu_ceiling:.0f} (from the x{basis['speedup']:g} step)"
        )
    out = Path(args.out)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(results, indent=2) + "\n", encoding="utf-8")
    except OSError as exc:
        raise InputError(f"{out}: cannot write results: {exc.strerror or exc}") from exc
    print(f"saved {out}")
    return 0
