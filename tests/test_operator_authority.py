"""The operator always wins, end to end: ``companion run ci --sim`` with a ground station on ``--gcs``.

The operator takes the relay (LOITER, then RTL; PX4: HOLD, then RTL) for 150 s of vehicle time each, then
hands it back (GUIDED / OFFBOARD). Checked in the companion's tlog, on the relay's own clock: after a 1 s
grace the relay stays in the operator's mode and the companion sends it no mode request and no guidance;
after the hand-back the companion guides it again within 3 s. Ground stations: a pymavlink script, and
MAVProxy (its ``mode`` command typed on its console, a pipe here) watched by a second, read-only GCS link.
"""

from __future__ import annotations

import itertools
import json
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
from pymavlink import mavutil
from service_support import free_udp_port

from companion.mavlink.dialect import mavlink as mav

pytestmark = pytest.mark.timeout(900)
HOLD_S = 150.0
GRACE_S = 1.0
RELAY = 1
COMPANION_COMPONENTS = {191, 192}  # the service, MAVSDK
GUIDANCE_TYPES = {
    "COMMAND_INT", "COMMAND_LONG", "SET_POSITION_TARGET_GLOBAL_INT", "MISSION_ITEM_INT", "SET_MODE",
}  # fmt: skip
#: (name, DO_SET_MODE param2, param3, HEARTBEAT custom_mode) per autopilot
MODES = {
    "ardupilot": {"LOITER": (12, 0, 12), "RTL": (11, 0, 11), "GUIDED": (15, 0, 15)},
    "px4": {"HOLD": (4, 3, 4 << 16 | 3 << 24), "RTL": (4, 5, 4 << 16 | 5 << 24), "OFFBOARD": (6, 0, 6 << 16)},
}
TAKEOVERS = {"ardupilot": ("LOITER", "RTL"), "px4": ("HOLD", "RTL")}
HANDBACK = {"ardupilot": "GUIDED", "px4": "OFFBOARD"}
MAVPROXY_NAMES = {"HOLD": "LOITER"}  # pymavlink's PX4 mode table calls AUTO.LOITER (HOLD) LOITER


@dataclass
class Watch:
    """What a GCS link shows: the relay's clock (time_boot_ms) and the companion's notices."""

    relay_s: float = 0.0
    relay_mode: int = -1
    texts: list[str] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def feed(self, m: Any) -> None:
        src = (m.get_srcSystem(), m.get_srcComponent())
        t = m.get_type()
        if src == (RELAY, 1) and hasattr(m, "time_boot_ms"):
            with self.lock:
                self.relay_s = max(self.relay_s, m.time_boot_ms / 1000.0)
        elif src == (RELAY, 1) and t == "HEARTBEAT":
            self.relay_mode = m.custom_mode
        elif t == "STATUSTEXT" and src[1] == 191:
            with self.lock:
                self.texts.append(m.text)

    def engaged(self) -> bool:
        with self.lock:
            return any("engaged" in x for x in self.texts)


def _pump(conn: Any, watch: Watch, until: float) -> None:
    while time.monotonic() < until:
        m = conn.recv_match(blocking=True, timeout=0.1)
        if m is not None:
            watch.feed(m)


def _wait_relay(conn: Any, watch: Watch, t_s: float, wall_limit: float) -> None:
    while watch.relay_s < t_s:
        assert time.monotonic() < wall_limit, f"relay clock stuck at {watch.relay_s} (wanted {t_s})"
        _pump(conn, watch, time.monotonic() + 0.05)


def operate(
    conn: Any, watch: Watch, autopilot: str, send_mode: Any, wall_s: float = 600.0
) -> dict[str, tuple[float, float]]:
    """Wait for engagement, take the relay twice, hand it back. Returns the relay time at which the relay
    first showed each mode, after the first command for it (a GCS re-sends a command that did not take,
    as ground stations do): name -> (command, shown)."""
    limit = time.monotonic() + wall_s
    while not watch.engaged():
        assert time.monotonic() < limit, f"never engaged: {watch.texts}"
        _pump(conn, watch, time.monotonic() + 0.1)
    _wait_relay(conn, watch, watch.relay_s + 10.0, limit)
    times: dict[str, tuple[float, float]] = {}
    for name in (*TAKEOVERS[autopilot], HANDBACK[autopilot]):
        want = MODES[autopilot][name][2]
        first_s = watch.relay_s
        while watch.relay_mode != want:
            send_mode(name)
            sent_s = watch.relay_s
            while watch.relay_mode != want and watch.relay_s < sent_s + 5.0:
                assert time.monotonic() < limit, f"relay never showed {name}: {watch.texts}"
                _pump(conn, watch, time.monotonic() + 0.05)
        times[name] = (first_s, watch.relay_s)
        hold = HOLD_S if name != HANDBACK[autopilot] else 10.0
        _wait_relay(conn, watch, watch.relay_s + hold, limit)
    return times


def check_tlog(
    tlog: Path, autopilot: str, times: dict[str, tuple[float, float]], texts: list[str]
) -> None:
    """The tlog, on the relay's clock: silence and the operator's mode while taken; guidance after."""
    log = mavutil.mavlink_connection(str(tlog))
    relay_s = 0.0
    out: list[tuple[float, str]] = []  # (relay time, type) of the companion's messages to the relay
    modes: list[tuple[float, int]] = []
    while (m := log.recv_match()) is not None:
        src = (m.get_srcSystem(), m.get_srcComponent())
        t = m.get_type()
        if src == (RELAY, 1):
            if hasattr(m, "time_boot_ms"):
                relay_s = max(relay_s, m.time_boot_ms / 1000.0)
            if t == "HEARTBEAT":
                modes.append((relay_s, m.custom_mode))
        elif src[1] in COMPANION_COMPONENTS and t in GUIDANCE_TYPES:
            out.extend([(relay_s, t)] if getattr(m, "target_system", 0) == RELAY else [])
    names = list(times)
    for a, b in itertools.pairwise(names):
        lo, hi = times[a][1] + GRACE_S, times[b][0]  # from the takeover shown to the next command
        sent = [x for x in out if lo <= x[0] < hi]
        assert not sent, f"{a}: the companion sent {len(sent)} messages to the relay, first {sent[:3]}"
        shown = {mode for ts, mode in modes if lo + 2.0 <= ts < hi}
        assert shown == {MODES[autopilot][a][2]}, f"{a}: relay showed modes {shown}"
        assert hi - lo >= HOLD_S - 7.0
    back = times[names[-1]][1]  # the relay shows the guided mode again: guidance within 3 s
    after = [ts for ts, _ in out if ts >= back]
    assert after and after[0] - back <= 3.0, f"no guidance within 3 s of {back} ({after[:1]}); {texts}"


def one_notice_each(watch: Watch, report: Path) -> None:
    """Every pause and every resume the driver counted gave exactly one STATUSTEXT (the operator's second
    mode change finds the relay paused already; a PX4 offboard-loss failsafe on a starved machine would be
    one more pause, honestly reported)."""
    drv = json.loads(report.read_text())["counters"]["driver"]
    assert drv["pauses"] >= 1 and drv["resumes"] >= 1, drv
    assert sum("paused:" in t for t in watch.texts) == drv["pauses"], (watch.texts, drv)
    assert sum("resumed:" in t for t in watch.texts) == drv["resumes"], (watch.texts, drv)


def watch_count(watch: Watch, what: str) -> int:
    return sum(what in t for t in watch.texts)


def start_service(
    tmp_path: Path, autopilot: str, driver: str, *gcs: int
) -> tuple[subprocess.Popen[str], Path]:
    tlog = tmp_path / "run.tlog"
    # the test stops the service; its --duration (200 s of wall at x20) only bounds a test that hangs, so
    # a busy machine never ends the run while the operator is still at work
    cmd = [sys.executable, "-m", "companion", "run", "ci", "--sim", "--speedup", "20", "--duration", "4000",
           "--set", f"vehicles.0.autopilot={autopilot}", "--relay-driver", driver, "--tlog", str(tlog),
           "--no-console", "--report", str(tmp_path / "report.json")]  # fmt: skip
    for port in gcs:
        cmd += ["--gcs", f"udpout:127.0.0.1:{port}"]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True), tlog


def stop_service(proc: subprocess.Popen[str]) -> str:
    proc.terminate()
    _, err = proc.communicate(timeout=60)
    return err


@pytest.mark.parametrize(("autopilot", "driver"), [("ardupilot", "pymavlink"), ("px4", "pymavlink"),
                                                   ("px4", "mavsdk")])  # fmt: skip
def test_operator_takes_the_relay_from_a_pymavlink_script(
    tmp_path: Path, autopilot: str, driver: str
) -> None:
    port = free_udp_port()
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255, source_component=190)
    proc, tlog = start_service(tmp_path, autopilot, driver, port)
    try:
        watch = Watch()

        def send_mode(name: str) -> None:
            p2, p3, _ = MODES[autopilot][name]
            flag = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            conn.mav.command_long_send(RELAY, 1, mav.MAV_CMD_DO_SET_MODE, 0, flag, p2, p3, 0, 0, 0, 0)

        times = operate(conn, watch, autopilot, send_mode)
    finally:
        err = stop_service(proc)
        conn.close()
    check_tlog(tlog, autopilot, times, watch.texts)
    one_notice_each(watch, tmp_path / "report.json")  # on the GCS link (STATUSTEXT), and on the console:
    assert err.count("paused:") == watch_count(watch, "paused:"), err[-3000:]
    assert err.count("resumed:") == watch_count(watch, "resumed:"), err[-3000:]


@pytest.mark.parametrize(("autopilot", "driver"), [("ardupilot", "pymavlink")])
def test_operator_takes_the_relay_with_mavproxy(tmp_path: Path, autopilot: str, driver: str) -> None:
    from test_sim_mavproxy import MAVPROXY, MODULES

    mp_port, watch_port = free_udp_port(), free_udp_port()
    proc, tlog = start_service(tmp_path, autopilot, driver, mp_port, watch_port)
    mp_log = (tmp_path / "mavproxy.out").open("w")  # read after: an unread pipe would stall MAVProxy
    conn = mavutil.mavlink_connection(
        f"udpin:127.0.0.1:{watch_port}", source_system=254, source_component=190
    )
    mp = subprocess.Popen(
        [sys.executable, str(MAVPROXY), f"--master=udpin:127.0.0.1:{mp_port}",  # interactive: stdin
         f"--default-modules={MODULES}", "--target-system=1", "--state-basedir", str(tmp_path)],
        stdin=subprocess.PIPE, stdout=mp_log, stderr=subprocess.STDOUT, text=True, cwd=tmp_path,
    )  # fmt: skip
    try:
        watch = Watch()

        def send_mode(name: str) -> None:
            assert mp.stdin is not None
            mp.stdin.write(f"mode {MAVPROXY_NAMES.get(name, name)}\n")
            mp.stdin.flush()

        times = operate(conn, watch, autopilot, send_mode)
    finally:
        mp.terminate()
        mp.communicate(timeout=30)
        mp_log.close()
        err = stop_service(proc)
        conn.close()
    check_tlog(tlog, autopilot, times, watch.texts)
    one_notice_each(watch, tmp_path / "report.json")
    assert err.count("paused:") == watch_count(watch, "paused:"), err[-3000:]
