"""Tracker tasking: the target-coverage ILP every ``ilp.update_period_s``, each tracker sent its waypoint.

Every update period (vehicle time) the latest target fixes and tracker positions go to the ILP tasker
(:class:`companion.ilp.tracking.TargetTasker` - thesis (3.12): place N connected trackers to cover the
most targets, each waypoint within one period's flight of its tracker); the solve runs
in a worker *process* when the service gives one (``executor``; building a PuLP model is seconds of pure
Python that would hold the GIL and starve the flight loop), else in a thread;
then each tracker is sent its waypoint:

* ``DO_REPOSITION`` (COMMAND_INT, ``MAV_DO_REPOSITION_FLAGS_CHANGE_MODE``): ArduPilot switches to GUIDED,
  PX4 to HOLD at the point; or ``MISSION_ITEM_INT`` current = 2 (ArduPilot guided "goto") when the
  vehicle's ``guidance`` is ``mission_item``.
* The operator always wins, trackers too: a tracker a ground station commands (a mode change, RTL, its own
  reposition...; :func:`~companion.service.drivers.operator.operator_intent`), or one that leaves GUIDED
  after the companion put it there, is *taken*: no waypoint goes to it (``waypoint_withheld``) until the
  operator sets GUIDED again or resumes the companion. One notice when taken, one when handed back.
* The ACK is checked; silence is retried ``tasking_retries`` times. A tracker that *denies* its waypoint
  (or never answers) gets a STATUSTEXT, a counter (``waypoint_denied`` / ``waypoint_no_ack``), and is sent
  its next waypoint at the next period; meanwhile the relay planner keeps whatever it does connected.

Seam to the ILP: :class:`Tasker` - ``assign(t_s, target_positions_m (T, 2), tracker_positions_m (N, 2))``
returning an object with ``waypoints_m`` (N, 2) in the trackers' order (ENU metres of the profile frame).
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections import Counter
from collections.abc import Callable, Sequence
from concurrent.futures import Executor
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from companion.clock import Clock
from companion.core.frames import LocalFrame
from companion.errors import CompanionError, ParameterError
from companion.mavlink.dialect import mavlink as mav
from companion.service.acks import CommandTracker, mission_result_name, result_name
from companion.service.bus import Bus
from companion.service.drivers.autopilots import guided_mode, mode_name
from companion.service.drivers.guidance import GuidanceEncoder, Target
from companion.service.drivers.operator import operator_intent
from companion.service.fleet import Fleet

log = logging.getLogger("companion.service")


class Tasker(Protocol):
    def assign(self, t_s: float, target_positions_m: np.ndarray, tracker_positions_m: np.ndarray) -> Any: ...


def make_tasker(profile: Any) -> Tasker:
    """The ILP tasker for a profile: :class:`companion.ilp.tracking.TargetTasker` (the one the bench uses)
    from the ``ilp`` section, with the reach rule at the slowest tracker's cruise speed."""
    from companion.settings import tasker

    made: Tasker = tasker(profile)
    return made


def count_solve(counts: Counter[str], assignment: Any) -> None:
    """Count one ILP solve and the targets it watches (``targets_watched`` / ``solves`` = mean per update)."""
    counts["solves"] += 1
    watched = getattr(assignment, "covered_targets", None)
    if watched is not None:
        counts["targets_watched"] += int(watched)


def waypoints_of(assignment: Any, n: int) -> np.ndarray:
    """(N, 2) waypoints from an assignment (``waypoints_m``); ParameterError if it has none of that shape."""
    wp = getattr(assignment, "waypoints_m", None)
    arr = np.asarray(wp, dtype=float) if wp is not None else np.zeros((0, 2))
    if arr.shape != (n, 2):
        raise ParameterError("ilp", f"assignment has no (N={n}, 2) waypoints_m (got shape {arr.shape})")
    return arr


def tasking_inputs(fleet: Fleet, targets: dict[int, Any]) -> tuple[list[Any], np.ndarray, np.ndarray] | None:
    """The trackers with a fresh fix, the target positions (T, 2) and tracker positions (N, 2), metres;
    None when there is no tracker or no target to task with (the update is skipped)."""
    trackers = [v for v in fleet.with_role("tracker") if v.fix is not None and not v.stale]
    if not trackers or not targets:
        return None
    tpos = np.array([[f.x_m, f.y_m] for f in targets.values()])
    kpos = np.array([[v.fix.x_m, v.fix.y_m] for v in trackers if v.fix is not None])
    return trackers, tpos, kpos


@dataclass(frozen=True, slots=True)
class WaypointOrder:
    """One tracker's waypoint as the message its guidance takes: ``MISSION_ITEM_INT`` current = 2 (answered
    by MISSION_ACK) for ``guidance == "mission_item"``, else ``DO_REPOSITION`` with a mode change
    (COMMAND_ACK)."""

    sysid: int
    message: Any
    mission_item: bool

    @classmethod
    def of(
        cls, frame: LocalFrame, sysid: int, x_m: float, y_m: float, altitude_m: float, guidance: str | None
    ) -> WaypointOrder:
        enc = GuidanceEncoder(frame, sysid, 1)
        target = Target(float(x_m), float(y_m), altitude_m, 0.0, 0.0)
        if guidance == "mission_item":
            return cls(sysid, enc.mission_item(target), True)
        return cls(sysid, enc.reposition(target, change_mode=True), False)

    def result_name(self, result: int | None) -> str:
        return mission_result_name(result) if self.mission_item else result_name(result)


def record_delivery(
    counts: Counter[str], event: Callable[[str, int], None], order: WaypointOrder, result: int | None
) -> bool:
    """Count one waypoint's answer (``result``: the MAV_RESULT / MAV_MISSION_RESULT, None = no ACK); a
    refusal or silence also raises a STATUSTEXT warning. True when accepted."""
    if result == 0:  # MAV_RESULT_ACCEPTED == MAV_MISSION_ACCEPTED
        counts["waypoints_accepted"] += 1
        return True
    counts["waypoint_no_ack" if result is None else "waypoint_denied"] += 1
    name = order.result_name(result)
    event(f"Tracker {order.sysid} waypoint {name}; retry next period", mav.MAV_SEVERITY_WARNING)
    return False


def _ardupilot_guided(cls: str) -> int:
    req = guided_mode("ardupilot", cls)  # type: ignore[arg-type]
    return req.custom_mode if req is not None else -1


#: the HEARTBEAT custom_mode a tracker shows after a waypoint (DO_REPOSITION with CHANGE_MODE), by family
TASKING_MODES: dict[str, Callable[[str], int]] = {
    "ardupilot": _ardupilot_guided,  # GUIDED
    "px4": lambda _cls: 4 << 16 | 3 << 24,  # AUTO.LOITER (HOLD)
}


@dataclass
class TaskingSettings:
    period_s: float
    altitude_m: float
    ack_timeout_s: float = 2.0
    retries: int = 2


class TrackerTasking:
    """The tasking loop (module docstring). ``guidance``: sysid -> 'auto' | 'mission_item' | ..."""

    def __init__(
        self,
        tasker: Tasker,
        *,
        clock: Clock,
        frame: LocalFrame,
        fleet: Fleet,
        targets: Callable[[], dict[int, Any]],
        acks: CommandTracker,
        event: Callable[[str, int], None],
        bus: Bus,
        settings: TaskingSettings,
        guidance: dict[int, str] | None = None,
        executor: Executor | None = None,
    ) -> None:
        self.tasker = tasker
        self.clock = clock
        self.frame = frame
        self.fleet = fleet
        self.targets = targets
        self.acks = acks
        self.event = event
        self.bus = bus
        self.settings = settings
        self.guidance = guidance or {}
        self.executor = executor
        self.counts: Counter[str] = Counter()
        self.last_waypoints: dict[int, tuple[float, float]] = {}
        self.taken: dict[int, str] = {}  # sysid -> why the operator has it

    # --- the operator's trackers -------------------------------------------------------------------------
    def _take(self, sysid: int, why: str) -> None:
        if sysid not in self.taken:
            self.taken[sysid] = why
            self.counts["trackers_taken"] += 1
            self.event(f"Tracker {sysid} taken by the operator ({why}): no waypoints to it until GUIDED "
                       "is set again or resume", mav.MAV_SEVERITY_WARNING)  # fmt: skip

    def _hand_back(self, sysid: int, why: str) -> None:
        if self.taken.pop(sysid, None) is not None:
            self.counts["trackers_handed_back"] += 1
            self.event(f"Tracker {sysid} handed back ({why}): tasking resumes", mav.MAV_SEVERITY_NOTICE)

    def operator_command(self, sysid: int, msg: Any) -> None:
        """A ground station's message to tracker ``sysid`` (seen on a GCS link)."""
        v = self.fleet.get(sysid)
        if v is None or not v.discovered:
            return
        intent = operator_intent(msg, v.family, v.vehicle_class)
        if intent is None:
            return
        to_guided, what = intent
        if to_guided:
            self._hand_back(sysid, f"operator {what}")
        else:
            self._take(sysid, f"operator {what}")

    def operator_request(self, action: str, source: str) -> None:
        """The companion's pause / resume covers the trackers it tasks."""
        for v in self.fleet.with_role("tracker"):
            if action == "pause":
                self._take(v.sysid, f"pause from {source}")
            else:
                self._hand_back(v.sysid, f"resume from {source}")

    def _check_modes(self) -> None:
        """A tasked tracker whose HEARTBEAT shows another mode than the one its waypoints put it in (GUIDED;
        PX4: HOLD) left it by someone else's hand; a taken one shown back in it (only the operator puts it
        there now) is handed back."""
        for v in self.fleet.with_role("tracker"):
            if not v.discovered or (mode := TASKING_MODES.get(v.family)) is None:
                continue
            want = mode(v.vehicle_class)
            in_mode = v.custom_mode == want
            name = mode_name(v.family, v.vehicle_class, want)
            if v.sysid in self.taken:
                if in_mode and self.taken[v.sysid].startswith("left"):
                    self._hand_back(v.sysid, f"{name} set again")
            elif v.sysid in self.last_waypoints and not in_mode:
                self._take(v.sysid, f"left {name} for {v.mode_name()}")

    async def run(self) -> None:
        while True:
            t0 = self.clock.now_s()
            try:
                await self.update(t0)
            except CompanionError as exc:
                self.counts["errors"] += 1
                self.event(f"Tasking failed: {exc}", mav.MAV_SEVERITY_ERROR)
            await self.clock.sleep_until(t0 + self.settings.period_s)

    #: RLY_TASK_EN (the companion's parameter): False = no re-tasking until set again
    enabled = True

    async def update(self, t_s: float) -> None:
        if not self.enabled:
            self.counts["disabled"] += 1
            return
        inputs = tasking_inputs(self.fleet, self.targets())
        if inputs is None:
            self.counts["skipped"] += 1
            return
        trackers, tpos, kpos = inputs
        ids = [v.sysid for v in trackers]
        w0 = time.perf_counter()
        loop = asyncio.get_running_loop()
        assignment = await loop.run_in_executor(self.executor, self.tasker.assign, t_s, tpos, kpos)
        solve_s = time.perf_counter() - w0
        wps = waypoints_of(assignment, len(ids))
        count_solve(self.counts, assignment)
        self.bus.publish(
            "ilp/assignment",
            {
                "t_s": t_s,
                "solve_s": solve_s,
                "status": str(getattr(assignment, "status", "")),
                "covered_targets": getattr(assignment, "covered_targets", None),
                "waypoints": {str(s): self._geo(x, y) for s, (x, y) in zip(ids, wps.tolist(), strict=True)},
                "waypoints_m": {str(s): [x, y] for s, (x, y) in zip(ids, wps.tolist(), strict=True)},
            },
        )
        self._check_modes()
        free = [(s, float(x), float(y)) for s, (x, y) in zip(ids, wps, strict=True) if s not in self.taken]
        self.counts["waypoint_withheld"] += len(ids) - len(free)
        await asyncio.gather(*(self._send(s, x, y) for s, x, y in free))

    def _geo(self, x: float, y: float) -> list[float]:
        lat, lon, _ = self.frame.to_geodetic(x, y, 0.0)
        return [float(lat), float(lon)]

    async def _send(self, sysid: int, x_m: float, y_m: float) -> None:
        s = self.settings
        order = WaypointOrder.of(self.frame, sysid, x_m, y_m, s.altitude_m, self.guidance.get(sysid))
        send = self.acks.mission_item if order.mission_item else self.acks.command
        res = await send(order.message, sysid, timeout_s=s.ack_timeout_s, retries=s.retries)
        if record_delivery(self.counts, self.event, order, res.result):
            self.last_waypoints[sysid] = (x_m, y_m)


def tracker_guidance(vehicles: Sequence[Any]) -> dict[int, str]:
    return {int(v.sysid): str(v.guidance) for v in vehicles if v.role == "tracker"}
