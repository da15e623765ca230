"""One coverage instance (thesis (3.1)-(3.12)) and the exact meaning both formulations give it.

What is optimised, precisely (both :mod:`~companion.ilp.literal` and :mod:`~companion.ilp.compact`):

    maximise   sum_m w_m [cell m covered]  -  epsilon * H
    subject to exactly N drones on N distinct placement cells, and
               hop(a, b) <= t for every pair of drones a != b,

where ``hop(a, b)`` is the number of links on a shortest path between a and b in the communication graph
*induced on the drones* (a link when the two cell centres are <= R_com apart; relaying through an empty
cell is impossible), and ``H = sum over ordered pairs (a, b), a != b, of hop(a, b)`` is the thesis's
"total hops" (at an optimum of (3.1) every flow f^{kl} is a shortest k-l path, so sum f = H). For N >= 2
the hop limit implies the drones are connected; with t >= N - 1 it means exactly "connected".

Weights ``w`` default to 1 (area coverage, (3.1)); target coverage (3.12) passes targets per cell or
priorities. ``epsilon`` defaults to ``1 / (N (N - 1) min(t, N - 1) + 1)``: H never exceeds
``N (N - 1) min(t, N - 1)``, so epsilon * H < 1 and, for integer weights, the coverage term dominates
strictly (lexicographic optimum: most coverage, then fewest total hops). With non-integer weights pass an
``epsilon`` smaller than the smallest coverage difference you care about.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.typing import ArrayLike, NDArray

from companion.errors import ParameterError
from companion.ilp.grid import UNREACHABLE, DroneFit, Geometry, GridSpec, placement_hops

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class CoverageProblem:
    """N drones on the grid of ``geometry`` within ``hops`` hops, maximising weighted coverage."""

    geometry: Geometry
    n_drones: int
    hops: int
    weights: FloatArray | None = None
    epsilon: float | None = None

    def __post_init__(self) -> None:
        n_cells = self.geometry.n_sites
        if isinstance(self.n_drones, bool) or int(self.n_drones) != self.n_drones or self.n_drones < 1:
            raise ParameterError("n_drones", f"must be an integer >= 1, got {self.n_drones!r}")
        if self.n_drones > n_cells:
            raise ParameterError(
                "n_drones", f"{self.n_drones} drones do not fit on {n_cells} placement cells"
            )
        if isinstance(self.hops, bool) or int(self.hops) != self.hops or self.hops < 1:
            raise ParameterError("hops", f"the hop limit must be an integer >= 1, got {self.hops!r}")
        object.__setattr__(self, "n_drones", int(self.n_drones))
        object.__setattr__(self, "hops", int(self.hops))
        if self.weights is not None:
            w = np.array(self.weights, dtype=float).ravel()
            if w.size != self.geometry.grid.n_cover_cells:
                raise ParameterError(
                    "weights",
                    f"need one weight per coverage cell ({self.geometry.grid.n_cover_cells}), got {w.size}",
                )
            if not np.all(np.isfinite(w)) or np.any(w < 0):
                raise ParameterError("weights", "weights must be finite and >= 0")
            w.setflags(write=False)
            object.__setattr__(self, "weights", w)
        if self.epsilon is not None and not (math.isfinite(self.epsilon) and self.epsilon >= 0):
            raise ParameterError("epsilon", f"must be finite and >= 0, got {self.epsilon!r}")

    @classmethod
    def build(
        cls,
        *,
        width_m: float,
        length_m: float,
        drone_grid_m: float,
        cover_grid_m: float,
        n_drones: int,
        r_cov_m: float,
        r_com_m: float,
        hops: int,
        weights: ArrayLike | None = None,
        epsilon: float | None = None,
        drone_fit: DroneFit = "exact",
    ) -> CoverageProblem:
        """Validate every parameter (raising ParameterError naming it) and build the instance."""
        grid = GridSpec(width_m, length_m, drone_grid_m, cover_grid_m, drone_fit)
        w = None if weights is None else np.asarray(weights, dtype=float)
        return cls(Geometry(grid, r_cov_m, r_com_m), n_drones, hops, w, epsilon)

    # --- derived ---------------------------------------------------------------------------------------
    @property
    def grid(self) -> GridSpec:
        return self.geometry.grid

    @cached_property
    def w(self) -> FloatArray:
        """Weight of every coverage cell (ones for area coverage)."""
        if self.weights is None:
            return np.ones(self.grid.n_cover_cells)
        return self.weights

    @property
    def hops_eff(self) -> int:
        """min(t, N - 1): hop distances in a connected N-drone network never exceed N - 1."""
        return max(1, min(self.hops, self.n_drones - 1))

    @property
    def max_total_hops(self) -> int:
        """Largest possible H for a feasible placement: N (N - 1) min(t, N - 1)."""
        return self.n_drones * (self.n_drones - 1) * self.hops_eff

    @property
    def eps(self) -> float:
        """The epsilon in use (see the module docstring)."""
        if self.epsilon is not None:
            return float(self.epsilon)
        return 1.0 / (self.max_total_hops + 1)

    # --- evaluation of a placement (independent of any solver) -----------------------------------------
    def evaluate(self, cells: ArrayLike) -> PlacementScore:
        """Coverage, hop distances and objective of one placement (N distinct placement-cell indices)."""
        c = np.asarray(cells, dtype=np.int64).ravel()
        if c.size != self.n_drones or np.unique(c).size != c.size:
            raise ParameterError("cells", f"need {self.n_drones} distinct placement cells, got {c.tolist()}")
        if c.min() < 0 or c.max() >= self.geometry.n_sites:
            raise ParameterError("cells", f"cell index out of range [0, {self.geometry.n_sites})")
        covered = self.geometry.cover[c].any(axis=0)
        hop = placement_hops(self.geometry.comm, c)[0]
        off = ~np.eye(c.size, dtype=bool)
        max_hop = int(hop[off].max()) if c.size > 1 else 0
        feasible = max_hop <= self.hops
        total = int(hop[off].sum()) if feasible else UNREACHABLE
        weighted = float(self.w[covered].sum())
        return PlacementScore(
            cells=tuple(int(i) for i in np.sort(c)),
            covered_cells=int(covered.sum()),
            weighted_coverage=weighted,
            total_hops=total,
            max_hops=max_hop,
            feasible=feasible,
            objective=weighted - self.eps * total if feasible else -math.inf,
        )


@dataclass(frozen=True, slots=True)
class PlacementScore:
    """What a placement achieves, computed directly from A and E (no solver values used)."""

    cells: tuple[int, ...]
    covered_cells: int  #: coverage cells covered (unweighted count)
    weighted_coverage: float  #: sum of the weights of the covered cells
    total_hops: int  #: H, sum over ordered drone pairs of the hop distance (UNREACHABLE if infeasible)
    max_hops: int  #: largest hop distance between two drones (the network's diameter)
    feasible: bool  #: max_hops <= t
    objective: float  #: weighted_coverage - epsilon * H (-inf if infeasible)
