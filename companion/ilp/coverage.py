"""Solve a coverage instance with either formulation; the result is scored independently of the solver.

>>> p = CoverageProblem.build(width_m=50e3, length_m=100e3, drone_grid_m=10e3, cover_grid_m=2e3,
...                           n_drones=4, r_cov_m=7.5e3, r_com_m=25e3, hops=3)
>>> sol = solve_coverage(p)                      # compact formulation, CBC
>>> sol.optimal, sol.covered_cells               # doctest: +SKIP
(True, 180)
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from companion.errors import ParameterError, SolverError
from companion.ilp.compact import TrackerLayer, build_compact
from companion.ilp.literal import MAX_FLOW_VARS, build_literal
from companion.ilp.model import BuiltModel
from companion.ilp.problem import CoverageProblem
from companion.ilp.solve import SolverOptions, solve_model

Formulation = Literal["literal", "compact"]
FORMULATIONS: tuple[Formulation, ...] = ("literal", "compact")


@dataclass(frozen=True, slots=True)
class CoverageSolution:
    """One solve. Coverage, hops and ``objective`` are recomputed from the chosen cells (not read from
    the solver's y/f/r values); ``model_objective`` is the solver's own value, for cross-checking."""

    formulation: str
    solver: str
    status: str  #: see :mod:`companion.ilp.solve`
    optimal: bool  #: proven optimal (zero gap)
    cells: tuple[int, ...]  #: chosen placement cells, sorted (empty without a solution)
    covered_cells: int
    covered_m2: float
    weighted_coverage: float
    total_hops: int  #: H (ordered pairs); 0 without a solution
    max_hops: int  #: network diameter in hops
    objective: float  #: weighted_coverage - eps * H
    model_objective: float | None
    build_s: float
    solve_s: float
    n_vars: int
    n_binaries: int
    n_constraints: int
    tracker_cells: tuple[int, ...] = ()  #: per labelled tracker (only with a TrackerLayer)

    @property
    def has_solution(self) -> bool:
        return bool(self.cells)


@dataclass(frozen=True, slots=True)
class _Sizes:
    n_vars: int
    n_binaries: int
    n_constraints: int


def build(
    problem: CoverageProblem,
    formulation: Formulation,
    *,
    max_flow_vars: int = MAX_FLOW_VARS,
    trackers: TrackerLayer | None = None,
) -> BuiltModel:
    if formulation == "compact":
        return build_compact(problem, trackers)
    if formulation == "literal":
        if trackers is not None:
            raise ParameterError("formulation", "labelled trackers need the compact formulation")
        return build_literal(problem, max_flow_vars)
    raise ParameterError("formulation", f"must be 'literal' or 'compact', got {formulation!r}")


def solve_coverage(
    problem: CoverageProblem,
    formulation: Formulation = "compact",
    options: SolverOptions | None = None,
    *,
    max_flow_vars: int = MAX_FLOW_VARS,
    trackers: TrackerLayer | None = None,
) -> CoverageSolution:
    """Build and solve; an infeasible instance comes back with ``status='infeasible'`` and no cells.

    Raises ModelTooLargeError (a SolverError) when the literal model exceeds ``max_flow_vars``, and
    SolverError when the solver is missing or returns a placement that violates the model.
    """
    opts = options or SolverOptions()
    built = build(problem, formulation, max_flow_vars=max_flow_vars, trackers=trackers)
    out = solve_model(built.prob, opts)
    sizes = _Sizes(built.n_vars, built.n_binaries, built.n_constraints)
    if not out.has_solution:
        return CoverageSolution(
            formulation=formulation,
            solver=opts.name,
            status=out.status,
            optimal=False,
            cells=(),
            covered_cells=0,
            covered_m2=0.0,
            weighted_coverage=0.0,
            total_hops=0,
            max_hops=0,
            objective=float("-inf"),
            model_objective=None,
            build_s=built.build_s,
            solve_s=out.solve_s,
            n_vars=sizes.n_vars,
            n_binaries=sizes.n_binaries,
            n_constraints=sizes.n_constraints,
        )
    cells = built.chosen_cells()
    if len(cells) != problem.n_drones:
        raise SolverError(f"{opts.name} returned {len(cells)} drones, expected {problem.n_drones}")
    score = problem.evaluate(cells)
    if not score.feasible:
        raise SolverError(f"{opts.name} returned a placement {cells} that breaks the hop limit")
    g = problem.grid.cover_grid_m
    return CoverageSolution(
        formulation=formulation,
        solver=opts.name,
        status=out.status,
        optimal=out.optimal,
        cells=score.cells,
        covered_cells=score.covered_cells,
        covered_m2=score.covered_cells * g * g,
        weighted_coverage=score.weighted_coverage,
        total_hops=score.total_hops,
        max_hops=score.max_hops,
        objective=score.objective,
        model_objective=out.model_objective,
        build_s=built.build_s,
        solve_s=out.solve_s,
        tracker_cells=built.tracker_cells(problem.n_drones) if trackers is not None else (),
        n_vars=sizes.n_vars,
        n_binaries=sizes.n_binaries,
        n_constraints=sizes.n_constraints,
    )
