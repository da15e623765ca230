"""Solve a coverage instance with either formulation; the result is scored independently of the solver.

>>> p = CoverageProblem.build(width_m=50e3, length_m=100e3, drone_grid_m=10e3, cover_grid_m=2e3,
...                           n_drones=4, r_cov_m=7.5e3, r_com_m=25e3, hops=3)
>>> sol = solve_coverage(p)                      # compact formulation, CBC
>>> sol.optimal, sol.covered_cells               # doctest: +SKIP
(True, 180)
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from typing import Literal

import numpy as np

from companion.errors import ParameterError, SolverError
from companion.ilp.bounds import Restriction, coverage_conflicts, max_diameter
from companion.ilp.compact import build_compact
from companion.ilp.compact_labels import TrackerLayer
from companion.ilp.heuristic import greedy_placement
from companion.ilp.literal import MAX_FLOW_VARS, build_literal
from companion.ilp.model import BuiltModel
from companion.ilp.problem import CoverageProblem
from companion.ilp.solve import SolveOutcome, SolverOptions, solve_model

Formulation = Literal["literal", "compact"]
FORMULATIONS: tuple[Formulation, ...] = ("literal", "compact")
Method = Literal["auto", "single", "lexicographic"]
METHODS: tuple[Method, ...] = ("auto", "single", "lexicographic")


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
    method: str = "single"  #: "single" (one eps model) or "lexicographic" (two stages, see solve_coverage)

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


def lexicographic_is_exact(problem: CoverageProblem) -> bool:
    """True when "most coverage, then fewest total hops" is exactly the optimum of coverage - eps * H.

    That holds when every weight is an integer (coverage differences are >= 1) and eps * H < 1 for every
    feasible placement (eps * N (N - 1) min(t, N - 1) < 1; the default epsilon satisfies it).
    """
    w = problem.w
    return bool(np.all(w == np.round(w))) and problem.eps * problem.max_total_hops < 1.0


def solve_coverage(
    problem: CoverageProblem,
    formulation: Formulation = "compact",
    options: SolverOptions | None = None,
    *,
    max_flow_vars: int = MAX_FLOW_VARS,
    trackers: TrackerLayer | None = None,
    method: Method = "auto",
) -> CoverageSolution:
    """Build and solve; an infeasible instance comes back with ``status='infeasible'`` and no cells.

    ``method``: ``"single"`` solves the one model ``coverage - eps * H``; ``"lexicographic"`` (compact,
    no trackers, needs :func:`lexicographic_is_exact`) solves (1) max coverage alone, then (2) whether a
    placement covering the proven optimum C* has fewer hops (cells/pairs/triples that cannot reach the
    coverage asked for excluded, :mod:`companion.ilp.bounds`) - the same optimum, usually much faster.
    ``"auto"`` picks the lexicographic solve whenever it is exact and there is a hop term, else single.
    ``optimal`` is True only when every stage was proven optimal. Raises ModelTooLargeError (a
    SolverError) when the literal model exceeds ``max_flow_vars``, and SolverError when the solver is
    missing or returns a placement that violates the model.
    """
    opts = options or SolverOptions()
    lex_possible = (
        formulation == "compact" and trackers is None and problem.n_drones >= 2 and problem.eps > 0
    )
    if method == "lexicographic" and not (lex_possible and lexicographic_is_exact(problem)):
        raise ParameterError(
            "method",
            "the lexicographic solve needs the compact formulation, no trackers, N >= 2, integer weights "
            "and 0 < eps * max H < 1",
        )
    if method not in METHODS:
        raise ParameterError("method", f"must be one of {', '.join(METHODS)}, got {method!r}")
    if method != "single" and lex_possible and lexicographic_is_exact(problem):
        return _solve_lexicographic(problem, opts)
    built = build(problem, formulation, max_flow_vars=max_flow_vars, trackers=trackers)
    out = solve_model(built.prob, opts)
    return _result(problem, formulation, opts, built, out, "single")


def _result(
    problem: CoverageProblem,
    formulation: str,
    opts: SolverOptions,
    built: BuiltModel,
    out: SolveOutcome,
    method: str,
    *,
    build_s: float | None = None,
    solve_s: float | None = None,
    status: str | None = None,
    optimal: bool | None = None,
    model_objective: float | None = None,
) -> CoverageSolution:
    """The solution record of ``built`` after ``out`` (timings/status overridable for staged solves)."""
    sizes = _Sizes(built.n_vars, built.n_binaries, built.n_constraints)
    common = {
        "formulation": formulation,
        "solver": opts.name,
        "status": out.status if status is None else status,
        "build_s": built.build_s if build_s is None else build_s,
        "solve_s": out.solve_s if solve_s is None else solve_s,
        "n_vars": sizes.n_vars,
        "n_binaries": sizes.n_binaries,
        "n_constraints": sizes.n_constraints,
        "method": method,
    }
    if not out.has_solution:
        return CoverageSolution(
            optimal=False,
            cells=(),
            covered_cells=0,
            covered_m2=0.0,
            weighted_coverage=0.0,
            total_hops=0,
            max_hops=0,
            objective=float("-inf"),
            model_objective=None,
            **common,  # type: ignore[arg-type]
        )
    cells = built.chosen_cells()
    if len(cells) != problem.n_drones:
        raise SolverError(f"{opts.name} returned {len(cells)} drones, expected {problem.n_drones}")
    score = problem.evaluate(cells)
    if not score.feasible:
        raise SolverError(f"{opts.name} returned a placement {cells} that breaks the hop limit")
    g = problem.grid.cover_grid_m
    return CoverageSolution(
        optimal=out.optimal if optimal is None else optimal,
        cells=score.cells,
        covered_cells=score.covered_cells,
        covered_m2=score.covered_cells * g * g,
        weighted_coverage=score.weighted_coverage,
        total_hops=score.total_hops,
        max_hops=score.max_hops,
        objective=score.objective,
        model_objective=out.model_objective if model_objective is None else model_objective,
        tracker_cells=built.tracker_cells(problem.n_drones) if built.assign else (),
        **common,  # type: ignore[arg-type]
    )


def _solve_lexicographic(
    problem: CoverageProblem,
    opts: SolverOptions,
    symmetry: bool = True,
    pair_hops: bool | None = None,
) -> CoverageSolution:
    """Stage 1: max coverage (eps = 0: no reach rows unless the hop limit binds), after a greedy placement
    (:mod:`companion.ilp.heuristic`) of coverage L has ruled out the cells/pairs/triples that cannot reach
    L; the model keeps coverage >= L - 1/2, valid since L is attained (stopped before an incumbent of its
    own, stage 1 returns the greedy placement as ``feasible``). Stage 2: is there a placement with
    coverage >= C* - 1/2 (exact for integer weights) and fewer hops, H <= H_1 - 2 (H_1: stage 1's
    placement; H counts ordered pairs, so it is even)? Such a network has a diameter of at most
    :func:`~companion.ilp.bounds.max_diameter` (N, H_1 - 2), which becomes stage 2's hop limit and sharpens
    its exclusions; an infeasible stage 2 proves stage 1's placement optimal, and none is needed when no
    connected network can have fewer hops. ``pair_hops``: for N <= 4 stage 2 counts hops with pair
    products instead of reach layers (:func:`companion.ilp.compact.build_compact`; on by default). No MIP
    start is given to stage 2 (stage 1's placement breaks its cutoff). Both stages know a good solution
    (the greedy floor, the cutoff), so both solve with ``proof=True`` (:mod:`companion.ilp.solve`)."""
    n = problem.n_drones
    pair_hops = (True if pair_hops is None else pair_hops) and n <= 4
    geo = problem.geometry
    t0 = time.perf_counter()
    p1 = CoverageProblem(geo, n, problem.hops, problem.weights, 0.0)
    greedy = greedy_placement(p1)
    site_hops = geo.hop_dist
    first_cut = None
    if greedy is not None:
        floor = greedy[1]
        conflicts = coverage_conflicts(geo.cover, problem.w, n, floor, site_hops <= problem.hops_eff)
        first_cut = Restriction(floor - 0.5, conflicts)
    prep_s = time.perf_counter() - t0
    b1 = build_compact(p1, break_symmetry=symmetry, restriction=first_cut)
    out1 = solve_model(b1.prob, opts, proof=first_cut is not None)
    if greedy is not None and not out1.has_solution:  # stopped before any incumbent: the floor stands
        for v, c in zip(b1.x, b1.cells or range(len(b1.x)), strict=True):
            v.varValue = float(c in greedy[0])
        out1 = replace(out1, status="feasible", has_solution=True, model_objective=greedy[1])
    first = _result(problem, "compact", opts, b1, out1, "lexicographic", build_s=b1.build_s + prep_s)
    diameter = max_diameter(n, first.total_hops - 2) if first.has_solution else 0
    if not out1.has_solution or not out1.optimal or diameter == 0:
        # infeasible / not proven / already the fewest hops a connected network can have
        if not first.has_solution or out1.model_objective is None:
            return first
        return replace(first, model_objective=out1.model_objective - problem.eps * first.total_hops)
    t0 = time.perf_counter()
    c_star = first.weighted_coverage
    limit = min(problem.hops, diameter)
    conflicts = coverage_conflicts(geo.cover, problem.w, n, c_star, site_hops <= limit)
    prep_s += time.perf_counter() - t0
    b2 = build_compact(
        CoverageProblem(geo, n, limit, problem.weights, problem.epsilon),
        objective="hops",
        restriction=Restriction(c_star - 0.5, conflicts),
        break_symmetry=symmetry,
        pair_hops=pair_hops,
        hop_cutoff=float(first.total_hops - 2),
    )
    left = None if opts.time_limit_s is None else opts.time_limit_s - out1.solve_s - prep_s - b2.build_s
    if left is not None and left <= 0:
        return replace(first, status="feasible", optimal=False)
    out2 = solve_model(b2.prob, replace(opts, time_limit_s=left), proof=True)
    build_s = b1.build_s + prep_s + b2.build_s
    solve_s = out1.solve_s + out2.solve_s
    if out2.status == "infeasible":  # no placement reaching C* has fewer hops than stage 1's
        return replace(
            first,
            build_s=build_s,
            solve_s=solve_s,
            model_objective=(out1.model_objective or 0.0) - problem.eps * first.total_hops,
        )
    if not out2.has_solution:  # a time-out: stage 1's placement stands, unproven
        return replace(first, status="feasible", optimal=False, build_s=build_s, solve_s=solve_s)
    both = out1.optimal and out2.optimal
    h_model = -(out2.model_objective or 0.0)
    sol = _result(
        problem,
        "compact",
        opts,
        b2,
        out2,
        "lexicographic",
        build_s=build_s,
        solve_s=solve_s,
        status="optimal" if both else out2.status,
        optimal=both,
        model_objective=(out1.model_objective or 0.0) - problem.eps * h_model,
    )
    if sol.weighted_coverage < c_star - 0.5:
        raise SolverError(f"{opts.name} stage 2 lost coverage ({sol.weighted_coverage} < {c_star})")
    return sol
