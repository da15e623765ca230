"""``companion bench relay`` / ``bench planner``: error paths (one line, exit 2) and tiny real runs."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from companion.bench.relay import (
    BenchSettings,
    RunSpec,
    Task,
    _measurements,
    _tracks,
    aggregate,
    engine_config,
    parse_numbers,
    parse_scenarios,
    relay_start,
    run_specs,
    run_task,
    simulate,
    simulate_views,
    tracker_views,
    work_units,
)
from companion.cli import main
from companion.core.engine import RelayEngine
from companion.core.planner import Mode
from companion.core.tracks import Tracks
from companion.tracks_io import save_tracks_csv


def _one_line_error(capsys: pytest.CaptureFixture[str], argv: list[str], *needles: str) -> str:
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse's own usage errors (already one line, exit 2)
        code = int(exc.code or 0)
    err = capsys.readouterr().err
    assert code == 2, err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    for n in needles:
        assert n in lines[0], lines[0]
    return lines[0]


def _write(tmp_path: Path, name: str, text: str) -> str:
    p = tmp_path / name
    p.write_text(text)
    return str(p)


def test_malformed_tracks_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    missing = _write(tmp_path, "missing.csv", "t_s,vehicle,x_m\n0,a,1\n")
    _one_line_error(capsys, ["bench", "relay", "--tracks", missing, "--no-plots"], "missing.csv", "y_m")
    bad = _write(tmp_path, "bad.csv", "t_s,vehicle,x_m,y_m\n0,a,0,0\n0,b,1,1\n2,a,zz,0\n2,b,1,1\n")
    _one_line_error(capsys, ["bench", "relay", "--tracks", bad, "--no-plots"], "bad.csv:4", "x_m")
    one = _write(tmp_path, "one.csv", "t_s,vehicle,x_m,y_m\n0,a,0,0\n2,a,1,1\n")
    _one_line_error(capsys, ["bench", "relay", "--tracks", one], "one.csv", "2 trackers")


@pytest.mark.parametrize(("argv", "needle"), [
    (["--algorithm", "teleport"], "--algorithm"),
    (["--ranges=-50"], "--ranges"),
    (["--ranges", "50,abc"], "--ranges"),
    (["--ranges", "0"], "--ranges"),
    (["--speeds", ""], "--speeds"),
    (["--heading-changes", " "], "--heading-changes"),
    (["--speeds", "20,-5"], "speeds"),
    (["--scenarios", "5-2"], "--scenarios"),
    (["--scenarios", "1,,2"], "--scenarios"),
    (["--scenarios", "x"], "--scenarios"),
    (["--horizon", "9"], "--horizon"),
    (["--horizon", "two"], "--horizon"),
    (["--workers", "0"], "--workers"),
    (["--mode", "star"], "--mode"),
    (["--lookahead-far=-60"], "--lookahead-far"),
    (["--noise-run=-1"], "--noise-run"),
])
def test_bad_flags_give_one_line_and_exit_2(argv: list[str], needle: str,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    _one_line_error(capsys, ["bench", "relay", "--no-plots", *argv], needle)


def test_bench_planner_bad_flags(capsys: pytest.CaptureFixture[str]) -> None:
    _one_line_error(capsys, ["bench", "planner", "--trackers", "3,x"], "--trackers")
    _one_line_error(capsys, ["bench", "planner", "--algorithm", "nope"], "--algorithm")
    _one_line_error(capsys, ["bench", "planner", "--cycles", "0"], "--cycles")


def test_parsers() -> None:
    assert parse_scenarios("0-4,7") == [0, 1, 2, 3, 4, 7]
    assert parse_scenarios(" 3 , 1-2 ") == [1, 2, 3]
    assert parse_numbers(["50,100", "150"]) == [50.0, 100.0, 150.0]
    for bad in ("-1", "1-", "a-b", "2-1", ""):
        with pytest.raises(ValueError):
            parse_scenarios(bad)
    specs = run_specs(["center_of_mass", "single_hop", "lookahead"], [0, 4], 4)
    assert specs == (RunSpec("center_of_mass", 0), RunSpec("single_hop", 0), RunSpec("single_hop", 4),
                     RunSpec("lookahead", 4))


def _check_runs(runs: list[dict[str, object]]) -> None:
    for r in runs:
        for key in ("scenario", "range_km", "mode", "algorithm", "horizon_steps", "connected_s", "ideal_s",
                    "ratio"):
            assert key in r
        c, i = float(r["connected_s"]), float(r["ideal_s"])  # type: ignore[arg-type]
        assert 0.0 <= c <= i
        assert r["connected_not_ideal_steps"] == 0
        if i > 0:
            assert r["ratio"] == pytest.approx(c / i)


def test_tiny_bench_writes_json_and_plots(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "bench.json"
    plots = tmp_path / "plots"
    code = main(["bench", "relay", "--scenarios", "0", "--ranges", "20,40", "--duration", "600",
                 "--workers", "1", "--json", str(out), "--plots", str(plots)])
    text = capsys.readouterr().out
    assert code == 0
    assert "Connected minutes" in text and "Connected / ideal" in text
    doc = json.loads(out.read_text())
    runs = doc["runs"]
    # single: CoM, single_hop F0/F4, lookahead; multi: CoM, 3 planners x F0/F4, lookahead; x 2 ranges
    assert len(runs) == 2 * (4 + 8)
    _check_runs(runs)
    assert {a["mode"] for a in doc["aggregates"]} == {"single", "multi"}
    for name in ("trajectories_single", "trajectories_multi", "ratios_single", "ratios_multi",
                 "boxplot_single", "boxplot_multi"):
        png = plots / f"{name}.png"
        assert png.exists() and png.stat().st_size > 1000
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_tracks_file_with_five_trackers_in_a_pool(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    t = np.arange(0.0, 402.0, 2.0)
    rng = np.random.default_rng(3)
    starts = rng.uniform(-3000, 3000, size=(5, 2))
    headings = rng.uniform(0, 2 * math.pi, size=5)
    vel = 30.0 * np.stack([np.cos(headings), np.sin(headings)], axis=1)
    pos = starts[:, None, :] + vel[:, None, :] * t[None, :, None]
    path = tmp_path / "five.csv"
    save_tracks_csv(Tracks.from_positions(t, [f"t{i}" for i in range(5)], pos), path)
    out = tmp_path / "five.json"
    code = main(["bench", "relay", "--tracks", str(path), "--ranges", "8", "--scenarios", "0,1",
                 "--algorithm", "hybrid", "--algorithm", "lookahead", "--horizon", "2", "--workers", "2",
                 "--json", str(out), "--no-plots"])
    capsys.readouterr()
    assert code == 0
    runs = json.loads(out.read_text())["runs"]
    assert len(runs) == 2 * 2 * 2  # 2 noise seeds x 2 modes x (hybrid F2, lookahead F4)
    _check_runs(runs)
    assert max(float(r["ideal_s"]) for r in runs) > 0


@pytest.mark.parametrize(("algorithm", "horizon", "mode"), [
    ("lookahead", 2, "multi"), ("hybrid", 2, "multi"), ("center_of_mass", 0, "multi"),
    ("single_hop", 1, "single"),
])
def test_shared_views_fly_exactly_as_the_engine_alone(algorithm: str, horizon: int, mode: Mode) -> None:
    """The bench predicts once per scenario and plans every algorithm from those views: the relay must fly
    exactly as with an engine observing the measurements itself."""
    settings = BenchSettings(duration_s=1200.0)
    tracks = _tracks(6, None, 1200.0)
    pos, vel = _measurements(6, None, 1200.0, 0, 3.0, 0.3)
    config = engine_config(RunSpec(algorithm, horizon), 40.0, mode, settings)
    start = relay_start(tracks, settings.control_set)
    alone, _ = simulate(RelayEngine(config), tracks, pos, vel, start)
    views = tracker_views(config, tracks, pos, vel)
    shared, _ = simulate_views(RelayEngine(config), tracks, views, start)
    assert np.array_equal(alone, shared)
    assert float(np.ptp(alone[:, 0])) > 100.0  # it flew


def test_runs_are_deterministic_and_scored_below_ideal() -> None:
    specs = (RunSpec("mid_point", 2), RunSpec("lookahead", 2))
    task = Task(4, 30.0, "multi", specs, BenchSettings(duration_s=900.0))
    a = run_task(task)
    b = run_task(task)
    timing = ("runtime_s", "cpu_s", "plan_p50_ms", "plan_p99_ms")
    assert [{k: v for k, v in r.items() if k not in timing} for r in a] == \
        [{k: v for k, v in r.items() if k not in timing} for r in b]
    _check_runs(a)
    agg = aggregate(a)
    assert [g["algorithm"] for g in agg] == ["lookahead", "mid_point"]


@pytest.mark.parametrize("workers", [1, 2, 3])
def test_work_units_keep_task_order_and_split_only_the_tail(workers: int) -> None:
    specs = (RunSpec("mid_point", 2),)
    tasks = [Task(sc, r, m, specs, BenchSettings()) for sc in range(9) for r in (50.0, 100.0)
             for m in ("single", "multi")]  # fmt: skip
    units = work_units(tasks, workers)
    assert [t for u in units for t in u] == tasks
    assert all(len({t.scenario for t in u}) == 1 for u in units)
    whole = [u for u in units if len(u) == 4]
    split = 0 if workers == 1 else min(9, 2 * workers)
    assert len(whole) == 9 - split and len(units) == 9 - split + 4 * split
    assert [u[0].scenario for u in whole] == list(range(9 - split))  # the tail is the sweep's end


def test_tiny_planner_bench(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "planner.json"
    code = main(["bench", "planner", "--trackers", "3", "--mode", "multi", "--algorithm", "hybrid",
                 "--algorithm", "lookahead", "--cycles", "20", "--start", "600", "--json", str(out)])
    assert code == 0
    assert "p50" in capsys.readouterr().out
    res = json.loads(out.read_text())["results"]
    got = {(r["algorithm"], r["horizon_steps"]) for r in res}
    assert got == {("hybrid", 0), ("hybrid", 4), ("lookahead", 4)}
    for r in res:
        assert r["cycles"] == 20 and 0 < r["p50_ms"] <= r["p99_ms"] <= r["max_ms"]


@pytest.mark.parametrize("trackers", [3, 6])
def test_a_bench_run_with_a_duration_sees_the_first_samples_of_the_full_run(trackers: int) -> None:
    from companion.bench.multirelay import fleet_views
    from companion.bench.relay import _views

    short, full = BenchSettings(duration_s=600.0), BenchSettings()
    views = fleet_views(4, trackers, short) if trackers != 3 else _views(4, short)
    whole = fleet_views(4, trackers, full) if trackers != 3 else _views(4, full)
    assert len(views) == 301 < len(whole)
    for a, b in zip(views, whole, strict=False):
        np.testing.assert_array_equal(a.pos_m, b.pos_m)
        np.testing.assert_array_equal(a.vel_mps, b.vel_mps)


def test_another_noise_run_is_other_noise_on_the_same_tracks(tmp_path: Path) -> None:
    out = {}
    for run in (0, 1):
        path = tmp_path / f"n{run}.json"
        argv = ["bench", "relay", "--relays", "2", "--trackers", "6", "--scenarios", "0", "--ranges", "3",
                "--mode", "multi", "--algorithm", "joint", "--duration", "300", "--workers", "1",
                "--no-plots", "--noise-run", str(run), "--json", str(path)]  # fmt: skip
        assert main(argv) == 0
        out[run] = json.loads(path.read_text())
    assert out[0]["settings"]["noise_run"] == 0 and out[1]["settings"]["noise_run"] == 1
    r0, r1 = out[0]["runs"][0], out[1]["runs"][0]
    assert r0["ideal_s"] == r1["ideal_s"] > 0  # the same tracks: the ideal is the truth's
    settings = BenchSettings(duration_s=300.0)
    from companion.bench.multirelay import fleet_views

    a = fleet_views(0, 6, settings)
    b = fleet_views(0, 6, BenchSettings(duration_s=300.0, measurement_run=1))
    assert not np.array_equal(a[5].pos_m, b[5].pos_m)  # the planner saw other fixes
