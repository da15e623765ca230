"""``companion bench ingest``: how much MAVLink the live service ingests on one core while it plans, how fast
a relay position becomes a setpoint, and whether memory stays flat over a long accelerated run.

Throughput and latency: the real service (``Service``: udpin endpoint, codecs, router, fleet, timebase,
estimator, planner every 2 s of vehicle time, relay driver) in this process, fed by a load generator in
another process (:mod:`companion.bench.loadgen`: a fleet's realistic telemetry mix, one message per
datagram) at increasing speed-ups. Per step: messages received per wall second and per CPU second of the
service process (the one-core figure; "CPU %" is the share of a core the service got: on a shared machine,
loss with a low share means it was starved, not saturated), loss, plans made, and the latency from a relay
GLOBAL_POSITION_INT entering the service to the setpoint it triggers leaving it (p50 / p99, wall time,
includes a plan when one is due). ``ingest_msg_s`` is the best received rate with < 1 % loss.
``--repeat N`` runs every step N times (a fresh service each time) and reports the medians (each run is
kept in the JSON); ``--tlog FILE`` also logs every message in and out, as ``companion run --tlog`` does;
``--web HOST:PORT`` serves the operator's page meanwhile and ``--browser PATH`` (implies ``--web
127.0.0.1:0``) keeps a headless chromium open on it for every step (:mod:`companion.web.browser`: launched
once the service is up, measured only once the page's WebSocket is connected, killed at the end of the
step): the flight loop's figures with a browser attached. Each step records the page server's connected
clients (min / max over the window) and the snapshots it sent, so the JSON shows the browser was there.

Memory: ``--memory-duration S`` of vehicle time of the CI profile with its sim vehicles (``--sim``, a child
process) at ``--memory-speedup``, the service's RSS sampled every wall second; the slope (MB per hour of
vehicle time, least squares over the last quarter, once the bounded report buffers - 20,000 samples,
80,000 estimate rows, 20,000 latencies - are full: about 17 h of vehicle time) says whether it is flat.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import resource
import statistics
import time
from pathlib import Path
from typing import Any

import numpy as np
from rich.console import Console
from rich.table import Table

from companion.errors import ParameterError

HELP = "service ingest throughput (msg/s on one core while planning), position->setpoint latency, memory"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--vehicles", type=int, default=20, help="vehicles (1 relay + trackers), default 20")
    p.add_argument("--speedups", default="20,40,60,80", help="load steps as vehicle speed-ups (comma list)")
    p.add_argument("--window", type=float, default=8.0, help="wall seconds per step")
    p.add_argument("--repeat", type=int, default=1, help="runs per step; medians are reported (default 1)")
    p.add_argument("--tlog", metavar="FILE", help="log every message to this tlog while measuring")
    p.add_argument("--web", metavar="HOST:PORT", help="serve the operator's page while measuring")
    p.add_argument(
        "--browser",
        metavar="PATH",
        help="keep this chromium open (headless) on the page meanwhile; implies --web",
    )
    p.add_argument("--position-hz", type=float, default=5.0, help="GLOBAL_POSITION_INT rate per vehicle")
    p.add_argument("--algorithm", default="hybrid", help="planner running meanwhile (default hybrid)")
    p.add_argument("--memory-duration", type=float, default=24 * 3600.0, help="vehicle seconds (0 = skip)")
    p.add_argument("--memory-speedup", type=float, default=200.0)
    p.add_argument("--json", metavar="OUT", default="out/bench_ingest.json", help="where to save the results")


def _profile(n: int, algorithm: str) -> Any:
    from companion.profiles import parse_profile

    vehicles = [{"sysid": 1, "role": "relay"}] + [{"sysid": i, "role": "tracker"} for i in range(2, n + 1)]
    return parse_profile(
        {
            "name": "bench_ingest",
            "origin": {"lat_deg": 47.397742, "lon_deg": 8.545594, "alt_m": 0.0},
            "radio": {"range_km": 100.0, "mode": "multi"},
            "planner": {"algorithm": algorithm},
            "vehicles": vehicles,
            "estimator": {"stale_after_s": 30.0},
        }
    )


async def _step(
    n: int,
    speedup: float,
    window_s: float,
    position_hz: float,
    algorithm: str,
    tlog: str | None = None,
    web: str | None = None,
    browser: str | None = None,
) -> dict[str, Any]:
    from companion.bench.loadgen import per_vehicle_rate_hz, start_sender
    from companion.commands.options import RunOptions
    from companion.mavlink.base import parse_endpoint  # noqa: F401  (import cost outside the window)
    from companion.service.service import Service

    svc = Service(
        RunOptions(
            profile=_profile(n, algorithm),
            mavlink=["udpin:127.0.0.1:0"],
            speedup=speedup,
            console=False,
            tlog=tlog,
            web=web,
        )
    )
    run = asyncio.create_task(svc.run())
    while not svc.started:  # noqa: ASYNC110 - polling state that has no event
        await asyncio.sleep(0.01)
    page = svc.web.server.page if svc.web is not None else None
    try:
        viewer = await _attach(browser, svc) if browser else None
    except BaseException:
        svc.stop()
        await run
        raise
    try:
        ep = svc.links.of_kind("fleet")[0]
        port = ep.local_address[1]  # type: ignore[attr-defined]
        proc, result = start_sender(port, n, speedup, window_s * speedup, position_hz, (47.397742, 8.545594))
        while svc.ingest.counts["messages_in"] == 0 and proc.is_alive():  # noqa: ASYNC110
            await asyncio.sleep(0.005)
        m0, c0, w0 = svc.ingest.counts["messages_in"], time.process_time(), time.perf_counter()
        plans0, lat0 = svc.mission.counts["plans"], len(svc.driver.stats().latencies_s)
        sent0 = page.sent if page is not None else 0
        clients = []
        while proc.is_alive():
            await asyncio.sleep(0.05)
            if page is not None:
                clients.append(page.clients)
        sent, sender_wall = await asyncio.to_thread(result.get, True, 30)
        await asyncio.sleep(0.3)  # drain the socket
        m1, c1, w1 = svc.ingest.counts["messages_in"], time.process_time(), time.perf_counter()
        plans = svc.mission.counts["plans"] - plans0
        lat = np.array(list(svc.driver.stats().latencies_s)[lat0:]) * 1e3
        plan_lat = svc.recorder.latencies_s.array[-max(plans, 1) :, 0] * 1e3
        pushed = page.sent - sent0 if page is not None else None
    finally:
        if viewer is not None:
            viewer.stop()
    svc.stop()
    await run
    received = m1 - m0
    total = svc.ingest.counts["messages_in"]
    return {
        "vehicles": n,
        "speedup": speedup,
        "offered_msg_s": per_vehicle_rate_hz(position_hz) * n * speedup,
        "sent": sent,
        "received": total,
        "loss": 1.0 - min(1.0, total / max(sent, 1)),
        "received_msg_s": received / max(sender_wall, 1e-9),
        "wall_s": w1 - w0,
        "cpu_s": c1 - c0,
        "msg_per_cpu_s": received / max(c1 - c0, 1e-9),
        "plans": plans,
        "plan_p99_ms": float(np.percentile(plan_lat, 99)) if plan_lat.size else None,
        "setpoint_latency_p50_ms": float(np.median(lat)) if lat.size else None,
        "setpoint_latency_p99_ms": float(np.percentile(lat, 99)) if lat.size else None,
        "setpoints": int(lat.size),
        "sender_wall_s": sender_wall,
        "page_clients_min": min(clients, default=None),
        "page_clients_max": max(clients, default=None),
        "page_snapshots_sent": pushed,
    }


async def _attach(path: str, svc: Any, timeout_s: float = 60.0) -> Any:
    """A headless browser on the service's page, once the page counts its WebSocket (CompanionError if it
    never connects: the figure would be one without a browser)."""
    from companion.errors import EndpointError
    from companion.web.browser import HeadlessBrowser

    viewer = HeadlessBrowser(path)
    viewer.start(svc.web.url)
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout_s
    while svc.web.server.page.clients < 1:
        if not viewer.running or loop.time() > deadline:
            viewer.stop()
            why = "exited" if loop.time() <= deadline else f"did not connect in {timeout_s:.0f} s"
            raise EndpointError(f"--browser {path}: the browser {why} (page {svc.web.url})")
        await asyncio.sleep(0.05)
    return viewer


def _median_step(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """One row for ``runs`` of the same step: the median of every figure (None where no run has one)."""
    out: dict[str, Any] = {}
    for key, first in runs[0].items():
        values = [r[key] for r in runs if r[key] is not None]
        if isinstance(first, (int, float)) or first is None:
            out[key] = statistics.median(values) if values else None
        else:
            out[key] = first
    out["repeat"] = len(runs)
    if len(runs) > 1:
        out["runs"] = runs
    return out


def _rss_mb() -> float:
    with open("/proc/self/statm") as fh:
        pages = int(fh.read().split()[1])
    return pages * resource.getpagesize() / 1e6


async def _memory(duration_s: float, speedup: float) -> dict[str, Any]:
    from companion.commands.options import RunOptions
    from companion.profiles import load_profile, resolve_profile_path
    from companion.service.service import Service

    svc = Service(
        RunOptions(
            profile=load_profile("ci"),
            profile_path=str(resolve_profile_path("ci")),
            mavlink=["udpin:127.0.0.1:0"],
            speedup=speedup,
            duration_s=duration_s,
            sim=True,
            console=False,
        )
    )
    samples: list[tuple[float, float]] = []

    async def sample() -> None:
        while True:
            samples.append((svc.clock.now_s(), _rss_mb()))
            await asyncio.sleep(1.0)

    s = asyncio.create_task(sample())
    report = await svc.run()
    s.cancel()
    a = np.array(samples)
    keep = a[a[:, 0] >= a[-1, 0] * 0.75] if len(a) > 10 else a  # the last quarter: buffers have filled
    slope = float(np.polyfit(keep[:, 0] / 3600.0, keep[:, 1], 1)[0]) if len(keep) >= 3 else None
    return {
        "vehicle_s": report["duration_s"],
        "wall_s": report["wall_s"],
        "speedup": speedup,
        "messages_in": report["messages_in"],
        "rss_start_mb": float(a[0, 1]),
        "rss_end_mb": float(a[-1, 1]),
        "rss_max_mb": float(a[:, 1].max()),
        "slope_mb_per_vehicle_hour": slope,
        "rss_growth_last_quarter_mb": float(keep[-1, 1] - keep[0, 1]),
        "samples": [[round(t, 1), round(m, 2)] for t, m in samples[:: max(1, len(samples) // 200)]],
    }


def run(args: argparse.Namespace) -> int:
    import logging

    logging.getLogger("companion").setLevel(logging.ERROR)  # overload events are counted, not printed
    try:
        speedups = [float(x) for x in args.speedups.split(",") if x.strip()]
    except ValueError:
        raise ParameterError(
            "--speedups", f"expected comma-separated numbers, got {args.speedups!r}"
        ) from None
    if args.vehicles < 2 or not speedups or any(k <= 0 for k in speedups):
        raise ParameterError("--vehicles/--speedups", "need >= 2 vehicles and speed-ups > 0")
    if args.repeat < 1:
        raise ParameterError("--repeat", f"must be >= 1, got {args.repeat}")
    web = args.web
    if args.browser:
        from companion.web.browser import browser_path

        browser_path(args.browser)  # a missing browser: one line, before any step
        web = web or "127.0.0.1:0"
    con = Console()
    steps = []
    every_run: list[dict[str, Any]] = []
    for k in speedups:
        runs = []
        for _ in range(args.repeat):
            st = asyncio.run(
                _step(
                    args.vehicles,
                    k,
                    args.window,
                    args.position_hz,
                    args.algorithm,
                    args.tlog,
                    web,
                    args.browser,
                )
            )
            runs.append(st)
            every_run.append(st)
            p99 = st["setpoint_latency_p99_ms"]
            page = (
                f", page: {st['page_snapshots_sent']} snapshots, {st['page_clients_min']}-"
                f"{st['page_clients_max']} browsers"
                if web
                else ""
            )
            con.print(
                f"x{k:g}: offered {st['offered_msg_s']:,.0f} msg/s, received {st['received_msg_s']:,.0f}/s "
                f"({st['msg_per_cpu_s']:,.0f} per CPU s), loss {100 * st['loss']:.2f} %, "
                f"setpoint p99 {'-' if p99 is None else f'{p99:.2f}'} ms" + page
            )
        steps.append(_median_step(runs))
    ok = [s for s in steps if s["loss"] < 0.01]
    out: dict[str, Any] = {
        "repeat": args.repeat,
        "tlog": bool(args.tlog),
        "web": web,
        "browser": args.browser,
        # every run of every step measured with the browser's WebSocket open the whole window
        "browser_attached": bool(args.browser) and all((r["page_clients_min"] or 0) >= 1 for r in every_run),
        "steps": steps,
        "ingest_msg_s": max((s["received_msg_s"] for s in ok), default=None),
        "msg_per_cpu_s": max((s["msg_per_cpu_s"] for s in steps), default=None),
        "setpoint_latency_p99_ms": max((s["setpoint_latency_p99_ms"] or 0.0 for s in ok), default=None),
    }
    if args.memory_duration > 0:
        out["memory"] = asyncio.run(_memory(args.memory_duration, args.memory_speedup))
    title = "companion bench ingest" + (f" (medians of {args.repeat} runs)" if args.repeat > 1 else "")
    extra = (", tlog on" if args.tlog else "") + (
        ", a browser on the page" if args.browser else ", page served" if web else ""
    )
    t = Table(title=title + extra)
    for c in (
        "speed-up",
        "offered msg/s",
        "received msg/s",
        "msg per CPU s",
        "CPU %",
        "loss %",
        "plans",
        "setpoint p50 ms",
        "setpoint p99 ms",
    ):
        t.add_column(c, justify="right")
    for s in steps:
        t.add_row(
            f"{s['speedup']:g}",
            f"{s['offered_msg_s']:,.0f}",
            f"{s['received_msg_s']:,.0f}",
            f"{s['msg_per_cpu_s']:,.0f}",
            f"{100 * s['cpu_s'] / max(s['wall_s'], 1e-9):.0f}",
            f"{100 * s['loss']:.2f}",
            f"{s['plans']:.0f}",
            f"{s['setpoint_latency_p50_ms'] or 0:.2f}",
            f"{s['setpoint_latency_p99_ms'] or 0:.2f}",
        )
    con.print(t)
    con.print(
        f"ingest (< 1 % loss): {out['ingest_msg_s'] or 0:,.0f} msg/s; one-core capacity: "
        f"{out['msg_per_cpu_s'] or 0:,.0f} msg per CPU second; position->setpoint p99 "
        f"{out['setpoint_latency_p99_ms'] or 0:.2f} ms"
    )
    mem = out.get("memory")
    if mem:
        con.print(
            f"memory: {mem['vehicle_s']:.0f} s of vehicle time in {mem['wall_s']:.0f} s: RSS "
            f"{mem['rss_start_mb']:.1f} -> {mem['rss_end_mb']:.1f} MB (max {mem['rss_max_mb']:.1f}), "
            f"last quarter: {mem['rss_growth_last_quarter_mb']:+.2f} MB, "
            f"{mem['slope_mb_per_vehicle_hour']:.3f} MB per vehicle hour"
        )
    path = Path(args.json)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(out, indent=2) + "\n", encoding="utf-8")
    con.print(f"saved {path}")
    return 0
