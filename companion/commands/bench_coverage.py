"""`companion bench coverage`: thesis Tables 3.1-3.3, the Figure 3.7 sweep and literal vs compact."""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path
from statistics import median
from typing import Any

from companion.bench.executor import add_arguments as add_execution_arguments
from companion.errors import ParameterError

HELP = "area-coverage ILPs: Tables 3.1-3.3, the R_cov sweep (Fig. 3.7), literal vs compact speed-up"

_INSTANCE_FLAGS = (
    "width_km",
    "length_km",
    "drone_grid_km",
    "cover_grid_km",
    "drones",
    "r_cov_km",
    "r_com_km",
    "hops",
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group(
        "pose one instance (any of these runs just that instance; others default to Table 3.1)"
    )
    g.add_argument("--width-km", type=float, help="map width w (default 50)")
    g.add_argument("--length-km", type=float, help="map length l (default 100)")
    g.add_argument("--drone-grid-km", type=float, help="drone placement grid G (default 10)")
    g.add_argument("--cover-grid-km", type=float, help="coverage grid g (default 2)")
    g.add_argument("--drones", type=int, help="number of drones N (default 4)")
    g.add_argument("--r-cov-km", type=float, help="coverage range R_cov (default 7.5)")
    g.add_argument("--r-com-km", type=float, help="communication range R_com (default 25)")
    g.add_argument("--hops", type=int, help="hop limit t between any two drones (default N - 1: any route)")
    p.add_argument("--formulation", choices=("literal", "compact"), default="compact")
    p.add_argument(
        "--solver",
        choices=("cbc", "highs"),
        default="cbc",
        help="MILP solver (default cbc, bundled with PuLP; highs needs the highspy package)",
    )
    p.add_argument(
        "--method",
        choices=("auto", "single", "lexicographic"),
        default="auto",
        help="compact solve: one eps model, or max coverage then min hops (auto: lexicographic when exact)",
    )
    p.add_argument("--time-limit-s", type=float, default=120.0, help="per table/posed solve (default 120)")
    p.add_argument(
        "--sweep-time-limit-s",
        type=float,
        default=30.0,
        help="per sweep and comparison solve (default 30; a stopped solve is reported as not proven)",
    )
    p.add_argument("--gap", type=float, default=0.0, help="relative MIP gap (default 0: prove optimality)")
    p.add_argument(
        "--max-flow-vars",
        type=int,
        default=400_000,
        help="largest literal model attempted, in flow variables (default 400000)",
    )
    p.add_argument("--no-sweep", action="store_true", help="skip the Figure 3.7 sweep")
    p.add_argument("--no-compare", action="store_true", help="skip literal vs compact on small instances")
    p.add_argument("--no-exhaustive", action="store_true", help="skip the check against every placement")
    p.add_argument("--no-plots", action="store_true")
    p.add_argument("--out", type=Path, default=Path("out/bench_coverage"), help="directory for PNG/JSON")
    p.add_argument("--json", type=Path, help="results JSON (default OUT/coverage.json)")
    p.add_argument("--workers", metavar="N", type=int, default=1,
                   help="local worker processes of a Dask LocalCluster, one solve each at a time (default 1: "
                        "in this process, solve times undisturbed); ignored with --scheduler")
    add_execution_arguments(p)


def _check_flags(args: argparse.Namespace) -> None:
    for name in ("width_km", "length_km", "drone_grid_km", "cover_grid_km", "r_cov_km", "r_com_km"):
        v = getattr(args, name)
        if v is not None and not (math.isfinite(v) and v > 0):
            raise ParameterError("--" + name.replace("_", "-"), f"must be > 0 km, got {v:g}")
    if args.drones is not None and args.drones < 1:
        raise ParameterError("--drones", f"must be >= 1, got {args.drones}")
    if args.hops is not None and args.hops < 1:
        raise ParameterError("--hops", f"the hop limit must be >= 1, got {args.hops}")
    for flag in ("time_limit_s", "sweep_time_limit_s"):
        v = getattr(args, flag)
        if not (math.isfinite(v) and v > 0):
            raise ParameterError("--" + flag.replace("_", "-"), f"must be > 0, got {v:g}")
    if not (math.isfinite(args.gap) and 0 <= args.gap < 1):
        raise ParameterError("--gap", f"must be in [0, 1), got {args.gap:g}")


def run(args: argparse.Namespace) -> int:
    from functools import partial

    from rich.console import Console
    from rich.progress import Progress

    from companion.bench import coverage as cb
    from companion.bench.executor import from_args, map_chunks
    from companion.ilp.coverage import Formulation
    from companion.ilp.solve import SolverOptions, make_solver

    _check_flags(args)
    execution = from_args(args, args.workers)
    options = SolverOptions(args.solver, args.time_limit_s, args.gap)
    quick = SolverOptions(args.solver, min(args.time_limit_s, args.sweep_time_limit_s), args.gap)
    make_solver(options)  # fail early, one line, if the solver is missing
    console = Console()
    custom = any(getattr(args, f) is not None for f in _INSTANCE_FLAGS)
    base = cb.TABLES[0]
    kw = {f: getattr(args, f) for f in _INSTANCE_FLAGS if getattr(args, f) is not None}
    tables = [cb.Instance("custom instance", **{**_fields(base), **kw})] if custom else list(cb.TABLES)
    for inst in tables:
        inst.problem()  # validate every instance before any solve
    jobs: list[tuple[str, Any, Formulation]] = [("tables", i, args.formulation) for i in tables]
    if not custom:
        jobs += [("tables", i, "literal" if args.formulation == "compact" else "compact") for i in tables]
        if not args.no_sweep:
            jobs += [("sweep", i, args.formulation) for i in cb.sweep_instances()]
        if not args.no_compare:
            for inst in cb.comparison_instances():
                jobs += [("comparison", inst, "compact"), ("comparison", inst, "literal")]
    rows: dict[str, list[dict[str, Any]]] = {"tables": [], "sweep": [], "comparison": []}
    t_start = time.perf_counter()
    with Progress(console=console, transient=True) as progress:
        task = progress.add_task("solving", total=len(jobs))

        def done(i: int, _res: Any) -> None:
            progress.update(task, advance=1, description=f"{jobs[i][2]:7s} {jobs[i][1].name} done")

        run = partial(cb.run_job, options, quick, max_flow_vars=args.max_flow_vars,
                      exhaustive=not args.no_exhaustive, method=args.method)
        results, record = map_chunks(run, jobs, execution, done, max_chunk=1)
    for (group, inst, form), (row, sol) in zip(jobs, results, strict=True):
        if (
            not args.no_plots
            and group == "tables"
            and sol is not None
            and sol.has_solution
            and form == args.formulation
        ):
            from companion.bench.coverage_plots import plot_coverage_map

            stem = "custom" if custom else f"sim{len(rows['tables']) + 1}"
            title = f"{inst.name}: {row['covered_km2']:.0f} km2 ({100 * row['frac_of_map']:.1f} % of map)"
            png = args.out / f"{stem}_map.png"
            row["png"] = str(plot_coverage_map(inst.problem(), sol.cells, png, title))
        rows[group].append(row)
    summary = _summary(rows, args)
    summary["bench_wall_s"] = time.perf_counter() - t_start
    _print(console, rows, summary, args)
    if not args.no_plots and rows["sweep"]:
        from companion.bench.coverage_plots import plot_sweep

        summary["sweep_png"] = str(plot_sweep(rows["sweep"], args.out / "sweep.png"))
    out = args.json or args.out / "coverage.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    payload = {
        "instances": rows["tables"] + rows["sweep"],
        "comparison": rows["comparison"],
        "summary": summary,
        "execution": record,
    }
    out.write_text(json.dumps(payload, indent=2, default=float))
    console.print(f"results: {out}")
    return 0


def _fields(inst: Any) -> dict[str, Any]:
    return {f: getattr(inst, f) for f in _INSTANCE_FLAGS}


def _summary(rows: dict[str, list[dict[str, Any]]], args: argparse.Namespace) -> dict[str, Any]:
    from companion.bench.coverage import speedups

    main = [r for r in rows["tables"] + rows["sweep"] if r["formulation"] == args.formulation]
    times = [r["solve_s"] for r in main if r.get("solve_s") is not None]
    comp = rows["comparison"]
    pairs = [(comp[i + 1], comp[i]) for i in range(0, len(comp) - 1, 2)]
    return {
        "formulation": args.formulation,
        "solver": args.solver,
        "all_optimal": all(r.get("optimal") for r in main),
        "max_solve_s": max(times) if times else None,
        "median_solve_s": median(times) if times else None,
        "all_match_exhaustive": all(r.get("matches_exhaustive", True) for r in main),
        "literal_vs_compact": speedups(pairs) if pairs else None,
    }


def _fmt(v: Any, spec: str = ".2f") -> str:
    return "-" if v is None else format(v, spec)


def _print(
    console: Any, rows: dict[str, list[dict[str, Any]]], summary: dict[str, Any], args: argparse.Namespace
) -> None:
    from rich.table import Table

    for r in rows["tables"]:
        if r["formulation"] != args.formulation:
            continue
        t = Table(title=r["name"], show_header=True)
        t.add_column("Parameter")
        t.add_column("Value", justify="right")
        for label, key, unit in (
            ("Number of Drones", "drones", ""),
            ("Width", "width_km", " km"),
            ("Length", "length_km", " km"),
            ("Coverage Range", "r_cov_km", " km"),
            ("Communication Range", "r_com_km", " km"),
            ("Hop limit t", "hops", ""),
            ("Grid Size for Drones", "drone_grid_km", " km"),
            ("Grid Size for Coverage", "cover_grid_km", " km"),
        ):
            t.add_row(label, f"{r[key]:g}{unit}")
        t.add_section()
        _result_rows(t, r)
        other = next((o for o in rows["tables"] if o["name"] == r["name"] and o is not r), None)
        if other is not None:
            t.add_row(f"{other['formulation']} formulation", _status(other))
        console.print(t)
    if rows["sweep"]:
        t = Table(title="Figure 3.7 sweep (R_com = 25 km)")
        for c in (
            "R_cov km",
            "covered km2",
            "% of map",
            "% of N pi R2",
            "hops H",
            "solve s",
            "status",
            "= exhaustive",
        ):
            t.add_column(c, justify="right")
        for r in rows["sweep"]:
            t.add_row(
                f"{r['r_cov_km']:g}",
                _fmt(r["covered_km2"], ".0f"),
                _fmt(_pct(r, "frac_of_map"), ".1f"),
                _fmt(_pct(r, "frac_of_n_pi_r2"), ".1f"),
                str(r.get("total_hops", "-")),
                _fmt(r["solve_s"]),
                r["status"],
                str(r.get("matches_exhaustive", "-")),
            )
        console.print(t)
    if rows["comparison"]:
        t = Table(title="literal vs compact (instances small enough for the literal model)")
        for c in ("instance", "literal s", "literal", "compact s", "compact", "same optimum", "speed-up"):
            t.add_column(c, justify="right")
        comp = rows["comparison"]
        for com, lit in zip(comp[0::2], comp[1::2], strict=False):
            same = (
                lit.get("objective") is not None
                and com.get("objective") is not None
                and abs(lit["objective"] - com["objective"]) <= 1e-6
            )
            sp = lit["solve_s"] / com["solve_s"] if lit.get("solve_s") and com.get("solve_s") else None
            t.add_row(
                com["name"],
                _fmt(lit["solve_s"]),
                lit["status"],
                _fmt(com["solve_s"]),
                com["status"],
                str(same),
                _fmt(sp, ".1f"),
            )
        console.print(t)
    console.print(f"summary: {json.dumps(summary, default=float)}")


def _pct(r: dict[str, Any], key: str) -> float | None:
    v = r.get(key)
    return None if v is None else 100.0 * v


def _status(r: dict[str, Any]) -> str:
    if r["status"] == "too_large":
        return f"not built: {r.get('note', '')}"
    return f"{r['status']} in {_fmt(r['solve_s'])} s"


def _result_rows(t: Any, r: dict[str, Any]) -> None:
    if r.get("covered_km2") is None:
        t.add_row("Result", _status(r))
        return
    t.add_row("Covered area", f"{r['covered_km2']:.0f} km2 ({r['covered_cells']} cells)")
    t.add_row("of N pi R_cov^2", f"{100 * r['frac_of_n_pi_r2']:.1f} % of {r['n_pi_r2_km2']:.2f} km2")
    t.add_row("of the grid's ideal (N full discs)", f"{100 * r['frac_of_grid_ideal']:.1f} %")
    t.add_row("of the map", f"{100 * r['frac_of_map']:.1f} %")
    t.add_row("Drone cells (centres, km)", " ".join(f"({x:g},{y:g})" for x, y in r["cells_xy_km"]))
    t.add_row("Total hops H / diameter", f"{r['total_hops']} / {r['max_hops']}")
    t.add_row(f"Solve ({r['formulation']}, {r['solver']})", f"{r['solve_s']:.2f} s, {r['status']}")
    t.add_row("Model size", f"{r['n_vars']} vars ({r['n_binaries']} integer), {r['n_constraints']} rows")
    if "exhaustive" in r:
        ex = r["exhaustive"]
        t.add_row(
            "Exhaustive check",
            f"{r.get('matches_exhaustive')} ({ex['n_placements']} placements, "
            f"{ex['n_optimal_placements']} optimal, {ex['time_s']:.2f} s)",
        )
