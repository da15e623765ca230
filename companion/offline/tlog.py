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

Time: a tlog is stamped in wall time, the vehicles count vehicle time. A log this service recorded
carries its own clock: with every heartbeat the companion sends SYSTEM_TIME (wall time and service time
read together), so the replay runs on exactly the live service's time, ``service_ms / 1000 + (t_unix -
t_unix_of_it) * speedup`` with the speed-up from the first and last of them (``speedup_source``
"companion"), and plans at the same fixes the live run did. Other logs: the speed-up is inferred from the
position reports (``Δtime_boot_ms / Δwall``, median over vehicles, "inferred") unless given
(``speedup``), and service time is ``(t_unix - t_first) * speedup``.

Connectivity is scored on the *reported* positions (no truth in a log): the fixes of the trackers and of
the relay, interpolated to a 2 s grid where all are known, with the bench's rules
(:func:`companion.service.report.score_truth`); ``scored_on`` says so. A truncated last record (a crash
mid-write) ends the log cleanly and is reported (``tlog.truncated``); a log with no usable record, or no
position of the profile's vehicles, is an :class:`~companion.errors.InputError`.
"""

from __future__ import annotations

import math
import statistics
import time
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass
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
from companion.profiles import Profile
from companion.service.acks import CommandTracker
from companion.service.drivers.replay import ReplayRelayDriver
from companion.service.fleet import Fix, FleetEvent, FleetVehicle
from companion.service.host import FlightHost, Schedule
from companion.service.ingest import Ingest, IngestHooks
from companion.service.links import Links
from companion.service.report import Recorder, Truth, build_report, score_truth
from companion.settings import driver_settings, radio_range_m

_GPI = mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
_SYSTIME = mav.MAVLINK_MSG_ID_SYSTEM_TIME
MAVSDK_COMPONENT = 192
SCORE_STEP_S = 2.0


@dataclass(frozen=True, slots=True)
class LogClock:
    """What one pre-scan of a log says about its time: ``anchor`` = (unix s, service s) of the recording
    service's first own SYSTEM_TIME (None if it sent none), ``own_speedup`` from its first to last one
    (None under 0.2 s of wall time or 1 s of service time), ``vehicle_speedup`` = Δtime_boot_ms / Δwall of
    GLOBAL_POSITION_INT, median over vehicles (None if too short); ``records`` read and the system ids that
    sent GLOBAL_POSITION_INT (``positions_from``), whether it ends inside a record."""

    anchor: tuple[float, float] | None
    own_speedup: float | None
    vehicle_speedup: float | None
    records: int = 0
    positions_from: frozenset[int] = frozenset()
    truncated: bool = False


def scan_clock(path: str | Path, own: tuple[int, int]) -> LogClock:
    """One pass over the log for :class:`LogClock`."""
    first: dict[int, tuple[float, float]] = {}
    last: dict[int, tuple[float, float]] = {}
    own_first: tuple[float, float] | None = None
    own_last: tuple[float, float] | None = None
    records = 0
    reader = read_tlog(path)
    for t_unix, msg in reader:
        records += 1
        mid = msg.get_msgId()
        if mid == _GPI:
            s = msg.get_srcSystem()
            first.setdefault(s, (t_unix, msg.time_boot_ms / 1000.0))
            last[s] = (t_unix, msg.time_boot_ms / 1000.0)
        elif mid == _SYSTIME and (msg.get_srcSystem(), msg.get_srcComponent()) == own:
            own_last = (msg.time_unix_usec / 1e6, msg.time_boot_ms / 1000.0)
            own_first = own_first or own_last
    ratios = []
    for s, (w0, b0) in first.items():
        w1, b1 = last[s]
        if w1 - w0 > 0.2 and b1 - b0 > 1.0:
            ratios.append((b1 - b0) / (w1 - w0))
    own_rate = None
    if own_first is not None and own_last is not None:
        span = own_last[0] - own_first[0]
        # SYSTEM_TIME carries both clocks to the microsecond and millisecond: a fifth of a wall second and
        # a vehicle second of them give the speed-up well (a short test run has no more)
        if span >= 0.2 and own_last[1] - own_first[1] >= 1.0:
            own_rate = (own_last[1] - own_first[1]) / span
    vehicle_rate = statistics.median(ratios) if ratios else None
    return LogClock(own_first, own_rate, vehicle_rate, records, frozenset(first), reader.stats.truncated)


class TlogReplay:
    """One pass of a log through the service's logic (module docstring)."""

    def __init__(self, profile: Profile, path: str | Path, *, speedup: float | None = None,
                 duration_s: float | None = None) -> None:  # fmt: skip
        self.profile = p = profile
        self.path = Path(path)
        self.duration_s = duration_s
        relay = p.relay
        self.relay_sysid = relay.sysid if relay is not None else None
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
        from companion.service.fleet import Fleet

        self.fleet = Fleet({v.sysid: v.role for v in p.vehicles}, stale_after_s=p.estimator.stale_after_s)
        self.mission = make_mission(p, self.frame, self.fleet)
        self.clock = ManualClock()
        self.t_first_s = 0.0  # service time of the first record
        self.links = Links(Router(now=self.clock.now_s), MavCodec(*self.own))
        self.endpoint = MemoryEndpoint("tlog")
        self.recorder = Recorder()
        self.events: list[dict[str, Any]] = []
        self.counts: Counter[str] = Counter()
        self.recorded: Counter[str] = Counter()
        self.recorded_targets: list[tuple[float, float, float]] = []
        self.fixes: dict[int, list[tuple[float, float, float]]] = {}
        hooks = IngestHooks(self._on_event, self._on_fix, lambda _t, _m: None, self._on_text)
        self.ingest = Ingest(clock=self.clock, frame=self.frame, fleet=self.fleet, links=self.links,
                             acks=CommandTracker(self.links.send), hooks=hooks, own=self.own)  # fmt: skip
        self.driver: ReplayRelayDriver | None = None
        if self.relay_sysid is not None:
            self.driver = ReplayRelayDriver(driver_settings(p), self.frame, self.fleet, self.relay_sysid,
                                            None, self._event, keep_targets=True)  # fmt: skip
        self.host = FlightHost(self.mission, self.recorder, self.driver, self._event,
                               record_period_s=p.service.record_period_s,
                               stale_after_s=p.estimator.stale_after_s)  # fmt: skip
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
        self.fixes.setdefault(v.sysid, []).append((fix.t_s, fix.x_m, fix.y_m))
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
        if lat is not None and lon is not None and msg.target_system == self.relay_sysid:
            self.recorded["guidance_to_relay"] += 1
            e, n, _ = self.frame.to_enu(lat, lon, 0.0)
            self.recorded_targets.append((t, float(e), float(n)))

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
        sched.every(p.service.stale_check_period_s, self._stale, "supervisor")
        if self.driver is not None:
            sched.every(p.planner.step_s, self.host.plan, "planning")
            sched.every(1.0 / driver_settings(p).stream_hz, self.driver.tick, "relay-stream")
        sched.start(0.0)
        reader = read_tlog(self.path)
        self.wall_s = 0.0
        wall0 = time.perf_counter()
        t0: float | None = None
        try:
            for t_unix, msg in reader:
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
                self.counts["records"] += 1
                if self._is_own(msg):
                    self._recorded_guidance(msg, now)
                else:
                    self.ingest.receive(self.endpoint, bytes(msg.get_msgbuf()), f"tlog:{msg.get_srcSystem()}")
                self.wall_s += time.perf_counter() - wall0
                yield now
                wall0 = time.perf_counter()
            self.wall_s += time.perf_counter() - wall0
        finally:
            self.read_stats = reader.stats
        self._check()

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
        if not any(self.fixes.get(s) for s in ids):
            raise InputError(f"{self.path}: no usable GLOBAL_POSITION_INT from the profile's vehicles "
                             f"(system ids {', '.join(map(str, ids))}; heard {self.fleet_ids() or 'none'})")

    def fleet_ids(self) -> str:
        return ", ".join(str(v.sysid) for v in self.fleet)

    # --- report -----------------------------------------------------------------------------------------
    def reported_positions(self) -> Truth:
        """The fixes of every vehicle on a common 2 s grid (where all of the scored ones are known)."""
        roles: dict[int, str] = {v.sysid: v.role for v in self.profile.vehicles}
        scored = [s for s in (*[v.sysid for v in self.profile.by_role("tracker")], self.relay_sysid)
                  if s is not None and self.fixes.get(s)]  # fmt: skip
        if not scored:
            return Truth(np.zeros(0), {}, roles)
        lo = max(self.fixes[s][0][0] for s in scored)
        hi = min(self.fixes[s][-1][0] for s in scored)
        t = np.arange(math.ceil(lo / SCORE_STEP_S) * SCORE_STEP_S, hi + 1e-9, SCORE_STEP_S)
        pos = {}
        for s in scored:
            a = np.asarray(self.fixes[s])
            pos[s] = np.column_stack([np.interp(t, a[:, 0], a[:, 1]), np.interp(t, a[:, 0], a[:, 2])])
        return Truth(t, pos, roles)

    def agreement(self) -> dict[str, Any]:
        """Distance from each recorded guidance target to the replayed target nearest in time (<= 1 s)."""
        rec, rep = self.recorded_targets, self.driver.targets if self.driver is not None else []
        if not rec or not rep:
            return {"compared": 0}
        rt = np.array([r[0] for r in rep])
        d = []
        for t, x, y in rec:
            i = int(np.clip(np.searchsorted(rt, t), 1, len(rt) - 1)) if len(rt) > 1 else 0
            j = i if len(rt) == 1 or abs(rt[i] - t) < abs(rt[i - 1] - t) else i - 1
            if abs(rt[j] - t) <= 1.0:
                d.append(math.hypot(rep[j][1] - x, rep[j][2] - y))
        if not d:
            return {"compared": 0}
        a = np.asarray(d)
        return {"compared": int(a.size), "median_m": float(np.median(a)),
                "p95_m": float(np.percentile(a, 95)), "max_m": float(a.max())}  # fmt: skip

    def report(self, report_path: str | None = None, *, plots: bool = True) -> dict[str, Any]:
        p = self.profile
        truth = self.reported_positions()
        trackers = [v.sysid for v in p.by_role("tracker")]
        score = score_truth(truth, radio_range_m(p), p.radio.mode, trackers=trackers,
                            relay=self.relay_sysid)  # fmt: skip
        d = self.driver.stats() if self.driver is not None else None
        rs = self.read_stats
        counters = {
            "ingest": dict(self.ingest.counts), "fleet": dict(self.fleet.counts),
            "mission": dict(self.mission.counts), "driver": d.as_dict() if d is not None else {},
            "would_send": dict(self.driver.would_send) if self.driver is not None else {},
            "recorded": dict(self.recorded), "events": self.events,
        }  # fmt: skip
        settings = {**run_settings(p, p.seed, d.guidance if d else "-"), "run": "replay-tlog"}
        report = build_report(
            profile=p.name, settings=settings, duration_s=self.clock.t - self.t_first_s, wall_s=self.wall_s,
            recorder=self.recorder, setpoints_sent=d.setpoints_sent if d is not None else 0,
            messages_in=self.ingest.counts["messages_in"],
            messages_out=self.driver.messages_out if self.driver is not None else 0, score=score,
            counters=counters,
        )  # fmt: skip
        report["truth_known"] = False
        report["scored_on"] = "reported positions (tlog fixes interpolated to a 2 s grid)"
        report["tlog"] = {"path": str(self.path), "records": rs.records, "unknown_id": rs.unknown_id,
                          "skipped_bytes": rs.skipped_bytes, "truncated": rs.truncated,
                          "speedup": self.speedup, "speedup_source": self.speedup_source}  # fmt: skip
        report["guidance_agreement"] = self.agreement()
        replayed_s = self.clock.t - self.t_first_s
        report["vehicle_s_per_wall_s"] = replayed_s / self.wall_s if self.wall_s > 0 else None
        return finish(report, report_path, self.recorder, truth, plots=plots, profile=p)


def replay_tlog(profile: Profile, path: str | Path, *, speedup: float | None = None,
                duration_s: float | None = None, report_path: str | None = None,
                plots: bool = True) -> dict[str, Any]:  # fmt: skip
    """Feed the log at ``path`` through the service's logic and return (and write) the report."""
    r = TlogReplay(profile, path, speedup=speedup, duration_s=duration_s)
    r.run()
    return r.report(report_path, plots=plots)
