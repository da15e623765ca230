"""Area-coverage bench (thesis 3.3.1): Tables 3.1-3.3, the R_cov sweep of Figure 3.7, literal vs compact.

Everything here returns plain dicts (JSON-ready); printing lives in :mod:`companion.commands.bench_coverage`
and figures in :mod:`companion.bench.coverage_plots`. Units: instance parameters in km (as in the thesis),
results in km and km^2, times in seconds.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, replace
from typing import Any

from companion.errors import ParameterError
from companion.ilp.coverage import CoverageSolution, Formulation, Method, solve_coverage
from companion.ilp.enumerate import enumerate_optimum
from companion.ilp.literal import MAX_FLOW_VARS, literal_size
from companion.ilp.model import ModelTooLargeError
from companion.ilp.problem import CoverageProblem
from companion.ilp.solve import SolverOptions

KM = 1000.0


@dataclass(frozen=True, slots=True)
class Instance:
    """One coverage instance in the thesis's units (km). ``hops=None`` means N - 1 (any route)."""

    name: str
    width_km: float = 50.0
    length_km: float = 100.0
    drone_grid_km: float = 10.0
    cover_grid_km: float = 2.0
    drones: int = 4
    r_cov_km: float = 7.5
    r_com_km: float = 25.0
    hops: int | None = None

    @property
    def hop_limit(self) -> int:
        return self.hops if self.hops is not None else max(1, self.drones - 1)

    def problem(self) -> CoverageProblem:
        """Validated model instance; ParameterError names the offending ``--flag``."""
        flags = {
            "width_m": "--width-km",
            "length_m": "--length-km",
            "drone_grid_m": "--drone-grid-km",
            "cover_grid_m": "--cover-grid-km",
            "n_drones": "--drones",
            "r_cov_m": "--r-cov-km",
            "r_com_m": "--r-com-km",
            "hops": "--hops",
        }
        try:
            return CoverageProblem.build(
                width_m=self.width_km * KM,
                length_m=self.length_km * KM,
                drone_grid_m=self.drone_grid_km * KM,
                cover_grid_m=self.cover_grid_km * KM,
                n_drones=self.drones,
                r_cov_m=self.r_cov_km * KM,
                r_com_m=self.r_com_km * KM,
                hops=self.hop_limit,
            )
        except ParameterError as exc:
            raise ParameterError(flags.get(exc.name, exc.name), str(exc).split(": ", 1)[-1]) from exc


TABLES = (
    Instance("Simulation 1 (Table 3.1)", r_cov_km=7.5),
    Instance("Simulation 2 (Table 3.2)", r_cov_km=25.0),
    Instance("Simulation 3 (Table 3.3)", r_cov_km=15.0),
)


def sweep_instances(base: Instance = TABLES[0]) -> list[Instance]:
    """Figure 3.7: R_cov from 7.5 to 37.5 km in 2.5 km steps, R_com = 25 km."""
    return [
        replace(base, name=f"sweep R_cov={7.5 + 2.5 * i:g} km", r_cov_km=7.5 + 2.5 * i) for i in range(13)
    ]


def comparison_instances() -> list[Instance]:
    """Small instances with the thesis's ranges and grids that the literal model can still solve."""
    maps = ((30.0, 30.0), (20.0, 50.0), (30.0, 40.0))
    return [
        Instance(f"{w:g}x{h:g} km R_cov={rc:g}", width_km=w, length_km=h, r_cov_km=rc)
        for w, h in maps
        for rc in (7.5, 15.0, 25.0)
    ]


def _solution_dict(inst: Instance, problem: CoverageProblem, sol: CoverageSolution) -> dict[str, Any]:
    g_km = problem.grid.cover_grid_m / KM
    map_km2 = problem.grid.width_m * problem.grid.length_m / KM**2
    disc_km2 = inst.drones * math.pi * inst.r_cov_km**2
    ideal_cells = min(problem.grid.n_cover_cells, inst.drones * problem.geometry.single_drone_cells())
    xy = problem.geometry.drone_xy_m
    return {
        "formulation": sol.formulation,
        "method": sol.method,
        "solver": sol.solver,
        "status": sol.status,
        "optimal": sol.optimal,
        "cells": list(sol.cells),
        "cells_xy_km": [[float(xy[c, 0] / KM), float(xy[c, 1] / KM)] for c in sol.cells],
        "covered_cells": sol.covered_cells,
        "covered_km2": sol.covered_cells * g_km**2,
        "frac_of_n_pi_r2": sol.covered_cells * g_km**2 / disc_km2,
        "frac_of_grid_ideal": sol.covered_cells / ideal_cells if ideal_cells else 0.0,
        "frac_of_map": sol.covered_cells * g_km**2 / map_km2,
        "n_pi_r2_km2": disc_km2,
        "grid_ideal_cells": ideal_cells,
        "total_hops": sol.total_hops,
        "max_hops": sol.max_hops,
        "objective": sol.objective if sol.has_solution else None,
        "model_objective": sol.model_objective,
        "build_s": sol.build_s,
        "solve_s": sol.solve_s,
        "n_vars": sol.n_vars,
        "n_binaries": sol.n_binaries,
        "n_constraints": sol.n_constraints,
    }


def run_instance(
    inst: Instance,
    formulation: Formulation,
    options: SolverOptions,
    *,
    max_flow_vars: int = MAX_FLOW_VARS,
    exhaustive: bool = True,
    max_placements: int = 3_000_000,
    method: Method = "auto",
) -> tuple[dict[str, Any], CoverageProblem, CoverageSolution | None]:
    """Solve one instance; the dict also holds the parameters, epsilon and (optionally) the exhaustive
    optimum over every placement, to show the solver's answer is the true optimum."""
    problem = inst.problem()
    base: dict[str, Any] = {
        "name": inst.name,
        **asdict(inst),
        "hops": inst.hop_limit,
        "epsilon": problem.eps,
        "n_drone_cells": problem.grid.n_drone_cells,
        "n_cover_cells": problem.grid.n_cover_cells,
        "literal_flow_vars": literal_size(problem),
    }
    sol: CoverageSolution | None = None
    try:
        method_used: Method = method if formulation == "compact" else "single"
        sol = solve_coverage(problem, formulation, options, max_flow_vars=max_flow_vars, method=method_used)
        base.update(_solution_dict(inst, problem, sol))
    except ModelTooLargeError as exc:
        base.update(
            {
                "formulation": formulation,
                "solver": options.name,
                "status": "too_large",
                "optimal": False,
                "cells": [],
                "covered_cells": None,
                "covered_km2": None,
                "solve_s": None,
                "note": str(exc),
            }
        )
    if exhaustive and math.comb(problem.grid.n_drone_cells, inst.drones) <= max_placements:
        t0 = time.perf_counter()
        ex = enumerate_optimum(problem, max_placements)
        base["exhaustive"] = {
            "objective": None if ex.best_objective == -math.inf else ex.best_objective,
            "covered_cells": ex.best_weighted_coverage,
            "total_hops": ex.best_total_hops,
            "n_optimal_placements": len(ex.best_cells),
            "n_feasible": ex.n_feasible,
            "n_placements": ex.n_placements,
            "time_s": time.perf_counter() - t0,
        }
        if sol is not None and sol.has_solution:
            base["matches_exhaustive"] = abs(sol.objective - ex.best_objective) <= 1e-6
        elif sol is not None:
            base["matches_exhaustive"] = ex.best_objective == -math.inf and sol.status == "infeasible"
    return base, problem, sol


Job = tuple[str, "Instance", Formulation]  # (group: tables / sweep / comparison, instance, formulation)


def run_job(
    options: SolverOptions,
    quick: SolverOptions,
    job: Job,
    *,
    max_flow_vars: int = MAX_FLOW_VARS,
    exhaustive: bool = True,
    method: Method = "auto",
) -> tuple[dict[str, Any], CoverageSolution | None]:
    """One bench job (the task ``bench coverage`` maps over its cluster): the table instances with
    ``options``, the sweep and comparison ones with ``quick``; the row (tagged with its group) and the
    solution (plain data, for the maps)."""
    group, inst, form = job
    row, _problem, sol = run_instance(inst, form, options if group == "tables" else quick,
                                      max_flow_vars=max_flow_vars, exhaustive=exhaustive, method=method)
    row["group"] = group
    return row, sol


def speedups(pairs: list[tuple[dict[str, Any], dict[str, Any]]]) -> dict[str, Any]:
    """Compact vs literal over instances both solved to proven optimality (same objective required)."""
    both = [(lit, com) for lit, com in pairs if lit.get("optimal") and com.get("optimal")]
    ratios = sorted(lit["solve_s"] / com["solve_s"] for lit, com in both if com["solve_s"] > 0)
    same = all(abs(lit["objective"] - com["objective"]) <= 1e-6 for lit, com in both)
    med = (
        ratios[len(ratios) // 2]
        if len(ratios) % 2
        else (0.5 * (ratios[len(ratios) // 2 - 1] + ratios[len(ratios) // 2]) if ratios else None)
    )
    return {
        "n_instances": len(pairs),
        "n_both_optimal": len(both),
        "identical_optima": same,
        "median_speedup": med,
        "min_speedup": ratios[0] if ratios else None,
        "max_speedup": ratios[-1] if ratios else None,
    }
