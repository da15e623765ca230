"""The operator always wins for trackers too: a tracker a ground station takes gets no ILP waypoint until it
is handed back (GUIDED again, or a resume), and one that leaves GUIDED after tasking is taken as well."""

from __future__ import annotations

import asyncio
from typing import Any

import numpy as np

from companion.clock import ManualClock
from companion.core.frames import GeoPoint, LocalFrame
from companion.mavlink.dialect import mavlink as mav
from companion.service.acks import AckResult
from companion.service.bus import Bus
from companion.service.fleet import Fix, Fleet
from companion.service.tasking import TaskingSettings, TrackerTasking

AP, PLANE = mav.MAV_AUTOPILOT_ARDUPILOTMEGA, mav.MAV_TYPE_FIXED_WING
AUTO, GUIDED, RTL = 10, 15, 11


class _Tasker:
    def assign(self, t_s: float, targets: np.ndarray, trackers: np.ndarray) -> Any:
        return type("A", (), {"waypoints_m": trackers + 500.0, "status": "optimal", "covered_targets": 1})()


class _Acks:
    def __init__(self) -> None:
        self.sent: list[int] = []

    async def command(self, msg: Any, sysid: int, *, timeout_s: float, retries: int) -> AckResult:
        self.sent.append(sysid)
        return AckResult(0, 1)

    mission_item = command


def _setup() -> tuple[TrackerTasking, Fleet, _Acks, list[str]]:
    fleet = Fleet({2: "tracker", 3: "tracker"}, stale_after_s=1e9)
    for s in (2, 3):
        fleet.heartbeat(s, PLANE, AP, 0, AUTO, 0, 0.0)
        v = fleet.get(s)
        assert v is not None
        v.fix = Fix(0.0, 100.0 * s, 0.0, 1000.0, 20.0, 0.0, 47.0, 8.0, 1000.0)
    texts: list[str] = []
    acks = _Acks()
    tasking = TrackerTasking(
        _Tasker(), clock=ManualClock(), frame=LocalFrame(GeoPoint(47.0, 8.0, 0.0)), fleet=fleet,
        targets=lambda: {9: fleet.get(2).fix},  # type: ignore[union-attr]
        acks=acks, event=lambda text, _sev: texts.append(text), bus=Bus(),  # type: ignore[arg-type]
        settings=TaskingSettings(period_s=60.0, altitude_m=1000.0),
    )  # fmt: skip
    return tasking, fleet, acks, texts


def _mode(fleet: Fleet, sysid: int, custom_mode: int, t_s: float) -> None:
    fleet.heartbeat(sysid, PLANE, AP, 0, custom_mode, 0, t_s)


def test_an_operator_command_takes_a_tracker_until_guided_or_resume() -> None:
    tasking, fleet, acks, texts = _setup()
    asyncio.run(tasking.update(0.0))
    assert sorted(acks.sent) == [2, 3]
    for s in (2, 3):
        _mode(fleet, s, GUIDED, 1.0)  # the waypoints put them in GUIDED
    rtl = mav.MAVLink_command_long_message(3, 1, mav.MAV_CMD_NAV_RETURN_TO_LAUNCH, 0, 0, 0, 0, 0, 0, 0, 0)
    tasking.operator_command(3, rtl)
    asyncio.run(tasking.update(60.0))
    assert sorted(acks.sent) == [2, 2, 3] and tasking.counts["waypoint_withheld"] == 1
    assert sum("Tracker 3 taken" in t for t in texts) == 1
    guided = mav.MAVLink_command_long_message(3, 1, mav.MAV_CMD_DO_SET_MODE, 0, 1, GUIDED, 0, 0, 0, 0, 0)
    tasking.operator_command(3, guided)  # the operator hands it back
    asyncio.run(tasking.update(120.0))
    assert acks.sent.count(3) == 2 and sum("handed back" in t for t in texts) == 1


def test_a_tasked_tracker_that_leaves_guided_is_taken_and_given_back_when_guided_again() -> None:
    tasking, fleet, acks, texts = _setup()
    asyncio.run(tasking.update(0.0))
    for s in (2, 3):
        _mode(fleet, s, GUIDED, 1.0)  # the waypoints put them in GUIDED
    _mode(fleet, 2, RTL, 30.0)  # RC switch / failsafe on tracker 2
    asyncio.run(tasking.update(60.0))
    assert acks.sent.count(2) == 1 and acks.sent.count(3) == 2
    assert any("Tracker 2 taken" in t and "RTL" in t for t in texts)
    _mode(fleet, 2, GUIDED, 90.0)
    asyncio.run(tasking.update(120.0))
    assert acks.sent.count(2) == 2


def test_pause_and_resume_of_the_companion_cover_its_trackers() -> None:
    tasking, _fleet, acks, texts = _setup()
    tasking.operator_request("pause", "web")
    asyncio.run(tasking.update(0.0))
    assert acks.sent == [] and tasking.counts["waypoint_withheld"] == 2
    tasking.operator_request("resume", "web")
    asyncio.run(tasking.update(60.0))
    assert sorted(acks.sent) == [2, 3] and sum("handed back" in t for t in texts) == 2
