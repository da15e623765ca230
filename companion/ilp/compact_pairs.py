"""The pair model of the compact formulation's second stage (few drones, N <= 4): total hops and
connectivity from pair products instead of a spanning tree and hop-indexed reach layers
(``build_compact(..., objective="hops", pair_hops=True)`` in :mod:`companion.ilp.compact`).
"""

from __future__ import annotations

import numpy as np
import pulp

from companion.ilp.bounds import Restriction
from companion.ilp.grid import SiteSubgraph
from companion.ilp.model import EQ, GE, LE, Var, add, affine
from companion.ilp.problem import CoverageProblem


def add_pair_model(
    prob: pulp.LpProblem,
    problem: CoverageProblem,
    sub: SiteSubgraph,
    x: list[Var],
    objective: pulp.LpAffineExpression,
    restriction: Restriction | None,
) -> None:
    """``-H`` exactly for 2 <= N <= 4 from pair products, and connectivity (used instead of the tree and
    the reach layers of :mod:`companion.ilp.compact`, so the coverage rows are the plain
    ``y_g <= sum_{S_g} x``).

    ``w_ij`` in [0, 1] for cells i < j at most t' = min(t, N - 1) hops apart on the site graph (pairs
    further apart get ``x_i + x_j <= 1``): ``w_ij <= x_i``, ``w_ij <= x_j``, ``sum_{j != i} w_ij =
    (N - 1) x_i``; with ``sum x = N`` this forces w_ij = x_i x_j at integer x. Between the drones of a
    connected placement of N <= 4, hop(i, j) is 1 on a link; otherwise 2 if N = 3, and for N = 4 it is 2
    when a drone sits on a common neighbour k in CN_ij, else 3. With ``c_ij <= w_ij``,
    ``c_ij <= sum_{k in CN_ij} x_k`` (maximised: exactly that indicator at integer x),

        H = 2 sum_{links} w_ij + 2 sum_{non-links} ((N - 1) w_ij - [N = 4] c_ij).

    A binding limit t = 2 (N = 4) adds ``w_ij <= sum_{k in CN_ij} x_k`` on non-links. Connectivity: at
    least N - 1 links (``sum_{links} w >= N - 1``) and a linked drone for each drone
    (``sum_{j linked to i} w_ij >= x_i``); for N <= 4 these are exact, since a disconnected graph on at
    most 4 nodes has an isolated node or is two separate links (2 < N - 1 = 3 links). With a
    ``restriction`` the pairwise coverage bound
    ``C(N, 2) C* <= sum_{i<j} w_ij (f({i, j}) + (N - 2)/2 (f_i(j) + f_j(i)))``: for every pair {i, j} of a
    placement P, submodularity gives f(P) <= f({i, j}) + sum_{k in P - {i, j}} f_{ij}(k), and
    f_{ij}(k) <= (f_i(k) + f_j(k)) / 2; summed over the C(N, 2) pairs of P.
    """
    n, t = problem.n_drones, problem.hops_eff
    local = {int(c): i for i, c in enumerate(sub.cells)}
    banned: set[tuple[int, ...]] = set()
    if restriction is not None:
        banned = {tuple(sorted(local[c] for c in q)) for q in restriction.conflicts.pairs}
    m = len(x)
    w: dict[tuple[int, int], Var] = {}
    for i in range(m):
        for j in range(i + 1, m):
            if (i, j) in banned:
                continue
            if sub.dist[i, j] > t:
                add(prob, affine([(x[i], 1.0), (x[j], 1.0)]), LE, 1, f"far_{i}_{j}")
                continue
            w[(i, j)] = prob.add_variable(f"w_{i}_{j}", lowBound=0, upBound=1)
    rows: list[list[tuple[Var, float]]] = [[] for _ in range(m)]
    for (i, j), v in w.items():
        add(prob, affine([(v, 1.0), (x[i], -1.0)]), LE, 0, f"wi_{i}_{j}")
        add(prob, affine([(v, 1.0), (x[j], -1.0)]), LE, 0, f"wj_{i}_{j}")
        rows[i].append((v, 1.0))
        rows[j].append((v, 1.0))
    for i in range(m):
        add(prob, affine([*rows[i], (x[i], -(n - 1.0))]), EQ, 0, f"wsum_{i}")
    add(prob, affine((v, 1.0) for (i, j), v in w.items() if sub.comm[i, j]), GE, n - 1, "links")
    for i in range(m):
        linked = [(v, 1.0) for (a, b), v in w.items() if i in (a, b) and sub.comm[a, b]]
        add(prob, affine([*linked, (x[i], -1.0)]), GE, 0, f"deg_{i}")
    if restriction is not None:
        a = sub.cover.astype(float)
        aw = a * problem.w
        single = aw.sum(axis=1)
        gain = (aw @ (1.0 - a).T).T  # gain[i, j] = f_i(j)
        half = (n - 2) / 2.0
        terms = [
            (v, float(single[i] + gain[i, j] + half * (gain[i, j] + gain[j, i]))) for (i, j), v in w.items()
        ]
        add(prob, affine(terms), GE, n * (n - 1) / 2.0 * restriction.min_coverage, "pair_cover")
    # H = 2 sum_{i<j} w_ij hop_ij; hop = 1 on links, else (N - 1) - (N - 3) c_ij (N = 3: always 2)
    objective.constant = 0.0
    comm = sub.comm
    for (i, j), v in w.items():
        if comm[i, j]:
            objective[v] = objective.get(v, 0.0) - 2.0
            continue
        objective[v] = objective.get(v, 0.0) - 2.0 * (n - 1)
        common = [k for k in np.flatnonzero(comm[i] & comm[j]) if int(k) not in (i, j)]
        if t < n - 1:  # t = 2 with N = 4: a common neighbour must hold a drone
            add(prob, affine([(v, 1.0), *((x[int(k)], -1.0) for k in common)]), LE, 0, f"lim_{i}_{j}")
        if n == 4 and common:
            c = prob.add_variable(f"c_{i}_{j}", lowBound=0, upBound=1)
            add(prob, affine([(c, 1.0), (v, -1.0)]), LE, 0, f"cw_{i}_{j}")
            add(prob, affine([(c, 1.0), *((x[int(k)], -1.0) for k in common)]), LE, 0, f"ck_{i}_{j}")
            objective[c] = 2.0
