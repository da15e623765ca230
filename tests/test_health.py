"""Honest under load: the health monitor's episodes and clock check, and the one scheduler."""

from __future__ import annotations

import asyncio
import json
import subprocess
import sys
from pathlib import Path

from conftest import free_udp_port

from companion.clock import ManualClock
from companion.service.health import Health, HealthConfig
from companion.service.host import Schedule


def monitor(speedup: float = 1.0) -> tuple[Health, list[tuple[str, str]], list[bool]]:
    said: list[tuple[str, str]] = []
    shed: list[bool] = []
    h = Health(speedup, lambda text, level: said.append((level, text)), shed=shed.append,
               config=HealthConfig(lag_warn_s=2.0, lag_warn_wall_s=0.5, clear_ticks=3,
                                   clear_wall_s=1.0))  # fmt: skip
    return h, said, shed


def test_one_warning_per_episode_and_one_notice_when_caught_up() -> None:
    h, said, shed = monitor()
    h.update(1.0, 0.1, 0, 0)
    assert not said and not h.behind
    h.update(2.0, 4.2, 3, 1)  # 4.2 s late, 3 slots missed
    for t in range(3, 10):  # still behind: no more warnings
        h.update(float(t), 3.0, 10 + t, 1)
    assert [lvl for lvl, _ in said] == ["warning"] and "4.2 s" in said[0][1] and h.behind
    for t in range(10, 13):  # three calm ticks
        h.update(float(t), 0.05, 19, 1)
    assert [lvl for lvl, _ in said] == ["warning", "notice"] and not h.behind
    assert shed == [True, False]
    ep = h.as_dict()["episodes"][0]
    assert ep["start_s"] == 2.0 and ep["end_s"] == 12.0 and ep["max_lag_s"] == 4.2
    assert ep["plan_slots_missed"] == 19 and h.as_dict()["episode_count"] == 1


def test_a_large_speedup_turns_no_hiccup_into_an_alarm() -> None:
    h, said, _ = monitor(speedup=90.0)
    h.update(1.0, 30.0, 0, 0)  # 30 vehicle s = 0.33 wall s at x90: a scheduling hiccup
    assert not said
    h.update(2.0, 90.0, 0, 0)  # a whole wall second late
    assert said and said[0][0] == "warning"


def test_missed_slots_alone_start_an_episode() -> None:
    h, said, _ = monitor()
    h.update(1.0, 0.0, 2, 0)
    assert h.behind and said[0][0] == "warning"


def test_a_vehicle_clock_at_another_speedup_is_said_once() -> None:
    h, said, _ = monitor(speedup=1.0)
    h.clock_rate(0.0, {2: 100.0, 3: 50.0})
    h.clock_rate(4.0, {2: 460.0, 3: 410.0})  # under the 5 s window: no verdict yet
    assert not said
    h.clock_rate(10.0, {2: 1000.0, 3: 950.0})  # x90
    h.clock_rate(20.0, {2: 1900.0, 3: 1850.0})
    assert len(said) == 1 and "x90" in said[0][1] and "--speedup 90" in said[0][1]
    assert h.as_dict()["clock_rate_mismatch"] == 90.0


def test_matching_clocks_and_reboots_say_nothing() -> None:
    h, said, _ = monitor(speedup=25.0)
    h.clock_rate(0.0, {2: 100.0})
    h.clock_rate(6.0, {2: 5.0})  # rebooted: its clock starts again
    h.clock_rate(16.0, {2: 5.0 + 25.0 * 10.0 * 1.1})  # x27.5: within tolerance
    assert not said and h.clock_mismatch is None


def test_schedule_replays_every_slot_in_time_order_and_counts_a_failing_job() -> None:
    sched = Schedule()
    calls: list[tuple[str, float]] = []
    sched.every(1.0, lambda t: calls.append(("a", t)), "a")
    sched.every(1.5, lambda t: calls.append(("b", t)), "b")

    def bad(_t: float) -> None:
        raise RuntimeError("boom")

    sched.every(2.0, bad, "bad")
    sched.start(0.5)
    sched.until(3.0)
    assert calls == [("a", 1.0), ("b", 1.5), ("a", 2.0), ("a", 3.0), ("b", 3.0)]
    assert sched.counts["task_errors"] == 1  # slot 2.0 (the slot at 0 is before the start)


def test_schedule_live_loop_skips_missed_slots_and_reports_lateness() -> None:
    async def main() -> tuple[list[float], Schedule]:
        clock = ManualClock()
        sched = Schedule()
        seen: list[float] = []
        sched.every(1.0, seen.append, "tick")
        task = asyncio.create_task(sched.run(clock))
        for _ in range(3):
            await asyncio.sleep(0)
            clock.advance(1.0)
        await asyncio.sleep(0)
        clock.advance(5.5)  # the loop stalls 5.5 s: the slots in between are skipped, not made up
        for _ in range(3):
            await asyncio.sleep(0)
        task.cancel()
        return seen, sched

    seen, sched = asyncio.run(main())
    assert seen[:4] == [0.0, 1.0, 2.0, 3.0] and seen[4] == 8.5
    assert sched.counts["slots_skipped"] >= 4
    assert sched.take_late() == 4.5 and sched.take_late() == 0.0  # slot 4 ran at 8.5


def test_guidance_under_2_hz_is_falling_behind() -> None:
    h, said, _ = monitor()
    h.update(1.0, 0.0, 0, 0, guidance_hz=4.0)
    assert not said
    h.update(2.0, 0.0, 0, 0, guidance_hz=1.6)
    assert h.behind and "guidance 1.6 Hz" in said[0][1] and h.as_dict()["min_guidance_hz"] == 1.6


def test_two_terminals_at_different_speedups_are_reported(tmp_path: Path) -> None:
    """The README's two-terminal set-up done wrong: the sim at x50, service told x5: said."""
    port = free_udp_port()
    run = subprocess.Popen(
        [sys.executable, "-m", "companion", "run", "ci", "--mavlink", f"udpin:127.0.0.1:{port}",
         "--speedup", "5", "--duration", "60", "--no-console", "--report", str(tmp_path / "r.json")],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    sim = subprocess.Popen(
        [sys.executable, "-m", "companion", "sim", "ci", "--connect", f"udpout:127.0.0.1:{port}",
         "--speedup", "50", "--duration", "1200"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    try:
        _, err = run.communicate(timeout=240)
    finally:
        sim.terminate()
        sim.wait(timeout=30)
    assert run.returncode == 0, err[-2000:]
    assert "clocks run x" in err and "the service was told x5" in err and "--speedup" in err, err[-3000:]
    rate = json.loads((tmp_path / "r.json").read_text())["health"]["clock_rate_mismatch"]
    assert 30.0 < rate < 70.0  # x50 nominal; a loaded machine slows the sim, never to the service's x5
