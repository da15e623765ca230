"""``companion replay PROFILE``: the whole profile flown offline through the live service's logic.

No sockets, no event loop, no clock: a fixed-step loop at the sim's position rate (``sim.stream_hz``, 5 Hz:
every vehicle reports at the same vehicle instants ``k / stream_hz``, as the sim does on the wire) drives

* the sim vehicles' steppable models (:func:`sim_vehicles.fleet.build_fleet`: the same scripted tracks,
  Random Waypoint targets, seeded GPS noise and autopilot personalities as ``--sim``),
* the service's flight logic (:class:`~companion.service.mission.Mission` around the
  :class:`~companion.core.engine.RelayEngine`: estimator decimation, planning on the ``planner.step_s``
  grid at relay fixes, relay state from its fix) and its fleet records (HEARTBEAT every 1 s, stale checks),
* the relay driver's rules (:class:`~companion.service.drivers.replay.ReplayRelayDriver`): MAVLink guidance
  messages built by the service's encoder and handed to the sim autopilot (packed by the companion's codec,
  so they carry a real header; then ``Autopilot.handle`` - the same code that answers them on the wire),
* the ILP tasker (``ilp.enabled``): every ``ilp.update_period_s`` the target-coverage ILP on the target
  fixes, each tracker sent DO_REPOSITION (or MISSION_ITEM_INT) and its ACK checked,
* the report writer of the live run (:mod:`companion.service.report`): recorder samples every
  ``service.record_period_s``, truth every ``sim.truth_period_s``, scored like ``companion bench relay``.

What is not replayed: the wire encoding of positions (degE7 / cm/s: < 1 cm, far below the 3 m GPS noise -
fixes go to the service in ENU directly) and per-vehicle boot times (the live timebase maps them away);
service time = vehicle time.

Determinism: a report depends only on the profile, the flags and the seed (noise streams per system id,
Random Waypoint seeds, Chapter 5 tracks); the only fields that differ between two runs are the wall-clock
ones listed in :data:`WALL_CLOCK_FIELDS`.
"""

from __future__ import annotations

import functools
import math
import time
from collections import Counter
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from companion.core.frames import FastLocalFrame, LocalFrame
from companion.errors import CompanionError, ProfileError
from companion.mavlink.codec import MavCodec
from companion.mavlink.dialect import MAVLinkMessage
from companion.mavlink.dialect import mavlink as mav
from companion.profiles import Profile
from companion.service.drivers.multi import combined_stats
from companion.service.drivers.replay import ReplayRelayDriver
from companion.service.fleet import Fix, Fleet
from companion.service.gcs import severity_name
from companion.service.host import FlightHost, Schedule
from companion.service.mission import Mission
from companion.service.report import (
    Recorder,
    Truth,
    build_report,
    estimator_error,
    save_plots,
    score_truth,
    write_report,
)
from companion.settings import driver_settings, make_engine, radio_range_m, relay_sysids

#: Report fields measured on the wall clock (everything else is a function of profile, flags and seed).
WALL_CLOCK_FIELDS = ("wall_s", "plan_latency_ms", "vehicle_s_per_wall_s", "files")
MAX_EVENTS = 200


def make_mission(profile: Profile, frame: LocalFrame, fleet: Fleet) -> Mission:
    """The live service's mission for ``profile`` (one relay, or k planned jointly)."""
    return Mission(
        make_engine(profile), frame, fleet, relay_sysids=relay_sysids(profile),
        range_m=radio_range_m(profile), mode=profile.radio.mode, altitude_m=profile.planner.altitude_m,
    )  # fmt: skip


class ProfileReplay:
    """One offline flight of a profile (module docstring). ``run()`` then ``report()``."""

    def __init__(self, profile: Profile, *, profile_path: str | None = None, seed: int | None = None,
                 duration_s: float | None = None, tasker: Any = None) -> None:  # fmt: skip
        """``tasker``: the ILP tasker to use (default: ``make_tasker(profile)`` when ``ilp.enabled``)."""
        from sim_vehicles.fleet import build_fleet

        self.profile = p = profile
        self.seed = p.seed if seed is None else int(seed)
        self.duration_s = float(duration_s if duration_s is not None else p.sim.duration_s)
        try:
            self.sim = build_fleet(p, profile_path=profile_path, seed=self.seed, armed=p.sim.armed,
                                   boot_spread_s=0.0, unix0_s=0.0, duration_s=self.duration_s)  # fmt: skip
        except CompanionError:
            raise
        except ValueError as exc:  # a vehicle envelope the sim cannot fly
            raise ProfileError(f"{profile_path or p.name}: vehicles: {exc}") from exc
        self.frame = FastLocalFrame(self.sim.frame.origin)
        self.aps = list(self.sim.autopilots)
        for ap in self.aps:
            ap.frame = self.frame  # same WGS-84 frame, scalar conversions without numpy (replay_geo)
        self.fleet = Fleet({v.sysid: v.role for v in p.vehicles}, stale_after_s=p.estimator.stale_after_s)
        self.mission = make_mission(p, self.frame, self.fleet)
        relay = p.relay
        self.relay_sysid = relay.sysid if relay is not None else None
        own = (p.service.system_id or self.relay_sysid or 1, p.service.component_id)
        self.codec = MavCodec(*own)
        self.recorder = Recorder()
        self.events: list[dict[str, Any]] = []
        self.counts: Counter[str] = Counter()
        self.tasking: Counter[str] = Counter()
        self.t_s = 0.0
        self.drivers: dict[int, ReplayRelayDriver] = {}  # one per relay, each its own engagement
        for sid in self.mission.relay_sysids:
            self.drivers[sid] = ReplayRelayDriver(
                driver_settings(p, sid), self.frame, self.fleet, sid, functools.partial(self.deliver,
                self.sim.by_sysid(sid)), self.event,
            )  # fmt: skip
        self.driver: ReplayRelayDriver | None = next(iter(self.drivers.values()), None)
        self.host = FlightHost(self.mission, self.recorder, self.driver, self.event,
                               record_period_s=p.service.record_period_s,
                               stale_after_s=p.estimator.stale_after_s, drivers=self.drivers)  # fmt: skip
        self.tasker: Any = tasker
        if p.ilp.enabled and tasker is None:
            from companion.service.tasking import make_tasker

            self.tasker = make_tasker(p)
        self.truth_t: list[float] = []
        self.truth_xy: dict[int, list[tuple[float, float]]] = {ap.sysid: [] for ap in self.aps}
        self.wall_s = 0.0

    # --- messages ---------------------------------------------------------------------------------------
    def event(self, text: str, severity: int) -> None:
        self.counts["events"] += 1
        if len(self.events) < MAX_EVENTS:
            self.events.append({"t_s": round(self.t_s, 3), "severity": severity_name(severity), "text": text})

    def deliver(self, ap: Any, msg: MAVLinkMessage) -> list[MAVLinkMessage]:
        """Pack ``msg`` with the companion's codec (header, sequence) and hand it to ``ap``; its replies."""
        self.codec.encode(msg)
        self.counts["messages_out"] += 1
        return self._replies(ap, [o.msg for o in ap.handle(msg, self.t_s)])

    def _replies(self, ap: Any, msgs: list[MAVLinkMessage]) -> list[MAVLinkMessage]:
        for m in msgs:
            self.counts["messages_in"] += 1
            if m.get_msgId() == mav.MAVLINK_MSG_ID_STATUSTEXT:
                text = m.text if isinstance(m.text, str) else bytes(m.text).decode("ascii", "replace")
                self.event(f"{ap.sysid}: {text.rstrip(chr(0))}", int(m.severity))
        return msgs

    # --- the loop ---------------------------------------------------------------------------------------
    def run(self) -> None:
        """The fixed-step loop: at each tick the vehicles move, the jobs due before the fixes run (HEARTBEATs,
        stale checks, truth), every vehicle reports, the plan slot and the driver's timers, then the jobs
        after the fixes (tasking, the recorder) - on the host's :class:`Schedule` grids."""
        for _ in self.steps():
            pass

    def steps(self) -> Iterator[float]:
        """:meth:`run` one tick at a time: yields each tick's vehicle time once it is done (``companion replay
        --web`` paces it on the wall clock). ``wall_s`` counts the time spent inside the ticks."""
        p = self.profile
        tick = 1.0 / p.sim.stream_hz
        before, after = Schedule(), Schedule()
        before.every(1.0, self._heartbeats, "heartbeat")
        before.every(p.service.stale_check_period_s, self._stale, "supervisor")
        before.every(p.sim.truth_period_s, self._truth, "truth")
        if self.tasker is not None:
            after.every(p.ilp.update_period_s, self._task, "tasking")
        after.every(p.service.record_period_s, self.host.record, "recorder")
        before.start(0.0)
        after.start(0.0)
        steps = math.floor(self.duration_s / tick + 1e-9)
        origin_alt = p.origin.alt_m
        self.wall_s = 0.0
        try:
            for k in range(steps + 1):
                wall0 = time.perf_counter()
                t = self.t_s = k * tick
                for ap in self.aps:
                    ap.vehicle.advance_to(t)
                    self._replies(ap, [o.msg for o in ap.poll(t)])
                before.until(t)
                for ap in self.aps:
                    self._fix(ap, t, origin_alt)
                if self.driver is not None:
                    self.host.plan(t)
                    for drv in self.drivers.values():
                        drv.tick(t)
                after.until(t)
                self.wall_s += time.perf_counter() - wall0
                yield t
        finally:  # also when a consumer stops early (the paced replay's Ctrl-C)
            self.counts.update(before.counts + after.counts)

    def _stale(self, t: float) -> None:
        for ev in self.fleet.check_stale(t):
            self.host.on_fleet_event(ev)

    def _heartbeats(self, t: float) -> None:
        for ap in self.aps:
            hb = ap.heartbeat()
            self.counts["messages_in"] += 1
            ev = self.fleet.heartbeat(ap.sysid, hb.type, hb.autopilot, hb.base_mode, hb.custom_mode,
                                      hb.system_status, t)  # fmt: skip
            if ev is not None:
                self.host.on_fleet_event(ev)

    def _fix(self, ap: Any, t: float, origin_alt: float) -> None:
        v = self.fleet.get(ap.sysid)
        if v is None or not v.discovered:
            return
        m = ap.sample(t)
        self.counts["messages_in"] += 1
        self.counts["positions"] += 1
        ev = self.fleet.touch(v, t)
        if ev is not None:
            self.host.on_fleet_event(ev)
        heading = math.pi / 2.0 - ap.vehicle.yaw_rad
        fix = Fix(
            t, m.x_m, m.y_m, m.up_m, m.vx_mps, m.vy_mps, math.nan, math.nan, origin_alt + m.up_m, heading
        )
        v.fix = fix
        self.host.on_fix(v, fix, t)

    def _truth(self, t: float) -> None:
        self.truth_t.append(t)
        for ap in self.aps:
            tr = ap.vehicle.truth()
            self.truth_xy[ap.sysid].append((tr.x_m, tr.y_m))

    # --- tasking (TrackerTasking.update, synchronous; the same steps from companion.service.tasking) --
    def _task(self, t: float) -> None:
        from companion.service.tasking import (
            WaypointOrder,
            count_solve,
            record_delivery,
            tasking_inputs,
            waypoints_of,
        )

        inputs = tasking_inputs(self.fleet, self.mission.targets)
        if inputs is None:
            self.tasking["skipped"] += 1
            return
        trackers, tpos, kpos = inputs
        try:
            assignment = self.tasker.assign(t, tpos, kpos)
            wps = waypoints_of(assignment, len(trackers))
        except CompanionError as exc:
            self.tasking["errors"] += 1
            self.event(f"Tasking failed: {exc}", mav.MAV_SEVERITY_ERROR)
            return
        count_solve(self.tasking, assignment)
        alt = self.profile.planner.altitude_m
        guidance = {v.sysid: v.guidance for v in self.profile.vehicles}
        for v, (x, y) in zip(trackers, wps.tolist(), strict=True):
            order = WaypointOrder.of(self.frame, v.sysid, x, y, alt, guidance.get(v.sysid))
            replies = self.deliver(self.sim.by_sysid(v.sysid), order.message)
            if order.mission_item:
                acks = [int(r.type) for r in replies if r.get_msgId() == mav.MAVLINK_MSG_ID_MISSION_ACK]
            else:
                acks = [int(r.result) for r in replies if r.get_msgId() == mav.MAVLINK_MSG_ID_COMMAND_ACK]
            record_delivery(self.tasking, self.event, order, acks[0] if acks else None)

    # --- report -----------------------------------------------------------------------------------------
    def truth(self) -> Truth:
        roles: dict[int, str] = {v.sysid: v.role for v in self.profile.vehicles}
        pos = {s: np.asarray(xy).reshape(-1, 2) for s, xy in self.truth_xy.items()}
        return Truth(np.asarray(self.truth_t), pos, roles)

    def report(self, report_path: str | None = None, *, plots: bool = True) -> dict[str, Any]:
        p = self.profile
        truth = self.truth()
        trackers = [v.sysid for v in p.by_role("tracker")]
        score = score_truth(truth, radio_range_m(p), p.radio.mode, trackers=trackers,
                            relays=self.mission.relay_sysids)  # fmt: skip
        d = self.driver.stats() if self.driver is not None else None
        if len(self.drivers) > 1:
            d = combined_stats({sid: drv.stats() for sid, drv in self.drivers.items()})
        counters = {
            "replay": dict(self.counts), "fleet": dict(self.fleet.counts),
            "mission": dict(self.mission.counts), "driver": d.as_dict() if d is not None else {},
            "tasking": dict(self.tasking),
            "vehicles": {str(ap.sysid): {"rejected": dict(ap.stats.rejected), "acks": dict(ap.stats.acks),
                                          "failsafes": ap.stats.failsafes} for ap in self.aps},
            "events": self.events,
        }  # fmt: skip
        settings = run_settings(p, self.seed, d.guidance if d is not None else "-")
        report = build_report(
            profile=p.name, settings=settings, duration_s=self.t_s, wall_s=self.wall_s,
            recorder=self.recorder, setpoints_sent=d.setpoints_sent if d is not None else 0,
            messages_in=self.counts["messages_in"], messages_out=self.counts["messages_out"], score=score,
            estimator=estimator_error(self.recorder, truth), counters=counters,
        )  # fmt: skip
        report["vehicle_s_per_wall_s"] = self.t_s / self.wall_s if self.wall_s > 0 else None
        return finish(report, report_path, self.recorder, truth, plots=plots, profile=p)


def run_settings(p: Profile, seed: int, guidance: str) -> dict[str, Any]:
    return {"run": "replay", "algorithm": p.planner.algorithm, "horizon_steps": p.planner.horizon_steps,
            "mode": p.radio.mode, "range_km": p.radio.range_km, "speedup": None, "relay_driver": "replay",
            "guidance": guidance, "seed": seed}  # fmt: skip


def finish(report: dict[str, Any], report_path: str | None, recorder: Recorder, truth: Truth | None, *,
           plots: bool, profile: Profile) -> dict[str, Any]:  # fmt: skip
    """Plots beside ``report_path`` and the JSON (like the live run's report)."""
    if report_path:
        out = Path(report_path)
        if plots:
            try:
                title = f"{profile.name}: {profile.planner.algorithm}, {profile.radio.mode}-hop, " \
                        f"{profile.radio.range_km:g} km (replay)"  # fmt: skip
                report["files"]["plots"] = save_plots(recorder, truth, out.with_suffix(""), title=title,
                                                      range_m=radio_range_m(profile),
                                                      mode=profile.radio.mode)  # fmt: skip
            except (OSError, ValueError) as exc:  # a plot must never lose the report
                report["files"]["plots_error"] = str(exc)
        report["files"]["report"] = str(out)
        write_report(report, out)
    return report


def replay_profile(profile: Profile, *, profile_path: str | None = None, seed: int | None = None,
                   duration_s: float | None = None, report_path: str | None = None,
                   plots: bool = True) -> dict[str, Any]:  # fmt: skip
    """Fly ``profile`` offline and return (and write) its report."""
    r = ProfileReplay(profile, profile_path=profile_path, seed=seed, duration_s=duration_s)
    r.run()
    return r.report(report_path, plots=plots)
