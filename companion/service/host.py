"""The flight host: what happens to a fix, a fleet event, a plan slot and a record slot - written once.

Three drivers host the same flight: the live :class:`~companion.service.service.Service` (fixes from the
ingest, periodic tasks on a :class:`~companion.clock.ScaledClock`), the profile replay
(:mod:`companion.offline.profile`, fixes from steppable sim vehicles) and the tlog replay
(:mod:`companion.offline.tlog`, fixes from a recorded log). Each calls :class:`FlightHost`:

* :meth:`FlightHost.on_fix` - a vehicle's fix, kept (:mod:`~companion.service.fixes`) and routed by
  role: trackers to the engine (a re-initialised estimate is announced), targets kept for tasking, a
  relay's fix triggers the due plan and that relay driver's guidance (position in to guidance out in one
  pass); with several relays each has its own driver (``drivers``: sysid -> driver) and a joint plan
  gives each its own path;
* :meth:`FlightHost.on_fleet_event` - discovered / stale / back / reboot, announced; a reboot resets the
  vehicle's estimate;
* :meth:`FlightHost.plan` - the planning slot on the ``planner.step_s`` grid (a relay fix usually comes
  first): the snapshot is taken here, the planner runs on the host's runner (in line; the live service's
  ``service.plan_worker: thread`` / ``process`` puts it on a worker thread / in a planning process), and
  the new paths go to the drivers and ``on_plan`` when it is done; the live service marks in its tlog where
  each plan began and was applied, and the tlog replay plans at those marks instead of its own grid
  (:mod:`companion.service.marks`);
* :meth:`FlightHost.record` - one report sample (estimates, relay, estimated connectivity; the truth time
  when the sim runs in-process).

:class:`Schedule` is the one scheduler of periodic work on a grid of service time: the live service runs it
as one task (:meth:`Schedule.run` on its clock), the replays call :meth:`Schedule.until` as their time
advances. Missed slots are skipped, not made up, and a failing job is counted, logged once, and does not
stop the others.
"""

from __future__ import annotations

import functools
import logging
import math
from collections import Counter
from collections.abc import Callable, Hashable, Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol

from companion.clock import Clock
from companion.mavlink.dialect import MAVLinkMessage
from companion.mavlink.dialect import mavlink as mav
from companion.service.drivers.guidance import PlannedPath
from companion.service.fixes import FixLog
from companion.service.fleet import Fix, FleetEvent, FleetVehicle
from companion.service.marks import APPLIED, BEGAN, MarkFeed, loop_mark
from companion.service.mission import Mission
from companion.service.plan_runner import PlanCancelled, PlanOutcome, PlanRequest, PlanRunner, SyncPlanRunner
from companion.service.report import Recorder
from companion.service.series import Series

STALE_NOTICE_EVERY_S = 10.0  # wall s between two stale notices of one vehicle (live service)

log = logging.getLogger("companion.service")
Announce = Callable[[str, int], None]  # (text, MAV_SEVERITY)


class GuidedRelay(Protocol):
    """What the host needs of a relay driver (live, MAVSDK or replay)."""

    def update_plan(self, path: PlannedPath, t_s: float) -> None: ...

    def on_relay_fix(self, t_s: float, t_in_perf: float | None = None) -> None: ...


class FlightHost:
    """See the module docstring. ``driver`` None: no relay (estimates only); ``drivers``: one per relay
    (sysid -> driver; default: ``driver`` for the mission's one relay); ``runner``: where a plan is computed
    (default in line; a worker thread or a planning process with ``service.plan_worker: thread`` /
    ``process``, see :mod:`companion.service.plan_runner`); ``wall_s``: the live service's wall clock (it
    rate-limits the stale notices; None offline); ``fixes``: where every fix is also logged, to score the
    network on the reported positions (:mod:`companion.service.fixes`); ``marks``: where the loop marks go
    (the live service's tlog), ``plan_feed``: the marks a tlog replay plans at
    (:mod:`companion.service.marks`)."""

    def __init__(self, mission: Mission, recorder: Recorder, driver: GuidedRelay | None,
                 announce: Announce, *, record_period_s: float, stale_after_s: float,
                 on_plan: Callable[[], None] | None = None,
                 drivers: Mapping[int, GuidedRelay] | None = None,
                 runner: PlanRunner | None = None,
                 wall_s: Callable[[], float] | None = None,
                 fixes: FixLog | None = None,
                 marks: Callable[[MAVLinkMessage], None] | None = None,
                 plan_feed: MarkFeed | None = None) -> None:  # fmt: skip
        self.mission = mission
        self.recorder = recorder
        self.driver = driver
        if drivers is not None:
            self.drivers: dict[int, GuidedRelay] = dict(drivers)
        elif driver is not None and mission.relay_sysid is not None:
            self.drivers = {mission.relay_sysid: driver}
        else:
            self.drivers = {}
        self.announce = announce
        self.record_period_s = record_period_s
        self.stale_after_s = stale_after_s
        self.on_plan = on_plan
        self.runner: PlanRunner = runner if runner is not None else SyncPlanRunner()
        # live only (a wall clock): a vehicle's stale / back notices at most once per STALE_NOTICE_EVERY_S
        self._wall_s = wall_s
        self._stale_said: dict[int, float] = {}  # sysid -> wall time of its last stale notice
        self._stale_quiet: dict[int, FleetVehicle] = {}  # stale, not announced yet (nor its "back")
        self.relay_sysid = mission.relay_sysid
        self.truth_offset_s: float | None = None  # sim clock - service clock (in-process sim only)
        self.counts: Counter[str] = Counter()
        # per plan: its arrival - its slot (vehicle s); preallocated, so a long run's memory stays flat
        self.arrival_s = Series(20_000, 1)
        self.fixes = fixes  # the trackers' and relays' fixes, to score the network on them (on_fixes)
        self.marks = marks  # the live service's tlog: where each plan began and was applied
        self.plan_feed = plan_feed  # a replay of a log with those marks: the marks to plan at
        self.plans_begun = 0

    # --- inputs -----------------------------------------------------------------------------------------
    def on_fix(self, v: FleetVehicle, fix: Fix, t_s: float, t_in_perf: float | None = None) -> None:
        if self.fixes is not None:
            self.fixes.add(v.sysid, fix.t_s, fix.x_m, fix.y_m)
        if v.role == "tracker":
            res = self.mission.observe_tracker(v.sysid, fix)
            if res.reason == "reinitialised":
                self.announce(f"Tracker {v.sysid}: estimate re-initialised (jump)", mav.MAV_SEVERITY_NOTICE)
        elif v.role == "target":
            self.mission.observe_target(v.sysid, fix)
        elif (drv := self.drivers.get(v.sysid)) is not None:
            self.plan(t_s)
            drv.on_relay_fix(t_s, t_in_perf)

    def on_fleet_event(self, ev: FleetEvent) -> None:
        v = ev.vehicle
        label = f"{v.role.capitalize()} {v.sysid}"
        self.counts[f"fleet_{ev.kind}"] += 1
        if ev.kind == "discovered":
            self.announce(f"{label} discovered: {v.family} {v.vehicle_class}", mav.MAV_SEVERITY_INFO)
        elif ev.kind == "stale":
            if self._stale_throttled(v.sysid):
                self.counts["fleet_stale_held"] += 1
                self._stale_quiet[v.sysid] = v
                return
            self._say_stale(v)
        elif ev.kind == "back":
            if self._stale_quiet.pop(v.sysid, None) is not None:
                return
            self.announce(f"{label} back", mav.MAV_SEVERITY_INFO)
        elif ev.kind == "reboot":
            self.mission.reset_vehicle(v.sysid)
            self.announce(f"{label} rebooted: estimate re-initialised", mav.MAV_SEVERITY_WARNING)

    def _say_stale(self, v: FleetVehicle) -> None:
        text = f"{v.role.capitalize()} {v.sysid} stale: silent {self.stale_after_s:g}s, estimate coasts"
        self.announce(text, mav.MAV_SEVERITY_WARNING)

    def _stale_throttled(self, sysid: int) -> bool:
        """A starved service sees every vehicle go stale and come back again and again: after one notice,
        the next ones within STALE_NOTICE_EVERY_S of wall time are only counted (and their "back" too)."""
        if self._wall_s is None:
            return False
        wall = self._wall_s()
        if wall - self._stale_said.get(sysid, -math.inf) < STALE_NOTICE_EVERY_S:
            return True
        self._stale_said[sysid] = wall
        return False

    def _late_stale_notices(self) -> None:
        """A vehicle whose stale notice was held back and that is still stale once the interval has passed
        is announced then: a real loss after a flap is never hidden for longer than the interval."""
        for sysid, v in list(self._stale_quiet.items()):
            if not v.stale:
                del self._stale_quiet[sysid]
            elif not self._stale_throttled(sysid):
                del self._stale_quiet[sysid]
                self._say_stale(v)

    # --- slots ------------------------------------------------------------------------------------------
    def plan(self, t_s: float) -> None:
        """A planning chance at ``t_s``: when due, the snapshot here and the planner's part on the runner
        (in line, or a worker thread: then a slot due while one is in flight is only counted). Replaying a
        log with loop marks (``plan_feed``): a plan where the live run began one, at its time."""
        m = self.mission
        if self.plan_feed is not None:
            t_mark = self.plan_feed.take_began()
            req = m.begin_plan(t_mark, force=True) if t_mark is not None else None
        elif not self.runner.ready:  # the live runner before its task runs / after the stop
            return
        elif self.runner.busy:
            m.skip_busy(t_s)
            return
        else:
            req = m.begin_plan(t_s)
        if req is not None:
            self.plans_begun += 1
            self.mark(BEGAN, req.t_s, self.plans_begun)
            self.runner.submit(
                req.t_s, m.job(req), functools.partial(self._apply, req, self.plans_begun)
            )

    def mark(self, kind: int, t_s: float, number: int = 0) -> None:
        """A loop mark (:mod:`companion.service.marks`) into the live service's tlog; nothing without one."""
        if self.marks is not None:
            self.marks(loop_mark(kind, t_s, number))

    def _apply(self, req: PlanRequest, number: int, out: PlanOutcome) -> None:
        """A computed plan, on the host's thread: kept, each path to its driver, the latency recorded."""
        if out.error is not None:
            self._plan_failed(out.error)
            return
        self.mark(APPLIED, out.t_s, number)
        paths = self.mission.finish_plan(req, out.plans)
        self.arrival_s.add(out.t_s - req.t_s)
        plan = self.mission.last_plan
        assert plan is not None
        self.recorder.plan(plan.latency_s)  # one joint cycle, one latency
        for sysid, path in paths.items():
            drv = self.drivers.get(sysid)
            if drv is not None:
                drv.update_plan(path, out.t_s)
        if self.on_plan is not None:
            self.on_plan()

    def _plan_failed(self, error: BaseException) -> None:
        """A plan from the worker that failed (counted, logged once) or was interrupted by a stop."""
        if isinstance(error, PlanCancelled):
            self.counts["plan_cancelled"] += 1
            return
        self.counts["plan_errors"] += 1
        if self.counts["plan_errors"] == 1:
            log.error("planning failed (counted in plan_errors from now on)", exc_info=error)

    def record(self, t_s: float) -> None:
        if self._stale_quiet:
            self._late_stale_notices()
        m = self.mission
        est = m.estimates(t_s)
        relay = m.relay_state(t_s)
        net = m.network(t_s)
        xy = (relay.x_m, relay.y_m) if relay is not None else None
        estimates: dict[Hashable, tuple[float, float]] = {s: (e[0], e[1]) for s, e in est.items()}
        t_truth = t_s + self.truth_offset_s if self.truth_offset_s is not None else None
        rec = self.recorder
        rec.sample(t_s, xy, estimates, net.connected, net.probability, self.record_period_s, t_truth)


@dataclass
class _Job:
    period_s: float
    fn: Callable[[float], Any]
    name: str
    next_s: float = math.nan
    failed: bool = False


@dataclass
class Schedule:
    """Periodic jobs on a grid of service time (module docstring)."""

    jobs: list[_Job] = field(default_factory=list)
    counts: Counter[str] = field(default_factory=Counter)
    max_late_s: float = 0.0  # the largest lateness of a live slot since take_late() (vehicle s)

    def take_late(self) -> float:
        """The largest lateness since the last call (how far the loop ran behind vehicle time), reset."""
        late, self.max_late_s = self.max_late_s, 0.0
        return late

    def every(self, period_s: float, fn: Callable[[float], Any], name: str) -> None:
        self.jobs.append(_Job(float(period_s), fn, name))

    def start(self, t_s: float) -> None:
        """Phase the grids: each job's first slot is the first multiple of its period at or after ``t_s``."""
        for j in self.jobs:
            j.next_s = math.ceil(t_s / j.period_s - 1e-9) * j.period_s

    def until(self, t_s: float) -> None:
        """Run every slot up to ``t_s``, in time order (the replays: slots are never skipped)."""
        while True:
            due = [j for j in self.jobs if j.next_s <= t_s + 1e-9]
            if not due:
                return
            j = min(due, key=lambda x: x.next_s)
            self._call(j, j.next_s)
            j.next_s += j.period_s

    def _call(self, j: _Job, t_s: float) -> None:
        try:
            j.fn(t_s)
        except Exception:
            self.counts["task_errors"] += 1
            if not j.failed:
                j.failed = True
                log.exception("periodic job %s failed (counted in task_errors from now on)", j.name)

    async def run(self, clock: Clock) -> None:
        """The live loop: each job at its slots on ``clock``; a slot missed by more than a period is skipped
        (counted in ``slots_skipped``), the next one is the next multiple after now."""
        if any(math.isnan(j.next_s) for j in self.jobs):
            self.start(clock.now_s())
        while self.jobs:
            j = min(self.jobs, key=lambda x: x.next_s)
            await clock.sleep_until(j.next_s)
            now = clock.now_s()
            self.max_late_s = max(self.max_late_s, now - j.next_s)
            self._call(j, now)
            j.next_s += j.period_s
            if now > j.next_s:
                skipped = math.floor((now - j.next_s) / j.period_s) + 1
                self.counts["slots_skipped"] += skipped
                j.next_s += skipped * j.period_s
