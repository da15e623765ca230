"""The lookahead planner's strategic layer: a backward dynamic programme over a space-time grid.

Given the trackers' estimates at ``t0``, predict them at the coarse times ``t0 + j * dt`` (j = 0..J,
``J * dt`` = the lookahead, typically 10 minutes) with constant velocity, and score every cell ``x`` of a
square grid centred on the relay (half-width ``V_max * J * dt``: everything the relay can reach):

    margin_j(x) = R - R*_j(x)            (R*: the range the network needs with the relay at x,
                                          :mod:`companion.core.planner.margin`; > 0 means connected)
    u_j         = margin0 + margin_rate * j * dt      (prediction uncertainty growing with lead time)
    reward_j(x) = clip(1/2 + margin_j(x) / (2 u_j), 0, 1) + shaping * margin_j(x) / R

The first term is the chance of being connected when the true configuration may be off by about u_j: 1/2
on the predicted boundary, 1 once ``u_j`` inside it. The small shaping term (:func:`shaping_margin`)
keeps a gradient everywhere: where the network is connected it prefers positions that would also survive
the trackers' weakest link failing (multi-hop, ``robust_weight``; any of their links failing, i.e. within
R of every tracker, while a single-hop star is achievable at all) - with the full weight only while that
link may break within ``risk_horizon_s`` (:func:`robust_weight_for`; a safe link, e.g. of two trackers
closing in, must not pull the relay to the far tip of a region about to shrink away) - and where it is
not it points at the nearest way to connect every component, so a relay far from any feasible region
still flies toward where it will be needed. Value iteration, backwards:

    V_J = reward_J,    V_j(x) = reward_j(x) + discount * max_{|y - x| <= V_max dt} V_{j+1}(y)

The max over the relay's one-step reachable disk is a grey dilation, done as a running ``np.maximum``
over the disk's cell offsets (a few dozen shifted views; no Python loop over cells). ``V_j(x)`` is then
the discounted expected connected time (in coarse steps) of the best coarse path from x at ``t0 + j dt``.
The tactical layer reads it, bilinearly interpolated, at its leaves (:meth:`ValueGrid.lookup`).

The far programme (multi-hop, ``far_s`` > 0, :func:`far_value`) continues the same recursion past the
window on a coarser grid (``far_step_s`` steps of 2 minutes, cells of ``V_max * far_step_s / 2``) and
enters as ``V_J``'s continuation. With more than three trackers the link that breaks next is often not the
longest one the hedge guards, and where the network needs the relay afterwards can be 40 minutes' flight
from a region that is comfortable now: the window alone sees the break when it is too late to fly there.
Its uncertainty has grown large by then (``u`` is 6-9 km at 20-30 minutes), so it moves the relay only
where the near window is indifferent, which is where the relay was idling.
"""

from __future__ import annotations

import math
from collections.abc import Generator
from dataclasses import dataclass
from typing import TypeVar

import numpy as np

from companion.core.planner.base import FloatArray, LookaheadSettings, Mode, Predictions
from companion.core.planner.margin import (
    needed_ranges,
    single_hop_possible,
    tracker_mst_edges,
    weakest_link_at_risk,
)


@dataclass(frozen=True)
class ValueGrid:
    """Value-to-go ``values[j, iy, ix]`` at time ``t0_s + j * step_s`` and cell centre
    ``(x0_m + ix * cell_m, y0_m + iy * cell_m)``."""

    t0_s: float
    step_s: float
    x0_m: float
    y0_m: float
    cell_m: float
    values: FloatArray
    continuation: FloatArray  # discount * max over the reachable disk of values[j + 1] (0 at the end)

    @property
    def n_steps(self) -> int:
        return int(self.values.shape[0]) - 1

    def index_at(self, t_s: float) -> int:
        """The first coarse time at or after ``t_s`` (clamped to the grid's span)."""
        j = math.ceil((t_s - self.t0_s) / self.step_s - 1e-9)
        return min(max(j, 0), self.n_steps)

    def lookup(self, t_s: float, x_m: FloatArray, y_m: FloatArray, *,
               continuation: bool = False) -> FloatArray:
        """Bilinearly interpolated value (M,) at points (x (M,), y (M,)), coarse time :meth:`index_at`
        (``continuation``: the value-to-go after that step's reward)."""
        v = (self.continuation if continuation else self.values)[self.index_at(t_s)]
        ny, nx = v.shape
        fx = np.clip((x_m - self.x0_m) / self.cell_m, 0.0, nx - 1.000001)
        fy = np.clip((y_m - self.y0_m) / self.cell_m, 0.0, ny - 1.000001)
        ix = fx.astype(np.intp)
        iy = fy.astype(np.intp)
        ax = fx - ix
        ay = fy - iy
        flat = v.ravel()
        i00 = iy * nx + ix
        v00 = flat[i00]
        v01 = flat[i00 + 1]
        v10 = flat[i00 + nx]
        v11 = flat[i00 + nx + 1]
        out: FloatArray = (v00 + ax * (v01 - v00)) * (1.0 - ay) + (v10 + ax * (v11 - v10)) * ay
        return out


def disk_offsets(radius_cells: float) -> list[tuple[int, int]]:
    """Integer cell offsets within ``radius_cells`` (+1/4 cell, so a 2-cell reach keeps its knight moves:
    the dilation stays close to isotropic instead of under-estimating diagonal speed)."""
    r = radius_cells + 0.25
    k = math.floor(r)
    return [(dy, dx) for dy in range(-k, k + 1) for dx in range(-k, k + 1) if dx * dx + dy * dy <= r * r]


def shaping_margin(need_m: FloatArray, robust_m: FloatArray, guide_m: FloatArray, range_m: float,
                   mode: Mode, robust_weight: float) -> FloatArray:
    """The margin (m) the shaping term and the tactical tie-break rank positions by.

    Where the network is connected: ``((R - R*) + w (R - R*_robust)) / (1 + w)``, so among connected
    positions the ones that would also survive the next tracker link to fail rank higher; elsewhere the
    guide margin ``R - R*_guide`` (negative, pointing at the nearest way to connect). Near the boundary
    the probability terms dominate by orders of magnitude, so the switch does not matter there.
    """
    if mode == "single" or robust_weight <= 0:
        out: FloatArray = range_m - guide_m
        return out
    connected = need_m <= range_m
    mixed = ((range_m - need_m) + robust_weight * (range_m - robust_m)) / (1.0 + robust_weight)
    out = np.where(connected, mixed, range_m - guide_m)
    return out


def robust_weight_for(points: FloatArray, vel_mps: FloatArray, edges: list[tuple[float, int, int]],
                      range_m: float, settings: LookaheadSettings) -> float:
    """The robust margin's weight for trackers at ``points``: ``robust_weight`` while their weakest link
    may break within ``risk_horizon_s`` (:func:`weakest_link_at_risk`), ``safe_robust_weight`` otherwise."""
    h = settings.risk_horizon_s
    if h <= 0 or weakest_link_at_risk(points, vel_mps, edges, range_m, h, settings.uncertainty_m(h)):
        return settings.robust_weight
    return settings.safe_robust_weight


def connect_chance(need_m: FloatArray, lead_s: float, range_m: float,
                   settings: LookaheadSettings) -> FloatArray:
    """The reward's first term (module docstring): ``clip(1/2 + (R - R*) / (2 u_j), 0, 1)``, the chance of
    being connected when the configuration may be off by the uncertainty ``u_j`` at ``lead_s``."""
    u = settings.uncertainty_m(lead_s)
    out: FloatArray = np.clip(0.5 + (range_m - need_m) * (0.5 / u), 0.0, 1.0)
    return out


def reward_of(need_m: FloatArray, robust_m: FloatArray, guide_m: FloatArray, lead_s: float, range_m: float,
              mode: Mode, settings: LookaheadSettings, robust_weight: float | None = None) -> FloatArray:
    """The reward of the module docstring from the needed ranges (:func:`needed_ranges`), at lead time
    (``robust_weight``: :func:`robust_weight_for`, default ``settings.robust_weight``)."""
    lam = settings.robust_weight if robust_weight is None else robust_weight
    reward = connect_chance(need_m, lead_s, range_m, settings)
    reward += (settings.shaping / range_m) * shaping_margin(need_m, robust_m, guide_m, range_m, mode, lam)
    return reward


def dilate_valid(a: FloatArray, offsets: list[tuple[int, int]], pad: int) -> FloatArray:
    """Grey dilation over ``offsets`` of the interior of ``a``: output shape ``a.shape - 2 * pad``."""
    ny, nx = a.shape[0] - 2 * pad, a.shape[1] - 2 * pad
    out = np.full((ny, nx), -np.inf)
    for dy, dx in offsets:
        np.maximum(out, a[pad + dy:pad + dy + ny, pad + dx:pad + dx + nx], out=out)
    return out


T = TypeVar("T")


def run_to_end(job: Generator[None, None, T]) -> T:
    """What a staged computation (a generator that yields between stages) returns, all stages run."""
    while True:
        try:
            next(job)
        except StopIteration as done:
            out: T = done.value
            return out


def run_stages(job: Generator[None, None, T], stages: int) -> tuple[T] | None:
    """Run up to ``stages`` stages of a staged computation (all when negative): ``(its value,)`` once it
    returns, ``None`` while it has stages left (a planner's budget per cycle)."""
    while stages != 0:
        try:
            next(job)
        except StopIteration as done:
            return (done.value,)
        stages -= 1
    return None


#: A far value grid: ``(x0_m, y0_m, cell_m, values[iy, ix])``.
FarGrid = tuple[float, float, float, FloatArray]


def far_value(view: Predictions, relay_xy: FloatArray, range_m: float, mode: Mode, max_speed_mps: float,
              settings: LookaheadSettings, start_lead_s: float) -> FarGrid | None:
    """:func:`far_steps` run to completion."""
    return run_to_end(far_steps(view, relay_xy, range_m, mode, max_speed_mps, settings, start_lead_s))


def far_steps(view: Predictions, relay_xy: FloatArray, range_m: float, mode: Mode, max_speed_mps: float,
              settings: LookaheadSettings, start_lead_s: float) -> Generator[None, None, FarGrid | None]:
    """The far programme (module docstring): from ``start_lead_s + far_s`` back to ``start_lead_s`` (the
    fine programme's last step), on a coarse grid about the relay (cells of ``V_max * far_step_s / 2``, so
    one far step moves at most two cells; steps of ``far_step_s``), with the fine programme's reward and
    discount (each far step counts ``far_step_s / coarse_step_s`` coarse steps). Returns the discounted
    value-to-go after ``start_lead_s`` (dilated by one far step's reach): the fine programme's terminal
    continuation. None when ``far_s`` is 0, and in single-hop mode (measured on multi-hop only). A generator
    that yields after each far step but the last (2-3 ms each at 6-14 nodes)."""
    if settings.far_s <= 0 or mode != "multi":
        return None
    step = settings.far_step_s
    n_far = settings.n_far_steps
    cell = max_speed_mps * step / 2.0
    offsets = disk_offsets(2.0 - 0.25)  # two cells: one far step at V_max
    pad = 2
    half = math.ceil((start_lead_s + settings.far_s) * max_speed_mps / cell) + 2 * pad
    axis = np.arange(-half, half + 1, dtype=np.float64) * cell
    xs = float(relay_xy[0]) + axis
    ys = float(relay_xy[1]) + axis
    per = step / settings.coarse_step_s
    gamma = settings.discount ** per

    def carried(v: FloatArray) -> FloatArray:  # discounted best value one far step on
        out: FloatArray = gamma * dilate_valid(np.pad(v, pad, mode="edge"), offsets, pad)
        return out

    value: FloatArray | None = None
    for m in range(n_far, 0, -1):
        lead = start_lead_s + m * step
        p = view.at(lead)
        dist = np.hypot(xs[None, None, :] - p[:, 0, None, None], ys[None, :, None] - p[:, 1, None, None])
        edges = tracker_mst_edges(p)
        lam = robust_weight_for(p, view.vel_mps, edges, range_m, settings)
        need, robust, guide = needed_ranges(dist, edges, mode, range_m,
                                            star_robust=single_hop_possible(p, range_m))
        reward = per * reward_of(need, robust, guide, lead, range_m, mode, settings, lam)
        value = reward if value is None else reward + carried(value)
        if m > 1:
            yield
    assert value is not None
    return float(xs[0]), float(ys[0]), cell, carried(value)


def sample_far(grid: FarGrid, x_m: FloatArray, y_m: FloatArray) -> FloatArray:
    """The far grid bilinearly interpolated on the lattice ``y_m (ny,) x x_m (nx,)``: (ny, nx)."""
    x0, y0, cell, v = grid
    ny, nx = v.shape
    fx = np.clip((x_m - x0) / cell, 0.0, nx - 1.000001)
    fy = np.clip((y_m - y0) / cell, 0.0, ny - 1.000001)
    ix, iy = fx.astype(np.intp), fy.astype(np.intp)
    ax, ay = fx - ix, fy - iy
    top = v[iy[:, None], ix[None, :]] * (1 - ax) + v[iy[:, None], ix[None, :] + 1] * ax
    bot = v[iy[:, None] + 1, ix[None, :]] * (1 - ax) + v[iy[:, None] + 1, ix[None, :] + 1] * ax
    out: FloatArray = top * (1 - ay)[:, None] + bot * ay[:, None]
    return out


def solve(view: Predictions, relay_xy: FloatArray, range_m: float, mode: Mode, max_speed_mps: float,
          settings: LookaheadSettings) -> ValueGrid:
    """Run the backward programme from ``view.t_s`` to completion (see :func:`solve_steps`)."""
    return run_to_end(solve_steps(view, relay_xy, range_m, mode, max_speed_mps, settings))


def solve_steps(view: Predictions, relay_xy: FloatArray, range_m: float, mode: Mode, max_speed_mps: float,
                settings: LookaheadSettings) -> Generator[None, None, ValueGrid]:
    """The backward programme from ``view.t_s`` (module docstring) as a generator that yields after each
    far step (:func:`far_steps`) and each coarse step and returns the :class:`ValueGrid`, so a caller can
    spread one solve over several cycles.

    Only cells the relay can reach by coarse step j are evaluated at step j (a square of half-width
    ``ceil(j * reach) + 2`` cells about the start), about a third of the full space-time grid; cells
    outside it hold the smallest value of their step (never preferred, finite for interpolation).
    """
    dt = settings.coarse_step_s
    n_steps = settings.n_window_steps
    cell = settings.cell_m
    reach_cells = max_speed_mps * dt / cell
    offsets = disk_offsets(reach_cells)
    pad = max(max(abs(a), abs(b)) for a, b in offsets)

    def half_at(j: int) -> int:
        return math.ceil(j * reach_cells - 1e-9) + 2

    half = half_at(n_steps) + pad
    n = 2 * half + 1
    axis = np.arange(-half, half + 1, dtype=np.float64) * cell
    xs = float(relay_xy[0]) + axis
    ys = float(relay_xy[1]) + axis
    values = np.full((n_steps + 1, n, n), -np.inf)
    cont = np.full((n_steps + 1, n, n), -np.inf)
    far = yield from far_steps(view, relay_xy, range_m, mode, max_speed_mps, settings, n_steps * dt)
    for j in range(n_steps, -1, -1):
        h = half_at(j)
        lo, hi = half - h, half + h + 1
        lead = j * dt
        p = view.at(lead)
        sx, sy = xs[lo:hi], ys[lo:hi]
        dist = np.empty((p.shape[0], hi - lo, hi - lo))  # (N, ny, nx)
        for i in range(p.shape[0]):
            dx = sx - p[i, 0]
            dy = sy - p[i, 1]
            np.sqrt(dy[:, None] * dy[:, None] + dx[None, :] * dx[None, :], out=dist[i])
        edges = tracker_mst_edges(p) if mode == "multi" else []
        star_ok = mode == "multi" and single_hop_possible(p, range_m)
        lam = robust_weight_for(p, view.vel_mps, edges, range_m, settings) if mode == "multi" else 0.0
        need, robust, guide = needed_ranges(dist, edges, mode, range_m, star_robust=star_ok)
        reward = reward_of(need, robust, guide, lead, range_m, mode, settings, lam)
        if j == n_steps:
            cont[j] = 0.0
            if far is not None:
                cont[j, lo:hi, lo:hi] = sample_far(far, sx, sy)
            values[j, lo:hi, lo:hi] = reward + cont[j, lo:hi, lo:hi]
        else:
            nxt = values[j + 1, lo - pad:hi + pad, lo - pad:hi + pad]
            cont[j, lo:hi, lo:hi] = settings.discount * dilate_valid(nxt, offsets, pad)
            values[j, lo:hi, lo:hi] = reward + cont[j, lo:hi, lo:hi]
        for arr in (values[j], cont[j]):
            arr[~np.isfinite(arr)] = float(np.min(arr[lo:hi, lo:hi]))
        if j:
            yield
    x0 = float(relay_xy[0]) - half * cell
    y0 = float(relay_xy[1]) - half * cell
    return ValueGrid(view.t_s, dt, x0, y0, cell, values, cont)
