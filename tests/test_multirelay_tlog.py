"""A two-relay live run's tlog replayed offline (``companion replay two_relays --tlog FILE``): both relays
replayed by their own drivers on the live service's clock, the guidance recorded for each compared with
the replayed one, each relay's engagement as the live run had it, and the k-relay score.

The run flies at 3 km (not the profile's 50 km) so that the network partitions within its 5 minutes and
the score is not trivially 100 % on both sides."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from service_support import OWN_PORT

from companion.cli import main

pytestmark = pytest.mark.timeout(600)
RANGE = ["--range-km", "3"]
STEP_S = 2.0  # both scores count 2 s steps (the sim's truth period; the replay's grid of fixes)
MAX_SPEED_MPS = 40.0  # the profile's relays


def test_a_two_relay_tlog_replays_both_relays_and_the_k_relay_score(tmp_path: Path) -> None:
    log, live_json, out = tmp_path / "live.tlog", tmp_path / "live.json", tmp_path / "replay.json"
    assert main(["run", "two_relays", "--sim", "--duration", "300", "--speedup", "10", *RANGE,
                 "--tlog", str(log), "--report", str(live_json), "--no-console", *OWN_PORT]) == 0  # fmt: skip
    assert main(["replay", "two_relays", *RANGE, "--tlog", str(log), "--report", str(out), "--no-plots"]) == 0
    live, rep = json.loads(live_json.read_text()), json.loads(out.read_text())
    assert rep["tlog"]["speedup_source"] == "companion" and rep["messages_in"] == live["messages_in"]
    # the replay plans at every slot; a live run that fell behind (load) skipped some, and counted them
    missed = live["counters"]["mission"].get("plan_slots_missed", 0)
    assert rep["plans"] == pytest.approx(live["plans"] + missed, abs=3)
    # both relays replayed, each with the engagement the live run had (a recorded takeover - or the sim's
    # offboard-loss failsafe under load - pauses that relay in the replay too)
    assert rep["relays"] == live["relays"] == 2
    for sid in ("1", "11"):
        for key in ("engagements", "pauses", "resumes", "mode_lost", "guidance"):
            assert rep["per_relay"][sid][key] == live["per_relay"][sid][key], (sid, key)
    sends = rep["counters"]["would_send_per_relay"]  # ArduPlane: DO_REPOSITION (+ its altitude once); PX4
    assert sends["1"].get("COMMAND_INT", 0) > 100 and sends["1"].get("SET_POSITION_TARGET_GLOBAL_INT", 0) < 5
    assert sends["11"].get("SET_POSITION_TARGET_GLOBAL_INT", 0) > 100 and "COMMAND_INT" not in sends["11"]
    health = live["health"]
    if health["episode_count"] > 0:
        # a machine too busy for x10: the live plans came late (17.9 s once, at load 5-9) where the replay
        # plans on time, so the guidance and the score are not the replay's; the service said so, and by
        # how much (the agreement below is measured when it keeps up)
        assert health["max_lag_s"] > 0.0 and live["counters"]["events"] > 0, health
        return
    # each relay's recorded guidance is the replayed one: nearly every target compared (a match must be
    # within 1 s), the median within what a relay flies in that second - a different plan is km away
    agree = rep["guidance_agreement"]["relays"]
    for sid in ("1", "11"):
        assert agree[sid]["compared"] > 0.9 * live["per_relay"][sid]["setpoints_sent"], agree
        assert agree[sid]["median_m"] < MAX_SPEED_MPS * 1.0, agree
    # the k-relay score on the reported fixes is the live one on the truth: each side counts 2 s steps on
    # its own grid (sim truth / fixes with 3 m GPS noise), so each series may differ by a step at its ends
    # and at a partition change
    assert 0.0 < live["ratio"] < 1.0 and live["ideal_s"] > live["ideal_one_s"] > 0.0  # a non-trivial window
    assert rep["ideal_one_s"] == pytest.approx(live["ideal_one_s"], abs=3 * STEP_S)
    assert rep["ideal_s"] == pytest.approx(live["ideal_s"], abs=3 * STEP_S)
    assert rep["connected_s"] == pytest.approx(live["connected_s"], abs=3 * STEP_S)
    # the ratio within the live-vs-offline bar (2 points), or within what one step of each series,
    # in opposite directions, moves it: on this 80-step window that is 2.4 points (seen: 134 / 156 against
    # 132 / 158 s); on a full scenario live and bench agree to the step (README)
    assert abs(rep["ratio"] - live["ratio"]) <= max(0.02, one_step_each(live["connected_s"], live["ideal_s"]))


def one_step_each(connected_s: float, ideal_s: float) -> float:
    """How far one step more of ``connected_s`` and one fewer of ``ideal_s`` (or the reverse) moves the
    ratio, the larger of the two (+ rounding)."""
    r = connected_s / ideal_s
    up = (connected_s + STEP_S) / (ideal_s - STEP_S) - r
    down = r - (connected_s - STEP_S) / (ideal_s + STEP_S)
    return max(up, down) + 1e-9
