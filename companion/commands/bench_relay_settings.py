"""The options both relay benches share: ``bench relay``'s arguments checked into the bench's settings
(:mod:`companion.commands.bench_relay`, and the k-relay bench :mod:`companion.commands.bench_multirelay`
it hands ``--relays``/``--trackers`` to), and their results JSON writer.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

from companion.errors import ParameterError

if TYPE_CHECKING:
    from companion.bench.relay import BenchSettings
    from companion.core.planner import Mode

DEFAULT_RANGES = "50,100,150,200"


def bench_settings(args: argparse.Namespace) -> tuple[BenchSettings, list[int], list[float], list[Mode],
                                                         dict[str, list[str]], list[int]]:
    """The options of ``bench relay`` checked (one ParameterError naming the option) and turned into the
    bench's settings, scenarios, ranges (km), modes, algorithms per mode and horizons."""
    from companion.bench.relay import BenchSettings, parse_numbers, parse_scenarios
    from companion.core.kinematics import ControlSet
    from companion.core.planner import DEFAULT_ALGORITHMS, PLANNERS, LookaheadSettings

    try:
        scenarios = parse_scenarios(args.scenarios if args.scenarios is not None else
                                    ("0" if args.tracks else "0-19"))
    except ValueError as exc:
        raise ParameterError("--scenarios", str(exc)) from None
    try:
        ranges = parse_numbers(args.ranges or [DEFAULT_RANGES])
    except ValueError as exc:
        raise ParameterError("--ranges", str(exc)) from None
    bad = [r for r in ranges if not r > 0]
    if bad:
        raise ParameterError("--ranges", f"ranges must be > 0 km, got {bad[0]:g}")
    try:
        horizons = [int(h) for h in parse_numbers(args.horizon or ["0,4"], integer=True)]
    except ValueError as exc:
        raise ParameterError("--horizon", str(exc)) from None
    for h in [*horizons, args.lookahead_horizon]:
        if not 0 <= h <= 8:
            raise ParameterError("--horizon", f"horizons must be integers in [0, 8], got {h}")
    try:
        speeds = tuple(parse_numbers([args.speeds])) if args.speeds.strip() else ()
        turns = tuple(parse_numbers([args.heading_changes])) if args.heading_changes.strip() else ()
    except ValueError as exc:
        raise ParameterError("--speeds/--heading-changes", str(exc)) from None
    if not speeds:
        raise ParameterError("--speeds", "the control set needs at least one speed")
    if not turns:
        raise ParameterError("--heading-changes", "the control set needs at least one heading change")
    controls = ControlSet.from_degrees(speeds, turns, args.step)
    for name, value in (("--update-period", args.update_period), ("--lookahead-s", args.lookahead_s),
                        ("--lookahead-far", args.lookahead_far)):
        if not (math.isfinite(value) and value >= 0):
            raise ParameterError(name, f"must be finite and >= 0, got {value!r}")
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration >= args.step):
        raise ParameterError("--duration", f"must be >= the step ({args.step} s), got {args.duration!r}")
    if args.noise_run < 0:
        raise ParameterError("--noise-run", f"must be >= 0, got {args.noise_run}")
    if args.workers is not None and args.workers < 1:
        raise ParameterError("--workers", f"must be >= 1, got {args.workers}")
    modes: list[Mode] = [args.mode] if args.mode else ["single", "multi"]
    algorithms: dict[str, list[str]] = {}
    for m in modes:
        if args.algorithm:
            for a in args.algorithm:
                if a not in PLANNERS:
                    raise ParameterError("--algorithm",
                                         f"unknown algorithm {a!r}; expected one of {', '.join(PLANNERS)}")
            algorithms[m] = list(dict.fromkeys(args.algorithm))
        else:
            algorithms[m] = list(DEFAULT_ALGORITHMS[m])
    tracks_path = None
    if args.tracks:
        from companion.tracks_io import load_tracks_csv

        load_tracks_csv(args.tracks)  # validate once here: one clear error line, before any worker starts
        tracks_path = str(Path(args.tracks).resolve())
    settings = BenchSettings(
        control_set=controls,
        update_period_s=args.update_period,
        lookahead=LookaheadSettings(lookahead_s=max(args.lookahead_s, args.step),
                                    endgame=args.lookahead_endgame, far_s=args.lookahead_far),
        lookahead_horizon=args.lookahead_horizon,
        tracks_path=tracks_path,
        duration_s=args.duration,
        measurement_run=args.noise_run,
    )
    return settings, scenarios, ranges, modes, algorithms, horizons


def write_json(out: Path, doc: dict[str, Any]) -> None:
    """Write a bench's results JSON (parents made); an unwritable path is a ParameterError on --json."""
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(doc, indent=1))
    except OSError as exc:
        raise ParameterError("--json", f"cannot write {out}: {exc.strerror or exc}") from exc
