"""``companion replay``: offline profile flights (determinism, agreement with the bench, ILP tasking), the
tlog mode (a synthesised log with known geometry, and a log recorded by a short live run), error paths."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from companion.bench.relay import BenchSettings, RunSpec, Task, run_task
from companion.cli import main
from companion.core.frames import FastLocalFrame, GeoPoint, LocalFrame
from companion.mavlink.codec import MavCodec
from companion.mavlink.dialect import mavlink as mav
from companion.mavlink.tlog import TlogWriter
from companion.offline.profile import WALL_CLOCK_FIELDS, ProfileReplay, replay_profile
from companion.offline.tlog import TlogReplay, replay_tlog
from companion.profiles import apply_overrides, load_profile, parse_profile
from companion.service.marks import APPLIED, BEGAN, STALE, loop_mark


def _comparable(report: dict[str, Any]) -> str:
    return json.dumps({k: v for k, v in report.items() if k not in WALL_CLOCK_FIELDS}, sort_keys=True)


# --- profile replay -----------------------------------------------------------------------------------
def test_same_seed_same_report_other_seed_other_noise() -> None:
    p = load_profile("ci")
    a = replay_profile(p, duration_s=240.0)
    b = replay_profile(p, duration_s=240.0)
    assert _comparable(a) == _comparable(b)
    c = replay_profile(p, duration_s=240.0, seed=7)
    assert c["seed"] == 7 and c["estimator"]["rmse_m"] != a["estimator"]["rmse_m"]
    for r in (a, c):
        assert r["duration_s"] == 240.0 and r["connected_s"] is not None and r["ideal_s"] is not None
        assert r["setpoints_sent"] > 0 and r["messages_in"] > 0 and r["plans"] >= 100
        assert r["counters"]["driver"]["state"] == "engaged" and r["counters"]["driver"]["mode_failures"] == 0


def test_replay_agrees_with_bench_relay() -> None:
    """Chapter 5 scenario 0, centre-of-mass baseline (the thesis's 79-89 % regime), 50 km multi-hop."""
    over = {"radio.range_km": 50.0, "planner.algorithm": "center_of_mass"}
    p = apply_overrides(load_profile("thesis_relay"), over)
    rep = replay_profile(p)
    bench = run_task(Task(0, 50.0, "multi", (RunSpec("center_of_mass", 0),), BenchSettings()))[0]
    assert rep["duration_s"] == pytest.approx(10260.0)
    assert abs(rep["ideal_s"] - bench["ideal_s"]) <= 4.0  # same tracks, same scoring grid
    assert 0.5 < bench["ratio"] < 0.99  # a regime where the planner matters
    assert abs(rep["ratio"] - bench["ratio"]) <= 0.02, (rep["ratio"], bench["ratio"])


class NearestTargetTasker:
    """A stand-in for the ILP tasker: tracker i -> target i (both sorted by x), to exercise the wiring."""

    def __init__(self) -> None:
        self.calls = 0

    def assign(self, t_s: float, targets_m: np.ndarray, trackers_m: np.ndarray) -> Any:
        self.calls += 1
        order = np.argsort(targets_m[:, 0])

        class _A:
            waypoints_m = targets_m[order][: len(trackers_m)]
            status = "Optimal"
            covered_targets = len(trackers_m)

        return _A()


def _tasking_profile() -> Any:
    return parse_profile({
        "name": "tasking-test", "origin": {"lat_deg": 47.0, "lon_deg": 8.0},
        "radio": {"range_km": 30.0, "mode": "multi"}, "ilp": {"enabled": True, "update_period_s": 60.0},
        "vehicles": [
            {"sysid": 1, "role": "relay", "start": {"x_m": 0.0, "y_m": 0.0, "alt_m": 1000.0}},
            {"sysid": 2, "role": "tracker", "start": {"x_m": -500.0, "y_m": 0.0, "alt_m": 1000.0}},
            {"sysid": 3, "role": "tracker", "start": {"x_m": 500.0, "y_m": 0.0, "alt_m": 1000.0}},
            {"sysid": 10, "role": "target", "kind": "ground", "min_speed_mps": 0.0,
             "start": {"x_m": -8000.0, "y_m": 3000.0, "alt_m": 0.0}},
            {"sysid": 11, "role": "target", "kind": "ground", "min_speed_mps": 0.0,
             "start": {"x_m": 8000.0, "y_m": -3000.0, "alt_m": 0.0}},
        ],
        "sim": {"duration_s": 900.0},
    })  # fmt: skip


def test_tasked_trackers_fly_to_their_waypoints() -> None:
    tasker = NearestTargetTasker()
    r = ProfileReplay(_tasking_profile(), tasker=tasker)
    r.run()
    rep = r.report()
    assert tasker.calls == 16  # every 60 s of 900 s, t = 0 included
    assert rep["counters"]["tasking"]["waypoints_accepted"] == 2 * tasker.calls
    assert rep["counters"]["tasking"]["targets_watched"] == 2 * tasker.calls  # summed over the solves
    for sysid, goal in ((2, (-8000.0, 3000.0)), (3, (8000.0, -3000.0))):
        tr = r.sim.by_sysid(sysid).vehicle.truth()
        assert math.dist((tr.x_m, tr.y_m), goal) < 1500.0  # arrived and loitering around the waypoint
    assert rep["ratio"] == pytest.approx(1.0)  # 17 km apart at 30 km range: the relay keeps them connected


def test_fast_frame_matches_pymap3d() -> None:
    o = GeoPoint(47.397742, 8.545594, 488.0)
    ref, fast = LocalFrame(o), FastLocalFrame(o)
    rng = np.random.default_rng(3)
    for e, n, u in zip(rng.uniform(-1e6, 1e6, 200), rng.uniform(-1e6, 1e6, 200), rng.uniform(-100, 2e4, 200),
                       strict=True):  # fmt: skip
        a = [float(x) for x in ref.to_geodetic(float(e), float(n), float(u))]
        b = [float(x) for x in fast.to_geodetic(float(e), float(n), float(u))]
        assert abs(a[0] - b[0]) < 1e-10 and abs(a[1] - b[1]) < 1e-10 and abs(a[2] - b[2]) < 1e-5
        back = [float(x) for x in fast.to_enu(*b)]
        assert max(abs(back[0] - e), abs(back[1] - n), abs(back[2] - u)) < 1e-5
    arr = fast.to_geodetic(np.array([1.0, 2.0]), np.array([3.0, 4.0]))  # arrays go to pymap3d
    assert arr[0].shape == (2,)


# --- tlog replay --------------------------------------------------------------------------------------
ORIGIN = (47.397742, 8.545594, 488.0)  # the ci profile's
T0_UNIX = 1.7e9


def synthesise_tlog(path: Path, *, duration_s: float = 1000.0, speedup: float = 10.0,
                    silent: range = range(0), marks: dict[int, list[tuple[int, float]]] | None = None,
                    ) -> dict[str, int]:  # fmt: skip
    """A ci-profile fleet on known geometry: relay 1 still at the origin, trackers 2 and 3 at (-+10 km, 0),
    tracker 4 flying north from (0, 0) at 100 m/s; plus the companion's own HEARTBEAT and guidance. Nothing
    in the seconds ``silent``; ``marks``: second -> loop marks (kind, service s) logged after its records."""
    frame = LocalFrame(GeoPoint(*ORIGIN))
    codecs = {s: MavCodec(s, 1) for s in (1, 2, 3, 4)}
    own = MavCodec(1, 191)
    boot = {1: 12.0, 2: 3.0, 3: 40.0, 4: 7.5}  # each vehicle booted at its own time
    counts = {"vehicle": 0, "own_guidance": 0}
    with TlogWriter(path) as w:
        for k in range(int(duration_s) + 1):
            t = float(k)
            wall = T0_UNIX + t / speedup
            for kind, t_s in (marks or {}).get(k, []):
                w.write(own.encode(loop_mark(kind, t_s)), wall + 3e-4)
            if k in silent:
                continue
            for s, codec in codecs.items():
                x, y, vy = {1: (0.0, 0.0, 0.0), 2: (-10e3, 0.0, 0.0), 3: (10e3, 0.0, 0.0),
                            4: (0.0, 100.0 * t, 100.0)}[s]  # fmt: skip
                lat, lon, alt = (float(v) for v in frame.to_geodetic(x, y, 1000.0))
                hb = mav.MAVLink_heartbeat_message(
                    mav.MAV_TYPE_FIXED_WING, mav.MAV_AUTOPILOT_ARDUPILOTMEGA,
                    mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 15, 4, 3)  # fmt: skip
                gpi = mav.MAVLink_global_position_int_message(
                    int((t + boot[s]) * 1000), round(lat * 1e7), round(lon * 1e7), round(alt * 1000),
                    1_000_000, int(vy * 100), 0, 0, 0 if vy else 9000)  # fmt: skip
                w.write(codec.encode(hb), wall)
                w.write(codec.encode(gpi), wall + 1e-4)
                counts["vehicle"] += 2
            own_hb = mav.MAVLink_heartbeat_message(
                mav.MAV_TYPE_ONBOARD_CONTROLLER, mav.MAV_AUTOPILOT_INVALID, 0, 0, 4, 3)  # fmt: skip
            w.write(own.encode(own_hb), wall)
            rep = mav.MAVLink_command_int_message(
                1, 1, 6, mav.MAV_CMD_DO_REPOSITION, 0, 0, -1, 0, 0, 0,
                round(ORIGIN[0] * 1e7), round(ORIGIN[1] * 1e7), 1000.0)  # fmt: skip
            w.write(own.encode(rep), wall + 2e-4)
            counts["own_guidance"] += 1
    return counts


def test_tlog_replay_of_known_geometry(tmp_path: Path) -> None:
    log = tmp_path / "synthetic.tlog"
    counts = synthesise_tlog(log)
    rep = replay_tlog(load_profile("ci"), log, report_path=str(tmp_path / "r.json"), plots=False)
    assert rep["tlog"]["speedup"] == pytest.approx(10.0, rel=1e-3)
    assert rep["tlog"]["speedup_source"] == "inferred"
    assert rep["tlog"]["truncated"] is False and rep["truth_known"] is False
    assert rep["messages_in"] == counts["vehicle"]  # the companion's own records are not fed back
    assert rep["counters"]["recorded"]["guidance_to_relay"] == counts["own_guidance"]
    # multi-hop at 50 km: connected while tracker 4 is within 50 km of the relay (t <= 500 s); an ideal
    # relay keeps it connected while some point is within 50 km of tracker 4 and of tracker 2/3 (t <= 989.9 s)
    assert rep["connected_s"] == pytest.approx(500.0, abs=4.0)
    assert rep["ideal_s"] == pytest.approx(990.0, abs=6.0)
    assert rep["setpoints_sent"] > 1000 and rep["counters"]["would_send"]["COMMAND_INT"] > 1000
    assert rep["counters"]["ingest"]["positions"] == counts["vehicle"] // 2
    assert json.loads((tmp_path / "r.json").read_text())["ratio"] == pytest.approx(rep["ratio"])
    # the speed-up can be given instead; a wrong one is visible in the duration
    slow = replay_tlog(load_profile("ci"), log, speedup=1.0, plots=False)
    assert slow["duration_s"] == pytest.approx(100.0, abs=1.0) and slow["tlog"]["speedup_source"] == "given"


def _spied_replay(log: Path) -> tuple[list[float], list[float], dict[str, Any]]:
    """The ci replay of ``log``: the times it planned at, the times it handed plans to the relay's driver,
    its report."""
    r = TlogReplay(load_profile("ci"), log)
    assert r.driver is not None
    began: list[float] = []
    applied: list[float] = []
    begin, update = r.mission.begin_plan, r.driver.update_plan

    def spy_begin(t_s: float, **kw: Any) -> Any:
        began.append(t_s)
        return begin(t_s, **kw)

    def spy_update(path: Any, t_s: float) -> None:
        applied.append(t_s)
        update(path, t_s)

    r.mission.begin_plan = spy_begin  # type: ignore[method-assign]
    r.driver.update_plan = spy_update  # type: ignore[method-assign]
    r.run()
    return began, applied, r.report(plots=False)


def test_a_log_with_marks_is_planned_and_found_stale_where_they_say(tmp_path: Path) -> None:
    """The recording service's loop marks, not the replay's grids: a plan at each ``began`` mark's time
    (10.05 s, then 25.5 s - off the 2 s grid), handed to the relay's driver at its ``applied`` mark (at once;
    one second later, as from a worker); no other plan. A silence of 20 s finds nobody stale without a
    ``stale`` mark (the live loop never checked during it); with one, at the mark."""
    marks = {10: [(BEGAN, 10.05), (APPLIED, 10.05)], 25: [(BEGAN, 25.5)], 26: [(APPLIED, 26.5)]}
    runs = {}
    for name, extra in (("no stale mark", {}), ("stale mark", {55: [(STALE, 55.0)]})):
        log = tmp_path / f"{name}.tlog"
        synthesise_tlog(log, duration_s=80.0, silent=range(40, 60), marks={**marks, **extra})
        began, applied, runs[name] = _spied_replay(log)
        assert began == [10.05, 25.5] and applied == [10.05, 26.5], name
    for rep in runs.values():
        assert rep["plans"] == 2 and rep["tlog"]["plans_at"] == "marks", rep["tlog"]
        assert rep["tlog"]["marks_unmatched"] == 0
    assert runs["no stale mark"]["counters"]["fleet"].get("stale", 0) == 0
    assert runs["stale mark"]["counters"]["fleet"]["stale"] == 4 and runs["stale mark"]["tlog"]["marks"] == 5
    # the same log without marks: plans and stale checks on the replay's own grids, as before
    plain = tmp_path / "plain.tlog"
    synthesise_tlog(plain, duration_s=80.0, silent=range(40, 60))
    rep = replay_tlog(load_profile("ci"), plain, plots=False)
    assert rep["tlog"]["plans_at"] == "grid" and rep["plans"] > 30 and rep["counters"]["fleet"]["stale"] == 4


def test_tlog_recorded_by_a_live_run(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    log, live_json, out = tmp_path / "live.tlog", tmp_path / "live.json", tmp_path / "replay.json"
    assert main(["run", "ci", "--sim", "--duration", "120", "--speedup", "25", "--tlog", str(log),
                 "--report", str(live_json), "--no-console"]) == 0  # fmt: skip
    assert main(["replay", "ci", "--tlog", str(log), "--report", str(out), "--no-plots"]) == 0
    live, rep = json.loads(live_json.read_text()), json.loads(out.read_text())
    # the companion's SYSTEM_TIME in the log: the replay runs on the live service's own clock ...
    assert rep["tlog"]["speedup_source"] == "companion"
    assert rep["tlog"]["speedup"] == pytest.approx(25.0, rel=0.05)
    assert rep["messages_in"] == live["messages_in"]  # every message the service received, replayed
    # ... and plans where the live service did (its loop marks): the same plans, at the same fixes, so its
    # guidance is the live guidance (median 0.2 m measured; a replay on its own time axis, phase-shifted
    # by the start-up, disagreed by 0.2-72 m)
    assert rep["tlog"]["plans_at"] == "marks" and rep["plans"] == live["plans"] == rep["tlog"]["marks_began"]
    agree = rep["guidance_agreement"]
    assert agree["compared"] > 0.9 * live["setpoints_sent"] and agree["median_m"] < 5.0
    assert rep["duration_s"] == pytest.approx(live["duration_s"], abs=15.0)
    assert rep["connected_s"] is not None and rep["connected_s"] > 100.0
    assert "guidance vs recorded" in capsys.readouterr().out


# --- error paths --------------------------------------------------------------------------------------
def _fails(argv: list[str], capsys: pytest.CaptureFixture[str], needle: str) -> None:
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse's own errors (bad choice) exit 2 from the parser
        code = int(exc.code or 0)
    assert code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err and needle in err, err


def test_bad_profile_one_line_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\norigin: {lat_deg: 47, lon_deg: 8}\nradio: {range_km: -5}\nvehicles: []\n")
    _fails(["replay", str(bad)], capsys, "radio.range_km")
    _fails(["replay", str(tmp_path / "missing.yaml")], capsys, "cannot read profile")
    (tmp_path / "yaml.yaml").write_text("name: [unclosed\n")
    _fails(["replay", str(tmp_path / "yaml.yaml")], capsys, "not valid YAML")


@pytest.mark.parametrize(("flags", "needle"), [
    (["--speedup", "5"], "--speedup"), (["--duration", "0"], "--duration"),
    (["--algorithm", "nope"], "algorithm"), (["--trackers", "a,b"], "--trackers"),
    (["--origin", "47"], "--origin"), (["--mode", "triple"], "invalid choice"),
])  # fmt: skip
def test_bad_flags_one_line_exit_2(flags: list[str], needle: str, capsys: pytest.CaptureFixture[str]) -> None:
    _fails(["replay", "ci", *flags], capsys, needle)


def test_bad_tlogs_one_line_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    _fails(["replay", "ci", "--tlog", str(tmp_path / "none.tlog")], capsys, "no such tlog file")
    garbage = tmp_path / "garbage.tlog"
    garbage.write_bytes(np.random.default_rng(0).integers(0, 256, 5000, dtype=np.uint8).tobytes())
    _fails(["replay", "ci", "--tlog", str(garbage)], capsys, "not a usable tlog")
    good = tmp_path / "good.tlog"
    synthesise_tlog(good, duration_s=20.0)
    head = tmp_path / "head.tlog"
    head.write_bytes(good.read_bytes()[:10])
    _fails(["replay", "ci", "--tlog", str(head)], capsys, "ends inside its first record")
    gcs_only = tmp_path / "gcs.tlog"
    with TlogWriter(gcs_only) as w:
        gcs = MavCodec(255, 190)
        for k in range(5):
            hb = mav.MAVLink_heartbeat_message(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 4, 3)
            w.write(gcs.encode(hb), T0_UNIX + k)
    _fails(["replay", "ci", "--tlog", str(gcs_only)], capsys, "no usable GLOBAL_POSITION_INT")


def test_truncated_tlog_is_replayed_up_to_the_cut(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    good = tmp_path / "good.tlog"
    synthesise_tlog(good, duration_s=300.0)
    cut = tmp_path / "cut.tlog"
    cut.write_bytes(good.read_bytes()[:-7])  # a crash mid-write
    out = tmp_path / "cut.json"
    assert main(["replay", "ci", "--tlog", str(cut), "--report", str(out), "--no-plots", "--quiet"]) == 0
    assert "ends inside a record" in capsys.readouterr().err
    rep = json.loads(out.read_text())
    assert rep["tlog"]["truncated"] is True and rep["duration_s"] == pytest.approx(300.0, abs=1.0)


def test_cli_overrides_reach_the_report(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "o.json"
    assert main(["replay", "ci", "--duration", "60", "--range-km", "80", "--mode", "single", "--algorithm",
                 "single_hop", "--seed", "3", "--origin", "46.5,7.5", "--report", str(out)]) == 0  # fmt: skip
    rep = json.loads(out.read_text())
    assert (rep["range_km"], rep["mode"], rep["algorithm"], rep["seed"]) == (80.0, "single", "single_hop", 3)
    assert rep["duration_s"] == pytest.approx(60.0) and len(rep["files"]["plots"]) == 2
    assert "vehicle s per wall s" in capsys.readouterr().out
