"""``companion sim PROFILE``: fly a profile's software vehicles over MAVLink 2 until stopped.

Every vehicle is a :class:`sim_vehicles.autopilot.Autopilot` with its own system id (component 1),
streaming to ``--connect`` (default the profile's ``sim.connect``, ``udpout:127.0.0.1:14540``) on a sim
clock ``--speedup`` times faster than the wall. A live table shows one line per vehicle; ``--truth``
writes the true trajectories (CSV). Ctrl-C / SIGTERM stop it within a second; a bad profile or
endpoint is one line on stderr and exit status 2.
"""

from __future__ import annotations

import argparse
import asyncio
import math
import signal
import sys
import time
from typing import TYPE_CHECKING

from companion.errors import ParameterError
from companion.profiles import load_profile, resolve_profile_path

if TYPE_CHECKING:
    from rich.table import Table

    from sim_vehicles.runner import RunnerStats, SimRunner

HELP = "fly a profile's software vehicles (MAVLink 2 over UDP) until stopped or for --duration"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("profile", help="mission profile YAML (or a name in mission_profiles/)")
    parser.add_argument(
        "--connect", metavar="URL", help="where the vehicles send (default: profile sim.connect)"
    )
    parser.add_argument(
        "--speedup", type=float, metavar="K", help="vehicle time per wall second (default: profile)"
    )
    parser.add_argument(
        "--seed",
        type=int,
        metavar="N",
        help="GPS noise, boot times and Random Waypoint walks (default: profile seed)",
    )
    parser.add_argument("--duration", type=float, metavar="S", help="stop after S seconds of vehicle time")
    parser.add_argument("--truth", metavar="OUT.csv", help="write the true trajectories here")
    parser.add_argument(
        "--truth-roles", metavar="ROLES", help="comma-separated roles in the truth CSV (e.g. tracker)"
    )
    parser.add_argument(
        "--disarmed", action="store_true", help="guided vehicles start disarmed on the ground"
    )
    parser.add_argument("--quiet", action="store_true", help="no live table, only the summary line")
    parser.add_argument(
        "--signing-key-file",
        metavar="PATH",
        help="MAVLink 2 signing key file (passphrase or 64 hex characters; wins over sim.signing_key)",
    )


def _positive(name: str, value: float | None) -> None:
    if value is not None and not (math.isfinite(value) and value > 0):
        raise ParameterError(name, f"must be a finite number > 0, got {value!r}")


def run(args: argparse.Namespace) -> int:
    from sim_vehicles.fleet import build_fleet, signing_key_bytes
    from sim_vehicles.runner import SimRunner
    from sim_vehicles.truth import TruthWriter

    _positive("--speedup", args.speedup)
    _positive("--duration", args.duration)
    path = resolve_profile_path(args.profile)
    profile = load_profile(path)
    sim = profile.sim
    speedup = args.speedup if args.speedup is not None else sim.speedup
    connect = args.connect or sim.connect
    from companion.mavlink.base import parse_endpoint

    parse_endpoint(connect)  # EndpointError naming the URL before anything starts
    key = signing_key_bytes(sim.signing_key) if sim.signing_key else None
    if getattr(args, "signing_key_file", None):
        from companion.mavlink.signing import load_key

        key = load_key(args.signing_key_file)  # InputError naming the file (never the key)
    fleet = build_fleet(profile, profile_path=path, seed=args.seed, armed=False if args.disarmed else None)
    roles = [r.strip() for r in args.truth_roles.split(",") if r.strip()] if args.truth_roles else None
    truth = TruthWriter(args.truth, roles=roles) if args.truth else None
    runner = SimRunner(
        fleet, connect, speedup=speedup, signing_key=key, truth=truth, truth_period_s=sim.truth_period_s
    )
    stats = asyncio.run(_main(runner, args.duration, quiet=args.quiet))
    rate = stats.achieved_speedup
    tail = f", truth: {truth.path} ({truth.rows} rows)" if truth is not None else ""
    print(
        f"sim: {len(fleet.autopilots)} vehicles, {stats.processed_until_s:.1f} s vehicle time in "
        f"{stats.wall_s:.1f} s wall (x{rate:.1f} of x{speedup:g}), {stats.messages_out} messages out, "
        f"{stats.messages_in} in{tail}"
    )
    return 0


async def _main(runner: SimRunner, duration_s: float | None, *, quiet: bool) -> RunnerStats:
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    try:
        await runner.start()
        fly = asyncio.create_task(runner.run(duration_s, stop))
        if quiet:
            await fly
        else:
            await _live(runner, fly)
        return fly.result()
    finally:
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.remove_signal_handler(sig)
        await runner.close()


async def _live(runner: SimRunner, fly: asyncio.Task[RunnerStats]) -> None:
    from rich.console import Console
    from rich.live import Live

    console = Console()
    if not console.is_terminal:
        console = Console(width=max(console.width, 120))
    with Live(status_table(runner), console=console, auto_refresh=False, transient=False) as live:
        last = 0.0
        while not fly.done():
            await asyncio.wait({fly}, timeout=0.25)
            if time.monotonic() - last >= 0.5 or fly.done():
                last = time.monotonic()
                live.update(status_table(runner), refresh=console.is_terminal or fly.done())
    if not console.is_terminal:
        console.line()


def status_table(runner: SimRunner) -> Table:
    """A rich Table: one line per vehicle (mode, armed, ENU km, altitude, speed, heading, counters)."""
    from rich import box
    from rich.table import Table

    now = runner.clock.now_s()
    s = runner.stats
    table = Table(
        title=f"sim t={now:8.1f} s  x{runner.speedup:g}  out={s.messages_out}  in={s.messages_in}  "
        f"lag={max(0.0, now - s.processed_until_s):.2f} s",
        title_justify="left",
        box=box.SIMPLE_HEAD,
    )
    for col in (
        "sys",
        "vehicle",
        "autopilot",
        "mode",
        "arm",
        "x km",
        "y km",
        "alt m",
        "m/s",
        "hdg",
        "cmd",
        "rej",
    ):
        table.add_column(
            col, justify="left" if col in ("vehicle", "autopilot", "mode") else "right", no_wrap=True
        )
    short = {"fixed_wing": "FW", "multirotor": "MC", "ground": "GND"}
    for ap in runner.fleet.autopilots:
        tr = ap.vehicle.truth()
        hdg = math.degrees(math.pi / 2 - tr.yaw_rad) % 360
        label = f"{'AP' if ap.p.name == 'ardupilot' else 'PX4'}-{short[ap.kind]}"
        table.add_row(
            str(ap.sysid),
            ap.vehicle.spec.name,
            label,
            ap.mode.name,
            "yes" if ap.armed else "no",
            f"{tr.x_m / 1000:.2f}",
            f"{tr.y_m / 1000:.2f}",
            f"{tr.up_m:.0f}",
            f"{tr.speed_mps:.1f}",
            f"{hdg:.0f}",
            str(ap.stats.commands),
            str(ap.stats.rejected_total),
        )
    return table


if __name__ == "__main__":  # pragma: no cover
    from companion.cli import main

    sys.exit(main(["sim", *sys.argv[1:]]))
