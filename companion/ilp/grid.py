"""The quantised map of thesis section 3.1.1: a drone-placement grid S and a finer coverage grid C.

Frame: the map is the rectangle [0, width_m] x [0, length_m] in local ENU metres, x east along the width,
y north along the length, origin at the south-west corner. Cells are numbered row-major from the south-west
corner, x fastest: cell ``n`` of a grid with ``nx`` columns sits in column ``n % nx`` and row ``n // nx``.

Both parameters of the model come from Euclidean distances between cell *centres*, as in the thesis:

* ``A[n, m]`` (cover): a drone at the centre of placement cell ``n`` covers coverage cell ``m`` when the
  distance between the two centres is <= R_cov;
* ``E[i, j]`` (comm): drones at placement cells ``i != j`` can talk when their centres are <= R_com apart.

Distances are compared with a relative slack of 1e-9 so that a centre lying exactly on the circle (a 2 km
grid and a 10 km range, say) counts as inside whatever the floating-point rounding.

The coverage grid must tile the map exactly. The drone grid either tiles it exactly (``drone_fit="exact"``,
the default; anything else is a :class:`~companion.errors.ParameterError`), or, for maps it does not tile
(the thesis's 70 km grid on a 500 km map), ``drone_fit="centred"`` lays ``floor(w / G) x floor(l / G)``
cells of side G centred on the map, leaving an equal margin on each side (5 km for 500 / 70).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from companion.errors import ParameterError

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]
IntArray = NDArray[np.int64]

DroneFit = Literal["exact", "centred"]

#: Relative slack on "tiles the map" and on "distance <= range" comparisons.
REL_TOL = 1e-9
#: Hop distance used for "unreachable" in :attr:`Geometry.hop_dist`.
UNREACHABLE = 1 << 30


def _positive(name: str, value: float) -> float:
    v = float(value)
    if not (math.isfinite(v) and v > 0):
        raise ParameterError(name, f"must be a finite number > 0, got {value!r}")
    return v


def _tiles(total: float, size: float) -> int | None:
    """Number of cells of ``size`` in ``total`` if it is a whole number (within REL_TOL), else None."""
    q = total / size
    k = round(q)
    return k if k >= 1 and abs(q - k) <= REL_TOL * max(1.0, q) else None


@dataclass(frozen=True, slots=True)
class GridSpec:
    """Map size and the two grid steps, metres. Validated on construction (names the bad parameter)."""

    width_m: float
    length_m: float
    drone_grid_m: float
    cover_grid_m: float
    drone_fit: DroneFit = "exact"

    def __post_init__(self) -> None:
        for name in ("width_m", "length_m", "drone_grid_m", "cover_grid_m"):
            object.__setattr__(self, name, _positive(name, getattr(self, name)))
        if self.drone_fit not in ("exact", "centred"):
            raise ParameterError("drone_fit", f"must be 'exact' or 'centred', got {self.drone_fit!r}")
        for side, total in (("width", self.width_m), ("length", self.length_m)):
            if _tiles(total, self.cover_grid_m) is None:
                raise ParameterError(
                    "cover_grid_m",
                    f"a {self.cover_grid_m:g} m coverage grid does not tile the {side} of {total:g} m",
                )
            if self.drone_fit == "exact" and _tiles(total, self.drone_grid_m) is None:
                raise ParameterError(
                    "drone_grid_m",
                    f"a {self.drone_grid_m:g} m drone grid does not tile the {side} of {total:g} m",
                )
            if self.drone_grid_m > total * (1 + REL_TOL):
                raise ParameterError(
                    "drone_grid_m", f"a {self.drone_grid_m:g} m drone cell is larger than the {side}"
                )

    def _count(self, total: float, size: float) -> int:
        k = _tiles(total, size)
        return k if k is not None else math.floor(total / size + REL_TOL)

    @property
    def drone_shape(self) -> tuple[int, int]:
        """(nx, ny): columns and rows of the placement grid S."""
        return self._count(self.width_m, self.drone_grid_m), self._count(self.length_m, self.drone_grid_m)

    @property
    def cover_shape(self) -> tuple[int, int]:
        """(nx, ny): columns and rows of the coverage grid C."""
        return self._count(self.width_m, self.cover_grid_m), self._count(self.length_m, self.cover_grid_m)

    @property
    def n_drone_cells(self) -> int:
        """N_G = |S|."""
        nx, ny = self.drone_shape
        return nx * ny

    @property
    def n_cover_cells(self) -> int:
        """N_g = |C|."""
        nx, ny = self.cover_shape
        return nx * ny

    def _centres(self, step: float, shape: tuple[int, int]) -> FloatArray:
        nx, ny = shape
        x0 = 0.5 * (self.width_m - nx * step)  # 0 when the grid tiles the map
        y0 = 0.5 * (self.length_m - ny * step)
        xs = x0 + (np.arange(nx) + 0.5) * step
        ys = y0 + (np.arange(ny) + 0.5) * step
        gx, gy = np.meshgrid(xs, ys)  # (ny, nx): row-major, x fastest
        return np.column_stack([gx.ravel(), gy.ravel()])

    def drone_centres_m(self) -> FloatArray:
        """(N_G, 2) centres of the placement cells, map frame metres."""
        return self._centres(self.drone_grid_m, self.drone_shape)

    def cover_centres_m(self) -> FloatArray:
        """(N_g, 2) centres of the coverage cells, map frame metres."""
        return self._centres(self.cover_grid_m, self.cover_shape)

    def nearest_drone_cell(self, xy_m: FloatArray) -> IntArray:
        """Index of the placement cell containing each point of ``xy_m`` (K, 2); points off the grid are
        clamped to the nearest edge cell. Points must be finite."""
        return self._cell_of(xy_m, self.drone_grid_m, self.drone_shape)

    def nearest_cover_cell(self, xy_m: FloatArray) -> IntArray:
        """Index of the coverage cell containing each point (K, 2); off-map points clamp to the edge."""
        return self._cell_of(xy_m, self.cover_grid_m, self.cover_shape)

    def _cell_of(self, xy_m: FloatArray, step: float, shape: tuple[int, int]) -> IntArray:
        nx, ny = shape
        x0 = 0.5 * (self.width_m - nx * step)
        y0 = 0.5 * (self.length_m - ny * step)
        p = np.asarray(xy_m, dtype=float).reshape(-1, 2)
        ix = np.clip(np.floor((p[:, 0] - x0) / step), 0, nx - 1).astype(np.int64)
        iy = np.clip(np.floor((p[:, 1] - y0) / step), 0, ny - 1).astype(np.int64)
        cells: IntArray = iy * nx + ix  # numpy 2.4's stubs type this Any
        return cells


@dataclass(frozen=True, eq=False)
class Geometry:
    """The model parameters A and E of one (grid, R_cov, R_com), and hop distances in the cell graph.

    ``cover`` is A (N_G, N_g) bool, ``comm`` is E (N_G, N_G) bool with a false diagonal, ``hop_dist`` is
    the (N_G, N_G) hop distance between placement cells in the graph E over *all* cells: a lower bound on
    the hop distance between two drones, whose paths may only pass through cells that hold drones.
    Unreachable pairs hold :data:`UNREACHABLE`.

    Drone *sites* are the placement-cell centres unless ``sites_m`` (K, 2) gives other points (map frame
    metres): the target tasker's reach model puts each tracker's candidate positions there. Everything
    downstream (A, E, both formulations, the enumeration) indexes sites ``0 .. n_sites - 1``.
    """

    grid: GridSpec
    r_cov_m: float
    r_com_m: float
    sites_m: FloatArray | None = field(default=None, repr=False)
    drone_xy_m: FloatArray = field(init=False, repr=False)
    cover_xy_m: FloatArray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "r_cov_m", _positive("r_cov_m", self.r_cov_m))
        object.__setattr__(self, "r_com_m", _positive("r_com_m", self.r_com_m))
        if self.sites_m is None:
            sites = self.grid.drone_centres_m()
        else:
            sites = np.array(self.sites_m, dtype=float)
            if sites.ndim != 2 or sites.shape[1] != 2 or sites.shape[0] < 1 or not np.isfinite(sites).all():
                raise ParameterError("sites_m", f"need a finite (K >= 1, 2) array, got shape {sites.shape}")
        object.__setattr__(self, "drone_xy_m", sites)
        object.__setattr__(self, "cover_xy_m", self.grid.cover_centres_m())

    @property
    def n_sites(self) -> int:
        """Number of drone sites (N_G, the placement cells, unless ``sites_m`` was given)."""
        return int(self.drone_xy_m.shape[0])

    @cached_property
    def cover(self) -> BoolArray:
        """A[n, m]: a drone at placement cell n covers coverage cell m."""
        d = np.linalg.norm(self.drone_xy_m[:, None, :] - self.cover_xy_m[None, :, :], axis=2)
        return np.asarray(d <= self.r_cov_m * (1 + REL_TOL))

    @cached_property
    def comm(self) -> BoolArray:
        """E[i, j]: drones at placement cells i != j can communicate."""
        d = np.linalg.norm(self.drone_xy_m[:, None, :] - self.drone_xy_m[None, :, :], axis=2)
        e = np.asarray(d <= self.r_com_m * (1 + REL_TOL))
        np.fill_diagonal(e, False)
        return e

    @cached_property
    def neighbours(self) -> tuple[tuple[int, ...], ...]:
        """For each placement cell, the cells it can talk to (E's rows as index tuples)."""
        return tuple(tuple(int(j) for j in np.flatnonzero(row)) for row in self.comm)

    @cached_property
    def hop_dist(self) -> IntArray:
        """(N_G, N_G) BFS hop distances in the full cell graph E (0 on the diagonal)."""
        return hop_distances(self.comm)

    def single_drone_cells(self) -> int:
        """Most coverage cells one drone covers: the 'disc' of R_cov on the grid's terms."""
        return int(self.cover.sum(axis=1).max())


def hop_distances(comm: BoolArray) -> IntArray:
    """All-pairs BFS hop distances of the graph ``comm`` (square bool); UNREACHABLE where disconnected."""
    n = comm.shape[0]
    dist = np.full((n, n), UNREACHABLE, dtype=np.int64)
    reach = np.eye(n, dtype=bool)
    frontier = reach.copy()
    dist[reach] = 0
    adj = comm.astype(np.int64)
    h = 0
    while frontier.any():
        h += 1
        nxt = ((frontier.astype(np.int64) @ adj) > 0) & ~reach
        dist[nxt] = h
        reach |= nxt
        frontier = nxt
    return dist


def placement_hops(comm: BoolArray, cells: IntArray) -> IntArray:
    """Hop distances between the drones of each placement, on the graph E induced on the placement.

    ``cells`` is (M, N) placement-cell indices (M placements of N drones, distinct cells). Returns (M, N, N)
    with :data:`UNREACHABLE` where two drones are not connected. Floyd-Warshall over the N drones,
    vectorised over the M placements.
    """
    c = np.asarray(cells, dtype=np.int64)
    if c.ndim == 1:
        c = c[None, :]
    n = c.shape[1]
    adj = comm[c[:, :, None], c[:, None, :]]
    d = np.where(adj, 1, UNREACHABLE).astype(np.int64)
    idx = np.arange(n)
    d[:, idx, idx] = 0
    for k in range(n):
        d = np.minimum(d, d[:, :, k, None] + d[:, None, k, :])
    return np.minimum(d, UNREACHABLE)


def group_cover_columns(cover: BoolArray, weights: FloatArray) -> tuple[BoolArray, FloatArray]:
    """Merge coverage cells that the same set of drone cells covers, summing their weights.

    Returns (A', w') with one column per distinct non-empty covering set having positive total weight.
    The weighted coverage of any placement is unchanged: sum_m w_m [m covered] = sum_g w'_g [g covered].
    """
    keep = (weights > 0) & cover.any(axis=0)
    cols = cover[:, keep]
    if cols.shape[1] == 0:
        return np.zeros((cover.shape[0], 0), dtype=bool), np.zeros(0)
    packed = np.packbits(cols, axis=0).T  # one row of bytes per coverage cell
    _, first, inverse = np.unique(packed, axis=0, return_index=True, return_inverse=True)
    w = np.zeros(first.size)
    np.add.at(w, inverse.ravel(), weights[keep])
    return cols[:, first], w


@dataclass(frozen=True, eq=False)
class SiteSubgraph:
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
    def of(cls, geo: Geometry, active: BoolArray | None) -> SiteSubgraph:
        cells = np.arange(geo.n_sites) if active is None else np.flatnonzero(active)
        comm = geo.comm[np.ix_(cells, cells)]
        nbrs = tuple(tuple(int(j) for j in np.flatnonzero(row)) for row in comm)
        return cls(cells, comm, geo.cover[cells], nbrs, hop_distances(comm))

    def balls(self, t: int) -> list[list[list[int]]]:
        """balls[k][h] = local cells j != k within h hops of k, for h = 0..t."""
        return [
            [[int(j) for j in np.flatnonzero((row <= h) & (row > 0))] for h in range(t + 1)]
            for row in self.dist
        ]
