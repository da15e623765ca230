"""The k-relay bench's tables (:func:`print_tables`), and ``companion bench relay --from-json FILE ...``
for k-relay results: report saved runs, merged.

Files of one fleet (relays, trackers) and the same bench settings pool: a sweep split over scenarios or
machines, a sweep stopped midway (its partial file, ``complete: false``; only whole scenarios are kept),
and the same scenarios on other noise draws (``--noise-run``: a run is keyed by its draw too, so the
pooled ratio is over scenarios x draws). The same run twice must agree; other settings must match.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from companion.errors import ParameterError

#: Settings that must agree between pooled files (the fleet is checked first).
SAME = ("duration_s", "tracks", "step_s", "lookahead_s", "lookahead_far_s", "lookahead_horizon",
        "joint_programme", "joint_pair_far", "joint_target_margin", "speeds_mps", "heading_changes_deg")
#: What a file written before a setting existed planned with.
BEFORE = {"joint_pair_far": False, "joint_target_margin": 0.25}


def k_relay_files(paths: list[str]) -> bool:
    """Whether the first readable file holds k-relay results (its settings name ``relays`` >= 2)."""
    for p in paths:
        try:
            saved = json.loads(Path(p).read_text()).get("settings", {})
        except (OSError, ValueError, AttributeError):
            continue
        return isinstance(saved, dict) and int(saved.get("relays", 1) or 1) >= 2
    return False


def load_k_files(paths: list[str]) -> tuple[dict[str, Any], list[dict[str, Any]], list[dict[str, Any]]]:
    """The first file's settings, the merged runs (each with its ``noise_run``), one record per file."""
    first: dict[str, Any] = {}
    runs: dict[tuple[Any, ...], dict[str, Any]] = {}
    sources = []
    for p in paths:
        try:
            doc = json.loads(Path(p).read_text())
            saved, file_runs = doc["settings"], doc["runs"]
            fleet = (int(saved["relays"]), int(saved["trackers"]))
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise ParameterError("--from-json", f"{p}: not a k-relay bench relay JSON ({exc})") from None
        if not first:
            first = saved
        elif fleet != (first["relays"], first["trackers"]):
            raise ParameterError("--from-json", f"{p}: {fleet[0]} relays and {fleet[1]} trackers, an earlier "
                                                f"file {first['relays']} and {first['trackers']}")
        for name in SAME:
            mine, theirs = (d.get(name, BEFORE.get(name)) for d in (saved, first))
            if mine != theirs:
                raise ParameterError("--from-json", f"{p}: {name} {mine!r}, an earlier file {theirs!r}")
        draw = int(saved.get("noise_run", 0) or 0)
        sources.append({"file": p, "complete": doc.get("complete", True), "noise_run": draw,
                        "runs": len(file_runs)})
        for r in file_runs:
            key = (draw, r["scenario"], r["range_km"], r["mode"], r["algorithm"], r["horizon_steps"])
            old = runs.setdefault(key, {**r, "noise_run": draw})
            if old["connected_s"] != r["connected_s"]:
                raise ParameterError("--from-json", f"{p}: run {key[1:]} (noise draw {draw}) differs from an "
                                                    "earlier file's")
    per: dict[tuple[int, int], int] = {}  # a partial file may hold some of a scenario's runs: whole ones
    for r in runs.values():
        per[(r["noise_run"], r["scenario"])] = per.get((r["noise_run"], r["scenario"]), 0) + 1
    full = max(per.values(), default=0)
    dropped = sorted(g for g, c in per.items() if c < full)
    kept = [r for r in runs.values() if (r["noise_run"], r["scenario"]) not in dropped]
    sources.append({"dropped_incomplete": [{"noise_run": d, "scenario": s} for d, s in dropped]})
    kept.sort(key=lambda r: (r["noise_run"], r["scenario"], r["mode"], r["range_km"]))
    return first, kept, sources


def report_files(args: argparse.Namespace, k: int, n: int | None) -> int:
    """Tables of the merged files; the merged runs and aggregates to ``--json`` (never over an input)."""
    from rich.console import Console

    from companion.bench.multirelay import aggregate_k
    from companion.commands.bench_relay_settings import write_json

    saved, runs, sources = load_k_files(args.from_json)
    fk, fn = int(saved["relays"]), int(saved["trackers"])
    if k not in (1, fk) or (n is not None and n != fn):
        raise ParameterError("--relays/--trackers", f"the files hold {fk} relays and {fn} trackers")
    if not runs:
        raise ParameterError("--from-json", "no complete scenario in the files")
    console = Console() if Console().is_terminal else Console(width=160)
    groups = sorted({(r["noise_run"], r["scenario"]) for r in runs})
    draws = sorted({d for d, _ in groups})
    console.print(f"{len(args.from_json)} file(s): {len(groups)} scenario run(s) "
                  f"({len({s for _, s in groups})} scenario(s), noise draw(s) {draws})")
    aggregates = aggregate_k(runs)
    print_tables(console, aggregates, fk, fn, len(groups))
    out = Path(args.json)
    if any(out.resolve() == Path(p).resolve() for p in args.from_json):
        console.print(f"not written: --json {out} is one of the inputs")
        return 0
    write_json(out, {"settings": {**saved, "scenarios": sorted({s for _, s in groups}), "noise_runs": draws},
                     "sources": sources, "complete": True, "runs": runs, "aggregates": aggregates})
    console.print(f"wrote {out}")
    return 0


def print_tables(console: Any, aggregates: list[dict[str, Any]], k: int, n: int, n_scenarios: int) -> None:
    """Per mode: connected / ideal per planner and range (k-relay ideal | single-relay ideal)."""
    from rich.table import Table

    from companion.bench.multirelay import CLAIRVOYANT

    modes = sorted({a["mode"] for a in aggregates}, key=["single", "multi"].index)
    ranges = sorted({a["range_km"] for a in aggregates})
    for mode in modes:
        table = Table(
            title=f"{k} relay(s), {n} trackers, {mode}-hop: connected / ideal, pooled over "
            f"{n_scenarios} scenario run(s) (k-relay ideal (95 % CI over scenarios) | single-relay ideal)"
        )
        table.add_column("planner")
        for rng in ranges:
            table.add_column(f"{rng:g} km", justify="right")
        rows = sorted({(a["algorithm"], a["horizon_steps"]) for a in aggregates if a["mode"] == mode})
        for alg, h in rows:
            cells = []
            for rng in ranges:
                cell = (mode, alg, h, rng)
                a = next((x for x in aggregates
                          if (x["mode"], x["algorithm"], x["horizon_steps"], x["range_km"]) == cell), None)
                if a is None:
                    cells.append("-")
                    continue
                pct = [f"{100 * v:.1f}" if v is not None else "-" for v in (a["ratio"], a["ratio_one"])]
                ci = a.get("ratio_ci")
                if ci is not None:  # the 95 % bootstrap over scenarios (aggregate_k)
                    pct[0] += f" ({100 * ci[0]:.1f}-{100 * ci[1]:.1f})"
                cells.append(f"{pct[0]} | {pct[1]}" if k > 1 else pct[0])
            table.add_row(alg if alg == CLAIRVOYANT else f"{alg} F{h}", *cells)
        console.print(table)
        if k > 1:
            gaps = [a for a in aggregates if a["mode"] == mode and a["gap"] > 0]
            worst = max((a["gap"] for a in gaps), default=0.0)
            console.print(
                f"ideal bound {'exact' if not gaps else f'bracketed: gap up to {100 * worst:.2f} %'}"
                " (ratio uses the upper side)"
            )
