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
    # the replay plans where the live service did (its loop marks), also where it fell behind and skipped
    # slots: the same plans, each applied where it was
    assert rep["tlog"]["plans_at"] == "marks" and rep["tlog"]["marks_unmatched"] == 0
    assert rep["plans"] == live["plans"] == rep["tlog"]["marks_began"] == rep["tlog"]["marks_applied"]
    # both relays replayed, each with the engagement the live run had (a recorded takeover - or the sim's
    # offboard-loss failsafe under load - pauses that relay in the replay too)
    assert rep["relays"] == live["relays"] == 2
    for sid in ("1", "11"):
        for key in ("engagements", "pauses", "resumes", "mode_lost", "guidance"):
            assert rep["per_relay"][sid][key] == live["per_relay"][sid][key], (sid, key)
    sends = rep["counters"]["would_send_per_relay"]  # ArduPlane: DO_REPOSITION (+ its altitude once); PX4
    assert sends["1"].get("COMMAND_INT", 0) > 100 and sends["1"].get("SET_POSITION_TARGET_GLOBAL_INT", 0) < 5
    assert sends["11"].get("SET_POSITION_TARGET_GLOBAL_INT", 0) > 100 and "COMMAND_INT" not in sends["11"]
    # the k-relay score of the replay is the live run's on the fixes it received (on_fixes), also when the
    # live run fell behind on its plans: the same fixes on the same grid of service time - a fix at a grid
    # point may land either side of it (the replay's timebase, from wall stamps, is within milliseconds)
    fixes, rep_fixes = live["on_fixes"], rep["on_fixes"]
    assert rep_fixes["connected_s"] == rep["connected_s"] and fixes["fixes_dropped"] == 0, rep_fixes
    assert abs(fixes["scored_steps"] - rep_fixes["scored_steps"]) <= 1, (fixes, rep_fixes)
    assert 0.0 < rep["connected_s"] < rep["ideal_s"], rep  # a non-trivial window
    assert rep["connected_s"] == pytest.approx(fixes["connected_s"], abs=STEP_S), (fixes, rep_fixes)
    # each relay's recorded guidance is the replayed one, also when the live run fell behind (its plans
    # late, slots skipped: the marks say where): nearly every target compared (a match must be within 1 s),
    # the median within what a relay flies in that second - a different plan is km away
    agree = rep["guidance_agreement"]["relays"]
    for sid in ("1", "11"):
        assert agree[sid]["compared"] > 0.9 * live["per_relay"][sid]["setpoints_sent"], agree
        assert agree[sid]["median_m"] < MAX_SPEED_MPS * 1.0, agree
    # against the truth: GPS noise and the grid's phase flip the steps where a link sits at the range, and
    # the joint plan holds the relays' own link there for tens of seconds (3,000 +- 70 m for 40 s seen)
    assert 0.0 < live["ratio"] < 1.0 and live["ideal_s"] > live["ideal_one_s"] > 0.0
    assert rep["ideal_one_s"] == pytest.approx(live["ideal_one_s"], abs=3 * STEP_S)
    assert rep["ideal_s"] == pytest.approx(live["ideal_s"], abs=3 * STEP_S)
