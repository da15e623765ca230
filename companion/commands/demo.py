"""``companion demo``: the live service on the demo profile's sim vehicles, with the report and plots.

The same service as ``companion run`` (``--sim``): the vehicles fly in a ``companion sim`` child at the
profile's speed-up (90x: 90 minutes of flight in about a minute), the service ingests their MAVLink over
UDP on 127.0.0.1, plans and steers the relay; at the end it prints the report and writes it (JSON), the
trajectory and connectivity plots and the truth CSV under ``--out``.
"""

from __future__ import annotations

import argparse
import asyncio
from pathlib import Path

from rich.console import Console

from companion.commands.options import add_profile_flags, options_from_args
from companion.commands.run import setup_logging
from companion.service.report import report_table

HELP = "the live demo: the service flies the demo profile's sim vehicles and reports (about a minute)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("profile", nargs="?", default="demo", help="mission profile (default: demo)")
    add_profile_flags(parser)
    parser.add_argument(
        "--speedup", metavar="K", type=float, help="vehicle time per wall second (profile: 90)"
    )
    parser.add_argument("--duration", metavar="S", type=float, help="seconds of vehicle time (profile: 5400)")
    parser.add_argument("--out", metavar="DIR", default="out/demo", help="where the report and plots go")
    parser.add_argument("--gcs", metavar="URL", action="append", default=[],
                        help="also show it in a ground station, e.g. udpout:127.0.0.1:14550")  # fmt: skip
    parser.add_argument("--mqtt", metavar="URL", help="also publish to an MQTT broker")
    parser.add_argument("--web", metavar="HOST:PORT",
                        help="live page address (default 127.0.0.1:8765, else a free port)")  # fmt: skip
    parser.add_argument("--no-web", action="store_true", help="no live page")
    parser.add_argument("--tlog", metavar="FILE", help="record every MAVLink message in and out")
    parser.add_argument("--no-console", action="store_true", help="no live view")
    parser.add_argument("-v", "--verbose", action="store_true", help="log every event")


def run(args: argparse.Namespace) -> int:
    setup_logging(bool(args.verbose))
    out = Path(args.out)
    args.sim = True
    args.report = str(out / "report.json")
    args.mavlink, args.relay_driver, args.truth = [], None, None
    from companion.web.live import DEFAULT_ADDRESS

    args.web_fallback = not args.web  # the default port may be taken: then any free one
    args.web = None if args.no_web else (args.web or DEFAULT_ADDRESS)
    options = options_from_args(args)
    from companion.service.service import Service

    report = asyncio.run(Service(options).run())
    con = Console()
    con.print(report_table(report))
    for name, path in sorted(report.get("files", {}).items()):
        for p in [path] if isinstance(path, str) else path:
            con.print(f"{name}: {p}")
    con.print(f"report: {args.report}")
    return 0
