"""The joint planner's per-relay programme (multi-hop): the lookahead's backward DP for one relay at a time.

The placement programme (:mod:`.strategic`) gives every relay a target trajectory: least-range placements
pulled toward what later leads need. It knows nothing of time spent connected: where the network will need
a relay 20-40 km away it moves the target only once a lead's placement is there. This stage refines the
trajectories relay after relay (Gauss-Seidel, as the tactical level): relay r's programme is the single-relay
lookahead's (:func:`~companion.core.planner.strategic.solve_steps`, window and far steps, same reward) on
the trackers plus the other relays on their current target trajectories as nodes of the network (multi-hop:
the graph over trackers, the others and relay r is connected iff it is with the others as fixed nodes), and
relay r's new trajectory is the programme's best path from where it is (:func:`best_path`).

Each relay's programme holds the others on targets that may then change, so the refinement can lose what
the placements had (at 50 km, where both relays must sit just so). :func:`pick` keeps, per relay, the
placement target or the refined one, whichever combination the window's reward prefers when the relays
fly them; ties go to the refined ones, which also count the far steps. Chosen on development seeds 0-9
(k = 2, N = 6, multi-hop, 50 / 100 / 150 / 200 km): placements alone 92.4 / 90.7 / 93.2 / 99.8 % of the
two-relay ideal, refined without the pick 91.3 / 96.6 / 92.8 / 99.8 %, with it 93.1 / 97.0 / 94.4 / 99.8 %;
ties to the placements lost scenario 3's gain (100 km 100 -> 95.5 %), as did refining from the placements
as flown, twice over (scenario 0 at 50 km 95.2 -> 81.2 %). Those runs staged each programme in 7-step chunks
with the far steps in one; it is 3 now, and 1 far step per stage (the latency of a 12-tracker cycle), so
targets arrive a few cycles sooner than in the runs that chose the design. Judged over four noise draws
(README, "What limits it"), ties decided by the far steps or by the most slack, a second sweep of the
refinement, and the others moving on with their trackers past the targets' span (not held at the last
target) traded ranges or lost; the ties stay with the refined.

With two relays the pick also counts, for each combination, the best the pair can still do together over
the far steps from where the window leaves it (:mod:`.pairfar`, a coarse programme over both relays' cells:
the window can tie a pair the network will soon outgrow with one it will need). Over six noise draws of the
development seeds (README, "What limits it") it took 150 km from 94.0 to 96.9 % of the two-relay ideal and
100 km from 97.0 to 97.7 %, for 50 km 94.3 -> 93.1 %; on the held-out seeds 20-39 (N = 6, 50 / 100 / 150 /
200 km) 94.3 / 93.0 / 93.4 / 100.0 -> 97.5 / 94.4 / 94.5 / 100.0 %.
"""

from __future__ import annotations

import itertools
from collections.abc import Generator

import numpy as np

from companion.core.multirelay.network import FloatArray, needed_range_k
from companion.core.multirelay.pairfar import PairFar, pair_far
from companion.core.multirelay.strategic import Targets
from companion.core.planner.base import PlannerConfig, TrackerView
from companion.core.planner.strategic import ValueGrid, connect_chance, disk_offsets, solve_steps


class WithRelays:
    """The trackers' predictions of ``view`` plus the relays ``others`` on ``targets``' trajectories
    (zero velocity: the robust-link hedge is about the trackers' links breaking)."""

    def __init__(self, view: TrackerView, targets: Targets, others: list[int]) -> None:
        self.view = view
        self.targets = targets
        self.others = others
        self.t_s = view.t_s
        self.vel_mps: FloatArray = np.concatenate([view.vel_mps, np.zeros((len(others), 2))])

    def at(self, dt_s: float) -> FloatArray:
        out: FloatArray = np.concatenate([self.view.at(dt_s), self.targets.at(self.t_s + dt_s)[self.others]])
        return out


def best_path(grid: ValueGrid, start_m: FloatArray, reach_cells: float, prior_m: FloatArray,
              tie_per_m: float) -> FloatArray:
    """The greedy path (J + 1, 2) on ``grid`` from ``start_m`` (its centre cell): at every coarse step the
    reachable cell of most value, ties (within ``tie_per_m`` per metre) to the one nearest ``prior_m[j]``."""
    n_lead = grid.values.shape[0]
    ny, nx = grid.values.shape[1:]
    offs = np.array(disk_offsets(reach_cells), dtype=np.intp)
    iy = round((float(start_m[1]) - grid.y0_m) / grid.cell_m)
    ix = round((float(start_m[0]) - grid.x0_m) / grid.cell_m)
    out = np.empty((n_lead, 2))
    out[0] = start_m
    for j in range(1, n_lead):
        cy = np.clip(iy + offs[:, 0], 0, ny - 1)
        cx = np.clip(ix + offs[:, 1], 0, nx - 1)
        px = grid.x0_m + cx * grid.cell_m
        py = grid.y0_m + cy * grid.cell_m
        score = grid.values[j, cy, cx] - tie_per_m * np.hypot(px - prior_m[j, 0], py - prior_m[j, 1])
        b = int(np.argmax(score))
        iy, ix = int(cy[b]), int(cx[b])
        out[j] = (px[b], py[b])
    return out


def _every(job: Generator[None, None, ValueGrid], steps: int) -> Generator[None, None, ValueGrid]:
    """``job`` yielding once per ``steps`` of its own yields (a programme's coarse step takes 1-10 ms)."""
    done = 0
    while True:
        try:
            next(job)
        except StopIteration as stop:
            grid: ValueGrid = stop.value
            return grid
        done += 1
        if done % steps == 0:
            yield


def refine_targets(view: TrackerView, relays_xy: FloatArray, pc: PlannerConfig,
                   targets: Targets, chunk: int = 3, pair: bool = True) -> Generator[None, None, Targets]:
    """Relay after relay, its programme with the others on their targets and its best path as its new
    target trajectory, then the pick (module docstring); one ``yield`` per ``chunk`` coarse steps of each
    programme and per far step of the pair's (:func:`~companion.core.multirelay.pairfar.pair_far`)."""
    s = pc.lookahead
    k = relays_xy.shape[0]
    v_max = pc.control_set.max_speed_mps
    pts = targets.points_m.copy()
    for r in range(k):
        others = [j for j in range(k) if j != r]
        nodes = WithRelays(view, Targets(targets.t0_s, targets.step_s, pts), others)  # read before pts moves
        grid = yield from _every(solve_steps(nodes, relays_xy[r], pc.range_m, "multi", v_max, s), chunk)
        path = best_path(grid, relays_xy[r], v_max * s.coarse_step_s / s.cell_m, targets.points_m[:, r],
                         1e-9 / max(pc.range_m, 1.0))
        pts[:, r] = path
    yield
    far = (yield from pair_far(view, relays_xy, pc)) if pair else None
    pts = pick(view, relays_xy, pc, targets.points_m, pts, far)
    return Targets(targets.t0_s, targets.step_s, pts)


def flown(points_m: FloatArray, start_m: FloatArray, reach_m: float) -> FloatArray:
    """The relays (k, 2) from ``start_m`` flying at most ``reach_m`` per lead straight at ``points_m``
    (J + 1, k, 2): their positions (J + 1, k, 2), the first the start."""
    out = np.empty_like(points_m)
    out[0] = start_m
    for j in range(1, points_m.shape[0]):
        d = points_m[j] - out[j - 1]
        n = np.hypot(d[:, 0], d[:, 1])
        f = np.minimum(1.0, reach_m / np.maximum(n, 1e-12))
        out[j] = out[j - 1] + d * f[:, None]
    return out


def scores(view: TrackerView, paths_m: FloatArray, pc: PlannerConfig) -> FloatArray:
    """The programme's window reward of the k relays on each of the candidate ``paths_m`` (C, J + 1, k, 2):
    (C,), the discounted sum over leads of the chance the k-relay network is connected,
    ``clip(1/2 + (R - R*) / (2 u_j), 0, 1)`` (the lookahead's reward without its shaping term)."""
    s = pc.lookahead
    total = np.zeros(paths_m.shape[0])
    for j in range(paths_m.shape[1]):
        lead = j * s.coarse_step_s
        need = needed_range_k(view.at(lead), paths_m[:, j], "multi")
        total += s.discount**j * connect_chance(need, lead, pc.range_m, s)
    return total


def pick(view: TrackerView, relays_xy: FloatArray, pc: PlannerConfig, placed_m: FloatArray,
         refined_m: FloatArray, far: PairFar | None = None) -> FloatArray:
    """Per relay the placement target or the refined one: the combination whose flown paths score most
    (:func:`scores`, plus with ``far`` the discounted value of the pair's far programme where the window
    leaves them), ties to the refined ones (they also count the far steps the window does not)."""
    k = relays_xy.shape[0]
    reach = pc.control_set.max_speed_mps * pc.lookahead.coarse_step_s
    masks = np.array(list(itertools.product((True, False), repeat=k)))  # (C, k), all refined first
    cands = np.where(masks[:, None, :, None], refined_m[None], placed_m[None])  # (C, J + 1, k, 2)
    paths = np.stack([flown(c, relays_xy, reach) for c in cands])
    sc = scores(view, paths, pc)
    if far is not None:  # the pair's best over the far steps from where the window leaves it
        sc = sc + pc.lookahead.discount ** (paths.shape[1] - 1) * far.lookup(paths[:, -1, 0], paths[:, -1, 1])
    best = 0
    for i in range(1, sc.size):  # the first of the best (within 1e-9)
        if sc[i] > sc[best] + 1e-9:
            best = i
    out: FloatArray = cands[best]
    return out
