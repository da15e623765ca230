"""Exhaustive evaluation of every control sequence of the horizon, vectorised over a :class:`ControlTree`.

The objective (4.28) of a sequence u_1..u_D is ``sum_k stage_k(node_k) + mayer(node_D)``: the Lagrange term
sums, over the levels k = 1..D of the tree, a stage value of the node reached after k steps (compared with
the trackers' predicted positions at ``t + k * step``), and the Mayer term scores the leaf. Because the
tree is stored breadth first in C order, the leaves under node ``i`` of level ``k`` are the contiguous
block ``i * b**(D-k) : (i + 1) * b**(D-k)`` (``b`` = controls per step), so adding a level's values to
all its leaves is a reshape and a broadcast add; nothing is looped over in Python but the D levels.

Exact shortcuts (no approximation):

* A stage value may be a plain float when it is the same for every node of its level (for instance every
  link is certain because no node of the level can reach the annulus ``R +- r`` where link probabilities
  are fractional); then it shifts every leaf equally and costs nothing.
* Node positions are only computed for levels that need them (:meth:`TreeContext.nodes`), distances are
  taken in the relay's body frame so the precomputed offsets are used as they are.
* :meth:`TreeContext.reach_m` is the exact largest distance from the root of a node of a level, used by
  objectives to prove certainty.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from companion.core.kinematics import ControlSet, ControlTree
from companion.core.planner.base import Decision, FloatArray, RelayState, TrackerView

Stage = Callable[["TreeContext", int], "float | FloatArray"]
Mayer = Callable[["TreeContext"], FloatArray]


class PlanningTree:
    """A :class:`ControlTree` of ``depth`` levels plus what every search needs, computed once."""

    def __init__(self, control_set: ControlSet, depth: int) -> None:
        self.tree = ControlTree.build(control_set, depth)
        self.control_set = control_set
        self.depth = depth
        self.branching = control_set.size
        self.speeds_mps, self.yaw_changes_rad = control_set.controls()
        self.off_x = tuple(np.ascontiguousarray(o[:, 0]) for o in self.tree.offsets)
        self.off_y = tuple(np.ascontiguousarray(o[:, 1]) for o in self.tree.offsets)
        # exact reach of each level (+ a rounding guard) for certainty proofs
        self.reach_m = tuple(float(np.max(np.hypot(o[:, 0], o[:, 1]))) * (1 + 1e-12) + 1e-9
                             for o in self.tree.offsets)
        self.block = tuple(self.branching ** (depth - k) for k in range(1, depth + 1))

    def context(self, relay: RelayState, view: TrackerView) -> TreeContext:
        return TreeContext(self, relay, view)


class TreeContext:
    """One search: the root state, the tracker view and lazily computed per-level data (levels 1..D)."""

    def __init__(self, tree: PlanningTree, relay: RelayState, view: TrackerView) -> None:
        self.tree = tree
        self.relay = relay
        self.view = view
        self.step_s = tree.control_set.step_s
        self.depth = tree.depth
        self._c = math.cos(relay.yaw_rad)
        self._s = math.sin(relay.yaw_rad)
        self._trackers: FloatArray | None = None
        self._nodes: dict[int, FloatArray] = {}
        self.cache: dict[object, object] = {}

    def reach_m(self, k: int) -> float:
        """Largest distance (m) from the root of any node of level k (exact, slightly rounded up)."""
        return self.tree.reach_m[k - 1]

    def trackers_all(self) -> FloatArray:
        """Trackers' predicted positions (D, N, 2) at ``t + k * step`` for every level k = 1..D."""
        p = self._trackers
        if p is None:
            v = self.view
            lead = self.step_s * np.arange(1, self.depth + 1, dtype=np.float64)
            p = v.pos_m[None, :, :] + v.vel_mps[None, :, :] * lead[:, None, None]
            self._trackers = p
        return p

    def trackers(self, k: int) -> FloatArray:
        """Trackers' predicted positions (N, 2) at ``t + k * step``."""
        out: FloatArray = self.trackers_all()[k - 1]
        return out

    def root_distances(self, points: FloatArray) -> FloatArray:
        """Distances (n,) from the relay's current position to ``points`` (n, 2)."""
        out: FloatArray = np.hypot(points[:, 0] - self.relay.x_m, points[:, 1] - self.relay.y_m)
        return out

    def body(self, points: FloatArray) -> tuple[FloatArray, FloatArray]:
        """``points`` (n, 2) in the relay's body frame (origin at the relay, x along its yaw)."""
        dx = points[:, 0] - self.relay.x_m
        dy = points[:, 1] - self.relay.y_m
        return self._c * dx + self._s * dy, -self._s * dx + self._c * dy

    def sq_distances(self, k: int, points: FloatArray) -> FloatArray:
        """Squared distances (n, M_k) from each of ``points`` (n, 2) to every node of level k.

        Rows are built one point at a time: contiguous 1-D operations are several times faster in numpy
        than broadcasting against a short trailing axis.
        """
        bx, by = self.body(points)
        ox, oy = self.tree.off_x[k - 1], self.tree.off_y[k - 1]
        out = np.empty((points.shape[0], ox.shape[0]))
        for j in range(points.shape[0]):
            dx = ox - bx[j]
            dy = oy - by[j]
            np.multiply(dx, dx, out=out[j])
            out[j] += dy * dy
        return out

    def distances(self, k: int, points: FloatArray) -> FloatArray:
        """Distances (n, M_k) from each of ``points`` (n, 2) to every node of level k."""
        out: FloatArray = np.sqrt(self.sq_distances(k, points))
        return out

    def nodes_xy(self, k: int) -> tuple[FloatArray, FloatArray]:
        """Absolute ENU coordinates (x (M_k,), y (M_k,)) of the nodes of level k."""
        p = self._nodes.get(k)
        if p is None:
            ox, oy = self.tree.off_x[k - 1], self.tree.off_y[k - 1]
            x = self.relay.x_m + self._c * ox - self._s * oy
            y = self.relay.y_m + self._s * ox + self._c * oy
            p = np.stack([x, y])
            self._nodes[k] = p
        return p[0], p[1]

    def node(self, k: int, index: int) -> FloatArray:
        """Absolute position (2,) of node ``index`` of level k (no full level computed)."""
        ox = self.tree.off_x[k - 1][index]
        oy = self.tree.off_y[k - 1][index]
        return np.array([self.relay.x_m + self._c * ox - self._s * oy,
                         self.relay.y_m + self._s * ox + self._c * oy])


@dataclass(frozen=True)
class SearchResult:
    """Best leaf of a search, its objective, the index path (one node index per level), and the stage
    value of the path's first node (``nan`` without stages)."""

    leaf: int
    objective: float
    path: tuple[int, ...]
    first_stage: float = math.nan


def search(ctx: TreeContext, stages: Stage | None, mayer: Mayer) -> SearchResult:
    """Maximise ``sum_k stages(ctx, k) + mayer(ctx)`` over every leaf; the first maximum wins ties.

    ``stages(ctx, k)`` returns the level-k values (array of the level's size, or a float for all nodes);
    ``mayer(ctx)`` returns the leaves' values (array of ``b**D``), and is always an array.
    """
    tree = ctx.tree
    depth = tree.depth
    total = np.array(mayer(ctx), dtype=np.float64, copy=True)
    const = 0.0
    first: float | FloatArray = math.nan
    if stages is not None:
        for k in range(1, depth + 1):
            s = stages(ctx, k)
            if k == 1:
                first = s
            if isinstance(s, float):
                const += s
            else:
                block = tree.block[k - 1]
                if block == 1:
                    total += s
                else:
                    total.reshape(-1, block)[...] += np.asarray(s)[:, None]
    leaf = int(np.argmax(total))
    path = tuple(leaf // b for b in tree.block)
    first_value = first if isinstance(first, float) else float(first[path[0]])
    return SearchResult(leaf, float(total[leaf]) + const, path, first_value)


def decision(ctx: TreeContext, result: SearchResult, probability: float) -> Decision:
    """The :class:`Decision` of a search: first control, planned positions and yaws along the path."""
    tree = ctx.tree
    first = result.path[0]
    c, s = ctx._c, ctx._s
    rx, ry, ryaw = ctx.relay.x_m, ctx.relay.y_m, ctx.relay.yaw_rad
    xy: list[list[float]] = []
    yaws: list[float] = []
    for k, i in enumerate(result.path):  # D <= 8 points: plain floats beat numpy's per-call overhead
        ox = float(tree.off_x[k][i])
        oy = float(tree.off_y[k][i])
        xy.append([rx + c * ox - s * oy, ry + s * ox + c * oy])
        yaws.append(ryaw + float(tree.tree.yaws[k][i]))
    return Decision(
        control_index=first,
        speed_mps=float(tree.speeds_mps[first]),
        yaw_change_rad=float(tree.yaw_changes_rad[first]),
        positions_m=np.array(xy),
        yaws_rad=np.array(yaws),
        probability=probability,
        objective=result.objective,
    )
