"""The compact formulation: a rooted spanning tree with a forest coverage bound, plus hop-indexed reach.

Same optimum as the literal model (3.1)-(3.12) (see :mod:`companion.ilp.problem` for the exact meaning);
its size grows like N_G * |ball| * t instead of N_G^2 * |E|. Only ``x`` is integer.

* ``x_n`` in {0, 1}: a drone at placement cell n; ``sum_n x_n = N``.
* Root ``rho_n`` in [0, 1]: the drone with the lowest cell index. ``rho_n <= x_n``,
  ``rho_n >= x_n - sum_{j<n} x_j``, ``sum_{j<n} x_j <= N (1 - rho_n)``, ``sum rho = 1`` (integral when x is).
* Spanning tree, arcs ``a_ij`` in [0, 1] on links E: ``a_ij <= x_i``, ``sum_i a_ij = x_j - rho_j`` (every
  non-root drone has one parent), and a single-commodity flow ``phi_ij <= (N - 1) a_ij`` with net inflow
  ``x_j - N rho_j`` at j: the root ships one unit to every other drone over arcs between drones, so the
  drones are connected.
* Coverage ``y_g`` in [0, 1], one per group of coverage cells with the same covering set S_g (summed
  weights; cells of weight 0 or that nobody covers are dropped):

      y_g <= sum_{n in S_g} x_n - sum_{i, j in S_g} a_ij

  Valid because the tree restricted to the drones covering g is a forest, whose node count minus edge
  count is its number of components (>= 1 when g is covered): a Hunter-type union bound. It makes the LP
  charge every tree link the overlap of its two discs, which is what keeps connected drones from looking
  spread out in the relaxation.
* Reach ``r^k_{j,h}`` in [0, 1] for source k, hop layer h = 1..t' (t' = min(t, N - 1)) and j within h
  hops of k in the full cell graph (the BFS ball B_h(k); other r are 0): "j holds a drone that the drone
  at k reaches in at most h hops through drones". With ``r^k_{k,h} = x_k``, ``r^k_{j,0} = 0``:

      r^k_{j,h} <= x_j,   r^k_{j,h} <= r^k_{j,h-1} + sum_{i in E(j)} r^k_{i,h-1},
      sum_{j != k} r^k_{j,h} <= (N - 1) x_k

  For integer x, r^k_{j,h} > 0 implies by induction that j is reachable from k within h hops through
  occupied cells, so continuous r is exact; the true reachability indicator is feasible.
* Hop limit (only when t < N - 1; otherwise the tree already implies it): one row per source,
  ``sum_{l != k} r^k_{l,t'} >= (N - 1) x_k``: when x_k = 1 every other drone must be reached within t'.
* Total hops: for a feasible placement hop(k, l) = sum_{h=0}^{t'-1} [hop(k, l) > h], hence
  ``H = t' N (N - 1) - sum_k sum_{h=1}^{t'-1} sum_{j != k} r^k_{j,h}``, and the objective
  ``sum_g w_g y_g - eps * H`` is exactly the literal objective at its optimum.

Labelled trackers (:class:`~companion.ilp.compact_labels.TrackerLayer`) are built by
:mod:`companion.ilp.compact_labels`; the second stage's pair model for N <= 4 by
:mod:`companion.ilp.compact_pairs`.
"""

from __future__ import annotations

import time
from typing import Literal

import numpy as np
import pulp

from companion.errors import ParameterError
from companion.ilp.bounds import Conflicts, Restriction, mirror_halves
from companion.ilp.compact_labels import TrackerLayer, add_label_reach, add_trackers
from companion.ilp.compact_pairs import add_pair_model
from companion.ilp.grid import SiteSubgraph, group_cover_columns
from companion.ilp.model import EQ, GE, LE, BuiltModel, Var, add, affine
from companion.ilp.problem import CoverageProblem

CompactObjective = Literal["eps", "hops"]
Arc = tuple[int, int]


def build_compact(
    problem: CoverageProblem,
    trackers: TrackerLayer | None = None,
    *,
    objective: CompactObjective = "eps",
    restriction: Restriction | None = None,
    break_symmetry: bool = False,
    pair_hops: bool = False,
    hop_cutoff: float | None = None,
) -> BuiltModel:
    """The compact MILP of ``problem`` (see the module docstring).

    With ``trackers``, cells no tracker may reach are left out of the model altogether. ``objective``
    ``"eps"`` is the problem's ``coverage - epsilon * H``; ``"hops"`` maximises ``-H`` alone (the second
    stage of the lexicographic solve, used with a ``restriction``: coverage >= its ``min_coverage``,
    dead cells left out, conflicting pairs/triples forbidden). ``break_symmetry`` adds one row per
    mirror symmetry of the map (:func:`companion.ilp.bounds.mirror_halves`; not with trackers): some
    optimum always satisfies them, so the optimal value is unchanged. ``pair_hops`` (objective ``"hops"``,
    N <= 4): H from pair products (:func:`~companion.ilp.compact_pairs.add_pair_model`) instead of reach
    layers. ``hop_cutoff`` (objective ``"hops"``): the row H <= hop_cutoff.
    """
    t0 = time.perf_counter()
    n = problem.n_drones
    if trackers is not None:
        trackers.check(n, problem.geometry.n_sites)
        if restriction is not None:
            raise ParameterError("restriction", "not available with labelled trackers")
    if objective not in ("eps", "hops"):
        raise ParameterError("objective", f"must be 'eps' or 'hops', got {objective!r}")
    active = None if trackers is None else np.asarray(trackers.allowed.any(axis=0))
    if restriction is not None:
        active = restriction.conflicts.alive
    sub = SiteSubgraph.of(problem.geometry, active)
    prob = pulp.LpProblem("coverage_compact", pulp.LpMaximize)
    x = [prob.add_variable(f"x_{int(c)}", cat=pulp.LpBinary) for c in sub.cells]
    add(prob, affine((v, 1.0) for v in x), EQ, n, "n_drones")
    obj = pulp.LpAffineExpression()
    # Labelled trackers: the label reach below enforces connectivity itself, so no tree (and the plain
    # coverage bound y_g <= sum x); its relaxation is much tighter than the tree's on few, close sites.
    # the pair model (stage 2, N <= 4) enforces connectivity itself: no tree
    pairs_only = pair_hops and objective == "hops" and n <= 4 and trackers is None
    arcs = _tree(prob, sub, n, x) if n >= 2 and trackers is None and not pairs_only else {}
    cover = _coverage(prob, problem, sub, x, arcs)
    built = BuiltModel("compact", prob, x, cells=tuple(int(c) for c in sub.cells))
    if objective == "eps":
        for v, c in cover.items():
            obj[v] = c
    if restriction is not None:
        add(prob, cover, GE, restriction.min_coverage, "min_coverage")
        _conflicts(prob, sub, x, restriction.conflicts)
    if break_symmetry and trackers is None:
        _mirror_rows(prob, problem, sub, x)
    if trackers is not None:
        add_trackers(prob, obj, sub, x, trackers, built)
    hop_weight = problem.eps if objective == "eps" else 1.0
    if n >= 2 and trackers is None:
        if pairs_only:
            add_pair_model(prob, problem, sub, x, obj, restriction)
        else:
            conflicts = None if restriction is None else restriction.conflicts
            _reach(prob, problem, sub, x, obj, hop_weight, conflicts)
        if hop_cutoff is not None and objective == "hops":
            add(prob, obj, GE, -hop_cutoff, "hop_cutoff")  # obj = -H exactly
    elif n >= 2 and trackers is not None:
        add_label_reach(prob, problem, trackers, built, obj)
    prob.setObjective(obj)
    built.build_s = time.perf_counter() - t0
    return built


def _mirror_rows(prob: pulp.LpProblem, problem: CoverageProblem, sub: SiteSubgraph, x: list[Var]) -> None:
    """sum_{low half} x >= sum_{high half} x for each mirror symmetry of the instance."""
    geo, grid = problem.geometry, problem.grid
    local = {int(c): i for i, c in enumerate(sub.cells)}
    halves = mirror_halves(geo.drone_xy_m, geo.cover_xy_m, problem.w, (grid.width_m, grid.length_m))
    for q, (low, high) in enumerate(halves):
        terms = [(x[local[int(c)]], 1.0) for c in low if int(c) in local]
        terms += [(x[local[int(c)]], -1.0) for c in high if int(c) in local]
        if terms:
            add(prob, affine(terms), GE, 0, f"mirror_{q}")


def _conflicts(prob: pulp.LpProblem, sub: SiteSubgraph, x: list[Var], conflicts: Conflicts) -> None:
    """x_i + x_j <= 1 and x_i + x_j + x_k <= 2 for the sets :mod:`companion.ilp.bounds` rules out."""
    local = {int(c): i for i, c in enumerate(sub.cells)}
    for q, pair in enumerate(conflicts.pairs):
        add(prob, affine((x[local[c]], 1.0) for c in pair), LE, 1, f"cf2_{q}")
    for q, triple in enumerate(conflicts.triples):
        add(prob, affine((x[local[c]], 1.0) for c in triple), LE, 2, f"cf3_{q}")


def _tree(prob: pulp.LpProblem, sub: SiteSubgraph, n: int, x: list[Var]) -> dict[Arc, Var]:
    """Root, arborescence arcs and the single-commodity flow; returns the arc variables."""
    m = len(x)
    rho = [prob.add_variable(f"rho_{i}", lowBound=0, upBound=1) for i in range(m)]
    add(prob, affine((v, 1.0) for v in rho), EQ, 1, "root")
    for i in range(m):
        below = [(x[j], 1.0) for j in range(i)]
        add(prob, affine([(rho[i], 1.0), (x[i], -1.0)]), LE, 0, f"rx_{i}")
        add(prob, affine([(rho[i], 1.0), (x[i], -1.0), *below]), GE, 0, f"rlo_{i}")
        if below:
            add(prob, affine([*below, (rho[i], float(n))]), LE, n, f"rup_{i}")
    links = [(int(i), int(j)) for i, j in zip(*np.nonzero(sub.comm), strict=True)]
    arcs = {e: prob.add_variable(f"a_{e[0]}_{e[1]}", lowBound=0, upBound=1) for e in links}
    flow = {e: prob.add_variable(f"phi_{e[0]}_{e[1]}", lowBound=0) for e in links}
    into: list[list[Arc]] = [[] for _ in range(m)]
    out: list[list[Arc]] = [[] for _ in range(m)]
    for e in links:
        into[e[1]].append(e)
        out[e[0]].append(e)
        add(prob, affine([(arcs[e], 1.0), (x[e[0]], -1.0)]), LE, 0, f"ax_{e[0]}_{e[1]}")
        add(prob, affine([(flow[e], 1.0), (arcs[e], -(n - 1.0))]), LE, 0, f"fa_{e[0]}_{e[1]}")
    for j in range(m):
        parent = [(arcs[e], 1.0) for e in into[j]]
        add(prob, affine([*parent, (x[j], -1.0), (rho[j], 1.0)]), EQ, 0, f"parent_{j}")
        net = [(flow[e], 1.0) for e in into[j]] + [(flow[e], -1.0) for e in out[j]]
        add(prob, affine([*net, (x[j], -1.0), (rho[j], float(n))]), EQ, 0, f"flow_{j}")
    return arcs


def _coverage(
    prob: pulp.LpProblem,
    problem: CoverageProblem,
    sub: SiteSubgraph,
    x: list[Var],
    arcs: dict[Arc, Var],
) -> pulp.LpAffineExpression:
    """One y per covering set, bounded by the forest (Hunter) inequality; returns sum_g w_g y_g."""
    cols, wg = group_cover_columns(sub.cover, problem.w)
    total = pulp.LpAffineExpression()
    for g in range(wg.size):
        y = prob.add_variable(f"y_{g}", lowBound=0, upBound=1)
        inside = cols[:, g]
        terms: list[tuple[Var, float]] = [(y, 1.0)]
        terms.extend((x[int(i)], -1.0) for i in np.flatnonzero(inside))
        terms.extend((v, 1.0) for (i, j), v in arcs.items() if inside[i] and inside[j])
        add(prob, affine(terms), LE, 0, f"cov_{g}")
        total[y] = float(wg[g])
    return total


def _reach(
    prob: pulp.LpProblem,
    problem: CoverageProblem,
    sub: SiteSubgraph,
    x: list[Var],
    objective: pulp.LpAffineExpression,
    eps: float,
    conflicts: Conflicts | None = None,
) -> None:
    """Hop-indexed reachability: the hop limit (if binding) and ``- eps * H`` added to ``objective``.

    With ``conflicts`` (cells that cannot hold drones together), ``r^k_j`` is left out (0) when k and j
    conflict, and a neighbour i is left out of j's recurrence when k, i, j conflict: reaching j through
    i would put drones on all three.
    """
    n = problem.n_drones
    local = {int(c): i for i, c in enumerate(sub.cells)}
    pairs: set[tuple[int, ...]] = set()
    triples: set[tuple[int, ...]] = set()
    if conflicts is not None:
        pairs = {tuple(sorted(local[c] for c in q)) for q in conflicts.pairs}
        triples = {tuple(sorted(local[c] for c in q)) for q in conflicts.triples}
    t = problem.hops_eff
    binding = problem.hops < n - 1
    top = t if binding else t - 1  # the last layer is only needed to enforce the limit
    if not binding and eps == 0:
        return  # no limit to enforce and no hop term: the tree alone is the model
    objective.constant = -eps * t * n * (n - 1)
    balls = sub.balls(t)
    for k in range(len(x)):
        prev: dict[int, Var] = {k: x[k]}  # layer h - 1: cell -> variable (layer 0: only k itself)
        for h in range(1, top + 1):
            cur: dict[int, Var] = {k: x[k]}
            for j in balls[k][h]:
                if (min(k, j), max(k, j)) in pairs:
                    continue
                r = prob.add_variable(f"r_{k}_{h}_{j}", lowBound=0, upBound=1)
                cur[j] = r
                add(prob, affine([(r, 1.0), (x[j], -1.0)]), LE, 0, f"ro_{k}_{h}_{j}")
                terms: list[tuple[Var, float]] = [(r, 1.0)]
                if j in prev:
                    terms.append((prev[j], -1.0))
                terms.extend(
                    (prev[i], -1.0)
                    for i in sub.nbrs[j]
                    if i in prev and (i == k or tuple(sorted((k, i, j))) not in triples)
                )
                add(prob, affine(terms), LE, 0, f"rp_{k}_{h}_{j}")
                if h < t and eps > 0:
                    objective[r] = eps
            reached = [(v, 1.0) for j, v in cur.items() if j != k]
            if reached:
                add(prob, affine([*reached, (x[k], -(n - 1.0))]), LE, 0, f"cap_{k}_{h}")
            if binding and h == t:
                add(prob, affine([*reached, (x[k], -(n - 1.0))]), GE, 0, f"hop_{k}")
            prev = cur
