"""Solving a PuLP model with CBC (bundled with PuLP, the default) or HiGHS (``pulp.HiGHS`` over highspy).

The outcome says whether the optimum is *proven*: PuLP reports "Optimal" for CBC even when it stopped on
its time limit with an incumbent, so the solution status (``LpProblem.sol_status``) is what is read here:

* ``optimal``     the solver proved optimality with a zero gap (``optimal=True``);
* ``within_gap``  proven within a non-zero relative gap the caller asked for;
* ``feasible``    stopped (time limit) with an integer solution that is not proven optimal;
* ``infeasible``  no placement satisfies the constraints;
* ``no_solution`` stopped before finding any integer solution.

The relative gap defaults to 0 for both solvers (HiGHS would otherwise stop at 1e-4, which is larger than
the epsilon-scaled hop term on big grids).

``proof=True`` is for a model whose good solution is already known (a coverage floor from a heuristic, a
hop cutoff): what is left is proving the bound, so CBC runs without primal heuristics, root cuts and strong
branching (:data:`CBC_PROOF_OPTIONS`). On the coverage models the cuts do not move the bound and each
strong-branching candidate costs a full LP. Over the 26 stage models of the Figure 3.7 sweep (CBC 2.10,
five settings tried) this was the fastest on 17 and within 0.5 s of the fastest on the other 9; 34 s in all
against 125 s at CBC's defaults (median 1.7x, up to 24x; 0.9x on three sub-second models), and on five
held-out instances (N = 3-5, other maps) 0.7-7.4x. HiGHS is left at its defaults.
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass
from typing import Any, Literal

import pulp

from companion.errors import ParameterError, SolverError

SolverName = Literal["cbc", "highs"]
SOLVERS: tuple[SolverName, ...] = ("cbc", "highs")
#: CBC command-line options for ``proof=True`` (see the module docstring).
CBC_PROOF_OPTIONS: tuple[str, ...] = ("strong 0", "cuts off", "heur off")


@dataclass(frozen=True, slots=True)
class SolverOptions:
    """Which MILP solver, and its limits. ``time_limit_s=None`` means no limit."""

    name: SolverName = "cbc"
    time_limit_s: float | None = None
    gap_rel: float = 0.0
    threads: int | None = None
    msg: bool = False

    def __post_init__(self) -> None:
        if self.name not in SOLVERS:
            raise ParameterError("solver", f"must be one of {', '.join(SOLVERS)}, got {self.name!r}")
        if self.time_limit_s is not None and not (math.isfinite(self.time_limit_s) and self.time_limit_s > 0):
            raise ParameterError("time_limit_s", f"must be > 0 s, got {self.time_limit_s!r}")
        if not (math.isfinite(self.gap_rel) and 0.0 <= self.gap_rel < 1.0):
            raise ParameterError("gap", f"relative gap must be in [0, 1), got {self.gap_rel!r}")
        if self.threads is not None and self.threads < 1:
            raise ParameterError("threads", f"must be >= 1, got {self.threads!r}")


def make_solver(options: SolverOptions, proof: bool = False) -> Any:
    """The PuLP solver object for ``options``; SolverError if that solver is not available here.
    ``proof``: CBC with :data:`CBC_PROOF_OPTIONS`.
    """
    kwargs: dict[str, Any] = {"msg": options.msg, "gapRel": options.gap_rel}
    if options.time_limit_s is not None:
        kwargs["timeLimit"] = options.time_limit_s
    if options.threads is not None:
        kwargs["threads"] = options.threads
    try:
        with warnings.catch_warnings():
            # PuLP 3.3 deprecates PULP_CBC_CMD in favour of a separately installed CBC; the bundled binary
            # is the one this project relies on, so silence that notice only.
            warnings.simplefilter("ignore", DeprecationWarning)
            if options.name == "cbc":
                extra = list(CBC_PROOF_OPTIONS) if proof else []
                solver = pulp.PULP_CBC_CMD(options=extra, **kwargs)
            else:
                solver = pulp.HiGHS(**kwargs)
        available = bool(solver.available())
    except (pulp.PulpSolverError, OSError, ImportError) as exc:  # pragma: no cover - broken install
        raise SolverError(f"solver {options.name!r} cannot be set up: {exc}") from exc
    if not available:
        hint = "PuLP's bundled CBC binary" if options.name == "cbc" else "the highspy package"
        raise SolverError(f"solver {options.name!r} is not available (install {hint})")
    return solver


@dataclass(frozen=True, slots=True)
class SolveOutcome:
    status: str  #: optimal | within_gap | feasible | infeasible | no_solution | unbounded
    optimal: bool  #: proven optimal with zero gap
    has_solution: bool  #: variable values are an integer-feasible solution
    solve_s: float  #: wall time of the solver call (writing/reading files for CBC included)
    model_objective: float | None  #: the solver's objective value (None without a solution)


def solve_model(prob: pulp.LpProblem, options: SolverOptions, *, proof: bool = False) -> SolveOutcome:
    """Solve ``prob`` in place and classify the result (see the module docstring); ``proof``: a good
    solution is known, spend the time on the bound."""
    solver = make_solver(options, proof)
    t0 = time.perf_counter()
    try:
        prob.solve(solver)
    except pulp.PulpSolverError as exc:
        raise SolverError(f"solver {options.name!r} failed: {exc}") from exc
    solve_s = time.perf_counter() - t0
    sol = prob.sol_status
    if sol == pulp.LpSolutionOptimal:
        status = "optimal" if options.gap_rel == 0.0 else "within_gap"
    elif sol == pulp.LpSolutionIntegerFeasible:
        status = "feasible"
    elif sol == pulp.LpSolutionInfeasible or prob.status == pulp.LpStatusInfeasible:
        status = "infeasible"
    elif sol == pulp.LpSolutionUnbounded:
        status = "unbounded"
    else:
        status = "no_solution"
    has_solution = status in ("optimal", "within_gap", "feasible")
    obj = pulp.value(prob.objective) if has_solution else None
    return SolveOutcome(
        status=status,
        optimal=status == "optimal",
        has_solution=has_solution,
        solve_s=solve_s,
        model_objective=None if obj is None else float(obj),
    )
