"""``companion bench reliability``: the service against what anyone on 127.0.0.1 sends, and on a bad network.

Parts (``--only`` picks some; all by default), each the live service in this process with the profile's sim
vehicles over real UDP on 127.0.0.1 (see :mod:`companion.bench.reliability` and
:mod:`companion.bench.attacks`):

* ``baseline``: ``--runs`` clean runs of ``--profile`` at ``--speedup`` (the ratio's noise);
* ``attacks``: one run per attack - the component-2 relay spoof, the tracker takeover after a 12 s fade,
  the pre-boot relay claim, the 200-id HEARTBEAT flood - with the ratio, what was counted, and how far
  north the guidance targets in the tlog reached (every fake position is 150 km north of the origin);
* ``jitter``: ``--runs`` runs through the jitter proxy (10 % loss, 0-200 ms wall jitter, 10 % reordered,
  5 % duplicated, both directions) at ``--jitter-speedup``: ratio, reboots, estimator re-initialisations;
* ``ids``: ``--ids`` frames of distinct undefined message ids through the receive path: RSS growth;
* ``burst``: ``--burst-mb`` MB of random datagrams at x1 during a run (``--runs`` runs, medians): the
  longest event-loop stall and the longest gap in the guidance stream (tlog stamps) around the burst, and
  why a gap was long (:mod:`companion.bench.burst`): how late the relay's fixes, which trigger the guidance,
  were read, whether any were lost, and the service socket's kernel receive queue.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

from rich.console import Console

from companion.errors import ParameterError

HELP = "reliability: attacks over loopback, the jitter proxy, undefined-id floods, garbage bursts"
PARTS = ("baseline", "attacks", "jitter", "ids", "burst")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--only", action="append", choices=PARTS, help="run only these parts (repeatable)")
    p.add_argument("--profile", default="ci", help="profile flown with its sim vehicles (default ci)")
    p.add_argument("--speedup", type=float, default=25.0, help="speed-up of the baseline and attack runs")
    p.add_argument("--jitter-speedup", type=float, default=25.0, help="speed-up of the jitter runs")
    p.add_argument("--runs", type=int, default=3, help="baseline and jitter runs (default 3)")
    p.add_argument("--ids", type=int, default=1_000_000, help="undefined-id frames (default 1 M)")
    p.add_argument("--burst-mb", type=float, default=10.0, help="garbage burst size (MB)")
    p.add_argument("--json", default="out/bench_reliability.json", help="where to save the results")
    p.add_argument(
        "--set",
        metavar="FIELD=VALUE",
        action="append",
        default=[],
        help="profile override for every live run, as `companion run --set` (repeatable)",
    )


def _tlog(tmp: str, name: str) -> str:
    return str(Path(tmp) / f"{name}.tlog")


async def _baseline(args: argparse.Namespace, tmp: str, con: Console) -> list[dict[str, Any]]:
    from companion.bench.reliability import run_live

    out = []
    for k in range(args.runs):
        r = await run_live(args.profile, args.speedup, tlog=_tlog(tmp, f"base{k}"), overrides=args.set)
        con.print(
            f"baseline {k}: ratio {r['ratio']}, reboots {r['reboots']}, "
            f"guidance max north {r.get('guidance_max_north_km')} km"
        )
        out.append(r)
    return out


async def _attacks(args: argparse.Namespace, tmp: str, con: Console) -> dict[str, Any]:
    from companion.bench.attacks import ATTACKS, tracker_fade
    from companion.bench.reliability import run_live
    from companion.profiles import load_profile

    tracker = load_profile(args.profile).by_role("tracker")[0].sysid
    out = {}
    for name, (attack, wrap) in ATTACKS.items():
        r = await run_live(
            args.profile,
            args.speedup,
            tlog=_tlog(tmp, name),
            attack=attack,
            wrap=tracker_fade(tracker) if wrap == "fade" else None,
            overrides=args.set,
        )
        con.print(
            f"{name}: ratio {r['ratio']}, conflicts {r['identity_conflict']}, moved {r['route_moved']}, "
            f"members {r['fleet_members']}, unexpected {r['unexpected_ids']}, sent {r.get('attack_sent')}, "
            f"answered {r.get('attack_received')}, guidance max north {r.get('guidance_max_north_km')} km, "
            f"beyond 100 km {r.get('guidance_beyond_100km')}"
        )
        out[name] = r
    return out


async def _jitter(args: argparse.Namespace, tmp: str, con: Console) -> list[dict[str, Any]]:
    import dataclasses

    from companion.bench.reliability import jitter_wrap, run_live

    out = []
    for k in range(args.runs):
        r = await run_live(args.profile, args.jitter_speedup, wrap=jitter_wrap(seed=k), overrides=args.set)
        r["faults"] = dataclasses.asdict(r["faults"]) if "faults" in r else None
        con.print(
            f"jitter {k}: ratio {r['ratio']}, reboots {r['reboots']}, pending {r['reboot_pending']}, "
            f"late/backwards {r['time_backwards']}, re-inits {r['estimator_reinitialised']}, "
            f"positions {r['positions']}, faults {r['faults']}"
        )
        out.append(r)
    return out


async def _burst(args: argparse.Namespace, tmp: str, con: Console) -> dict[str, Any]:
    from companion.bench.burst import burst_attack, guidance_gaps, relay_fixes
    from companion.bench.reliability import run_live
    from companion.profiles import load_profile

    at = 20.0
    tlog = _tlog(tmp, "burst")
    r = await run_live(
        args.profile,
        1.0,
        tlog=tlog,
        attack=burst_attack(args.burst_mb, at),
        duration_s=at + 15.0,
        overrides=args.set,
    )
    t_b = r.get("burst_wall_unix_s")
    if t_b is not None:
        own = load_own(args.profile)
        r.update(guidance_gaps(tlog, own, t_b - 3.0, t_b + 8.0))
        r["before"] = guidance_gaps(tlog, own, t_b - 15.0, t_b - 1.0)
        r["gap_max_at_s"] = r["gap_max_end_unix_s"] - t_b if "gap_max_end_unix_s" in r else None
        relay = load_profile(args.profile).relay
        if relay is not None:  # were the relay's fixes (which trigger guidance) late, or lost?
            r.update(relay_fixes(tlog, relay.sysid, t_b - 3.0, t_b + 8.0, t_b))
    con.print(
        f"burst {args.burst_mb:g} MB at x1: loop max stall {r.get('loop_max_lag_burst_s', 0):.3f} s "
        f"(before {r.get('loop_max_lag_before_s', 0):.3f}), guidance gap max {r.get('gap_max_s', 0):.3f} s "
        f"(median {r.get('gap_median_s', 0):.3f}, before max {r.get('before', {}).get('gap_max_s', 0):.3f}), "
        f"shed {r['shed_datagrams']}, rate-limited {r.get('rate_limited', 0)}, receive CPU per 50 ms max "
        f"{r.get('receive_cpu_max_per_50ms_burst_s', 0):.3f} s (before "
        f"{r.get('receive_cpu_max_per_50ms_before_s', 0):.3f}), ratio {r['ratio']}; longest gap ends "
        f"{r.get('gap_max_at_s') or 0:+.3f} s after the burst began; relay fixes: latest read "
        f"{r.get('relay_fix_late_max_s') or 0:.3f} s late ({r.get('relay_fix_late_max_at_s') or 0:+.3f} s), "
        f"{r.get('relay_datagrams_lost')} of its datagrams lost; the socket's kernel queue: max "
        f"{r.get('kernel_queue_max_bytes')} B at {r.get('kernel_queue_max_at_s') or 0:+.3f} s, empty "
        f"again at {r.get('kernel_queue_empty_at_s')}, {r.get('kernel_drops')} drops; the loop thread ran "
        f"{100 * (r.get('drain_cpu_share') or 0):.0f} % of the wall time while it was not empty"
    )
    return r


def load_own(profile: str) -> tuple[int, int]:
    from companion.profiles import load_profile

    p = load_profile(profile)
    relay = p.relay
    return (p.service.system_id or (relay.sysid if relay is not None else 1), p.service.component_id)


def run(args: argparse.Namespace) -> int:
    import logging

    logging.getLogger("companion").setLevel(logging.ERROR)
    if args.runs < 1 or args.ids < 1 or not args.burst_mb > 0:
        raise ParameterError("--runs/--ids/--burst-mb", "must be >= 1 (MB > 0)")
    from companion.commands.options import apply_flags
    from companion.profiles import load_profile

    # a bad profile or override: one line, before any run
    apply_flags(load_profile(args.profile), argparse.Namespace(set=args.set), "--set")
    parts = args.only or list(PARTS)
    con = Console()
    res: dict[str, Any] = {"profile": args.profile, "speedup": args.speedup, "set": args.set}
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="bench_reliability_") as tmp:
        if "baseline" in parts:
            res["baseline"] = asyncio.run(_baseline(args, tmp, con))
            ratios = [r["ratio"] for r in res["baseline"] if r["ratio"] is not None]
            if ratios:
                res["baseline_ratio"] = {
                    "min": min(ratios),
                    "median": statistics.median(ratios),
                    "max": max(ratios),
                }
        if "attacks" in parts:
            res["attacks"] = asyncio.run(_attacks(args, tmp, con))
        if "jitter" in parts:
            res["jitter"] = asyncio.run(_jitter(args, tmp, con))
        if "ids" in parts:
            from companion.bench.reliability import undefined_ids

            r = undefined_ids(args.ids, args.profile)
            con.print(
                f"{r['frames']:,} distinct undefined ids: RSS {r['rss_growth_mb']:+.2f} MB "
                f"(control, one id: {r['control_one_id']['rss_growth_mb']:+.2f} MB) in "
                f"{r['distinct_ids']['wall_s']:.1f} s"
            )
            res["ids"] = r
        if "burst" in parts:
            runs = [asyncio.run(_burst(args, tmp, con)) for _ in range(args.runs)]
            res["burst_runs"] = runs
            res["burst"] = {
                key: statistics.median(r.get(key) or 0.0 for r in runs)
                for key in (
                    "loop_max_lag_burst_s",
                    "loop_max_lag_before_s",
                    "gap_max_s",
                    "gap_median_s",
                    "receive_cpu_max_per_50ms_burst_s",
                    "receive_cpu_max_per_50ms_before_s",
                    "shed_datagrams",
                    "rate_limited",
                    "load_average_1min",
                    "relay_fix_late_max_s",
                    "relay_datagrams_lost",
                    "kernel_queue_max_bytes",
                    "kernel_drops",
                    "drain_cpu_share",
                )
            }
            res["burst"]["gap_max_before_s"] = statistics.median(
                r["before"].get("gap_max_s", 0.0) for r in runs
            )
            con.print(f"burst, medians of {len(runs)}: {res['burst']}")
    res["wall_s"] = time.perf_counter() - t0
    path = Path(args.json)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(res, indent=2, default=str) + "\n", encoding="utf-8")
    con.print(f"saved {path}")
    return 0
