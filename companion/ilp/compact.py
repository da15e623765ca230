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

An optional :class:`TrackerLayer` labels the drones (trackers d = 1..N): binaries ``u_{d,n}`` only where
tracker d may go, ``sum_n u_{d,n} = 1``, ``x_n = sum_d u_{d,n}``, and a tertiary cost
``- weight * sum cost_{d,n} u_{d,n}`` (travel) scaled below epsilon so it only breaks ties.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import pulp

from companion.errors import ParameterError
from companion.ilp.bounds import Conflicts, mirror_halves
from companion.ilp.grid import BoolArray, FloatArray, IntArray, group_cover_columns, hop_distances
from companion.ilp.model import BuiltModel, add, affine
from companion.ilp.problem import CoverageProblem

Var = Any
CompactObjective = Literal["eps", "hops"]
Arc = tuple[int, int]
LE, GE, EQ = pulp.LpConstraintLE, pulp.LpConstraintGE, pulp.LpConstraintEQ


@dataclass(frozen=True, eq=False)
class Restriction:
    """Second stage of the lexicographic solve: weighted coverage >= ``min_coverage``, and the cells,
    pairs and triples of ``conflicts`` (which cannot reach it, :mod:`companion.ilp.bounds`) excluded."""

    min_coverage: float
    conflicts: Conflicts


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


@dataclass(frozen=True, eq=False)
class _Sub:
    """The placement cells a model may use (all, or those some tracker may reach), locally indexed.

    Hop distances are recomputed on this subgraph: drones only sit on these cells, so paths between
    drones never leave it.
    """

    cells: IntArray  #: local index -> global placement cell
    comm: BoolArray
    cover: BoolArray
    nbrs: tuple[tuple[int, ...], ...]
    dist: IntArray

    @classmethod
    def of(cls, problem: CoverageProblem, active: BoolArray | None) -> _Sub:
        geo = problem.geometry
        cells = np.arange(problem.geometry.n_sites) if active is None else np.flatnonzero(active)
        comm = geo.comm[np.ix_(cells, cells)]
        nbrs = tuple(tuple(int(j) for j in np.flatnonzero(row)) for row in comm)
        return cls(cells, comm, geo.cover[cells], nbrs, hop_distances(comm))

    def balls(self, t: int) -> list[list[list[int]]]:
        """balls[k][h] = local cells j != k within h hops of k, for h = 0..t."""
        return [
            [[int(j) for j in np.flatnonzero((row <= h) & (row > 0))] for h in range(t + 1)]
            for row in self.dist
        ]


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
    N <= 4): H from pair products (:func:`_pair_hops`) instead of reach layers. ``hop_cutoff`` (objective
    ``"hops"``): the row H <= hop_cutoff.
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
    sub = _Sub.of(problem, active)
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
        _add_trackers(prob, obj, sub, x, trackers, built)
    hop_weight = problem.eps if objective == "eps" else 1.0
    if n >= 2 and trackers is None:
        if pairs_only:
            _pair_hops(prob, problem, sub, x, obj, restriction)
        else:
            conflicts = None if restriction is None else restriction.conflicts
            _reach(prob, problem, sub, x, obj, hop_weight, conflicts)
        if hop_cutoff is not None and objective == "hops":
            add(prob, obj, GE, -hop_cutoff, "hop_cutoff")  # obj = -H exactly
    elif n >= 2 and trackers is not None:
        _label_reach(prob, problem, trackers, built, obj)
    prob.setObjective(obj)
    built.build_s = time.perf_counter() - t0
    return built


def _mirror_rows(prob: pulp.LpProblem, problem: CoverageProblem, sub: _Sub, x: list[Var]) -> None:
    """sum_{low half} x >= sum_{high half} x for each mirror symmetry of the instance."""
    geo, grid = problem.geometry, problem.grid
    local = {int(c): i for i, c in enumerate(sub.cells)}
    halves = mirror_halves(geo.drone_xy_m, geo.cover_xy_m, problem.w, (grid.width_m, grid.length_m))
    for q, (low, high) in enumerate(halves):
        terms = [(x[local[int(c)]], 1.0) for c in low if int(c) in local]
        terms += [(x[local[int(c)]], -1.0) for c in high if int(c) in local]
        if terms:
            add(prob, affine(terms), GE, 0, f"mirror_{q}")


def _conflicts(prob: pulp.LpProblem, sub: _Sub, x: list[Var], conflicts: Conflicts) -> None:
    """x_i + x_j <= 1 and x_i + x_j + x_k <= 2 for the sets :mod:`companion.ilp.bounds` rules out."""
    local = {int(c): i for i, c in enumerate(sub.cells)}
    for q, pair in enumerate(conflicts.pairs):
        add(prob, affine((x[local[c]], 1.0) for c in pair), LE, 1, f"cf2_{q}")
    for q, triple in enumerate(conflicts.triples):
        add(prob, affine((x[local[c]], 1.0) for c in triple), LE, 2, f"cf3_{q}")


def _tree(prob: pulp.LpProblem, sub: _Sub, n: int, x: list[Var]) -> dict[Arc, Var]:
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
    sub: _Sub,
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
    sub: _Sub,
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


def _pair_hops(
    prob: pulp.LpProblem,
    problem: CoverageProblem,
    sub: _Sub,
    x: list[Var],
    objective: pulp.LpAffineExpression,
    restriction: Restriction | None,
) -> None:
    """``-H`` exactly for 2 <= N <= 4 from pair products, and connectivity (used instead of the tree and
    :func:`_reach`, so the coverage rows are the plain ``y_g <= sum_{S_g} x``).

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


def _label_reach(
    prob: pulp.LpProblem,
    problem: CoverageProblem,
    layer: TrackerLayer,
    built: BuiltModel,
    objective: pulp.LpAffineExpression,
) -> None:
    """Hop limit and total hops on the N labelled trackers (used instead of :func:`_reach`).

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


def _add_trackers(
    prob: pulp.LpProblem,
    objective: pulp.LpAffineExpression,
    sub: _Sub,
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
