"""``companion run PROFILE``: the live companion service (see :mod:`companion.service.service`)."""

from __future__ import annotations

import argparse
import asyncio
import logging
import sys

from rich.console import Console

from companion.commands.options import add_profile_flags, add_run_flags, options_from_args
from companion.service.gcs import NOTICE
from companion.service.report import report_table

HELP = "run the companion service: MAVLink in, estimator and planner, guidance to the relay"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("profile", help="mission profile (YAML file, or a name in mission_profiles/)")
    add_profile_flags(parser)
    add_run_flags(parser)
    parser.add_argument("-v", "--verbose", action="store_true", help="log every event (INFO)")


def setup_logging(verbose: bool) -> None:
    logging.basicConfig(
        level=logging.INFO if verbose else NOTICE,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
    )


def run(args: argparse.Namespace) -> int:
    setup_logging(bool(getattr(args, "verbose", False)))
    options = options_from_args(args)
    from companion.service.service import Service

    report = asyncio.run(Service(options).run())
    Console(stderr=False).print(report_table(report))
    if options.report:
        print(f"report: {options.report}")
    return 0
