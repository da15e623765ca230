"""companion.service.live_truth: the truth scored in chunks while the sim writes it equals the report's
scoring of the whole file at the end (score and estimator error), whatever the chunking."""

from __future__ import annotations

import functools
import math
import random
from collections.abc import Callable, Hashable
from concurrent.futures import Executor, Future
from pathlib import Path
from typing import Any

import pytest

from companion.errors import InputError
from companion.service.live_truth import LiveTruth
from companion.service.report import Recorder, Truth, estimator_error, load_truth, score_truth

HEADER = "t_s,vehicle,x_m,y_m,up_m,vx_mps,vy_mps,vz_mps,speed_mps,heading_deg,sysid,role,mode,armed\n"
ROLES = {1: "relay", 2: "tracker", 3: "tracker", 4: "tracker"}


def _score(mode: str) -> Callable[[Truth], dict[str, Any]]:
    """The tests' score, picklable (for a process pool)."""
    return functools.partial(score_truth, range_m=3000.0, mode=mode, trackers=[2, 3, 4], relay=1)


def _rows(steps: int, seed: int) -> list[list[str]]:
    """Time-major truth rows every 2 s: random walks that wander in and out of a 3 km range."""
    rng = random.Random(seed)
    pos = {s: [rng.uniform(-2e3, 2e3), rng.uniform(-2e3, 2e3)] for s in ROLES}
    out = []
    for k in range(steps):
        step = []
        for s, role in ROLES.items():
            pos[s][0] += rng.uniform(-150, 150)
            pos[s][1] += rng.uniform(-150, 150)
            step.append(f"{2.0 * k:.3f},v{s},{pos[s][0]:.3f},{pos[s][1]:.3f},0,0,0,0,0,0,{s},{role},AUTO,1\n")
        out.append(step)
    return out


def _record(rec: Recorder, rows: list[list[str]], seed: int) -> None:
    """Estimates every 0.5 s of truth time: the truth plus noise (interpolated by hand)."""
    rng = random.Random(seed)
    grid = [[tuple(map(float, r.split(",")[2:4])) for r in step] for step in rows]
    t = 0.25
    while t < 2.0 * (len(rows) - 1):
        k, f = int(t // 2.0), (t % 2.0) / 2.0
        est: dict[Hashable, tuple[float, float]] = {}
        for i, s in enumerate(ROLES):
            if ROLES[s] == "tracker":
                x = grid[k][i][0] + f * (grid[k + 1][i][0] - grid[k][i][0]) + rng.gauss(0, 30)
                y = grid[k][i][1] + f * (grid[k + 1][i][1] - grid[k][i][1]) + rng.gauss(0, 30)
                est[s] = (x, y)
        rec.sample(t, (0.0, 0.0), est, True, 0.9, 0.5, t)
        t += 0.5


@pytest.mark.parametrize(("chunk", "pieces", "mode"), [(2, 7, "multi"), (64, 3, "single"), (5, 40, "multi")])
def test_chunked_scoring_equals_the_whole_file(tmp_path: Path, chunk: int, pieces: int, mode: str) -> None:
    path = tmp_path / "truth.csv"
    rows = _rows(400, seed=chunk)
    rec = Recorder()
    _record(rec, rows, seed=pieces)

    def score(truth: Truth) -> dict[str, Any]:
        return score_truth(truth, 3000.0, mode, trackers=[2, 3, 4], relay=1)

    live = LiveTruth(path, scorer=lambda: score, key=lambda: (3000.0, mode), recorder=rec,
                     recorded_until=lambda: math.inf, chunk_steps=chunk)  # fmt: skip
    text = HEADER + "".join(r for step in rows for r in step)
    cuts = sorted(random.Random(1).sample(range(1, len(text)), pieces))  # mid-line, mid-step cuts
    written = 0
    with path.open("w", encoding="utf-8") as fh:
        for c in [*cuts, len(text)]:
            fh.write(text[written:c])
            fh.flush()
            written = c
            live.poll()
    got = live.finish()
    assert got is not None
    sc, est = got
    truth = load_truth(path)
    want = score(truth)
    assert 0.05 < want["ratio"] < 0.95  # the range is crossed: the test can tell steps apart
    assert sc["scored_steps"] == want["scored_steps"] == 399
    assert sc["connected_s"] == pytest.approx(want["connected_s"])
    assert sc["ideal_s"] == pytest.approx(want["ideal_s"])
    assert sc["ratio"] == pytest.approx(want["ratio"])
    want_est = estimator_error(rec, truth)
    assert est["rmse_m"] == pytest.approx(want_est["rmse_m"])
    assert est["per_vehicle_rmse_m"] == pytest.approx(want_est["per_vehicle_rmse_m"])
    assert len(live._pending) <= 2 and live.bad_rows == 0


class _HeldExecutor(Executor):
    """Futures that stay pending until ``release()``: what a busy scoring process looks like to poll()."""

    def __init__(self) -> None:
        self.held: list[tuple[Future[Any], Callable[..., Any], tuple[Any, ...]]] = []
        self.at_once = False  # answer each submission at once (for finish(), which waits)

    def submit(self, fn: Callable[..., Any], /, *args: Any, **kwargs: Any) -> Future[Any]:
        fut: Future[Any] = Future()
        self.held.append((fut, fn, args))
        if self.at_once:
            self.release()
        return fut

    def release(self) -> None:
        for fut, fn, args in self.held:
            try:
                fut.set_result(fn(*args))
            except Exception as exc:  # as a process pool hands an error back
                fut.set_exception(exc)
        self.held.clear()


def _write_steps(path: Path, rows: list[list[str]], header: bool) -> None:
    with path.open("a", encoding="utf-8") as fh:
        fh.write((HEADER if header else "") + "".join(r for step in rows for r in step))


def test_poll_never_waits_for_the_scoring(tmp_path: Path) -> None:
    """With an executor, poll() submits a chunk and goes on: while the scoring is busy nothing is added
    and at most max_inflight chunks are out; the steps that come meanwhile wait for a later (larger)
    chunk, and the end result is the whole file's, to the step."""
    path = tmp_path / "truth.csv"
    rows = _rows(300, seed=12)
    pool = _HeldExecutor()
    score = _score("multi")
    live = LiveTruth(path, scorer=lambda: score, key=lambda: 0, recorder=Recorder(),
                     recorded_until=lambda: math.inf, chunk_steps=10, executor=pool,
                     max_inflight=2)  # fmt: skip
    for i in range(0, 150, 15):
        _write_steps(path, rows[i : i + 15], header=i == 0)
        live.poll()
        assert len(pool.held) <= 2 and not live.totals  # busy: nothing waited for, nothing added
    assert len(pool.held) == 2 and len(live._unscored) > 100  # the rest waits, none dropped
    pool.release()
    live.poll()  # collects the two, submits what waited as one chunk
    assert live.totals["scored_steps"] > 0 and len(pool.held) == 1
    _write_steps(path, rows[150:], header=False)
    live.poll()
    pool.at_once = True
    pool.release()
    got = live.finish()
    assert got is not None
    want = score(load_truth(path))
    assert got[0]["scored_steps"] == want["scored_steps"] == 299
    assert got[0]["connected_s"] == pytest.approx(want["connected_s"])
    assert got[0]["ratio"] == pytest.approx(want["ratio"]) and 0.05 < want["ratio"] < 0.95


def test_a_scoring_process_scores_what_the_loop_would(tmp_path: Path) -> None:
    """A real one-process pool (spawned, as the service's): the same score as the whole file; and an
    error raised there ends live scoring (the report then scores the whole file), not the run."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    path = tmp_path / "truth.csv"
    rows = _rows(200, seed=13)
    _write_steps(path, rows, header=True)
    score = _score("single")
    with ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn")) as pool:
        live = LiveTruth(path, scorer=lambda: score, key=lambda: 0, recorder=Recorder(),
                         recorded_until=lambda: math.inf, chunk_steps=16, executor=pool)  # fmt: skip
        live.poll()
        got = live.finish()
        bad = LiveTruth(path, scorer=lambda: functools.partial(score_truth, range_m=-1.0, mode="nope"),
                        key=lambda: 0, recorder=Recorder(), recorded_until=lambda: math.inf,
                        chunk_steps=16, executor=pool)  # fmt: skip
        bad.poll()
        assert bad.finish() is None and "range_m" in bad.failed
    assert got is not None
    want = score(load_truth(path))
    assert got[0]["scored_steps"] == want["scored_steps"] == 199
    assert got[0]["connected_s"] == pytest.approx(want["connected_s"])


def test_a_key_changed_during_the_run_asks_for_the_whole_file(tmp_path: Path) -> None:
    path = tmp_path / "truth.csv"
    rows = _rows(200, seed=3)
    key = ["multi"]
    live = LiveTruth(path, scorer=lambda: _score(key[0]),
                     key=lambda: key[0], recorder=Recorder(), recorded_until=lambda: math.inf,
                     chunk_steps=10)  # fmt: skip
    with path.open("w", encoding="utf-8") as fh:
        fh.write(HEADER + "".join(r for step in rows[:100] for r in step))
        fh.flush()
        live.poll()
        key[0] = "single"
        fh.write("".join(r for step in rows[100:] for r in step))
    assert live.finish() is None


def test_a_partial_last_step_and_no_file_yet(tmp_path: Path) -> None:
    path = tmp_path / "truth.csv"
    live = LiveTruth(path, scorer=lambda: _score("multi"),
                     key=lambda: 0, recorder=Recorder(), recorded_until=lambda: math.inf)  # fmt: skip
    assert live.poll() == 0  # nothing written yet
    rows = _rows(50, seed=4)
    path.write_text(
        HEADER + "".join(r for step in rows for r in step) + rows[0][0].replace("0.000,", "100.000,", 1)
    )
    got = live.finish()
    assert got is not None
    assert got[0]["scored_steps"] == 49 == load_truth(path).t_s.size - 1
    assert live.steps == 50


async def test_a_failing_score_ends_live_scoring_not_the_run(tmp_path: Path) -> None:
    path = tmp_path / "truth.csv"
    rows = _rows(100, seed=5)
    path.write_text(HEADER + "".join(r for step in rows for r in step))

    def boom(_t: Truth) -> dict[str, Any]:
        raise ValueError("no")

    live = LiveTruth(path, scorer=lambda: boom, key=lambda: 0, recorder=Recorder(),
                     recorded_until=lambda: math.inf, chunk_steps=10)  # fmt: skip
    await live.run(0.0)  # returns by itself
    assert live.failed == "ValueError: no" and live.finish() is None


def test_estimates_recorded_after_the_truth_was_written_are_compared_too(tmp_path: Path) -> None:
    """The sim runs ahead of the service: truth steps wait until the recorder has passed them."""
    path = tmp_path / "truth.csv"
    rows = _rows(120, seed=8)
    path.write_text(HEADER + "".join(r for step in rows for r in step))
    full = Recorder()
    _record(full, rows, seed=9)
    rec = Recorder()
    live = LiveTruth(path, scorer=lambda: _score("multi"),
                     key=lambda: 0, recorder=rec, chunk_steps=8)  # fmt: skip
    every = list(full.estimates.rows())
    for i in range(0, len(every), 37):  # the recorder catches up in bits, a poll after each
        for t, vid, x, y in every[i : i + 37]:
            rec.estimates.add_keyed(t, vid, x, y)
        live.poll()
    got = live.finish()
    assert got is not None
    want = estimator_error(full, load_truth(path))
    assert got[1]["rmse_m"] == pytest.approx(want["rmse_m"])
    assert sum(live.n.values()) == sum(1 for r in every if r[0] <= 2.0 * 119)


def test_the_run_report_takes_the_live_score(tmp_path: Path) -> None:
    from companion.commands.options import RunOptions
    from companion.profiles import load_profile
    from companion.service import runtime
    from companion.service.service import Service

    svc = Service(RunOptions(profile=load_profile("ci"), mavlink=[], console=False))
    path = tmp_path / "truth.csv"
    rows = _rows(150, seed=10)
    path.write_text(HEADER + "".join(r for step in rows for r in step))
    _record(svc.recorder, rows, seed=11)
    svc.truth_path, svc.truth_offset_s = str(path), 0.0
    whole = runtime.make_report(svc)
    svc.live_truth = LiveTruth(path, scorer=lambda: runtime._scorer(svc), key=lambda: 0,
                               recorder=svc.recorder)
    svc.live_truth.poll()
    live = runtime.make_report(svc)
    assert whole["ratio"] is not None and live["ratio"] == pytest.approx(whole["ratio"])
    assert live["connected_s"] == pytest.approx(whole["connected_s"])
    assert live["estimator"]["rmse_m"] == pytest.approx(whole["estimator"]["rmse_m"])


def test_a_sim_stopped_before_it_wrote_leaves_a_readable_truth(tmp_path: Path) -> None:
    from sim_vehicles.truth import COLUMNS, TruthWriter

    path = tmp_path / "truth.csv"
    writer = TruthWriter(path)  # the header is on disk before any row, even if the sim is then killed
    assert path.read_text().splitlines() == [",".join(COLUMNS)]
    assert load_truth(path).t_s.size == 0
    writer.close()
    empty = tmp_path / "empty.csv"  # a file the sim created and never wrote to
    empty.write_text("")
    got = load_truth(empty)
    assert got.t_s.size == 0 and got.pos_m == {}
    assert score_truth(got, 50_000.0, "multi")["ratio"] is None
    bad = tmp_path / "bad.csv"
    bad.write_text("a,b\n1,2\n")
    with pytest.raises(InputError, match=r"bad.csv:1: not a truth header"):
        load_truth(bad)


@pytest.mark.parametrize("plots", [False, True])
def test_a_bad_truth_file_costs_the_score_not_the_report(tmp_path: Path, plots: bool,
                                                        caplog: pytest.LogCaptureFixture) -> None:
    import json

    from companion.commands.options import RunOptions
    from companion.profiles import load_profile
    from companion.service import runtime
    from companion.service.service import Service

    out = tmp_path / "r.json"
    opts = RunOptions(profile=load_profile("ci"), mavlink=[], console=False, report=str(out), plots=plots)
    svc = Service(opts)
    path = tmp_path / "truth.csv"
    path.write_text("not,a,truth\n1,2,3\n")
    svc.truth_path, svc.truth_offset_s = str(path), 0.0
    report = runtime.make_report(svc)
    assert report["ratio"] is None and json.loads(out.read_text())["ratio"] is None
    assert caplog.text.count("not a truth header") == 1  # read once, warned once
    if plots:
        assert json.loads(out.read_text())["files"].get("plots")  # drawn without the truth


def test_finish_gives_up_on_a_scoring_process_that_never_answers(tmp_path: Path,
                                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    """finish() waits at most FINISH_WAIT_S for the chunks out; then the report scores the whole file."""
    from companion.service import live_truth

    monkeypatch.setattr(live_truth, "FINISH_WAIT_S", 0.0)
    path = tmp_path / "truth.csv"
    _write_steps(path, _rows(100, seed=14), header=True)
    pool = _HeldExecutor()  # never released
    live = LiveTruth(path, scorer=lambda: _score("multi"), key=lambda: 0, recorder=Recorder(),
                     recorded_until=lambda: math.inf, chunk_steps=10, executor=pool)  # fmt: skip
    live.poll()
    assert len(pool.held) == 1
    assert live.finish() is None and "TimeoutError" in live.failed
