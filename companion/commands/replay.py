"""``companion replay PROFILE``: fly a profile offline through the service's engine (no sockets,
deterministic for a seed, as fast as the CPU allows), or ``--tlog FILE``: replay a recorded log."""

from __future__ import annotations

import argparse
import math
import sys

from rich.console import Console

from companion.commands.options import add_profile_flags, apply_flags
from companion.errors import ParameterError
from companion.profiles import load_profile, resolve_profile_path
from companion.service.report import report_table

HELP = "fly a mission profile offline through the service's engine, or replay a recorded tlog"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("profile", help="mission profile (YAML file, or a name in mission_profiles/)")
    add_profile_flags(parser)
    parser.add_argument("--duration", metavar="S", type=float,
                        help="seconds of vehicle time (default: sim.duration_s of the profile; tlog: all)")
    parser.add_argument("--report", metavar="OUT.json", help="write the report (JSON) and plots beside it")
    parser.add_argument("--tlog", metavar="FILE",
                        help="replay this recorded log through estimator and planner instead of flying")
    parser.add_argument("--speedup", metavar="K", type=float,
                        help="with --tlog: the recording's speed-up (default: inferred from the log)")
    parser.add_argument("--no-plots", action="store_true", help="do not write plots beside the report")
    parser.add_argument("--quiet", action="store_true", help="no summary table")
    parser.add_argument("--web", metavar="HOST:PORT",
                        help="play the replay (or the --tlog log) in the live page served here")  # fmt: skip
    parser.add_argument("--web-speed", metavar="K", type=float, default=60.0,
                        help="with --web: vehicle seconds per wall second (default 60)")
    parser.add_argument("--web-hold", action="store_true", help="with --web: keep the page up after the end")


def _positive(name: str, value: float | None) -> float | None:
    if value is not None and not (math.isfinite(value) and value > 0):
        raise ParameterError(name, f"must be a finite number > 0, got {value!r}")
    return value


def run(args: argparse.Namespace) -> int:
    duration = _positive("--duration", args.duration)
    speedup = _positive("--speedup", args.speedup)
    if speedup is not None and not args.tlog:
        raise ParameterError("--speedup", "only applies to --tlog (a replay runs as fast as it can)")
    profile = apply_flags(load_profile(args.profile), args)
    plots = not args.no_plots
    web_speed = _positive("--web-speed", args.web_speed)
    if args.web and args.tlog:
        from companion.web.replay import tlog_in_page

        report = tlog_in_page(profile, args.tlog, args.web, speed=float(web_speed or 60.0),
                              hold=args.web_hold, speedup=speedup, duration_s=duration,
                              report_path=args.report, plots=plots)  # fmt: skip
    elif args.web:
        from companion.web.replay import replay_in_page

        report = replay_in_page(profile, args.web, speed=float(web_speed or 60.0), hold=args.web_hold,
                                profile_path=str(resolve_profile_path(args.profile)), seed=args.seed,
                                duration_s=duration, report_path=args.report, plots=plots)  # fmt: skip
    elif args.tlog:
        from companion.offline.tlog import replay_tlog

        report = replay_tlog(profile, args.tlog, speedup=speedup, duration_s=duration,
                             report_path=args.report, plots=plots)  # fmt: skip
    else:
        from companion.offline.profile import replay_profile

        report = replay_profile(profile, profile_path=str(resolve_profile_path(args.profile)), seed=args.seed,
                                duration_s=duration, report_path=args.report, plots=plots)  # fmt: skip
    if args.tlog and report["tlog"]["truncated"]:
        print(f"companion: warning: {args.tlog}: the log ends inside a record (replayed up to it)",
              file=sys.stderr)  # fmt: skip
    if not args.quiet:
        console = Console()
        console.print(report_table(report))
        speed = report.get("vehicle_s_per_wall_s")
        if speed:
            console.print(f"replayed {report['duration_s']:.0f} s of vehicle time in "
                          f"{report['wall_s']:.2f} s ({speed:,.0f} vehicle s per wall s)")  # fmt: skip
        if args.tlog:
            agr = report["guidance_agreement"]
            if agr.get("compared"):
                console.print(f"guidance vs recorded: {agr['compared']} targets, "
                              f"median {agr['median_m']:.0f} m, p95 {agr['p95_m']:.0f} m")  # fmt: skip
    if args.report:
        print(f"report: {args.report}")
    return 0
