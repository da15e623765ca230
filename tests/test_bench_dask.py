"""The benches on a real Dask cluster: a ``dask scheduler`` and two ``dask worker`` subprocesses (started as
a cluster would be), ``bench relay --scheduler`` against them, and the bad-input paths of ``--scheduler``."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from companion.bench.executor import Execution, chunk_size, map_chunks
from companion.cli import main

DASK = Path(sys.executable).with_name("dask")
TIMING = {"runtime_s", "cpu_s", "plan_p50_ms", "plan_p99_ms"}
TESTS = Path(__file__).resolve().parent


@dataclass
class Cluster:
    address: str
    worker_pids: list[int]  # the `dask worker` processes (each the nanny of its worker process)


def _wait_for(cond: Any, timeout_s: float, what: str) -> Any:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = cond()
        if value:
            return value
        time.sleep(0.2)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


def _address(path: Path) -> str | None:
    try:
        return str(json.loads(path.read_text())["address"])
    except (OSError, ValueError, KeyError):
        return None


def _n_workers(address: str) -> int:
    from distributed import Client

    with Client(address, timeout=30, set_as_default=False) as c:  # type: ignore[no-untyped-call]
        return len(c.scheduler_info()["workers"])


@pytest.fixture(scope="module")
def cluster(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Cluster]:
    # distributed (a dependency) installs the `dask` CLI beside this Python: missing is a broken install
    assert DASK.exists(), f"{DASK} is missing: pip install -e . installs distributed and its dask CLI"
    tmp = tmp_path_factory.mktemp("dask")
    sched_file = tmp / "scheduler.json"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(TESTS), os.environ.get("PYTHONPATH", "")])}
    procs = [subprocess.Popen(
        [str(DASK), "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
         "--dashboard-address", "127.0.0.1:0", "--scheduler-file", str(sched_file)],
        stdout=subprocess.DEVNULL, stderr=(tmp / "scheduler.log").open("w"), env=env)]
    try:
        address = _wait_for(lambda: _address(sched_file), 120, "the scheduler file")
        procs.extend(subprocess.Popen(
            [str(DASK), "worker", address, "--nthreads", "1", "--nworkers", "1", "--host", "127.0.0.1",
             "--no-dashboard", "--dashboard-address", "127.0.0.1:0", "--memory-limit", "0",
             "--death-timeout", "60", "--name", f"w{i}"],
            stdout=subprocess.DEVNULL, stderr=(tmp / f"worker{i}.log").open("w"), env=env) for i in range(2))
        _wait_for(lambda: _n_workers(address) == 2, 180, "two workers to join the scheduler")
        yield Cluster(address, [p.pid for p in procs[1:]])
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in reversed(procs):
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(timeout=30)


def _parent(pid: int) -> int:
    stat = Path(f"/proc/{pid}/stat").read_text()
    return int(stat.rsplit(")", 1)[1].split()[1])


def _relay(tmp_path: Path, name: str, *extra: str) -> dict[str, Any]:
    out = tmp_path / f"{name}.json"
    argv = ["bench", "relay", "--scenarios", "0,1", "--ranges", "30", "--duration", "120", "--algorithm",
            "hybrid", "--algorithm", "lookahead", "--horizon", "2", "--no-plots", "--json", str(out),
            "--compare", "lookahead", "hybrid", *extra]
    assert main(argv) == 0
    doc: dict[str, Any] = json.loads(out.read_text())
    return doc


def _without_timing(runs: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [{k: v for k, v in r.items() if k not in TIMING} for r in runs]


def test_bench_relay_on_a_cluster_gives_the_local_runs_and_runs_on_the_workers(
        cluster: Cluster, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    remote = _relay(tmp_path, "remote", "--scheduler", cluster.address)
    local = _relay(tmp_path, "local", "--workers", "1")
    capsys.readouterr()
    assert len(remote["runs"]) == 2 * 2 * 2  # scenarios x modes x algorithms
    assert _without_timing(remote["runs"]) == _without_timing(local["runs"])
    assert remote["aggregates"] == local["aggregates"]  # intervals included: same runs, same resamples
    assert remote["comparisons"] == local["comparisons"]
    ex = remote["execution"]
    assert ex["scheduler"] == cluster.address and ex["local_cluster"] is False
    assert ex["n_workers"] == 2 and ex["tasks"] == 4
    assert ex["client_pid"] == os.getpid()
    assert ex["scenario_groups"] == 2
    # the sweep's tail (here all of it) goes out task by task: a unit per chunk
    assert sum(w["items"] for w in ex["workers"]) == ex["units"] == ex["chunks"] == 4
    for w in ex["workers"]:
        assert w["address"] in ex["cluster_workers"]
        assert w["pid"] != os.getpid()
        # the worker process is a child of one of the `dask worker` processes this test started
        assert _parent(w["pid"]) in cluster.worker_pids
    assert local["execution"]["workers"][0]["pid"] == os.getpid()


def _double_or_die_once(marker: str, x: int) -> int:
    """Kills its worker process the first time it runs anywhere (the marker file says it did)."""
    if x == 3 and not os.path.exists(marker):
        Path(marker).write_text("died")
        os._exit(3)
    return 2 * x


def test_a_worker_lost_mid_sweep_costs_a_retry_not_the_sweep(cluster: Cluster, tmp_path: Path) -> None:
    from functools import partial

    marker = tmp_path / "died"
    fn = partial(_double_or_die_once, str(marker))  # the workers import this module (PYTHONPATH: tests/)
    out, record = map_chunks(fn, list(range(8)), Execution(scheduler=cluster.address), max_chunk=1)
    assert marker.exists()  # a worker really died
    assert out == [2 * x for x in range(8)]
    assert record["chunks"] == 8
    # the nanny restarts the dead worker: the cluster is whole again for the next test
    _wait_for(lambda: _n_workers(cluster.address) == 2, 180, "the lost worker to come back")


def _one_line_exit_2(capsys: pytest.CaptureFixture[str], argv: list[str], *needles: str) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in err, err
    for n in needles:
        assert n in lines[0], lines[0]
    return lines[0]


@pytest.mark.parametrize("bench", [["relay", "--no-plots"], ["estimator", "--runs", "1", "--no-plots"],
                                   ["targets", "--no-plots"], ["coverage", "--no-plots"]])
def test_a_malformed_scheduler_address_is_one_line(bench: list[str], tmp_path: Path,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    _one_line_exit_2(capsys, ["bench", *bench, "--json", str(tmp_path / "x.json"), "--scheduler", "nonsense"],
                     "--scheduler", "tcp://HOST:PORT")


def test_an_unreachable_scheduler_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with socket.socket() as s:  # a port nobody listens on (bound, then closed)
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    line = _one_line_exit_2(capsys, ["bench", "relay", "--scenarios", "0", "--ranges", "30", "--duration",
                                     "20", "--no-plots", "--json", str(tmp_path / "x.json"), "--scheduler",
                                     f"tcp://127.0.0.1:{port}", "--connect-timeout", "1"],
                            "--scheduler", f"127.0.0.1:{port}")
    assert "cannot reach" in line


def test_chunks() -> None:
    assert chunk_size(1600, 2, 8) == 8
    assert chunk_size(4, 2, 8) == 1
    assert chunk_size(100, 1, 64) == 25
    out, record = map_chunks(abs, [-3, 2, -1], Execution(workers=1))
    assert out == [3, 2, 1] and record["scheduler"] == "in-process" and record["tasks"] == 3


def test_a_sweep_writes_its_finished_runs_as_it_goes(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    import companion.commands.bench_relay as br

    writes: list[dict[str, Any]] = []
    real = br.write_json

    def spy(out: Path, doc: dict[str, Any]) -> None:
        writes.append(json.loads(json.dumps(doc)))
        real(out, doc)

    monkeypatch.setattr(br, "CHECKPOINT_S", 0.0)
    monkeypatch.setattr(br, "write_json", spy)
    full = _relay(tmp_path, "full", "--workers", "1")
    partial = [w for w in writes if w.get("complete") is False]
    assert partial and 0 < len(partial[0]["runs"]) < len(full["runs"]) and full["complete"] is True
    stopped = tmp_path / "stopped.json"  # what a sweep killed after its first checkpoint leaves
    stopped.write_text(json.dumps(partial[0]))
    assert main(["bench", "relay", "--from-json", str(stopped), "--no-plots", "--json",
                 str(tmp_path / "re.json")]) == 0
    capsys.readouterr()
    again = json.loads((tmp_path / "re.json").read_text())
    assert [{k: v for k, v in r.items() if k != "noise_runs"} for r in again["runs"]] == partial[0]["runs"]
    assert again["sources"][0]["complete"] is False
    assert {tuple(r["noise_runs"]) for r in again["runs"]} == {(0,)}
    # a scenario with only some of its tasks done is left out of the report, and said so
    ragged = [r for r in full["runs"] if r["scenario"] == 0]
    ragged += [r for r in full["runs"] if r["scenario"] == 1][:1]
    stopped.write_text(json.dumps({**partial[0], "runs": ragged}))
    assert main(["bench", "relay", "--from-json", str(stopped), "--no-plots", "--json",
                 str(tmp_path / "re.json")]) == 0
    capsys.readouterr()
    again = json.loads((tmp_path / "re.json").read_text())
    assert {r["scenario"] for r in again["runs"]} == {0}
    assert again["sources"][-1] == {"dropped_incomplete_scenarios": [{"noise_run": 0, "scenario": 1}]}


def test_noise_draws_pool_per_scenario_and_other_settings_do_not(tmp_path: Path,
                                                                 capsys: pytest.CaptureFixture[str]) -> None:
    d0 = _relay(tmp_path, "d0", "--workers", "1")
    d1 = _relay(tmp_path, "d1", "--workers", "1", "--noise-run", "1")
    argv = ["bench", "relay", "--from-json", str(tmp_path / "d0.json"), "--from-json",
            str(tmp_path / "d1.json"), "--no-plots", "--compare", "lookahead", "hybrid", "--json",
            str(tmp_path / "both.json")]
    assert main(argv) == 0
    capsys.readouterr()
    both = json.loads((tmp_path / "both.json").read_text())
    def key(r: dict[str, Any]) -> tuple[Any, ...]:
        return r["scenario"], r["range_km"], r["mode"], r["algorithm"], r["horizon_steps"]

    by = {key(r): r for r in both["runs"]}
    assert len(by) == len(both["runs"]) == len(d0["runs"])  # one run per scenario and cell: the draws summed
    for r0, r1 in zip(d0["runs"], d1["runs"], strict=True):
        got = by[key(r0)]
        assert got["noise_runs"] == [0, 1] and got["connected_s"] == r0["connected_s"] + r1["connected_s"]
        assert got["ideal_s"] == r0["ideal_s"] + r1["ideal_s"]
    cmp = both["comparisons"][0]
    assert cmp["scenarios"] == 2  # the scenarios are the paired units, not scenario x draw
    # a file of another duration is refused, one line
    _relay(tmp_path, "short", "--workers", "1", "--duration", "60")
    argv = ["bench", "relay", "--from-json", str(tmp_path / "d0.json"), "--from-json",
            str(tmp_path / "short.json"), "--no-plots", "--json", str(tmp_path / "x.json")]
    assert main(argv) == 2
    assert "duration_s" in capsys.readouterr().err
