"""Profiles with several relays (issue 14, the live system): what a k-relay profile is, the engine and
drivers it maps to, and its bad input - one line naming the key, exit 2."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from conftest import assert_usage_error

from companion.core.multirelay.engine import MultiRelayEngine
from companion.errors import ProfileError
from companion.profiles import load_profile, parse_profile
from companion.settings import make_engine, relay_sysids

BASE = {"name": "k", "origin": {"lat_deg": 47.0, "lon_deg": 8.0}}
TWO = [{"sysid": 1, "role": "relay"}, {"sysid": 5, "role": "relay", "kind": "multirotor",
                                       "autopilot": "px4"}, {"sysid": 2, "role": "tracker"}]  # fmt: skip


def _profile(**extra: object) -> dict[str, object]:
    return {**BASE, "vehicles": TWO, "planner": {"algorithm": "joint"}, **extra}


def test_the_two_relay_profile_replays_the_benchs_six_tracker_scenario() -> None:
    p = load_profile("two_relays")
    assert relay_sysids(p) == (1, 11)
    assert [(v.kind, v.autopilot) for v in p.relays] == [("fixed_wing", "ardupilot"), ("multirotor", "px4")]
    trackers = p.by_role("tracker")
    assert [v.motion.kind for v in trackers] == ["chapter5"] * 6
    assert [(v.motion.index, v.motion.trackers) for v in trackers] == [(i, 6) for i in range(6)]  # type: ignore[union-attr]
    assert p.planner.algorithm == "joint" and p.planner.relays == 2 and p.planner.horizon_steps == 4
    engine = make_engine(p)
    assert isinstance(engine, MultiRelayEngine) and engine.relays == 2
    # the bench starts its k relays at the trackers' true centroid, yaw 2 pi r / k (east, then west)
    from companion.core.scenario import Chapter5Config

    starts = Chapter5Config.for_trackers(6).starts_m
    cx, cy = (sum(s[i] for s in starts) / 6 for i in (0, 1))
    for v, heading in zip(p.relays, (90.0, 270.0), strict=True):
        assert abs(v.start.x_m - cx) < 0.01 and abs(v.start.y_m - cy) < 0.01
        assert v.start.heading_deg == heading


@pytest.mark.parametrize(
    ("extra", "needle"),
    [
        ({"planner": {"algorithm": "joint", "relays": 3}},
         "planner.relays: 3 relays requested, but the profile has 2 relay vehicles"),
        ({"planner": {"algorithm": "joint", "relays": 0}}, "planner.relays"),
        ({"planner": {"algorithm": "hybrid"}}, "planner.algorithm: 'hybrid' plans one relay"),
        ({"planner": {"algorithm": "joint"}, "relay_driver": {"kind": "mavsdk"}}, "relay_driver.kind"),
        ({"vehicles": [*TWO, {"sysid": 5, "role": "tracker"}]},
         "system id 5 is both relay and tracker"),
        ({"vehicles": [{"sysid": 2, "role": "tracker"}]}, "planner.algorithm: 'joint' plans 2..3 relays"),
        ({"vehicles": [*TWO, {"sysid": 8, "role": "relay"}, {"sysid": 9, "role": "relay"}]},
         "vehicles: 4 relay vehicles"),
    ],
)
def test_bad_k_relay_profiles_name_the_key(extra: dict[str, object], needle: str) -> None:
    with pytest.raises(ProfileError) as exc:
        parse_profile(_profile(**extra), "k.yaml")
    assert str(exc.value).startswith("k.yaml: ") and needle in str(exc.value), str(exc.value)
    assert "\n" not in str(exc.value)


def test_a_chapter5_tracker_index_must_be_in_its_fleet() -> None:
    bad = {**BASE, "vehicles": [{"sysid": 1, "role": "relay"}, {"sysid": 2, "role": "tracker", "motion": {
        "kind": "chapter5", "scenario": 0, "index": 6, "trackers": 6}}]}  # fmt: skip
    with pytest.raises(ProfileError, match=r"vehicles\.1\.motion\.chapter5: .*index 6 is not below"):
        parse_profile(bad, "k.yaml")


def _companion(*argv: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "companion", *argv, "--no-console"], check=False,
                          capture_output=True, text=True, timeout=120)  # fmt: skip


@pytest.mark.parametrize(
    ("argv", "needles"),
    [
        (("run", "two_relays", "--relays", "3"), ("planner.relays", "3 relays requested", "2 relay")),
        (("run", "ci", "--relays", "2"), ("planner.relays", "2 relays requested", "1 relay vehicle")),
        (("run", "two_relays", "--relays", "0"), ("planner.relays", "got 0")),
        (("run", "two_relays", "--relay", "1,2", "--trackers", "2,3"), ("--relay", "[2]", "--trackers")),
        (("run", "two_relays", "--algorithm", "hybrid"), ("planner.algorithm", "joint")),
        (("run", "two_relays", "--relay-driver", "mavsdk"), ("relay_driver.kind",)),
        (("run", "ci", "--algorithm", "joint"), ("planner.algorithm", "'joint' plans 2..3 relays")),
    ],
)
def test_k_relay_command_line_errors_are_one_line_and_exit_2(argv: tuple[str, ...],
                                                             needles: tuple[str, ...]) -> None:  # fmt: skip
    r = _companion(*argv)
    assert_usage_error(r.returncode, r.stderr, *needles)


def test_a_profile_file_with_a_relay_that_is_also_a_tracker_exits_2(tmp_path: Path) -> None:
    f = tmp_path / "dup.yaml"
    f.write_text("name: dup\norigin: {lat_deg: 47, lon_deg: 8}\nplanner: {algorithm: joint}\nvehicles:\n"
                 "  - {sysid: 1, role: relay}\n  - {sysid: 5, role: relay}\n  - {sysid: 5, role: tracker}\n",
                 encoding="utf-8")  # fmt: skip
    r = _companion("run", str(f))
    assert_usage_error(r.returncode, r.stderr, str(f), "system id 5 is both relay and tracker")


def test_sim_px4_relays_planned_in_line_at_speed_get_a_warning() -> None:
    from companion.service.runtime import plan_worker_hint

    p = load_profile("two_relays")  # ArduPlane + PX4, in line
    hint = plan_worker_hint(p, 20.0)
    assert hint is not None and "plan_worker=process" in hint and "x20" in hint
    assert plan_worker_hint(p, 2.0) is None  # slow enough: a plan stays under PX4's timeout
    proc = p.model_copy(update={"service": p.service.model_copy(update={"plan_worker": "process"})})
    assert plan_worker_hint(proc, 20.0) is None
    no_px4 = p.model_copy(update={"vehicles": tuple(
        v.model_copy(update={"autopilot": "ardupilot"}) if v.role == "relay" else v for v in p.vehicles)})
    assert plan_worker_hint(no_px4, 20.0) is None
    assert plan_worker_hint(load_profile("ci"), 20.0) is None  # one relay
