"""What a formulation builder hands to the solver layer, and small PuLP helpers shared by the builders."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

import pulp

from companion.errors import SolverError

Var = Any  #: a PuLP variable (pulp is untyped)
LE, GE, EQ = pulp.LpConstraintLE, pulp.LpConstraintGE, pulp.LpConstraintEQ


class ModelTooLargeError(SolverError):
    """The literal formulation of this instance has more variables than the caller allowed."""


@dataclass(eq=False)
class BuiltModel:
    """A PuLP model plus the handles needed to read a placement back.

    ``x[i]`` is the occupancy of placement cell ``cells[i]`` (a binary variable); ``assign[(d, n)]``, present
    only when trackers are labelled (:class:`~companion.ilp.compact_labels.TrackerLayer`), is 1 when tracker
    ``d`` is sent to cell ``n``.
    """

    formulation: str
    prob: pulp.LpProblem
    x: list[Any]
    build_s: float = 0.0
    cells: tuple[int, ...] | None = None  #: global cell of each x (None: x[n] is cell n)
    assign: dict[tuple[int, int], Any] = field(default_factory=dict)

    @property
    def n_vars(self) -> int:
        return len(self.prob.variables())

    @property
    def n_binaries(self) -> int:
        return sum(1 for v in self.prob.variables() if v.cat in (pulp.LpBinary, pulp.LpInteger))

    @property
    def n_constraints(self) -> int:
        return int(self.prob.numConstraints())

    def chosen_cells(self) -> tuple[int, ...]:
        """Placement cells holding a drone in the solver's solution (x > 0.5)."""
        local = [i for i, v in enumerate(self.x) if (v.varValue or 0.0) > 0.5]
        return tuple(local) if self.cells is None else tuple(self.cells[i] for i in local)

    def tracker_cells(self, n_trackers: int) -> tuple[int, ...]:
        """Cell of each labelled tracker in the solution (needs an assignment layer)."""
        out = [-1] * n_trackers
        for (d, n), v in self.assign.items():
            if (v.varValue or 0.0) > 0.5:
                out[d] = n
        if any(c < 0 for c in out):
            raise SolverError("solver returned a solution that does not assign every tracker")
        return tuple(out)


def affine(terms: Iterable[tuple[Any, float]], constant: float = 0.0) -> pulp.LpAffineExpression:
    """A PuLP affine expression from (variable, coefficient) pairs (faster than lpSum for big rows)."""
    expr = pulp.LpAffineExpression(constant=constant)
    for var, coef in terms:
        expr[var] = expr.get(var, 0.0) + coef
    return expr


def add(prob: pulp.LpProblem, lhs: pulp.LpAffineExpression, sense: int, rhs: float, name: str) -> None:
    """Add ``lhs (sense) rhs`` as a named constraint."""
    prob.addConstraint(pulp.LpConstraint(lhs, sense, name=name, rhs=rhs))
