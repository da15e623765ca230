"""The quantised map (grids, A and E), the problem's validation, and the solver options."""

from __future__ import annotations

import math

import numpy as np
import pulp
import pytest

from companion.errors import ParameterError, SolverError
from companion.ilp.grid import UNREACHABLE, Geometry, GridSpec, group_cover_columns, hop_distances
from companion.ilp.problem import CoverageProblem
from companion.ilp.solve import CBC_PROOF_OPTIONS, SolverOptions, make_solver, solve_model

KM = 1000.0


def test_thesis_grids_and_the_simulation_1_disc() -> None:
    grid = GridSpec(50 * KM, 100 * KM, 10 * KM, 2 * KM)
    assert grid.drone_shape == (5, 10) and grid.n_drone_cells == 50
    assert grid.cover_shape == (25, 50) and grid.n_cover_cells == 1250
    geo = Geometry(grid, 7.5 * KM, 25 * KM)
    # A drone at an interior cell centre covers 45 coverage cells of 2 km (180 km2 > pi 7.5^2 = 176.7).
    assert geo.single_drone_cells() == 45
    assert geo.cover.sum(axis=1).min() < 45  # edge cells lose part of the disc
    # cell 0 is the south-west corner, x fastest
    assert np.allclose(geo.drone_xy_m[0], [5 * KM, 5 * KM])
    assert np.allclose(geo.drone_xy_m[1], [15 * KM, 5 * KM])
    assert not geo.comm.diagonal().any() and (geo.comm == geo.comm.T).all()


def test_centred_drone_grid_for_the_target_map() -> None:
    with pytest.raises(ParameterError, match=r"drone_grid_m.*does not tile"):
        GridSpec(500 * KM, 500 * KM, 70 * KM, 10 * KM)
    grid = GridSpec(500 * KM, 500 * KM, 70 * KM, 10 * KM, "centred")
    assert grid.drone_shape == (7, 7)
    xy = grid.drone_centres_m()
    assert xy[:, 0].min() == pytest.approx(40 * KM) and xy[:, 0].max() == pytest.approx(460 * KM)
    # points map to the cell containing them, off-map points to the nearest edge cell
    cells = grid.nearest_drone_cell(np.array([[40 * KM, 40 * KM], [-5 * KM, 600 * KM], [460 * KM, 40 * KM]]))
    assert cells.tolist() == [0, 42, 6]


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"r_cov_m": 0.0}, "r_cov_m"),
        ({"r_com_m": -1.0}, "r_com_m"),
        ({"r_cov_m": math.nan}, "r_cov_m"),
        ({"cover_grid_m": 3 * KM}, "cover_grid_m"),
        ({"drone_grid_m": 7 * KM}, "drone_grid_m"),
        ({"n_drones": 51}, "n_drones"),
        ({"n_drones": 0}, "n_drones"),
        ({"hops": 0}, "hops"),
        ({"weights": np.ones(3)}, "weights"),
        ({"epsilon": -0.1}, "epsilon"),
    ],
)
def test_bad_parameters_name_the_parameter(kwargs: dict[str, object], name: str) -> None:
    base: dict[str, object] = {
        "width_m": 50 * KM, "length_m": 100 * KM, "drone_grid_m": 10 * KM, "cover_grid_m": 2 * KM,
        "n_drones": 4, "r_cov_m": 7.5 * KM, "r_com_m": 25 * KM, "hops": 3,
    }
    with pytest.raises(ParameterError) as info:
        CoverageProblem.build(**{**base, **kwargs})  # type: ignore[arg-type]
    assert info.value.name == name


def test_hop_distances_and_grouping() -> None:
    line = np.zeros((4, 4), dtype=bool)
    for i in range(3):
        line[i, i + 1] = line[i + 1, i] = True
    d = hop_distances(line)
    assert d[0].tolist() == [0, 1, 2, 3]
    cut = line.copy()
    cut[1, 2] = cut[2, 1] = False
    assert hop_distances(cut)[0, 3] == UNREACHABLE
    rng = np.random.default_rng(0)
    cover = rng.random((6, 40)) < 0.3
    w = rng.integers(0, 3, 40).astype(float)
    cols, wg = group_cover_columns(cover, w)
    for placement in ([0, 1], [2, 5], [1, 3, 4]):  # grouping never changes a placement's coverage
        assert w[cover[placement].any(axis=0)].sum() == pytest.approx(wg[cols[placement].any(axis=0)].sum())


def test_solver_options_and_a_missing_solver(monkeypatch: pytest.MonkeyPatch) -> None:
    with pytest.raises(ParameterError, match="solver"):
        SolverOptions("gurobi")  # type: ignore[arg-type]
    with pytest.raises(ParameterError, match="gap"):
        SolverOptions(gap_rel=1.5)
    with pytest.raises(ParameterError, match="time_limit_s"):
        SolverOptions(time_limit_s=0.0)
    make_solver(SolverOptions("cbc"))
    make_solver(SolverOptions("highs"))
    monkeypatch.setattr(pulp.HiGHS, "available", lambda self: False)
    with pytest.raises(SolverError, match="'highs' is not available"):
        make_solver(SolverOptions("highs"))


def test_proof_mode_only_changes_cbc_options_not_answers() -> None:
    assert make_solver(SolverOptions("cbc")).options == []
    assert make_solver(SolverOptions("cbc"), proof=True).options == list(CBC_PROOF_OPTIONS)
    # a tiny knapsack: proof mode still finds and proves the optimum (8 = items 1 and 2)
    prob = pulp.LpProblem("knap", pulp.LpMaximize)
    x = [prob.add_variable(f"x{i}", cat=pulp.LpBinary) for i in range(3)]
    prob += 3 * x[0] + 4 * x[1] + 4 * x[2]
    prob += 3 * x[0] + 2 * x[1] + 3 * x[2] <= 5
    out = solve_model(prob, SolverOptions("cbc"), proof=True)
    assert out.optimal and out.model_objective == pytest.approx(8.0)
