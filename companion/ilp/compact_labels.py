"""Labelled trackers for the compact formulation (:mod:`companion.ilp.compact`): the target tasker's case.

An optional :class:`TrackerLayer` labels the drones (trackers d = 1..N): binaries ``u_{d,n}`` only where
tracker d may go, ``sum_n u_{d,n} = 1``, ``x_n = sum_d u_{d,n}``, and a tertiary cost
``- weight * sum cost_{d,n} u_{d,n}`` (travel) scaled below epsilon so it only breaks ties.
The label reach (:func:`add_label_reach`) then enforces connectivity and the hop limit among the N labels
itself, instead of the tree and the cell-level reach layers.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pulp

from companion.errors import ParameterError
from companion.ilp.grid import BoolArray, FloatArray, SiteSubgraph
from companion.ilp.model import EQ, GE, LE, BuiltModel, Var, add, affine
from companion.ilp.problem import CoverageProblem


@dataclass(frozen=True, eq=False)
class TrackerLayer:
    """Labelled trackers: ``allowed`` (N, N_G) bool, ``cost`` (N, N_G) in [0, 1], ``weight`` >= 0.

    The builder forbids cells not ``allowed`` for a tracker and subtracts ``weight * cost`` of each
    assignment from the objective.
    """

    allowed: BoolArray
    cost: FloatArray
    weight: float

    def check(self, n_drones: int, n_cells: int) -> None:
        shape = (n_drones, n_cells)
        if self.allowed.shape != shape or self.cost.shape != shape:
            raise ParameterError("trackers", f"allowed/cost must have shape {shape}")
        if not self.allowed.any(axis=1).all():
            d = int(np.flatnonzero(~self.allowed.any(axis=1))[0])
            raise ParameterError("trackers", f"tracker {d} has no cell it may be assigned to")


def add_trackers(
    prob: pulp.LpProblem,
    objective: pulp.LpAffineExpression,
    sub: SiteSubgraph,
    x: list[Var],
    layer: TrackerLayer,
    built: BuiltModel,
) -> None:
    """Labelled trackers u_{d,n}: one cell each, only where allowed, travel cost as a tie-breaker."""
    local = {int(c): i for i, c in enumerate(sub.cells)}
    per_cell: list[list[tuple[Var, float]]] = [[] for _ in x]
    for d in range(layer.allowed.shape[0]):
        row: list[tuple[Var, float]] = []
        for c in np.flatnonzero(layer.allowed[d]):
            u = prob.add_variable(f"u_{d}_{int(c)}", cat=pulp.LpBinary)
            built.assign[(d, int(c))] = u
            row.append((u, 1.0))
            per_cell[local[int(c)]].append((u, -1.0))
            objective[u] = -layer.weight * float(layer.cost[d, c])
        add(prob, affine(row), EQ, 1, f"one_{d}")
    for i, terms in enumerate(per_cell):
        add(prob, affine([(x[i], 1.0), *terms]), EQ, 0, f"link_{i}")


def add_label_reach(
    prob: pulp.LpProblem,
    problem: CoverageProblem,
    layer: TrackerLayer,
    built: BuiltModel,
    objective: pulp.LpAffineExpression,
) -> None:
    """Hop limit and total hops on the N labelled trackers (used instead of the cell-level
    reach layers of :mod:`companion.ilp.compact`).

    ``L_de`` (tracker d and e linked) is bounded by a transport of the assignment mass over linked cell
    pairs: ``w_{de}(k, l) >= 0`` for allowed k of d, l of e with E_kl, ``sum_l w(k, l) <= u_{d,k}``,
    ``sum_k w(k, l) <= u_{e,l}``, ``L_de <= sum w``; at integer u this is exactly [d, e linked]. Reach
    among labels: ``R^1 = L``, ``R^h_de <= R^{h-1}_de + sum_c z^h_dce`` with ``z <= R^{h-1}_dc``,
    ``z <= L_ce`` (both orientations). ``H = t' N (N - 1) - 2 sum_{h<t'} sum_{d<e} R^h_de``; the limit is
    ``R^t'_de >= 1``. Every tracker is a drone, so no occupancy factor is needed; the model stays small
    (N^2 |A|^2 transport variables at most) and its relaxation much tighter than the cell-level one.
    """
    n, eps, t = problem.n_drones, problem.eps, problem.hops_eff
    comm = problem.geometry.comm
    cells = [np.flatnonzero(layer.allowed[d]) for d in range(n)]
    link: dict[tuple[int, int], Var] = {}
    for d in range(n):
        for e in range(d + 1, n):
            lv = prob.add_variable(f"L_{d}_{e}", lowBound=0, upBound=1)
            link[(d, e)] = link[(e, d)] = lv
            pairs = [(int(k), int(m)) for k in cells[d] for m in cells[e] if comm[k, m]]
            w = {kl: prob.add_variable(f"w_{d}_{e}_{kl[0]}_{kl[1]}", lowBound=0) for kl in pairs}
            add(prob, affine([(lv, 1.0)] + [(v, -1.0) for v in w.values()]), LE, 0, f"L_{d}_{e}")
            for side, dd in ((0, d), (1, e)):
                rows: dict[int, list[tuple[Var, float]]] = {}
                for kl, v in w.items():
                    rows.setdefault(kl[side], []).append((v, 1.0))
                for c, row in rows.items():
                    add(prob, affine([*row, (built.assign[(dd, c)], -1.0)]), LE, 0, f"w{side}_{d}_{e}_{c}")
    reach = {1: link}
    for h in range(2, t + 1):
        layer_h: dict[tuple[int, int], Var] = {}
        for d in range(n):
            for e in range(d + 1, n):
                v = prob.add_variable(f"R_{h}_{d}_{e}", lowBound=0, upBound=1)
                layer_h[(d, e)] = layer_h[(e, d)] = v
                for a, b in ((d, e), (e, d)):
                    terms: list[tuple[Var, float]] = [(v, 1.0), (reach[h - 1][(a, b)], -1.0)]
                    for c in range(n):
                        if c in (a, b):
                            continue
                        z = prob.add_variable(f"z_{h}_{a}_{c}_{b}", lowBound=0, upBound=1)
                        add(
                            prob,
                            affine([(z, 1.0), (reach[h - 1][(a, c)], -1.0)]),
                            LE,
                            0,
                            f"za_{h}_{a}_{c}_{b}",
                        )
                        add(prob, affine([(z, 1.0), (link[(c, b)], -1.0)]), LE, 0, f"zb_{h}_{a}_{c}_{b}")
                        terms.append((z, -1.0))
                    add(prob, affine(terms), LE, 0, f"R_{h}_{a}_{b}")
        reach[h] = layer_h
    objective.constant = -eps * t * n * (n - 1)
    for d in range(n):
        for e in range(d + 1, n):
            for h in range(1, t):
                objective[reach[h][(d, e)]] = 2.0 * eps
            # t' = min(t, N - 1): within t' hops of each other for every pair <=> connected within t hops
            add(prob, affine([(reach[t][(d, e)], 1.0)]), GE, 1, f"hop_{d}_{e}")
