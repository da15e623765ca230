"""Command-line entry point: ``companion <command> ...`` (also ``python -m companion``).

Each command lives in its own module under :mod:`companion.commands` exposing::

    HELP: str
    def add_arguments(parser: argparse.ArgumentParser) -> None: ...
    def run(args: argparse.Namespace) -> int: ...

Modules are imported lazily so that ``companion bench coverage`` does not pay for pymavlink, and the
other way round. Every :class:`~companion.errors.CompanionError` becomes one line on stderr and exit 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence
from types import ModuleType

from companion import __version__
from companion.errors import CompanionError

# command name -> module under companion.commands
COMMANDS: dict[str, str] = {
    "run": "run",
    "demo": "demo",
    "replay": "replay",
    "sim": "sim",
}
BENCHES: dict[str, str] = {
    "relay": "bench_relay",
    "estimator": "bench_estimator",
    "planner": "bench_planner",
    "coverage": "bench_coverage",
    "targets": "bench_targets",
    "sim": "bench_sim",
    "ingest": "bench_ingest",
    "soak": "bench_soak",
    "reliability": "bench_reliability",
}


def _load(module: str) -> ModuleType:
    return importlib.import_module(f"companion.commands.{module}")


class _Parser(argparse.ArgumentParser):
    """argparse exits 2 on bad flags already; make its message one line naming the program."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser(argv: Sequence[str]) -> argparse.ArgumentParser:
    parser = _Parser(prog="companion", description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--version", action="version", version=f"companion {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    # Only import the module of the command actually asked for (its help is shown lazily).
    wanted = [a for a in argv if not a.startswith("-")]
    for name, module in COMMANDS.items():
        if wanted[:1] == [name]:
            mod = _load(module)
            p = sub.add_parser(name, help=mod.HELP, description=mod.HELP)
            mod.add_arguments(p)
            p.set_defaults(_run=mod.run)
        else:
            sub.add_parser(name, help=f"see `companion {name} --help`")
    bench = sub.add_parser("bench", help="offline benchmarks")
    bsub = bench.add_subparsers(dest="bench", metavar="BENCH", parser_class=_Parser)
    bsub.required = True
    for name, module in BENCHES.items():
        if wanted[:2] == ["bench", name]:
            mod = _load(module)
            p = bsub.add_parser(name, help=mod.HELP, description=mod.HELP)
            mod.add_arguments(p)
            p.set_defaults(_run=mod.run)
        else:
            bsub.add_parser(name, help=f"see `companion bench {name} --help`")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args_list = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser(args_list)
    args = parser.parse_args(args_list)
    run = getattr(args, "_run", None)
    if run is None:  # pragma: no cover - argparse requires a command
        parser.print_help()
        return 2
    try:
        return int(run(args))
    except CompanionError as exc:
        print(f"companion: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print("companion: interrupted", file=sys.stderr)
        return 130


#: commands whose process ends right after the command: no interpreter teardown (see :func:`entry`)
FAST_EXIT = frozenset({"run", "sim", "demo"})


def entry() -> None:
    """The process entry point (the ``companion`` script, ``python -m companion``).

    After ``run`` / ``sim`` / ``demo`` the process exits without the interpreter's teardown: freeing a long
    run's heap object by object and finalising ~1,100 modules took 0.2-1.2 s of wall time on a loaded
    2-core machine, in the service and again in its sim child (the service waits for it), while a SIGTERM
    must end a run within a second. Everything those commands write (tlog, report, truth CSV) is closed
    before they return; the log handlers and stdio are flushed here."""
    import logging
    import os

    argv = sys.argv[1:]
    rc = main(argv)
    if argv and argv[0] in FAST_EXIT:
        logging.shutdown()
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(rc)
    sys.exit(rc)


if __name__ == "__main__":  # pragma: no cover
    entry()
