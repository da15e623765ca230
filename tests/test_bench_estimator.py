"""``companion bench estimator``: a tiny real run writes JSON and PNGs; bad flags exit 2 with one line."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from companion.bench.estimator import EstimatorBenchSpec, run_monte_carlo, run_one, summarize
from companion.cli import main
from companion.core.estimator import EstimatorConfig
from companion.core.scenario import chapter5_scenario
from companion.errors import ParameterError
from companion.tracks_io import save_tracks_csv


def test_tiny_run_writes_json_and_plots(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out, plots = tmp_path / "o" / "e.json", tmp_path / "plots"
    rc = main(["bench", "estimator", "--runs", "3", "--duration", "400", "--noise-scale", "5,10",
               "--json", str(out), "--plots", str(plots), "--workers", "2"])
    assert rc == 0
    doc = json.loads(out.read_text())
    assert doc["bench"] == "estimator" and doc["runs"] == 3 and doc["scenario"] == 0
    assert [r["noise_scale"] for r in doc["results"]] == [5.0, 10.0]
    res = doc["results"][0]
    assert [t["name"] for t in res["trackers"]] == ["tracker1", "tracker2", "tracker3"]
    for tr in res["trackers"]:
        assert 0 < tr["pos_rmse_m"]["mean"] < tr["raw_pos_rmse_m"]
        assert tr["counts"]["accepted"] == 3 * 200  # 3 runs x 200 samples after t = 0
    series = res["series"]
    assert len(series["t_s"]) == 201 and len(series["trackers"][0]["pos_x_rmse_m"]) == 201
    assert doc["timing"]["filter_us_per_update"] > 0 and doc["timing"]["decimated_us_per_msg"] > 0
    for name in ("estimator_tracks.png", "estimator_rmse_ns5.png", "estimator_rmse_ns10.png"):
        assert (plots / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    text = capsys.readouterr().out
    assert "tracker3" in text and "us" in text


def test_tracks_file_and_update_period(tmp_path: Path) -> None:
    csv = tmp_path / "t.csv"
    save_tracks_csv(chapter5_scenario(4, duration_s=300.0).subset([0, 2]), csv)
    out = tmp_path / "e.json"
    rc = main(["bench", "estimator", "--runs", "2", "--tracks", str(csv), "--update-period", "30",
               "--json", str(out), "--no-plots", "--workers", "1"])
    assert rc == 0
    doc = json.loads(out.read_text())
    assert doc["source"] == str(csv) and doc["scenario"] is None and doc["update_period_s"] == 30.0
    counts = doc["results"][0]["trackers"][1]["counts"]
    assert counts["accepted"] == 2 * 10 and counts["decimated"] == 2 * 140
    assert not (tmp_path / "plots").exists()


@pytest.mark.parametrize(
    ("argv", "words"),
    [
        (["--runs", "0"], "--runs"),
        (["--runs", "many"], "invalid int"),
        (["--noise-scale", "1,x"], "--noise-scale"),
        (["--noise-scale", "-2"], "--noise-scale"),
        (["--update-period", "-1"], "--update-period"),
        (["--scenario", "-3"], "--scenario"),
        (["--workers", "0"], "--workers"),
        (["--outliers", "2"], "--outliers"),
        (["--process-noise", "pink"], "invalid choice"),
        (["--tracks", "/nonexistent/t.csv"], "/nonexistent/t.csv"),
        (["--bogus"], "unrecognized"),
    ],
)
def test_bad_flags_exit_2_with_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], argv: list[str], words: str
) -> None:
    base = ["bench", "estimator", "--duration", "100", "--runs", "1", "--json", str(tmp_path / "x.json"),
            "--no-plots", "--workers", "1"]
    try:
        rc = main([*base, *argv])
    except SystemExit as exc:  # argparse errors
        rc = int(exc.code or 0)
    assert rc == 2
    err = capsys.readouterr().err.strip()
    assert words in err and len(err.splitlines()) == 1 and "Traceback" not in err


def test_parallel_equals_serial_and_runs_are_reproducible() -> None:
    tracks = chapter5_scenario(1, duration_s=200.0)
    spec = EstimatorBenchSpec(runs=4, seed=3)
    a = run_monte_carlo(tracks, spec, workers=1)
    b = run_monte_carlo(tracks, spec, workers=2)
    np.testing.assert_allclose(a.sq_est, b.sq_est, rtol=1e-12)
    one = run_one(tracks, spec, 2)
    assert not np.array_equal(one.sq_est, run_one(tracks, spec, 1).sq_est)
    np.testing.assert_array_equal(one.sq_est, run_one(tracks, spec, 2).sq_est)
    s = summarize(tracks, spec, a)
    assert s["noise_scale"] == EstimatorConfig().noise_scale


def test_glitches_are_rejected_by_the_gate() -> None:
    tracks = chapter5_scenario(2, duration_s=600.0)
    clean = EstimatorBenchSpec(runs=2)
    glitchy = EstimatorBenchSpec(runs=2, outlier_prob=0.02, outlier_m=300.0)
    ref = summarize(tracks, clean, run_monte_carlo(tracks, clean))
    res = summarize(tracks, glitchy, run_monte_carlo(tracks, glitchy))
    for a, b in zip(ref["trackers"], res["trackers"], strict=True):
        assert b["counts"].get("gate", 0) > 5 and b["counts"].get("reinit_count", 0) == 0
        assert b["raw_pos_rmse_m"] > 5 * a["raw_pos_rmse_m"]  # the glitches are in the data...
        assert b["pos_rmse_m"]["mean"] < 1.05 * a["pos_rmse_m"]["mean"]  # ...but not in the estimate


def test_spec_validation() -> None:
    with pytest.raises(ParameterError, match="--outlier-m"):
        EstimatorBenchSpec(outlier_m=-1.0)
