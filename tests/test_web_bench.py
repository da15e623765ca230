"""``companion bench ingest --browser PATH``: the flight-loop bench with a real headless chromium on the page.

The figures themselves are the bench's business (measured on an idle machine, quoted in the README); this
pins that the browser really connected (the page server counted its WebSocket for the whole window and sent
it snapshots), that it is gone afterwards, and that a missing browser is one line and exit 2."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import assert_usage_error
from web_support import CHROMIUM

from companion.web.browser import HeadlessBrowser, browser_path

pytestmark = pytest.mark.timeout(300)


def _companion(*argv: str, timeout: float = 240) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "companion", *argv], capture_output=True, text=True,
                          timeout=timeout, check=False)  # fmt: skip


def test_a_missing_browser_is_one_line_and_exit_2(tmp_path: Path) -> None:
    for path, why in ((tmp_path / "no-chromium", "no such file"), (tmp_path, "is not a file")):
        r = _companion("bench", "ingest", "--browser", str(path), "--memory-duration", "0", timeout=60)
        assert_usage_error(r.returncode, r.stderr, "--browser", str(path), why)
    plain = tmp_path / "chromium"
    plain.write_text("#!/bin/sh\n")  # not executable
    r = _companion("bench", "ingest", "--browser", str(plain), "--memory-duration", "0", timeout=60)
    assert_usage_error(r.returncode, r.stderr, "--browser", "is not executable")
    assert browser_path(CHROMIUM) == CHROMIUM


def test_bench_ingest_with_a_browser_attached(tmp_path: Path) -> None:
    out = tmp_path / "ingest.json"
    r = _companion("bench", "ingest", "--vehicles", "4", "--speedups", "10", "--window", "3",
                   "--memory-duration", "0", "--browser", CHROMIUM, "--json", str(out))  # fmt: skip
    assert r.returncode == 0, r.stderr[-3000:]
    res = json.loads(out.read_text())
    assert res["browser"] == CHROMIUM and res["web"] == "127.0.0.1:0"
    step = res["steps"][0]
    # the page server counted the browser's WebSocket over the whole window, and pushed it snapshots
    assert step["page_clients_min"] == step["page_clients_max"] == 1, step
    assert step["page_snapshots_sent"] > 0, step
    assert res["browser_attached"] is True
    assert step["received"] > 0 and step["setpoints"] > 0  # the bench itself still ran
    assert "browsers" in r.stdout and "a browser on the page" in r.stdout


def test_the_browser_is_stopped_with_its_helpers(tmp_path: Path) -> None:
    viewer = HeadlessBrowser(CHROMIUM)
    viewer.start("about:blank")
    proc = viewer.proc
    assert proc is not None and viewer.running
    viewer.stop()
    assert proc.returncode is not None and viewer.proc is None
    left = subprocess.run(["pgrep", "-g", str(proc.pid)], capture_output=True, text=True, check=False)
    assert left.stdout.strip() == "", f"processes left in the browser's group: {left.stdout}"
