"""The thesis's formulation (3.1)-(3.11) / (3.12), written as printed: the reference for small instances.

Variables, all binary: ``x_n`` (drone at n), ``y_m`` (coverage cell m covered), ``z_ij`` (drones at both
i and j) and the flows ``f^{kl}_{ij}`` (unit k -> l flow on link i -> j). Constraints:

* (3.2) ``sum x_n = N``; (3.3) ``y_m >= x_n`` wherever A_nm = 1; (3.4) ``y_m <= sum_n A_nm x_n``;
* (3.5)-(3.7) ``z_ij <= x_i, z_ij <= x_j, z_ij >= x_i + x_j - 1``;
* (3.8) ``f^{kl}_{ij} <= z_ij E_ij``; (3.9) flow conservation: at node j, inflow - outflow of commodity
  (k, l) is -z_kl at j = k, +z_kl at j = l, 0 elsewhere; (3.10) ``sum_ij f^{kl}_ij <= t``;
* objective (3.1) ``max sum_m w_m y_m - eps sum f``.

Faithful reductions that change nothing: z is symmetric, so one variable per unordered pair {i, j}; f
exists only where E_ij = 1 and i != j (elsewhere (3.8) fixes it to 0); commodities are the ordered pairs
k != l ((3.9) is contradictory for k = l). The printed (3.12) has ``f^{lk}_{ij}`` in its conservation row,
a typo for ``f^{kl}_{ji}`` (as in (3.9)); (3.9) is used for both.

Size: N_G (N_G - 1) |E| flow binaries, |E| the number of directed links: 1.7 million for the 50-cell maps
of Tables 3.1-3.3, which is why :func:`build_literal` refuses instances above ``max_flow_vars``.
"""

from __future__ import annotations

import time

import numpy as np
import pulp

from companion.ilp.model import BuiltModel, ModelTooLargeError, add, affine
from companion.ilp.problem import CoverageProblem

#: Default cap on literal flow variables (a PuLP model of this size takes ~1 GB and minutes to write).
MAX_FLOW_VARS = 400_000


def literal_size(problem: CoverageProblem) -> int:
    """Number of flow variables f^{kl}_{ij} the literal model needs."""
    n_cells = problem.geometry.n_sites
    if problem.n_drones < 2:
        return 0
    return n_cells * (n_cells - 1) * int(problem.geometry.comm.sum())


def build_literal(problem: CoverageProblem, max_flow_vars: int = MAX_FLOW_VARS) -> BuiltModel:
    """The literal MILP; ModelTooLargeError if it needs more than ``max_flow_vars`` flow variables."""
    n_flow = literal_size(problem)
    if n_flow > max_flow_vars:
        raise ModelTooLargeError(
            f"literal formulation needs {n_flow:,} flow variables (limit {max_flow_vars:,})"
        )
    t0 = time.perf_counter()
    geo = problem.geometry
    n_cells = problem.geometry.n_sites
    eps = problem.eps
    prob = pulp.LpProblem("coverage_literal", pulp.LpMaximize)
    x = [prob.add_variable(f"x_{i}", cat=pulp.LpBinary) for i in range(n_cells)]
    add(prob, affine((v, 1.0) for v in x), pulp.LpConstraintEQ, problem.n_drones, "c3_2")

    objective = pulp.LpAffineExpression()
    w = problem.w
    for m in range(problem.grid.n_cover_cells):
        y = prob.add_variable(f"y_{m}", cat=pulp.LpBinary)
        coverers = np.flatnonzero(geo.cover[:, m])
        for c in coverers:
            add(prob, affine([(y, 1.0), (x[int(c)], -1.0)]), pulp.LpConstraintGE, 0, f"c3_3_{m}_{int(c)}")
        add(
            prob,
            affine([(y, 1.0)] + [(x[int(c)], -1.0) for c in coverers]),
            pulp.LpConstraintLE,
            0,
            f"c3_4_{m}",
        )
        if w[m] != 0:
            objective[y] = float(w[m])

    if problem.n_drones >= 2:
        z: dict[tuple[int, int], pulp.LpVariable] = {}
        for i in range(n_cells):
            for j in range(i + 1, n_cells):
                v = prob.add_variable(f"z_{i}_{j}", cat=pulp.LpBinary)
                z[(i, j)] = v
                add(prob, affine([(v, 1.0), (x[i], -1.0)]), pulp.LpConstraintLE, 0, f"c3_5_{i}_{j}")
                add(prob, affine([(v, 1.0), (x[j], -1.0)]), pulp.LpConstraintLE, 0, f"c3_6_{i}_{j}")
                add(
                    prob,
                    affine([(v, 1.0), (x[i], -1.0), (x[j], -1.0)]),
                    pulp.LpConstraintGE,
                    -1,
                    f"c3_7_{i}_{j}",
                )
        links = [(int(i), int(j)) for i, j in zip(*np.nonzero(geo.comm), strict=True)]
        for k in range(n_cells):
            for m in range(n_cells):
                if k != m:
                    _commodity(prob, objective, z, links, n_cells, k, m, problem.hops, eps)

    prob.setObjective(objective)
    built = BuiltModel("literal", prob, x)
    built.build_s = time.perf_counter() - t0
    return built


def _commodity(
    prob: pulp.LpProblem,
    objective: pulp.LpAffineExpression,
    z: dict[tuple[int, int], pulp.LpVariable],
    links: list[tuple[int, int]],
    n_cells: int,
    k: int,
    l: int,  # noqa: E741 - the thesis's name for the sink
    hops: int,
    eps: float,
) -> None:
    """Flow variables and rows (3.8)-(3.10) of commodity (k, l)."""
    z_kl = z[(min(k, l), max(k, l))]
    balance: list[list[tuple[object, float]]] = [[] for _ in range(n_cells)]
    total: list[tuple[object, float]] = []
    for i, j in links:
        f = prob.add_variable(f"f_{k}_{l}_{i}_{j}", cat=pulp.LpBinary)
        add(
            prob,
            affine([(f, 1.0), (z[(min(i, j), max(i, j))], -1.0)]),
            pulp.LpConstraintLE,
            0,
            f"c3_8_{k}_{l}_{i}_{j}",
        )
        balance[j].append((f, 1.0))  # inflow at j
        balance[i].append((f, -1.0))  # outflow at i
        total.append((f, 1.0))
        objective[f] = -eps
    for j in range(n_cells):
        rhs_z = -1.0 if j == k else (1.0 if j == l else 0.0)
        if not balance[j] and rhs_z == 0.0:
            continue
        terms = balance[j] + ([(z_kl, -rhs_z)] if rhs_z else [])
        add(prob, affine(terms), pulp.LpConstraintEQ, 0, f"c3_9_{k}_{l}_{j}")
    add(prob, affine(total), pulp.LpConstraintLE, hops, f"c3_10_{k}_{l}")
