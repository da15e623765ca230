"""``companion replay PROFILE --tlog FILE``: a recorded log through the estimator and planner, offline.

Every record of the log (:func:`companion.mavlink.tlog.read_tlog`) that a vehicle sent goes through the
live service's receive path (:class:`~companion.service.ingest.Ingest`: timebase, fleet discovery, position
validation, stale/reboot handling) on a replay clock, into the service's flight logic
(:class:`~companion.service.mission.Mission`: estimator, planning on the ``planner.step_s`` grid) and a
*dry* relay driver (:class:`~companion.service.drivers.replay.ReplayRelayDriver` with ``send=None``) that
counts the guidance it would have sent. What the companion itself sent (its own system id with component
191, or 192 for its MAVSDK bridge) is not fed back; it is counted as ``recorded`` and its guidance targets
are compared with the replayed ones (``guidance_agreement``: distance between the recorded target and the
replayed target nearest in time).

Several relays (a k-relay profile, e.g. ``two_relays``): the mission plans them jointly as the live service
did, each relay has its own dry driver and engagement machine (a recorded mode change pauses that relay
only), its stream on its own timer; the recorded guidance is told apart by ``target_system`` and compared
per relay (``guidance_agreement.relays``), and the report scores the k-relay network against the k-relay
ideal, with ``per_relay`` engagement and guidance, as the live report does.

Time: a tlog is stamped in wall time, the vehicles count vehicle time. A log this service recorded
carries its own clock: with every heartbeat the companion sends SYSTEM_TIME (wall time and service time
read together), so the replay runs on exactly the live service's time, ``service_ms / 1000 + (t_unix -
t_unix_of_it) * speedup`` with the speed-up from the first and last of them (``speedup_source``
"companion"). It also carries the live loop's marks (:mod:`companion.service.marks`): where each plan began
and was applied, where a stale check found a vehicle stale; the replay plans and checks staleness there and
nowhere else (``tlog.plans_at`` "marks"), so it plans at the same fixes and times the live run did, also
when that run fell behind or planned on a worker. Other logs (no marks: "grid") are planned on the
``planner.step_s`` grid and checked on the ``stale_check_period_s`` grid. Without SYSTEM_TIME the speed-up
is inferred from the position reports (``Δtime_boot_ms / Δwall``, median over vehicles, "inferred") unless
given (``speedup``), and service time is ``(t_unix - t_first) * speedup``.

Connectivity is scored on the *reported* positions (no truth in a log): the fixes of the trackers and of
the relays, interpolated to a 2 s grid where all are known, with the bench's rules
(:func:`companion.service.report.score_truth`); ``scored_on`` says so. A truncated last record (a crash
mid-write) ends the log cleanly and is reported (``tlog.truncated``); a log with no usable record, or no
position of the profile's vehicles, is an :class:`~companion.errors.InputError`.
"""

from __future__ import annotations

import math
import time
from collections import Counter
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from companion.clock import ManualClock
from companion.core.frames import FastLocalFrame, GeoPoint
from companion.errors import InputError
from companion.mavlink.codec import MavCodec
from companion.mavlink.dialect import MAVLinkMessage
from companion.mavlink.dialect import mavlink as mav
from companion.mavlink.memory import MemoryEndpoint
from companion.mavlink.router import Router
from companion.mavlink.tlog import TlogReadStats, read_tlog
from companion.offline.profile import finish, make_mission, run_settings
from companion.offline.tlog_clock import LogClock, scan_clock
from companion.profiles import Profile
from companion.service.acks import CommandTracker
from companion.service.drivers.multi import combined_stats
from companion.service.drivers.replay import ReplayRelayDriver
from companion.service.fixes import ConnectedCounter, FixLog, GridKeeper
from companion.service.fleet import Fix, FleetEvent, FleetVehicle
from companion.service.host import FlightHost, Schedule
from companion.service.ingest import Ingest, IngestHooks
from companion.service.links import Links
from companion.service.marks import APPLIED, BEGAN, STALE, LogPlanRunner, Mark, MarkFeed, read_mark
from companion.service.report import Recorder, Truth, build_report, score_truth
from companion.settings import driver_settings, profile_fleet, radio_range_m, relay_sysids

__all__ = ["LogClock", "TlogReplay", "replay_tlog", "scan_clock"]
MAVSDK_COMPONENT = 192


class TlogReplay:
    """One pass of a log through the service's logic (module docstring)."""

    def __init__(self, profile: Profile, path: str | Path, *, speedup: float | None = None,
                 duration_s: float | None = None) -> None:  # fmt: skip
        self.profile = p = profile
        self.path = Path(path)
        self.duration_s = duration_s
        self.relay_sysids = relay_sysids(p)  # several relays: each replayed by its own driver
        self.relay_sysid = self.relay_sysids[0] if self.relay_sysids else None
        self.own = (p.service.system_id or self.relay_sysid or 1, p.service.component_id)
        self.scan = clock = scan_clock(self.path, self.own)
        self.anchor = clock.anchor
        own_rate, inferred = clock.own_speedup, clock.vehicle_speedup
        self.speedup = float(speedup if speedup is not None else own_rate or inferred or 1.0)
        self.speedup_source = (
            "given" if speedup is not None
            else "companion" if own_rate else "inferred" if inferred else "default"
        )  # fmt: skip
        o = p.origin
        self.frame = FastLocalFrame(GeoPoint(o.lat_deg, o.lon_deg, o.alt_m))
        # the fleet and timebases the recording service had at this speed-up (their floors of wall time)
        self.fleet = profile_fleet(p, self.speedup)
        self.mission = make_mission(p, self.frame, self.fleet)
        self.clock = ManualClock()
        self.t_first_s = 0.0  # service time of the first record
        self.links = Links(Router(now=self.clock.now_s), MavCodec(*self.own))
        self.endpoint = MemoryEndpoint("tlog")
        self.recorder = Recorder()
        self.events: list[dict[str, Any]] = []
        self.counts: Counter[str] = Counter()
        self.recorded: Counter[str] = Counter()
        self.recorded_targets: dict[int, list[tuple[float, float, float]]] = {}  # per relay (t, x_m, y_m)
        self.recorded_targets.update((sid, []) for sid in self.relay_sysids)
        hooks = IngestHooks(self._on_event, self._on_fix, lambda _t, _m: None, self._on_text)
        self.ingest = Ingest(clock=self.clock, frame=self.frame, fleet=self.fleet, links=self.links,
                             acks=CommandTracker(self.links.send), hooks=hooks, own=self.own)  # fmt: skip
        self.drivers = {
            sid: ReplayRelayDriver(
                driver_settings(p, sid), self.frame, self.fleet, sid, None, self._event, keep_targets=True
            )
            for sid in self.relay_sysids
        }
        self.driver: ReplayRelayDriver | None = next(iter(self.drivers.values()), None)
        trackers = [v.sysid for v in p.by_role("tracker")]
        self.grid = GridKeeper()  # the reported positions, scored with their ideal (the report)
        at = (radio_range_m(p), p.radio.mode)
        self.fix_score = ConnectedCounter(trackers, self.relay_sysids, lambda: at)
        self.fix_log = FixLog([*trackers, *self.relay_sysids], [self.grid, self.fix_score])
        self.fixed: set[int] = set()  # every vehicle with a fix
        # a log with loop marks: plan and check staleness where the live run did (companion.service.marks)
        self.plan_feed = MarkFeed() if clock.marks else None
        self.runner = LogPlanRunner(self.plan_feed) if self.plan_feed is not None else None
        self.host = FlightHost(self.mission, self.recorder, self.driver, self._event, fixes=self.fix_log,
                               record_period_s=p.service.record_period_s,
                               stale_after_s=self.fleet.stale_after_s, drivers=self.drivers,
                               runner=self.runner, plan_feed=self.plan_feed)  # fmt: skip
        self.read_stats = TlogReadStats()
        self.wall_s = 0.0

    # --- hooks ------------------------------------------------------------------------------------------
    def _event(self, text: str, severity: int) -> None:
        self.counts["events"] += 1
        if len(self.events) < 200:
            self.events.append({"t_s": round(self.clock.t, 3), "severity": int(severity), "text": text})

    def _on_event(self, ev: FleetEvent) -> None:
        self.host.on_fleet_event(ev)

    def _on_text(self, sysid: int, text: str, severity: int) -> None:
        self._event(f"{sysid}: {text}", severity)

    def _on_fix(self, v: FleetVehicle, fix: Fix, _t_in: float) -> None:
        self.fixed.add(v.sysid)
        self.host.on_fix(v, fix, self.clock.t)

    # --- what the companion sent ------------------------------------------------------------------------
    def _is_own(self, msg: MAVLinkMessage) -> bool:
        own_component = msg.get_srcComponent() in (self.own[1], MAVSDK_COMPONENT)
        return bool(msg.get_srcSystem() == self.own[0] and own_component)

    def _recorded_guidance(self, msg: MAVLinkMessage, t: float) -> None:
        self.recorded[msg.get_type()] += 1
        mid = msg.get_msgId()
        lat = lon = None
        if mid == mav.MAVLINK_MSG_ID_SET_POSITION_TARGET_GLOBAL_INT and not msg.type_mask & 0x3:
            lat, lon = msg.lat_int / 1e7, msg.lon_int / 1e7
        elif (mid == mav.MAVLINK_MSG_ID_COMMAND_INT and msg.command == mav.MAV_CMD_DO_REPOSITION) or (
                mid == mav.MAVLINK_MSG_ID_MISSION_ITEM_INT and msg.current == 2):  # fmt: skip
            lat, lon = msg.x / 1e7, msg.y / 1e7
        if lat is not None and lon is not None and msg.target_system in self.recorded_targets:
            self.recorded["guidance_to_relay"] += 1
            e, n, _ = self.frame.to_enu(lat, lon, 0.0)
            self.recorded_targets[msg.target_system].append((t, float(e), float(n)))

    # --- the loop ---------------------------------------------------------------------------------------
    @property
    def t_s(self) -> float:
        """Service time of the last record replayed."""
        return self.clock.t

    def run(self) -> None:
        for _ in self.steps():
            pass

    def steps(self) -> Iterator[float]:
        """:meth:`run` one record at a time: yields the service time of each record once it is handled
        (``companion replay --tlog FILE --web`` paces it on the wall clock). ``wall_s`` counts the time
        spent handling them; a consumer that stops early gets the counters up to there (no :meth:`_check`)."""
        p = self.profile
        sched = Schedule()
        sched.every(p.service.record_period_s, self.host.record, "recorder")
        if self.plan_feed is None:  # no marks: stale checks and plans on the replay's own grids
            sched.every(p.service.stale_check_period_s, self._stale, "supervisor")
            if self.driver is not None:
                sched.every(p.planner.step_s, self.host.plan, "planning")
        for sid, drv in self.drivers.items():  # each relay's stream on its own timer, as the live drivers'
            sched.every(1.0 / driver_settings(p, sid).stream_hz, drv.tick, f"relay-{sid}-stream")
        sched.start(0.0)
        reader = read_tlog(self.path)
        self.wall_s = 0.0
        wall0 = time.perf_counter()
        t0: float | None = None
        try:
            for t_unix, msg, marks in self._with_marks(reader):
                if t0 is None:
                    t0 = t_unix
                    if self.anchor is not None:  # the grids start with the log, as the live timers did
                        self.t_first_s = self._service_s(t_unix, t0)
                        self.clock.set(self.t_first_s)
                        sched.start(self.t_first_s)
                now = max(self.clock.t, self._service_s(t_unix, t0))
                if self.duration_s is not None and now - self.t_first_s > self.duration_s:
                    break
                sched.until(now)
                self.clock.set(now)
                if self.plan_feed is not None:  # what the live run planned while it handled this record
                    self.plan_feed.pending.extend(marks)
                if msg is not None:
                    self.counts["records"] += 1
                    if self._is_own(msg):
                        self._recorded_guidance(msg, now)
                    else:
                        data, src = bytes(msg.get_msgbuf()), f"tlog:{msg.get_srcSystem()}"
                        self.ingest.receive(self.endpoint, data, src)
                self._play_marks()
                self.wall_s += time.perf_counter() - wall0
                yield now
                wall0 = time.perf_counter()
            self.wall_s += time.perf_counter() - wall0
        finally:
            self.read_stats = reader.stats
            if self.runner is not None:
                self.runner.finish()
        self._check()

    def _with_marks(self, reader: Iterable[tuple[float, MAVLinkMessage]]
                    ) -> Iterator[tuple[float, MAVLinkMessage | None, list[Mark]]]:  # fmt: skip
        """Each record with the loop marks logged right after it (``msg`` None: marks before any record)."""
        cur: tuple[float, MAVLinkMessage | None] | None = None
        marks: list[Mark] = []
        for t_unix, msg in reader:
            mark = read_mark(msg) if self._is_own(msg) else None
            if mark is not None:
                self.counts["marks"] += 1
                marks.append(mark)
                continue
            if cur is not None or marks:
                yield (*(cur or (t_unix, None)), marks)
            cur, marks = (t_unix, msg), []
        if cur is not None or marks:
            yield (*(cur or (self.anchor[0] if self.anchor else 0.0, None)), marks)

    def _play_marks(self) -> None:
        """The marks left once a record is handled, in order: a plan began (planned here) or was applied, a
        stale check found a vehicle stale."""
        feed, runner = self.plan_feed, self.runner
        while feed is not None and runner is not None and feed.pending:
            if feed.pending[0].kind == BEGAN:
                self.host.plan(self.clock.t)  # takes the mark
            elif (mark := feed.take(APPLIED)) is not None:
                runner.apply_next(mark.t_s)
            elif (mark := feed.take(STALE)) is not None:
                self._stale(mark.t_s)

    def _service_s(self, t_unix: float, t0_unix: float) -> float:
        """Service time of a record stamped ``t_unix``: on the live service's clock when the log carries it
        (its SYSTEM_TIME), else counted from the first record ``t0_unix``."""
        if self.anchor is not None:
            return self.anchor[1] + (t_unix - self.anchor[0]) * self.speedup
        return (t_unix - t0_unix) * self.speedup

    def _stale(self, t: float) -> None:
        for ev in self.fleet.check_stale(t):
            self._on_event(ev)

    def precheck(self) -> None:
        """:meth:`_check`'s verdict from the pre-scan, before replaying: no record, or no position report
        of the profile's vehicles (the web replay says so before it serves a page)."""
        if self.scan.records == 0:
            why = "it ends inside its first record" if self.scan.truncated else "no MAVLink record"
            raise InputError(f"{self.path}: not a usable tlog: {why}")
        ids = sorted(v.sysid for v in self.profile.vehicles)
        if not self.scan.positions_from & set(ids):
            heard = ", ".join(map(str, sorted(self.scan.positions_from))) or "none"
            raise InputError(f"{self.path}: no usable GLOBAL_POSITION_INT from the profile's vehicles "
                             f"(system ids {', '.join(map(str, ids))}; heard {heard})")  # fmt: skip

    def _check(self) -> None:
        if self.counts["records"] == 0:
            why = "it ends inside its first record" if self.read_stats.truncated else "no MAVLink record"
            raise InputError(f"{self.path}: not a usable tlog: {why}")
        ids = sorted(v.sysid for v in self.profile.vehicles)
        if not self.fixed & set(ids):
            raise InputError(
                f"{self.path}: no usable GLOBAL_POSITION_INT from the profile's vehicles "
                f"(system ids {', '.join(map(str, ids))}; heard {self.fleet_ids() or 'none'})"
            )

    def fleet_ids(self) -> str:
        return ", ".join(str(v.sysid) for v in self.fleet)

    # --- report -----------------------------------------------------------------------------------------
    def reported_positions(self) -> Truth:
        """The fixes of every scored vehicle on a common 2 s grid (where all of them are known)."""
        self.fix_log.flush()
        return self.grid.truth({v.sysid: v.role for v in self.profile.vehicles})

    def agreement(self) -> dict[str, Any]:
        """Distance from each recorded guidance target to the replayed target nearest in time (<= 1 s), of
        every relay pooled; several relays: each relay's in ``relays`` {sysid: the same fields}."""
        per = {sid: _distances(self.recorded_targets[sid], drv.targets) for sid, drv in self.drivers.items()}
        out = _summary(np.concatenate([*per.values(), np.zeros(0)]))
        if len(per) > 1:
            out["relays"] = {str(sid): _summary(d) for sid, d in per.items()}
        return out

    def report(self, report_path: str | None = None, *, plots: bool = True) -> dict[str, Any]:
        p = self.profile
        truth = self.reported_positions()
        trackers = [v.sysid for v in p.by_role("tracker")]
        score = score_truth(truth, radio_range_m(p), p.radio.mode, trackers=trackers,
                            relays=self.relay_sysids)  # fmt: skip
        d = self.driver.stats() if self.driver is not None else None
        if len(self.drivers) > 1:  # the sums, and each relay's own (report per_relay)
            d = combined_stats({sid: drv.stats() for sid, drv in self.drivers.items()})
        would_send = sum((drv.would_send for drv in self.drivers.values()), Counter())
        rs = self.read_stats
        counters = {
            "ingest": dict(self.ingest.counts), "fleet": dict(self.fleet.counts),
            "mission": dict(self.mission.counts), "driver": d.as_dict() if d is not None else {},
            "would_send": dict(would_send), "recorded": dict(self.recorded), "events": self.events,
        }  # fmt: skip
        if len(self.drivers) > 1:
            counters["would_send_per_relay"] = {str(s): dict(v.would_send) for s, v in self.drivers.items()}
        settings = {**run_settings(p, p.seed, d.guidance if d else "-"), "run": "replay-tlog"}
        report = build_report(
            profile=p.name, settings=settings, duration_s=self.clock.t - self.t_first_s, wall_s=self.wall_s,
            recorder=self.recorder, setpoints_sent=d.setpoints_sent if d is not None else 0,
            messages_in=self.ingest.counts["messages_in"],
            messages_out=sum(drv.messages_out for drv in self.drivers.values()), score=score,
            counters=counters,
        )  # fmt: skip
        report["truth_known"] = False
        report["scored_on"] = "reported positions (tlog fixes interpolated to a 2 s grid)"
        report["tlog"] = {"path": str(self.path), "records": rs.records, "unknown_id": rs.unknown_id,
                          "skipped_bytes": rs.skipped_bytes, "truncated": rs.truncated,
                          "speedup": self.speedup, "speedup_source": self.speedup_source,
                          "plans_at": "marks" if self.plan_feed is not None else "grid",
                          "marks": self.counts["marks"],
                          **(dict(self.plan_feed.counts) if self.plan_feed is not None else {})}  # fmt: skip
        report["guidance_agreement"] = self.agreement()
        report["on_fixes"] = self.fix_score.as_dict(self.fix_log)  # as the live report counts them
        replayed_s = self.clock.t - self.t_first_s
        report["vehicle_s_per_wall_s"] = replayed_s / self.wall_s if self.wall_s > 0 else None
        return finish(report, report_path, self.recorder, truth, plots=plots, profile=p)


def _distances(rec: list[tuple[float, float, float]], rep: list[tuple[float, float, float]]) -> np.ndarray:
    """Metres from each recorded (t, x, y) to the replayed target nearest in time, if within 1 s."""
    if not rec or not rep:
        return np.zeros(0)
    rt = np.array([r[0] for r in rep])
    d = []
    for t, x, y in rec:
        i = int(np.clip(np.searchsorted(rt, t), 1, len(rt) - 1)) if len(rt) > 1 else 0
        j = i if len(rt) == 1 or abs(rt[i] - t) < abs(rt[i - 1] - t) else i - 1
        if abs(rt[j] - t) <= 1.0:
            d.append(math.hypot(rep[j][1] - x, rep[j][2] - y))
    return np.asarray(d, dtype=float)


def _summary(a: np.ndarray) -> dict[str, Any]:
    if not a.size:
        return {"compared": 0}
    return {"compared": int(a.size), "median_m": float(np.median(a)),
            "p95_m": float(np.percentile(a, 95)), "max_m": float(a.max())}  # fmt: skip


def replay_tlog(profile: Profile, path: str | Path, *, speedup: float | None = None,
                duration_s: float | None = None, report_path: str | None = None,
                plots: bool = True) -> dict[str, Any]:  # fmt: skip
    """Feed the log at ``path`` through the service's logic and return (and write) the report."""
    r = TlogReplay(profile, path, speedup=speedup, duration_s=duration_s)
    r.run()
    return r.report(report_path, plots=plots)
