"""SIGTERM to ``companion run ci --sim`` as a user runs it: the process exits by itself (status 0), the tlog
holds every message the service received (read back to its last record, not truncated) and the report is
complete (scored against the truth, its counters agree with the tlog); and the stop leaves no worker process
behind.

No timed assertion: how long the stop takes is measured by ``companion bench soak`` (``stop_s``).
"""

from __future__ import annotations

import json
import multiprocessing
import signal
import subprocess
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import pytest

from companion.mavlink.tlog import read_tlog
from companion.service.runtime import stop_pool

pytestmark = pytest.mark.timeout(300)


def _lines(path: Path) -> int:
    try:
        return path.read_bytes().count(b"\n")
    except OSError:
        return 0


def test_a_sigterm_run_exits_with_a_complete_tlog_and_report(tmp_path: Path) -> None:
    tlog, report = tmp_path / "run.tlog", tmp_path / "report.json"
    truth = tmp_path / "report_files" / "truth.csv"
    cmd = [
        sys.executable, "-m", "companion", "run", "ci", "--sim", "--speedup", "20", "--duration", "100000",
        "--no-console", "--tlog", str(tlog), "--report", str(report),
    ]  # fmt: skip
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert p.stderr is not None
        line = p.stderr.readline()  # the start-up banner: the sim flies, the signal handlers are installed
        assert line.startswith("companion: running ci with sim vehicles"), line
        deadline = time.monotonic() + 180.0
        while _lines(truth) < 200 and time.monotonic() < deadline and p.poll() is None:  # ~50 truth steps
            time.sleep(0.2)
        assert p.poll() is None, "the run ended before the signal"
        p.send_signal(signal.SIGTERM)
        out, err = p.communicate(timeout=180)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 0, err[-2000:]
    assert "Traceback" not in err
    rep = json.loads(report.read_text(encoding="utf-8"))
    assert rep["ratio"] is not None and rep["truth_known"]  # scored against the sim's truth
    assert rep["duration_s"] > 60.0 and rep["estimator"].get("rmse_m") is not None
    assert rep["signal_to_report_s"] >= 0.0  # the stop's own time, measured by bench soak (no bound here)
    phases = rep["stop_phases_s"]  # where that time went: every phase, in the order they ran
    order = ["stopper_woke", "before_stop", "tasks_cancelled", "driver_stopped", "sim_stopped",
             "links_closed", "tlog_closed", "scored", "report_built"]  # fmt: skip
    assert list(phases) == order, phases
    marks = [phases[k] for k in order]
    assert marks == sorted(marks) and marks[0] >= 0.0 and marks[-1] <= rep["signal_to_report_s"]
    reader = read_tlog(tlog)
    own = (1, 191)
    received = 0
    sent = 0
    for _t, m in reader:
        if (m.get_srcSystem(), m.get_srcComponent()) == own:
            sent += 1
        else:
            received += 1
    assert not reader.stats.truncated and reader.stats.skipped_bytes == 0
    assert received == rep["counters"]["ingest"]["messages_in"] > 1000  # every message received is in it
    assert sent > 0 and rep["setpoints_sent"] > 0
    assert "companion run report" in out


def test_stopping_a_pool_ends_its_worker_even_mid_task() -> None:
    # the run's pools (live truth, ILP) are spawned; a stop abandons what they compute, and the process
    # exits without the teardown that would end them: stop_pool itself must leave no worker behind
    pool = ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn"))
    busy = pool.submit(time.sleep, 3600.0)  # mid-chunk at the stop: shutdown(wait=False) leaves it an hour
    while not busy.running():
        time.sleep(0.05)
    procs = list(pool._processes.values())
    assert len(procs) == 1 and procs[0].is_alive()
    stop_pool(pool)
    procs[0].join(timeout=120.0)  # gone at once; the bound only keeps a broken stop_pool from hanging
    assert not procs[0].is_alive()
