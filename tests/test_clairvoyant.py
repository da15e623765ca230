"""The clairvoyant relay (companion.bench.clairvoyant): a path at <= V_max that the scorer confirms."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from companion.bench.clairvoyant import clairvoyant_paths
from companion.cli import main
from companion.core.ideal import ideal_series
from companion.core.planner.scoring import connected_series
from companion.errors import ParameterError

STEP_S = 2.0


def _static(points: list[tuple[float, float]], n_samples: int) -> np.ndarray:
    return np.repeat(np.asarray(points, dtype=np.float64)[:, None, :], n_samples, axis=1)


@pytest.mark.parametrize("mode", ["single", "multi"])
def test_a_far_static_region_is_reached_in_the_time_the_speed_limit_takes(mode: str) -> None:
    # two trackers 100 km apart, range 60 km: the relay must stand within 60 km of both (single-hop) or
    # bridge their gap (multi-hop); either region is a lens about (50, 0) km reaching x = 40 km toward
    # the start at (-100, 0) km, 140 km away: 3,500 s at 40 m/s
    pos = _static([(0.0, 0.0), (100e3, 0.0)], 3001)  # 6,000 s
    (xy,) = clairvoyant_paths(pos, STEP_S, (-100e3, 0.0), [60e3], mode, 40.0)  # type: ignore[arg-type]
    speed = np.hypot(*np.diff(xy, axis=0).T) / STEP_S
    assert speed.max() <= 40.0 + 1e-9
    conn = connected_series(pos, xy, 60e3, mode)  # type: ignore[arg-type]
    first = int(np.argmax(conn)) * STEP_S
    assert conn[int(first / STEP_S):].all()  # once there, it stays
    assert 3500.0 - 1e-6 <= first <= 3500.0 + 60.0 + STEP_S  # the earliest arrival, to within a block


def test_it_follows_a_moving_region_and_never_beats_the_ideal() -> None:
    rng = np.random.default_rng(5)
    t = np.arange(0.0, 4000.0, STEP_S)
    heads = rng.uniform(0, 2 * math.pi, 4)
    pos = np.stack([np.stack([30e3 * i + 15.0 * t * math.cos(h), 15.0 * t * math.sin(h)], axis=1)
                    for i, h in enumerate(heads)])
    ranges = [35e3, 60e3]
    paths = clairvoyant_paths(pos, STEP_S, (45e3, 0.0), ranges, "multi", 40.0)
    for rng_m, xy in zip(ranges, paths, strict=True):
        assert np.hypot(*np.diff(xy, axis=0).T).max() / STEP_S <= 40.0 + 1e-9
        conn = connected_series(pos, xy, rng_m, "multi")
        ideal = ideal_series(pos, rng_m, "multi")
        assert not (conn & ~ideal).any()
        # where the ideal is never lost for long, a clairvoyant relay keeps nearly all of it
        assert conn.sum() >= 0.9 * ideal.sum() > 0


def test_bad_grid_is_refused() -> None:
    pos = _static([(0.0, 0.0)], 10)
    with pytest.raises(ParameterError, match="block_s"):
        clairvoyant_paths(pos, STEP_S, (0.0, 0.0), [1e3], "multi", 40.0, block_s=3.0)
    with pytest.raises(ParameterError, match="max_speed_mps"):
        clairvoyant_paths(pos, STEP_S, (0.0, 0.0), [1e3], "multi", 0.0)


def test_bench_row(tmp_path: Path) -> None:
    out = tmp_path / "b.json"
    code = main(["bench", "relay", "--trackers", "6", "--scenarios", "3", "--ranges", "100", "--mode",
                 "multi", "--algorithm", "center_of_mass", "--horizon", "0", "--clairvoyant",
                 "--duration", "1200", "--workers", "1", "--no-plots", "--json", str(out)])
    assert code == 0
    runs = {r["algorithm"]: r for r in json.loads(out.read_text())["runs"]}
    assert set(runs) == {"center_of_mass", "clairvoyant"}
    c = runs["clairvoyant"]
    assert c["relays"] == 1 and c["trackers"] == 6 and 0 < c["connected_s"] <= c["ideal_s"]
