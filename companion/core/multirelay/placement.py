"""The best placement of k relays for one instant: the configuration that needs the least radio range.

``R*_k(P) = min over relay positions X (k, 2) of needed_range_k(P, X)`` (:mod:`.network`) is not convex;
:func:`search_placement` finds a good X by a multi-start pattern search. Whatever it returns is a real
placement whose needed range is evaluated exactly, so ``R*_k <= returned value``: a certificate (the ideal
bound's lower side). Starts (:func:`initial_placements`): the previous instant's placement (warm start),
the k-means centres of the trackers, greedy k-centre centres, and relays spaced along the trackers' longest
MST edges (the Steiner-like chains that bridge gaps).

Local search: every relay alone and every pair together try 8 compass moves of the current step; the best
move by a smoothed objective (log-sum-exp of the few longest edges that set R*, temperature tied to the
step) is taken, the step halves when none improves, down to ``tol_m``. The smoothing matters: R* is a
max, and moving one relay of a tie (two equal longest links) never lowers it.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Generator, Sequence

import numpy as np

from companion.core.multirelay.network import BoolArray, FloatArray
from companion.core.planner.margin import tracker_mst_edges

_DIRS = np.array([[math.cos(a), math.sin(a)] for a in np.arange(8) * (math.pi / 4)])


def tracker_distances(points: FloatArray) -> FloatArray:
    """Distances (N, N) between the trackers ``points`` (N, 2): the block every configuration shares."""
    x, y = points[:, 0], points[:, 1]
    dx = x[:, None] - x[None, :]
    dy = y[:, None] - y[None, :]
    out: FloatArray = np.sqrt(dx**2 + dy**2)
    return out


def _distances(points: FloatArray, dtt: FloatArray, configs: FloatArray) -> FloatArray:
    """Distance matrices (M, N + k, N + k) of trackers (N, 2) + each relay configuration (M, k, 2), the
    trackers' block ``dtt`` (:func:`tracker_distances`) copied, only the relay rows computed. The values
    are the same, bit for bit, as from the full difference array (same operands, same operations)."""
    m, k, n = configs.shape[0], configs.shape[1], points.shape[0]
    cx, cy = configs[..., 0], configs[..., 1]  # (M, k)
    d = np.empty((m, n + k, n + k))
    d[:, :n, :n] = dtt
    allx = np.concatenate([np.broadcast_to(points[:, 0], (m, n)), cx], axis=1)
    ally = np.concatenate([np.broadcast_to(points[:, 1], (m, n)), cy], axis=1)
    dx = cx[:, :, None] - allx[:, None, :]
    dy = cy[:, :, None] - ally[:, None, :]
    rows = np.sqrt(dx**2 + dy**2)  # (M, k, N + k): relay r to every node
    d[:, n:, :] = rows
    d[:, :n, n:] = rows[:, :, :n].transpose(0, 2, 1)
    return d


def _config_edges(points: FloatArray, dtt: FloatArray, configs: FloatArray, mode: str) -> FloatArray:
    """Per relay configuration (M, k, 2), the lengths (M, E) that set R* (max = R*), for trackers
    ``points`` (N, 2) whose distances ``dtt`` (:func:`tracker_distances`) are computed once per search."""
    k = configs.shape[1]
    if mode == "single":
        dx = points[None, :, None, 0] - configs[:, None, :, 0]
        dy = points[None, :, None, 1] - configs[:, None, :, 1]
        cover = np.sqrt(dx**2 + dy**2).min(axis=2)  # (M, N)
        if k == 1:
            out: FloatArray = cover
            return out
        return np.concatenate([cover, _prim_edges(configs)], axis=1)
    return _prim_on(_distances(points, dtt, configs))


def feasible(points: FloatArray, configs: FloatArray, mode: str, range_m: float) -> BoolArray:
    """``evaluate(points, configs, mode) <= range_m`` (M,), exactly, without the spanning trees: R* <= R
    iff the graph of the links within R is connected (single-hop: every tracker within R of some relay
    and the relays' graph connected), tested by squaring its reachability matrix. Same distances, same
    comparisons, so the same answer bit for bit; a few matrix products instead of N + k Prim steps."""
    m, n = configs.shape[0], points.shape[0]
    if not range_m >= 0.0:
        return np.zeros(m, dtype=bool)
    d = _distances(points, tracker_distances(points), configs)
    if mode == "single":
        ok: BoolArray = np.all(np.min(d[:, :n, n:], axis=2, initial=np.inf) <= range_m, axis=1)
        d = d[:, n:, n:]
    else:
        ok = np.ones(m, dtype=bool)
    a = (d <= range_m).astype(np.float64)  # the diagonal (0 <= R) is 1: paths of every shorter length
    for _ in range(max(1, (a.shape[1] - 1).bit_length())):
        a = np.minimum(a @ a, 1.0)
    out: BoolArray = ok & np.all(a[:, 0, :] > 0.0, axis=1)
    return out


def _prim_edges(points: FloatArray) -> FloatArray:
    """MST edge lengths (M, n - 1) of each point set (M, n, 2)."""
    x, y = points[..., 0], points[..., 1]
    dx = x[:, :, None] - x[:, None, :]
    dy = y[:, :, None] - y[:, None, :]
    return _prim_on(np.sqrt(dx**2 + dy**2))


def _prim_on(d: FloatArray) -> FloatArray:
    """MST edge lengths (M, n - 1), in Prim's order from vertex 0, of distance matrices ``d`` (M, n, n).

    Vertices already in the tree hold +inf in ``best``, so each step is an argmin, a gather of the
    chosen rows and a minimum (no masked copy of the whole array per step)."""
    m, n = d.shape[0], d.shape[1]
    flat = d.reshape(m * n, n)
    best = d[:, 0, :].copy()
    done = np.zeros((m, n), dtype=bool)
    done[:, 0] = True
    best[:, 0] = np.inf
    base = np.arange(m) * n
    rows = np.arange(m)
    out = np.empty((m, n - 1))
    for e in range(n - 1):
        j = best.argmin(axis=1)
        out[:, e] = best[rows, j]
        done[rows, j] = True
        np.minimum(best, flat[base + j], out=best)
        np.copyto(best, np.inf, where=done)
    return out


def _score(edges: FloatArray, tau: float) -> tuple[FloatArray, FloatArray]:
    """(exact R*, smoothed R*) per row."""
    top = edges.max(axis=1)
    soft = top + tau * np.log(np.exp((edges - top[:, None]) / tau).sum(axis=1))
    return top, soft


def kmeans_centres(points: FloatArray, k: int, iters: int = 20) -> FloatArray:
    """Deterministic k-means (farthest-point start, Lloyd iterations) of points (N, 2): centres (k, 2)."""
    n = points.shape[0]
    if n == 0:
        return np.zeros((k, 2))
    centres = [points.mean(axis=0)]
    for _ in range(1, k):
        d = np.min([np.hypot(*(points - c).T) for c in centres], axis=0)
        centres.append(points[int(np.argmax(d))].copy())
    c = np.array(centres)
    for _ in range(iters):
        lab = np.argmin(
            np.hypot(points[:, None, 0] - c[None, :, 0], points[:, None, 1] - c[None, :, 1]), axis=1
        )
        new = np.array([points[lab == j].mean(axis=0) if np.any(lab == j) else c[j] for j in range(k)])
        if np.allclose(new, c):
            break
        c = new
    return c


def _kcentre(points: FloatArray, k: int) -> FloatArray:
    """Greedy (farthest-point) k-centre, then each centre moved to its cluster's bounding-box middle."""
    idx = [int(np.argmax(np.hypot(*(points - points.mean(axis=0)).T)))]
    for _ in range(1, k):
        d = np.min([np.hypot(*(points - points[i]).T) for i in idx], axis=0)
        idx.append(int(np.argmax(d)))
    c = points[idx]
    lab = np.argmin(np.hypot(points[:, None, 0] - c[None, :, 0], points[:, None, 1] - c[None, :, 1]), axis=1)
    out = c.copy()
    for j in range(k):
        mem = points[lab == j]
        if mem.size:  # empty when fewer than k distinct positions (trackers together at the start)
            out[j] = 0.5 * (mem.min(axis=0) + mem.max(axis=0))
    return out


def _mst_chains(points: FloatArray, k: int) -> FloatArray:
    """k relays spaced along the trackers' longest MST edges (each relay to the edge whose hops are then
    longest, ``w / (relays on it + 1)``)."""
    edges = tracker_mst_edges(points)
    if not edges:
        return np.repeat(points[:1], k, axis=0)
    count = [0] * len(edges)
    for _ in range(k):
        e = max(range(len(edges)), key=lambda i: edges[i][0] / (count[i] + 1))
        count[e] += 1
    out: list[FloatArray] = []
    for (_, i, j), c in zip(edges, count, strict=True):
        out.extend(points[i] + (points[j] - points[i]) * (s / (c + 1)) for s in range(1, c + 1))
    return np.array(out)


def _edge_allocations(points: FloatArray, k: int, top: int) -> list[FloatArray]:
    """Every way to spread k relays over the ``top`` longest tracker MST edges, evenly along each."""
    edges = tracker_mst_edges(points)[::-1][:top]
    out: list[FloatArray] = []
    for combo in itertools.combinations_with_replacement(range(len(edges)), k):
        pts: list[FloatArray] = []
        for e in sorted(set(combo)):
            c = combo.count(e)
            _, i, j = edges[e]
            pts.extend(points[i] + (points[j] - points[i]) * (s / (c + 1)) for s in range(1, c + 1))
        out.append(np.array(pts))
    return out


def initial_placements(points: FloatArray, mode: str, k: int) -> list[FloatArray]:
    """Starting configurations (each (k, 2)) for :func:`search_placement` (module docstring)."""
    out = [kmeans_centres(points, k), _mst_chains(points, k)]
    if mode == "multi" and points.shape[0] >= 2:
        out.extend(_edge_allocations(points, k, k + 2))
    if points.shape[0] >= k:
        out.append(_kcentre(points, k))
    if mode == "single" and k > 1:
        c = kmeans_centres(points, k)
        out.append(0.5 * (c + c.mean(axis=0)))  # centres pulled together: a shorter backbone
    return out


def evaluate(points: FloatArray, configs: FloatArray, mode: str) -> FloatArray:
    """Exact R* (M,) of configurations (M, k, 2) for trackers (N, 2)."""
    out: FloatArray = _config_edges(points, tracker_distances(points), configs, mode).max(axis=1)
    return out


def local_search(
    points: FloatArray, start: FloatArray, mode: str, step_m: float, tol_m: float, max_iter: int = 200
) -> tuple[FloatArray, float]:
    """Pattern search from ``start`` (k, 2) (module docstring): (configuration, its exact R*)."""
    job = local_steps(points, start, mode, step_m, tol_m, max_iter)
    while True:
        try:
            next(job)
        except StopIteration as done:
            result: tuple[FloatArray, float] = done.value
            return result


def _basis(k: int) -> FloatArray:
    """Unit moves (B, k, 2): stay, each relay alone in 8 directions, each pair together and opposite."""
    moves = [np.zeros((k, 2))]
    for r in range(k):
        for d in _DIRS:
            mv = np.zeros((k, 2))
            mv[r] = d
            moves.append(mv)
    for a in range(k):
        for b in range(a + 1, k):
            for d in _DIRS:
                mv = np.zeros((k, 2))
                mv[a] = d
                mv[b] = d
                moves.append(mv)
                mv2 = np.zeros((k, 2))
                mv2[a] = d
                mv2[b] = -d
                moves.append(mv2)
    return np.array(moves)


def local_steps(
    points: FloatArray,
    start: FloatArray,
    mode: str,
    step_m: float,
    tol_m: float,
    max_iter: int = 200,
    chunk: int = 12,
) -> Generator[None, None, tuple[FloatArray, float]]:
    """:func:`local_search` as a generator yielding every ``chunk`` iterations."""
    k = start.shape[0]
    basis = _basis(k)  # row 0 = stay
    dtt = tracker_distances(points)
    x = start.copy()
    best_x, best = x.copy(), float(_config_edges(points, dtt, x[None], mode).max(axis=1)[0])
    step = step_m
    for it in range(max_iter):
        if step < tol_m:
            break
        if it and it % chunk == 0:
            yield
        cand = x[None] + step * basis
        exact, soft = _score(_config_edges(points, dtt, cand, mode), tau=0.25 * step)
        i = int(np.argmin(soft))
        j = int(np.argmin(exact))
        if exact[j] < best:
            best, best_x = float(exact[j]), cand[j].copy()
        if i == 0 or soft[i] >= soft[0] - 1e-9 * step:
            step *= 0.5
        else:
            x = cand[i]
    return best_x, best


def grid_moves(
    points: FloatArray, start: FloatArray, mode: str, cells: int = 17, rounds: int = 2
) -> FloatArray:
    """Global block moves: each relay in turn jumps to the best node of a ``cells`` x ``cells`` grid over
    the trackers' bounding box (the others held), by the smoothed objective; ``rounds`` sweeps. Escapes the
    local optima of the pattern search (a relay on an MST edge that should be a hub between components)."""
    k = start.shape[0]
    lo, hi = points.min(axis=0), points.max(axis=0)
    gx, gy = np.meshgrid(np.linspace(lo[0], hi[0], cells), np.linspace(lo[1], hi[1], cells))
    grid = np.stack([gx.ravel(), gy.ravel()], axis=1)
    x = start.copy()
    scale = float(np.max(hi - lo)) / (cells - 1) + 1.0
    dtt = tracker_distances(points)
    for _ in range(rounds):
        for r in range(k):
            cand = np.repeat(x[None], grid.shape[0] + 1, axis=0)
            cand[1:, r] = grid
            _, soft = _score(_config_edges(points, dtt, cand, mode), tau=0.25 * scale)
            x = cand[int(np.argmin(soft))]
    return x


def search_placement(
    points: FloatArray,
    mode: str,
    k: int,
    warm: Sequence[FloatArray] = (),
    *,
    tol_m: float = 25.0,
    starts: int = 3,
) -> tuple[FloatArray, float]:
    """A good k-relay placement for trackers ``points`` (N, 2): ``(X (k, 2), R*(X))`` (module docstring).

    ``warm``: configurations to try first (e.g. the previous instant's). The ``starts`` best starting
    configurations by R* are refined; the exact R* of the best result is returned.
    """
    job = placement_steps(points, mode, k, warm, tol_m=tol_m, starts=starts)
    while True:
        try:
            next(job)
        except StopIteration as done:
            result: tuple[FloatArray, float] = done.value
            return result


def placement_steps(
    points: FloatArray,
    mode: str,
    k: int,
    warm: Sequence[FloatArray] = (),
    *,
    tol_m: float = 25.0,
    starts: int = 3,
) -> Generator[None, None, tuple[FloatArray, float]]:
    """:func:`search_placement` as a generator that yields between its stages (the starts, the global
    moves, each refinement), so a planner can spread one search over several cycles."""
    inits = [np.asarray(w, dtype=np.float64).reshape(k, 2) for w in warm]
    inits += initial_placements(points, mode, k)
    if k > 1 and points.shape[0] >= 2:
        yield
        inits.append(grid_moves(points, inits[0], mode))
    arr = np.array(inits)
    need = evaluate(points, arr, mode)
    order = np.argsort(need, kind="stable")[:starts]
    best_x, best = arr[order[0]].copy(), float(need[order[0]])
    for i in order:
        yield
        step = max(4.0 * tol_m, 0.1 * float(need[i]))
        x, v = yield from local_steps(points, arr[i], mode, step, tol_m)
        if v < best:
            best_x, best = x, v
    return best_x, best
