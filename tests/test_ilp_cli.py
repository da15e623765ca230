"""`companion bench coverage|targets`: bad input is one line and exit 2; a small posed instance's JSON."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pulp
import pytest
from conftest import assert_usage_error

from companion.cli import main


@pytest.mark.parametrize(
    ("argv", "name"),
    [
        (["bench", "coverage", "--r-cov-km", "0"], "--r-cov-km"),
        (["bench", "coverage", "--r-com-km", "-5"], "--r-com-km"),
        (["bench", "coverage", "--drone-grid-km", "7"], "--drone-grid-km"),
        (["bench", "coverage", "--cover-grid-km", "3"], "--cover-grid-km"),
        (["bench", "coverage", "--drones", "51"], "--drones"),
        (["bench", "coverage", "--hops", "0"], "--hops"),
        (["bench", "targets", "--hours", "0"], "--hours"),
        (["bench", "targets", "--hops", "0"], "--hops"),
    ],
)
def test_bad_input_is_one_line_naming_the_parameter_and_exit_2(
    argv: list[str], name: str, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    assert main([*argv, "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and name in err and "Traceback" not in err
    assert not list(tmp_path.iterdir())  # nothing solved, nothing written


def test_a_solver_that_is_not_installed(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    monkeypatch.setattr(pulp.HiGHS, "available", lambda self: False)
    assert main(["bench", "coverage", "--solver", "highs", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "'highs' is not available" in err


def test_the_real_cli_process_exits_2_without_a_traceback(tmp_path: Path) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "companion.cli", "bench", "coverage", "--r-cov-km", "0",
         "--out", str(tmp_path)],
        capture_output=True, text=True, timeout=120, check=False,
    )  # fmt: skip
    assert_usage_error(proc.returncode, proc.stderr, "--r-cov-km")


def test_a_posed_instance_writes_the_documented_json(tmp_path: Path) -> None:
    out = tmp_path / "c.json"
    argv = ["bench", "coverage", "--width-km", "30", "--length-km", "20", "--drone-grid-km", "10",
            "--cover-grid-km", "5", "--drones", "3", "--r-cov-km", "7.5", "--r-com-km", "15",
            "--formulation", "compact", "--solver", "highs",
            "--json", str(out), "--out", str(tmp_path)]  # fmt: skip
    assert main(argv) == 0
    data = json.loads(out.read_text())
    (inst,) = data["instances"]
    for key in ("covered_cells", "covered_km2", "optimal", "solve_s", "cells"):
        assert key in inst
    assert inst["optimal"] is True and inst["drones"] == 3 and len(inst["cells"]) == 3
    assert inst["covered_km2"] == pytest.approx(inst["covered_cells"] * 25.0)
    assert inst["matches_exhaustive"] is True
    assert (tmp_path / "custom_map.png").stat().st_size > 1000


def test_the_cli_choices_are_the_library_s() -> None:
    # the commands spell their choices out so that `companion --help` does not import PuLP (0.2 s);
    # this keeps the two lists from drifting apart
    import argparse

    from companion.commands import bench_coverage, bench_targets
    from companion.ilp.coverage import FORMULATIONS, METHODS
    from companion.ilp.solve import SOLVERS

    def choices(add: object, flag: str) -> tuple[str, ...]:
        p = argparse.ArgumentParser()
        add(p)  # type: ignore[operator]
        action = next(a for a in p._actions if flag in a.option_strings)
        return tuple(action.choices or ())

    assert choices(bench_coverage.add_arguments, "--solver") == SOLVERS
    assert choices(bench_coverage.add_arguments, "--formulation") == FORMULATIONS
    assert choices(bench_coverage.add_arguments, "--method") == METHODS
    assert choices(bench_targets.add_arguments, "--solver") == SOLVERS
