"""Two relays live, end to end: ``companion run two_relays --sim`` over loopback UDP (six sim trackers, an
ArduPlane relay and a PX4 multicopter relay, each its own system id and socket), with a pymavlink ground
station on ``--gcs``.

Both relays are engaged and guided from the joint plan; the operator takes relay 1 (LOITER); from the
HEARTBEAT that shows it (plus a 1 s grace) the companion sends relay 1 nothing, while relay 11 keeps being
guided - checked in the companion's tlog on the relays' own clocks. The report scores the run with the
k-relay network against the ideal two-relay bound and gives each relay's engagement and guidance.
"""

from __future__ import annotations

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
from service_support import OWN_PORT, free_udp_port

from companion.mavlink.dialect import mavlink as mav

pytestmark = pytest.mark.timeout(900)
A, B = 1, 11  # relay 1: ArduPlane (LOITER = 12); relay 11: PX4 multicopter
LOITER = 12
GRACE_S = 1.0
AFTER_S = 120.0  # relay seconds watched after the takeover
# x5, not the profile's x20: PX4's offboard-loss failsafe (COM_OF_LOSS_T = 1 s of vehicle time) is 50 ms of
# wall time at x20. A joint plan no longer holds the service's event loop (companion.service.plan_runner
# computes it on a worker thread while the setpoint streams go on: tests/test_plan_runner.py), but any other
# stall of the service or the sim child over 50 ms of wall time (scheduling on a loaded 2-core machine)
# would still make the sim's PX4 relay fall back to HOLD and relay 11 be paused by the rules; x5 needs a
# 200 ms stall for that. Not yet tried at x20 on an idle machine (the shared one was saturated when the
# worker thread came in, 2026-12-23)
SPEEDUP = 5.0
# The run ends soon after the watched window (engaged at ~2 s, taken at ~40 s, watched to ~160 s of service
# time): the report's per-relay counters then cover what the GCS link watched; a longer run only adds
# exposure to the offboard-loss failsafe above.
DURATION_S = 300.0
GUIDANCE_TYPES = {
    "COMMAND_INT", "COMMAND_LONG", "SET_POSITION_TARGET_GLOBAL_INT", "MISSION_ITEM_INT", "SET_MODE",
}  # fmt: skip


@dataclass
class Watch:
    """What the GCS link shows: each relay's clock and mode, the companion's notices."""

    clock_s: dict[int, float] = field(default_factory=lambda: {A: 0.0, B: 0.0})
    mode: dict[int, int] = field(default_factory=lambda: {A: -1, B: -1})
    texts: list[str] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def feed(self, m: Any) -> None:
        src, t = (m.get_srcSystem(), m.get_srcComponent()), m.get_type()
        with self.lock:
            if src[0] in self.clock_s and src[1] == 1:
                if hasattr(m, "time_boot_ms"):
                    self.clock_s[src[0]] = max(self.clock_s[src[0]], m.time_boot_ms / 1000.0)
                elif t == "HEARTBEAT":
                    self.mode[src[0]] = m.custom_mode
            elif t == "STATUSTEXT" and src[1] == 191:
                self.texts.append(m.text)

    def engaged(self, sysid: int) -> bool:
        with self.lock:
            return any(x.startswith(f"Relay {sysid} engaged") for x in self.texts)


def _pump(conn: Any, watch: Watch, wall_s: float) -> None:
    end = time.monotonic() + wall_s
    while time.monotonic() < end:
        m = conn.recv_match(blocking=True, timeout=0.05)
        if m is not None:
            watch.feed(m)


def _wait(conn: Any, watch: Watch, what: str, pred: Any, limit: float, proc: Any = None) -> None:
    while not pred():
        assert time.monotonic() < limit, f"{what} never happened: {watch.texts[-10:]}"
        if proc is not None and proc.poll() is not None:  # the run ended (or died) before it happened
            _out, err = proc.communicate()
            raise AssertionError(f"{what} never happened: the run exited {proc.returncode}: {err[-3000:]}")
        _pump(conn, watch, 0.05)


def _tlog_guidance(tlog: Path) -> dict[int, list[float]]:
    """Per relay: its own clock (time_boot_ms of its last message) at each guidance message sent to it."""
    log = mavutil.mavlink_connection(str(tlog))
    clock = {A: 0.0, B: 0.0}
    sent: dict[int, list[float]] = {A: [], B: []}
    while (m := log.recv_match()) is not None:
        src, t = (m.get_srcSystem(), m.get_srcComponent()), m.get_type()
        if src[0] in clock and src[1] == 1 and hasattr(m, "time_boot_ms"):
            clock[src[0]] = max(clock[src[0]], m.time_boot_ms / 1000.0)
        elif src[1] == 191 and t in GUIDANCE_TYPES and getattr(m, "target_system", 0) in sent:
            sent[m.target_system].append(clock[m.target_system])
    return sent


def test_two_sim_relays_both_guided_and_an_operator_takes_one(tmp_path: Path) -> None:
    port = free_udp_port()
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255, source_component=190)
    tlog, report = tmp_path / "run.tlog", tmp_path / "report.json"
    cmd = [sys.executable, "-m", "companion", "run", "two_relays", "--sim", "--speedup", str(SPEEDUP),
           "--duration", str(DURATION_S), "--gcs", f"udpout:127.0.0.1:{port}", "--tlog", str(tlog),
           "--no-console", "--report", str(report), *OWN_PORT]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    watch = Watch()
    try:
        limit = time.monotonic() + 600.0
        _wait(conn, watch, "both relays engaged", lambda: watch.engaged(A) and watch.engaged(B), limit, proc)
        start = watch.clock_s[A]
        _wait(conn, watch, "30 s of guided flight", lambda: watch.clock_s[A] >= start + 30.0, limit, proc)
        while watch.mode[A] != LOITER:  # a GCS sends again a command that did not take, as ground stations do
            flag = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            conn.mav.command_long_send(A, 1, mav.MAV_CMD_DO_SET_MODE, 0, flag, LOITER, 0, 0, 0, 0, 0)
            sent_s = watch.clock_s[A]
            back = lambda s=sent_s: watch.mode[A] == LOITER or watch.clock_s[A] > s + 5.0  # noqa: E731
            _wait(conn, watch, "relay 1 in LOITER", back, limit, proc)
        taken = {A: watch.clock_s[A], B: watch.clock_s[B]}
        _wait(conn, watch, f"{AFTER_S:g} s after the takeover",
              lambda: watch.clock_s[B] >= taken[B] + AFTER_S, limit, proc)  # fmt: skip
        while proc.poll() is None:  # the run ends at --duration and writes its report; watch to its end
            assert time.monotonic() < limit + 300.0, "the run did not end at --duration"
            _pump(conn, watch, 0.2)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.terminate()
            proc.communicate(timeout=60)
        conn.close()
    assert proc.returncode == 0, err[-3000:]
    assert any(x.startswith("Relay 1 paused") for x in watch.texts), watch.texts
    assert not any(x.startswith("Relay 11 paused") for x in watch.texts), watch.texts
    sent = _tlog_guidance(tlog)
    before = [s for s in sent[A] if s < taken[A]]
    assert len(before) > 50, "relay 1 was not guided before the takeover"
    late = [s for s in sent[A] if s >= taken[A] + GRACE_S]
    assert not late, f"relay 1 got {len(late)} guidance messages after the operator took it: {late[:3]}"
    b_after = [s for s in sent[B] if taken[B] + GRACE_S <= s <= taken[B] + AFTER_S]
    assert len(b_after) >= 2.0 * AFTER_S, f"relay 11 was not kept guided: {len(b_after)} messages"
    rep = json.loads(report.read_text())
    assert rep["relays"] == 2 and rep["truth_known"]
    assert isinstance(rep["ratio"], float) and 0.0 < rep["ratio"] <= 1.0 + 1e-9
    assert rep["ideal_s"] >= rep["ideal_one_s"] > 0 and rep["ideal_lower_s"] <= rep["ideal_s"]
    per = rep["per_relay"]
    # after the run every driver has stopped; what happened on the way is in the counters
    assert per["1"]["state"] == per["11"]["state"] == "stopped", per
    assert per["1"]["pauses"] >= 1 and per["1"]["engagements"] >= 1 and per["1"]["resumes"] == 0, per
    assert per["11"]["pauses"] == 0 and per["11"]["mode_lost"] == 0 and per["11"]["engagements"] == 1, per
    assert min(per["1"]["setpoints_sent"], per["11"]["setpoints_sent"]) > 50
    assert rep["setpoints_sent"] == per["1"]["setpoints_sent"] + per["11"]["setpoints_sent"]
    assert rep["counters"]["mission"]["plans"] > 0 and rep["plans"] == rep["counters"]["mission"]["plans"]
