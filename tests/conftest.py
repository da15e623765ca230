"""Helpers shared by the tests: free loopback ports, polling for a condition, the one-line exit-2 check for
bad input, and a real mosquitto broker (fixtures ``mosquitto``, running, and ``mosquitto_stopped``).

``scripts/test.sh`` installs Debian's mosquitto; the fixture starts its own broker process from a generated
config (no persistence, anonymous, loopback only) and can stop and restart it on the same port. Test
modules import the plain helpers with ``from conftest import ...``; the fixtures are found by pytest.
"""

from __future__ import annotations

import asyncio
import itertools
import math
import shutil
import socket
import subprocess
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from companion.core.multirelay.network import needed_range_k


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that was free a moment ago (bound and released)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


async def wait_for(pred: Callable[[], Any], timeout_s: float = 10.0, step_s: float = 0.02) -> bool:
    """Poll ``pred()`` on the loop until true or ``timeout_s`` of wall time; its last value."""
    loop = asyncio.get_running_loop()
    end = loop.time() + timeout_s
    while loop.time() < end:
        if pred():
            return True
        await asyncio.sleep(step_s)
    return bool(pred())


async def until(pred: Callable[[], Any], timeout_s: float = 10.0, step_s: float = 0.005,
                what: str = "condition") -> None:  # fmt: skip
    """As :func:`wait_for`, but an AssertionError naming ``what`` when it never holds."""
    if not await wait_for(pred, timeout_s, step_s):
        raise AssertionError(f"{what} not met within {timeout_s:g} s")


def assert_usage_error(code: int, stderr: str, *needles: str) -> str:
    """Bad input: exit code 2, exactly one line on stderr naming every needle, no traceback; the line."""
    lines = stderr.strip().splitlines()
    assert code == 2, (code, stderr)
    assert len(lines) == 1 and "Traceback" not in stderr, stderr
    for n in needles:
        assert n in lines[0], (n, lines[0])
    return lines[0]


# --- a real mosquitto broker --------------------------------------------------------------------------
def _mosquitto_binary() -> str:
    found = shutil.which("mosquitto") or shutil.which("mosquitto", path="/usr/sbin:/usr/local/sbin")
    if found is None:
        raise RuntimeError("mosquitto is not installed (scripts/test.sh installs it with apt)")
    return found


class Broker:
    """One mosquitto process; ``stop()`` / ``start()`` keep the port, so clients can reconnect."""

    def __init__(self, workdir: Path, port: int | None = None) -> None:
        self.port = port or free_tcp_port()
        self.host = "127.0.0.1"
        self.config = workdir / "mosquitto.conf"
        self.log = workdir / "mosquitto.log"
        self.config.write_text(
            f"listener {self.port} 127.0.0.1\n"
            "allow_anonymous true\n"
            "persistence false\n"
            f"log_dest file {self.log}\n"
            "log_type error\nlog_type warning\nlog_type notice\n",
            encoding="utf-8",
        )
        self.proc: subprocess.Popen[bytes] | None = None

    @property
    def url(self) -> str:
        return f"mqtt://{self.host}:{self.port}"

    def start(self, timeout_s: float = 10.0) -> None:
        assert self.proc is None, "already running"
        self.proc = subprocess.Popen([_mosquitto_binary(), "-c", str(self.config)],
                                     stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                err = self.proc.stderr.read().decode() if self.proc.stderr else ""
                raise RuntimeError(f"mosquitto exited with {self.proc.returncode}: {err}")
            try:
                with socket.create_connection((self.host, self.port), timeout=0.2):
                    return
            except OSError:
                time.sleep(0.02)
        raise RuntimeError(f"mosquitto did not listen on port {self.port} within {timeout_s} s")

    def stop(self) -> None:
        if self.proc is None:
            return
        self.proc.terminate()
        try:
            self.proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        if self.proc.stderr:
            self.proc.stderr.close()
        self.proc = None


@pytest.fixture(name="mosquitto")
def mosquitto_fixture(tmp_path: Path) -> Iterator[Broker]:
    broker = Broker(tmp_path)
    broker.start()
    try:
        yield broker
    finally:
        broker.stop()


@pytest.fixture(name="mosquitto_stopped")
def mosquitto_stopped_fixture(tmp_path: Path) -> Iterator[Broker]:
    """A configured broker (port chosen) that is NOT running yet: the test starts it."""
    broker = Broker(tmp_path)
    try:
        yield broker
    finally:
        broker.stop()


def grid_min_need(points: np.ndarray, mode: str, k: int, cells: int) -> tuple[float, float]:
    """Exhaustive search: the least R* over every placement of k relays on a cells x cells grid over the
    trackers' box (+ margin), and the grid spacing h (m)."""
    lo, hi = points.min(axis=0) - 1.0, points.max(axis=0) + 1.0
    xs = np.linspace(lo[0], hi[0], cells)
    ys = np.linspace(lo[1], hi[1], cells)
    h = float(max(xs[1] - xs[0], ys[1] - ys[0]))
    grid = np.stack(np.meshgrid(xs, ys), axis=-1).reshape(-1, 2)
    best = math.inf
    idx = np.array(list(itertools.combinations_with_replacement(range(grid.shape[0]), k)))
    for s in range(0, idx.shape[0], 20000):
        conf = grid[idx[s : s + 20000]]
        best = min(best, float(needed_range_k(points, conf, mode).min()))
    return best, h
