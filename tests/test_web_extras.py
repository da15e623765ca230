"""The operator page's own Bus topics and its bounded state (no browser)."""

from __future__ import annotations

import math
from pathlib import Path

from companion.web.extras import TruthScorer, TruthTail
from companion.web.state import LiveState

HEADER = "t_s,vehicle,x_m,y_m,up_m,vx_mps,vy_mps,vz_mps,speed_mps,heading_deg,sysid,role,mode,armed\n"


def _row(t: float, sysid: int, role: str, x: float, y: float) -> str:
    return f"{t:.3f},{role}-{sysid},{x:.3f},{y:.3f},50,0,0,0,0,0,{sysid},{role},GUIDED,1\n"


def test_truth_tail_returns_only_complete_steps_across_partial_writes(tmp_path: Path) -> None:
    path = tmp_path / "truth.csv"
    tail = TruthTail(path)
    assert tail.poll() == []  # no file yet
    step0 = _row(0, 1, "relay", 0, 0) + _row(0, 2, "tracker", 100, 0)
    step1 = _row(2, 1, "relay", 10, 0) + _row(2, 2, "tracker", 5000, 0)
    path.write_text(HEADER + step0 + step1[:20])  # the writer stopped mid-line
    assert tail.poll() == []  # step 0 is not known to be complete until step 2 starts
    with path.open("a") as fh:
        fh.write(step1[20:] + _row(4, 1, "relay", 20, 0)[:5])
    steps = tail.poll()
    assert steps == [(0.0, {1: (0.0, 0.0), 2: (100.0, 0.0)})]
    with path.open("a") as fh:
        fh.write(_row(4, 1, "relay", 20, 0)[5:] + "garbage,row\n")
    assert [t for t, _ in tail.poll()] == [2.0]
    assert tail.bad_rows == 1


def test_truth_scorer_follows_the_bench_rules() -> None:
    sc = TruthScorer(3000.0, "single", trackers=[2, 3], relay=1)
    near = {1: (0.0, 0.0), 2: (1000.0, 0.0), 3: (-1000.0, 0.0)}
    relay_away = {1: (8000.0, 0.0), 2: (1000.0, 0.0), 3: (-1000.0, 0.0)}  # ideal yes, connected no
    apart = {1: (0.0, 0.0), 2: (5000.0, 0.0), 3: (-5000.0, 0.0)}  # 10 km apart: no relay can connect
    assert sc.step(0.0, near) is None  # a step is scored once the next one starts
    s = sc.step(2.0, relay_away)
    assert s is not None and s["connected"] and s["ideal"] and s["ratio"] == 1.0 and s["t_s"] == 0.0
    s = sc.step(4.0, apart)
    assert s is not None and not s["connected"] and s["ideal"]
    assert (s["connected_s"], s["ideal_s"], s["ratio"]) == (2.0, 4.0, 0.5)
    s = sc.step(6.0, near)
    assert s is not None and not s["ideal"] and s["ideal_s"] == 4.0  # an impossible step does not count
    assert sc.step(7.0, {1: (0.0, 0.0)}) is None  # a tracker missing: not scored


def test_live_state_is_bounded_and_latest_wins() -> None:
    st = LiveState(trail_points=5, trail_period_s=1.0, timeline_points=32, max_events=3)
    for k in range(1000):
        t = float(k)
        st.feed("network", {"t_s": t, "probability": math.nan if k == 3 else 0.5, "connected": k % 2 == 0})
        st.feed("vehicle/2/estimate", {"t_s": t, "sysid": 2, "role": "tracker", "x_m": t, "y_m": 0.0})
        st.feed("service/event", {"t_s": t, "severity": "INFO", "text": f"e{k}"})
    st.feed("vehicle/2/state", {"sysid": 2, "role": "tracker"})
    st.feed("vehicle/x/estimate", {"t_s": 0.0})
    st.feed("something/else", {})
    snap = st.snapshot(1.0)
    assert snap["network"]["t_s"] == 999.0  # latest wins
    est = snap["timeline"]["estimated"]
    assert 16 <= len(est["t_s"]) < 32 and est["t_s"][0] == 0.0 and est["t_s"][-1] > 900  # whole run, thinned
    assert None in est["probability"] or 3.0 not in est["t_s"]  # NaN never reaches the page
    (v,) = snap["vehicles"]
    assert v["role"] == "tracker" and v["trail"] == [(995.0, 0.0), (996.0, 0.0), (997.0, 0.0),
                                                     (998.0, 0.0), (999.0, 0.0)]  # fmt: skip
    assert [e["text"] for e in snap["events"]] == ["e997", "e998", "e999"]
    assert st.ignored == 2
