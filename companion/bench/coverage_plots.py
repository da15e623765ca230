"""Figures for the coverage and target benches (matplotlib, Agg backend, PNG files).

Colours follow the thesis: covered cells yellow, uncovered purple, target cells green; drones are red
triangles, links between drones (centres <= R_com apart) white lines.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from companion.ilp.problem import CoverageProblem

KM = 1000.0
COVERED, UNCOVERED, TARGET = "#fde725", "#440154", "#35b779"


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def draw_cells(
    ax: Any,
    problem: CoverageProblem,
    drone_cells: Sequence[int],
    *,
    drone_xy_m: NDArray[np.float64] | None = None,
    target_cells: Sequence[int] = (),
    targets_xy_m: NDArray[np.float64] | None = None,
) -> None:
    """Coverage map on ``ax``: coverage cells coloured by covered / uncovered / holding a target."""
    from matplotlib.colors import ListedColormap

    grid, geo = problem.grid, problem.geometry
    nx, ny = grid.cover_shape
    if drone_xy_m is not None and len(drone_xy_m):  # drones off the cell centres: cover from where they are
        d = np.linalg.norm(geo.cover_xy_m[:, None, :] - np.asarray(drone_xy_m)[None, :, :], axis=2)
        covered = (d <= geo.r_cov_m).any(axis=1)
    elif len(drone_cells):
        covered = geo.cover[list(drone_cells)].any(axis=0)
    else:
        covered = np.zeros(grid.n_cover_cells, bool)
    state = covered.astype(int)
    state[list(target_cells)] = 2
    img = state.reshape(ny, nx)
    cmap = ListedColormap([UNCOVERED, COVERED, TARGET])
    ax.imshow(
        img,
        origin="lower",
        extent=(0, grid.width_m / KM, 0, grid.length_m / KM),
        cmap=cmap,
        vmin=0,
        vmax=2,
        interpolation="nearest",
    )
    xy = geo.drone_xy_m[list(drone_cells)] if drone_xy_m is None else drone_xy_m
    for i in range(len(xy)):
        for j in range(i + 1, len(xy)):
            if np.hypot(*(xy[i] - xy[j])) <= geo.r_com_m * (1 + 1e-9):
                ax.plot([xy[i, 0] / KM, xy[j, 0] / KM], [xy[i, 1] / KM, xy[j, 1] / KM], "w-", lw=1.2)
    ax.plot(xy[:, 0] / KM, xy[:, 1] / KM, "r^", ms=8, mec="k")
    if targets_xy_m is not None and len(targets_xy_m):
        ax.plot(targets_xy_m[:, 0] / KM, targets_xy_m[:, 1] / KM, "k.", ms=4)
    ax.set_xlim(0, grid.width_m / KM)
    ax.set_ylim(0, grid.length_m / KM)
    ax.set_aspect("equal")
    ax.set_xlabel("x east (km)")
    ax.set_ylabel("y north (km)")


def plot_coverage_map(problem: CoverageProblem, cells: Sequence[int], path: Path, title: str) -> Path:
    """One coverage map (Figures 3.4-3.6)."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(5, 8))
    draw_cells(ax, problem, cells)
    ax.set_title(title, fontsize=9)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_sweep(rows: Sequence[dict[str, Any]], path: Path) -> Path:
    """Figure 3.7: fraction of the map covered against R_cov (blue stars), with N pi R^2 / map for scale."""
    plt = _pyplot()
    ok = [r for r in rows if r.get("covered_km2") is not None]
    rc = [r["r_cov_km"] for r in ok]
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(rc, [100 * r["frac_of_map"] for r in ok], "b*", ms=9, label="covered / map (optimum)")
    ax.plot(
        rc,
        [100 * min(1.0, r["n_pi_r2_km2"] / (r["width_km"] * r["length_km"])) for r in ok],
        "k--",
        lw=0.8,
        label="min(1, N pi R_cov^2 / map)",
    )
    ax.set_xlabel("coverage range R_cov (km)")
    ax.set_ylabel("area covered (% of map)")
    ax.set_ylim(0, 105)
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right", fontsize=8)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_target_tracks(tracks_xy_m: NDArray[np.float64], width_m: float, length_m: float, path: Path) -> Path:
    """Figure 3.8: the targets' Random Waypoint tracks, (T, samples, 2) metres."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6, 6))
    for i, tr in enumerate(tracks_xy_m):
        ax.plot(tr[:, 0] / KM, tr[:, 1] / KM, "-", lw=1)
        ax.plot(tr[0, 0] / KM, tr[0, 1] / KM, "o", ms=4, color="k")
        ax.annotate(str(i), (tr[0, 0] / KM, tr[0, 1] / KM), fontsize=7)
    ax.set_xlim(0, width_m / KM)
    ax.set_ylim(0, length_m / KM)
    ax.set_aspect("equal")
    ax.set_xlabel("x east (km)")
    ax.set_ylabel("y north (km)")
    ax.set_title("Random Waypoint targets (o = start)", fontsize=9)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_snapshots(problem: CoverageProblem, frames: Sequence[dict[str, Any]], path: Path) -> Path:
    """Figures 3.9-3.10: one panel per frame (``cells``, ``drones_xy_m``, ``targets_xy_m``, ``title``)."""
    plt = _pyplot()
    n = len(frames)
    cols = min(3, n)
    rows = (n + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(4 * cols, 4 * rows), squeeze=False)
    for ax, fr in zip(axes.ravel(), frames, strict=False):
        cells_t: list[int] = (
            problem.grid.nearest_cover_cell(fr["targets_xy_m"]).tolist() if len(fr["targets_xy_m"]) else []
        )
        draw_cells(
            ax,
            problem,
            fr["cells"],
            drone_xy_m=fr["drones_xy_m"],
            target_cells=list(cells_t),
            targets_xy_m=fr["targets_xy_m"],
        )
        ax.set_title(fr["title"], fontsize=8)
    for ax in axes.ravel()[n:]:
        ax.axis("off")
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
