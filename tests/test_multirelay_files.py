"""``companion bench relay --from-json`` with k-relay files, and the k-relay sweep's partial JSON."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
from conftest import assert_usage_error

from companion.bench.stats import pooled_ci
from companion.cli import main

BASE = ["bench", "relay", "--relays", "2", "--trackers", "4", "--ranges", "8,12", "--mode", "multi",
        "--algorithm", "kmeans", "--duration", "240", "--workers", "1", "--no-plots"]


def _run(tmp_path: Path, name: str, *extra: str) -> dict[str, Any]:
    out = tmp_path / f"{name}.json"
    assert main([*BASE, *extra, "--json", str(out)]) == 0
    doc: dict[str, Any] = json.loads(out.read_text())
    return doc


def _cells(doc: dict[str, Any]) -> dict[tuple[str, float], tuple[float, float, int]]:
    return {(a["algorithm"], a["range_km"]): (a["connected_s"], a["ideal_s"], a["scenarios"])
            for a in doc["aggregates"]}


def _merge(tmp_path: Path, *names: str, extra: tuple[str, ...] = ()) -> dict[str, Any]:
    out = tmp_path / "merged.json"
    argv = ["bench", "relay", *extra, "--json", str(out)]
    for n in names:
        argv += ["--from-json", str(tmp_path / f"{n}.json")]
    assert main(argv) == 0
    doc: dict[str, Any] = json.loads(out.read_text())
    return doc


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("kfiles")
    _run(d, "a", "--scenarios", "0")
    _run(d, "b", "--scenarios", "1")
    _run(d, "both", "--scenarios", "0-1")
    _run(d, "draw1", "--scenarios", "0-1", "--noise-run", "1")
    return d


def test_files_split_over_scenarios_pool_as_one_run(files: Path) -> None:
    both = json.loads((files / "both.json").read_text())
    assert both["complete"] is True and both["settings"]["relays"] == 2
    merged = _merge(files, "a", "b")  # no --relays: the files say it
    assert _cells(merged) == _cells(both)
    assert merged["settings"]["scenarios"] == [0, 1] and merged["settings"]["noise_runs"] == [0]


def test_noise_draws_pool_as_more_scenario_runs(files: Path) -> None:
    both = _cells(json.loads((files / "both.json").read_text()))
    draw1 = _cells(json.loads((files / "draw1.json").read_text()))
    doc = _merge(files, "both", "draw1", extra=("--relays", "2", "--trackers", "4"))
    merged = _cells(doc)
    for cell, (conn, ideal, n) in merged.items():
        assert n == 4
        assert conn == both[cell][0] + draw1[cell][0] and ideal == both[cell][1] + draw1[cell][1]
    # the interval resamples the 2 scenarios, each with both of its draws (they share its tracks)
    for a in doc["aggregates"]:
        rs = [r for r in doc["runs"] if (r["algorithm"], r["range_km"]) == (a["algorithm"], a["range_km"])]
        per = [[sum(r[key] for r in rs if r["scenario"] == s) for s in (0, 1)]
               for key in ("connected_s", "ideal_s")]
        assert a["distinct_scenarios"] == 2 and a["ratio_ci"] == pytest.approx(list(pooled_ci(*per) or []))
        if a["ratio"] is not None:
            assert a["ratio_ci"][0] <= a["ratio"] <= a["ratio_ci"][1]
    assert _cells(_merge(files, "both", "a")) == both  # the same runs twice count once


def test_a_stopped_sweep_keeps_whole_scenarios(files: Path) -> None:
    doc = json.loads((files / "both.json").read_text())
    one_of_1 = next(r for r in doc["runs"] if r["scenario"] == 1)
    partial = {"settings": doc["settings"], "complete": False,
               "runs": [r for r in doc["runs"] if r["scenario"] == 0] + [one_of_1]}
    (files / "partial.json").write_text(json.dumps(partial))
    merged = _merge(files, "partial")
    assert _cells(merged) == _cells(json.loads((files / "a.json").read_text()))
    assert merged["sources"][-1]["dropped_incomplete"] == [{"noise_run": 0, "scenario": 1}]


def test_the_sweep_writes_partial_json_as_it_goes(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from companion.commands import bench_multirelay, bench_relay_settings

    written: list[dict[str, Any]] = []
    real = bench_relay_settings.write_json

    def spy(out: Path, doc: dict[str, Any]) -> None:
        written.append(json.loads(json.dumps(doc)))
        real(out, doc)

    monkeypatch.setattr(bench_relay_settings, "write_json", spy)
    monkeypatch.setattr(bench_multirelay, "CHECKPOINT_S", 0.0)
    final = _run(tmp_path, "ckpt", "--scenarios", "0-1")
    partial = [d for d in written if d.get("complete") is False and d["runs"]]
    assert partial and partial[0]["settings"] == final["settings"]
    assert all(r in final["runs"] for r in partial[-1]["runs"])


def test_bad_files_are_one_line(files: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    doc = json.loads((files / "both.json").read_text())
    (tmp_path / "k3.json").write_text(json.dumps({**doc, "settings": {**doc["settings"], "relays": 3}}))
    bad_run = json.loads(json.dumps(doc))
    bad_run["runs"][0]["connected_s"] += 2.0
    (tmp_path / "tampered.json").write_text(json.dumps(bad_run))
    longer = {**doc, "settings": {**doc["settings"], "duration_s": 9.0}}
    (tmp_path / "longer.json").write_text(json.dumps(longer))
    (tmp_path / "junk.json").write_text("{not json")
    both = str(files / "both.json")
    for argv, needles in (
        ([both, str(tmp_path / "k3.json")], ("--from-json", "3 relays")),
        ([both, str(tmp_path / "tampered.json")], ("--from-json", "differs")),
        ([both, str(tmp_path / "longer.json")], ("--from-json", "duration_s")),
        ([both, str(tmp_path / "junk.json")], ("--from-json", "junk.json")),
    ):
        args = ["bench", "relay", "--relays", "2", "--json", str(tmp_path / "o.json")]
        for p in argv:
            args += ["--from-json", p]
        assert_usage_error(main(args), capsys.readouterr().err, *needles)
    code = main(["bench", "relay", "--relays", "3", "--from-json", both, "--json", str(tmp_path / "o.json")])
    assert_usage_error(code, capsys.readouterr().err, "--relays", "2 relays")
    before = (files / "both.json").read_text()
    assert main(["bench", "relay", "--from-json", both, "--json", both]) == 0  # never over an input
    assert (files / "both.json").read_text() == before


@pytest.mark.parametrize(("name", "now", "before", "other"), [("joint_pair_far", True, False, True),
                                                               ("joint_target_margin", 0.25, 0.25, 0.5)])
def test_files_from_before_a_setting_pool_only_with_runs_planned_as_they_were(
        name: str, now: object, before: object, other: object, files: Path, tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    doc = json.loads((files / "a.json").read_text())
    assert doc["settings"][name] == now
    old = {**doc, "settings": {k: v for k, v in doc["settings"].items() if k != name}}
    (tmp_path / "old.json").write_text(json.dumps(old))
    b = json.loads((files / "b.json").read_text())
    for label, value in (("as_before", before), ("other", other)):
        (tmp_path / f"{label}.json").write_text(json.dumps({**b, "settings": {**b["settings"], name: value}}))
    args = ["bench", "relay", "--json", str(tmp_path / "o.json"), "--from-json", str(tmp_path / "old.json")]
    assert main([*args, "--from-json", str(tmp_path / "as_before.json")]) == 0
    code = main([*args, "--from-json", str(tmp_path / "other.json")])
    assert_usage_error(code, capsys.readouterr().err, "--from-json", name)


@pytest.mark.parametrize("margin", ["1", "-0.1", "nan"])
def test_a_target_margin_outside_zero_to_one_is_one_line(margin: str, tmp_path: Path,
                                                         capsys: pytest.CaptureFixture[str]) -> None:
    code = main([*BASE, "--joint-target-margin", margin, "--json", str(tmp_path / "o.json")])
    assert_usage_error(code, capsys.readouterr().err, "--joint-target-margin", "[0, 1)")
    assert not (tmp_path / "o.json").exists()


def test_the_target_margin_reaches_the_joint_planner(monkeypatch: pytest.MonkeyPatch) -> None:
    import companion.bench.multirelay as bench_module
    from companion.bench.relay import BenchSettings, RunSpec
    from companion.core.multirelay.planner import make_multi_planner

    seen: list[float] = []
    real = make_multi_planner

    def spy(name: str, config: Any) -> Any:
        seen.append(config.target_margin)
        return real(name, config)

    monkeypatch.setattr(bench_module, "make_multi_planner", spy)
    for margin in (0.25, 0.5):
        task = bench_module.KTask(0, 12.0, "multi", 2, 4, (RunSpec("joint", 4),),
                                  BenchSettings(duration_s=60.0), joint_target_margin=margin)
        assert len(bench_module.run_k_task(task)) == 1
    assert seen == [0.25, 0.5]
