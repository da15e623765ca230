"""The service's commands as users run them: ``companion demo``, ``bench ingest``, ``run`` errors."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import assert_usage_error

pytestmark = pytest.mark.timeout(180)


def _companion(*argv: str, timeout: float = 150) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "companion", *argv],
        capture_output=True,
        text=True,
        timeout=timeout,
        check=False,
    )


def test_demo_flies_the_demo_profile_and_writes_the_report_and_plots(tmp_path: Path) -> None:
    r = _companion("demo", "--duration", "600", "--speedup", "60", "--out", str(tmp_path), "--no-console")
    assert r.returncode == 0, r.stderr
    assert "companion run report: demo" in r.stdout
    rep = json.loads((tmp_path / "report.json").read_text())
    assert {"connected_s", "ideal_s", "ratio", "setpoints_sent", "messages_in"} <= set(rep)
    assert rep["truth_known"] and rep["ratio"] is not None and rep["ratio"] > 0.9
    assert rep["algorithm"] == "lookahead"
    assert rep["setpoints_sent"] > 1200 or rep["health"]["episode_count"] > 0, rep["health"]  # or said so
    assert (tmp_path / "report_trajectory.png").stat().st_size > 10_000
    assert (tmp_path / "report_files" / "truth.csv").exists()


def test_bench_ingest_reports_throughput_latency_and_saves_json(tmp_path: Path) -> None:
    out = tmp_path / "ingest.json"
    r = _companion(
        "bench",
        "ingest",
        "--vehicles",
        "4",
        "--speedups",
        "10",
        "--window",
        "2",
        "--memory-duration",
        "300",
        "--memory-speedup",
        "60",
        "--json",
        str(out),
    )
    assert r.returncode == 0, r.stderr
    res = json.loads(out.read_text())
    step = res["steps"][0]
    assert step["received"] == step["sent"] > 0 and step["loss"] == 0.0
    assert step["plans"] > 0 and step["setpoints"] > 0 and step["setpoint_latency_p99_ms"] > 0
    mem = res["memory"]
    assert mem["vehicle_s"] >= 299 and mem["rss_max_mb"] >= mem["rss_start_mb"] > 0
    assert "msg per CPU second" in r.stdout


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (("run", "no_such_profile"), "cannot read profile"),
        (("run", "ci", "--origin", "x"), "--origin: expected LAT,LON"),
        (("run", "ci", "--speedup", "0"), "--speedup: must be a finite number > 0"),
        (("run", "ci", "--algorithm", "teleport"), "unknown algorithm 'teleport'"),
        (("run", "ci", "--gcs", "udpout:no.such.host.invalid:14550"), "udpout:no.such.host.invalid:14550"),
    ],
)
def test_run_errors_are_one_line_and_exit_2(argv: tuple[str, ...], needle: str) -> None:
    r = _companion(*argv, "--no-console", timeout=60)
    assert_usage_error(r.returncode, r.stderr, needle)
