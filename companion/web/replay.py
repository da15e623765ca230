"""``companion replay PROFILE [--tlog FILE] --web HOST:PORT``: an offline replay played in the page at a
chosen speed.

The offline replays have no event loop and no clock: they run their loop as fast as the CPU allows.
:class:`PacedReplay` drives the same loop one step at a time on the wall clock (``ProfileReplay.steps()``:
a fixed tick; ``TlogReplay.steps()``: one record of the log, on the tlog replay's one FlightHost +
Schedule), ``speed`` vehicle seconds per wall second, and publishes on a
:class:`~companion.service.bus.Bus` what the live service publishes (``service/status``,
``vehicle/<id>/state``, ``network``, ``relay/plan``, ``service/event``) plus the page's topics
(``web/estimates``, ``network/links``, ``service/health`` and, when the replay knows the truth - a profile
replay; a log has none - ``truth/score``), every ``status_period_s`` of replay time (at most 10 times a
wall second). The page's server runs beside it on the same loop; the loop yields at least every
``YIELD_WALL_S``, so a fast replay never starves the page.

Pause / resume (the page's operator controls, :meth:`operator`) pause the playback: the replay is the
thing the operator is watching. The report is the replay's own and does not depend on the pacing (only its
wall-clock fields do).
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import signal
import sys
from typing import Any

from companion.errors import CompanionError, ParameterError
from companion.service.bus import Bus
from companion.service.drivers.multi import relay_engagement
from companion.service.gcs import severity_name
from companion.service.telemetry import estimate_payloads, network_payload, vehicle_state_payload
from companion.web.extras import HealthTracker, TruthScorer, links_payload
from companion.web.relays import drivers_of

YIELD_WALL_S = 0.02
#: ahead of the wall clock by less than this: go on (a log's records are ~1 ms of wall time apart at x60)
MIN_SLEEP_S = 0.002
MAX_PUBLISH_HZ = 10.0


class PacedReplay:
    """See the module docstring. ``replay``: a ``ProfileReplay`` or a ``TlogReplay`` (not yet run)."""

    def __init__(self, replay: Any, bus: Bus, *, speed: float) -> None:
        self.replay = replay
        self.bus = bus
        self.speed = float(speed)
        p = replay.profile
        self.period_s = max(p.service.status_period_s, self.speed / MAX_PUBLISH_HZ)
        self._running = asyncio.Event()
        self._running.set()
        self.health = HealthTracker()
        trackers = [v.sysid for v in p.by_role("tracker")]
        self.scorer = TruthScorer(p.radio.range_km * 1000.0, p.radio.mode, trackers, replay.relay_sysid,
                                  replay.mission.relay_sysids)  # fmt: skip
        self._truth_seen = 0
        self._events_seen = 0
        self._plans_seen = -1
        self.published_ticks = 0
        self.paused_wall_s = 0.0
        self.stopped = False  # set by stop(): the loop ends after the current tick (the report covers it)

    def stop(self) -> None:
        self.stopped = True
        self._running.set()

    # --- the operator hook ------------------------------------------------------------------------------
    def operator(self, action: str, source: str) -> tuple[bool, str]:
        if action == "pause":
            if not self._running.is_set():
                return False, "the replay is already paused"
            self._running.clear()
            return True, f"replay paused at {self.replay.t_s:.0f} s (by {source})"
        if action == "resume":
            if self._running.is_set():
                return False, "the replay is not paused"
            self._running.set()
            return True, f"replay resumed at {self.replay.t_s:.0f} s (by {source})"
        return False, f"unknown action {action!r}"

    # --- publishing -------------------------------------------------------------------------------------
    def status(self, state: str, t_s: float) -> dict[str, Any]:
        r = self.replay
        d = r.driver.stats() if r.driver is not None else None
        return {
            "state": state,
            "profile": r.profile.name,
            "t_s": t_s,
            "speedup": self.speed,
            "plans": int(r.mission.counts.get("plans", 0)),
            "driver_state": d.state if d is not None else "-",
            "setpoints_sent": d.setpoints_sent if d is not None else 0,
            **self._io_counts(),
            "bad_data": 0,
            "probability": r.mission.last_plan.probability if r.mission.last_plan is not None else None,
            "connected": None,
            "vehicles": len(r.fleet),
            **(fs.running() if (fs := getattr(r, "fix_score", None)) is not None else {}),  # a tlog replay
        }

    def _io_counts(self) -> dict[str, int]:
        r = self.replay
        ingest = getattr(r, "ingest", None)  # a tlog replay: what went through the service's receive path
        if ingest is not None:
            out = r.driver.messages_out if r.driver is not None else 0
            return {"messages_in": int(ingest.counts["messages_in"]), "messages_out": int(out)}
        return {"messages_in": int(r.counts["messages_in"]), "messages_out": int(r.counts["messages_out"])}

    def publish(self, t_s: float, loop_lag_ms: float | None) -> None:
        r, bus = self.replay, self.bus
        net = r.mission.network(t_s)
        for v in r.fleet:
            if v.discovered:
                bus.publish(f"vehicle/{v.sysid}/state", vehicle_state_payload(v), retain=True)
        rows = estimate_payloads(r.mission, r.fleet, r.frame, t_s)
        bus.publish("web/estimates", {"t_s": t_s, "estimates": [p for _, p in rows]})
        bus.publish("network", network_payload(net, r.mission))
        plans = int(r.mission.counts.get("plans", 0))
        if plans != self._plans_seen:
            self._plans_seen = plans
            drivers = drivers_of(r)
            payload = r.mission.plan_payload(lambda sid: relay_engagement(drivers.get(sid), sid))
            if payload is not None:
                bus.publish("relay/plan", payload)
                for sysid, one in (payload.get("relays") or {}).items():  # several relays: each its own
                    bus.publish(f"relay/{sysid}/plan", one)
        bus.publish("network/links", links_payload(r.mission, t_s, drivers_of(r)))
        bus.publish("service/health", self.health.payload(r, t_s, loop_lag_ms))
        for ev in r.events[self._events_seen :]:
            sev = ev.get("severity")  # a tlog replay keeps the number
            bus.publish("service/event", {**ev, "severity": severity_name(sev)} if type(sev) is int else ev)
        self._events_seen = len(r.events)
        batch = []
        truth_t, truth_xy = getattr(r, "truth_t", ()), getattr(r, "truth_xy", {})  # a log has no truth
        while self._truth_seen < len(truth_t):
            k = self._truth_seen
            batch.append((truth_t[k], {s: xy[k] for s, xy in truth_xy.items() if k < len(xy)}))
            self._truth_seen += 1
        for score in self.scorer.steps(batch):
            bus.publish("truth/score", score)
        status = self.status("online", t_s)
        status["connected"] = net.connected
        bus.publish("service/status", status, retain=True)
        self.published_ticks += 1

    # --- the paced loop ---------------------------------------------------------------------------------
    async def run(self) -> None:
        """Play the whole replay (then ``replay.report()`` as usual)."""
        loop = asyncio.get_running_loop()
        wall0 = loop.time()
        next_pub = -math.inf
        t_start: float | None = None  # the first step's time (a log starts at its own service time)
        last_yield = wall0
        lag_ms: float | None = None
        self.bus.publish("service/status", self.status("starting", 0.0), retain=True)
        ticks = self.replay.steps()
        for t in ticks:
            if self.stopped:
                ticks.close()  # the replay's counters are taken on close
                break
            if t_start is None:
                t_start = t
            if t >= next_pub:
                self.publish(t, lag_ms)
                next_pub = t + self.period_s
            ahead_s = wall0 + self.paused_wall_s + (t - t_start) / self.speed - loop.time()
            if ahead_s > MIN_SLEEP_S:
                due = loop.time() + ahead_s
                await asyncio.sleep(ahead_s)
                lag_ms = max(0.0, (loop.time() - due) * 1e3)
                last_yield = loop.time()
            elif loop.time() - last_yield > YIELD_WALL_S:  # behind schedule: still let the page run
                await asyncio.sleep(0)
                last_yield = loop.time()
            if not self._running.is_set():
                paused_at = loop.time()
                self.publish(t, lag_ms)
                await self._running.wait()
                self.paused_wall_s += loop.time() - paused_at
        self.publish(self.replay.t_s, lag_ms)
        self.bus.publish("service/status", self.status("offline", self.replay.t_s), retain=True)


async def serve_replay(replay: Any, address: str, *, speed: float, hold: bool, info: dict[str, Any],
                       what: str | None = None) -> None:  # fmt: skip
    """Run ``replay`` paced in the page served at ``address`` (the URL is printed on stderr). ``hold``: keep
    the page up after the end until SIGINT / SIGTERM. SIGINT during the replay ends it early (the report
    covers what was replayed)."""
    from companion.web.server import WebServer

    bus = Bus()
    paced = PacedReplay(replay, bus, speed=speed)
    web = WebServer(bus, address, operator=paced.operator, info={**info, "kind": "replay", "speed": speed})
    web.bind()
    name = what or replay.profile.name
    print(f"companion: replaying {name} at x{speed:g}, page {web.url} (Ctrl-C to stop)", file=sys.stderr,
          flush=True)  # fmt: skip
    done = asyncio.Event()
    loop = asyncio.get_running_loop()

    def interrupt() -> None:
        paced.stop()
        done.set()

    sigs = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(NotImplementedError, RuntimeError, ValueError):
            loop.add_signal_handler(sig, interrupt)
            sigs.append(sig)
    try:
        await _play(paced, web, hold, done)
    except BaseExceptionGroup as group:  # one clear error (a log with no usable record), not a group of one
        first = group.exceptions[0] if len(group.exceptions) == 1 else None
        if isinstance(first, CompanionError):
            raise first from None
        raise
    finally:
        for sig in sigs:
            loop.remove_signal_handler(sig)


async def _play(paced: PacedReplay, web: Any, hold: bool, done: asyncio.Event) -> None:
    async with asyncio.TaskGroup() as tg:
        server = tg.create_task(web.run(), name="web")
        try:
            await paced.run()
            if hold and not paced.stopped:
                print("companion: replay finished; the page stays up until Ctrl-C", file=sys.stderr,
                      flush=True)  # fmt: skip
                await done.wait()
        finally:
            web.stop()
            await asyncio.wait([server], timeout=5.0)
            server.cancel()  # no-op when it returned


def replay_info(profile: Any, relay: int | None) -> dict[str, Any]:
    """The page's static facts for a replay of ``profile`` (as :func:`companion.web.live.page_info`)."""
    o = profile.origin
    return {"profile": profile.name, "mode": profile.radio.mode, "range_m": profile.radio.range_km * 1000.0,
            "relay": relay, "relays": [v.sysid for v in profile.by_role("relay")],
            "origin": {"lat_deg": o.lat_deg, "lon_deg": o.lon_deg},
            "roles": {str(v.sysid): v.role for v in profile.vehicles},
            "tile_url": profile.web.tile_url}  # fmt: skip


def replay_in_page(profile: Any, address: str, *, speed: float, hold: bool = False,
                   profile_path: str | None = None, seed: int | None = None, duration_s: float | None = None,
                   report_path: str | None = None, plots: bool = True) -> dict[str, Any]:  # fmt: skip
    """``companion replay PROFILE --web``: the replay played in the page, then its report (as
    ``replay_profile`` returns it)."""
    from companion.offline.profile import ProfileReplay

    if not hasattr(ProfileReplay, "steps"):  # the tick-at-a-time loop this needs (see the module docstring)
        raise ParameterError("--web", "this offline replay cannot be paced (no ProfileReplay.steps())")
    r = ProfileReplay(profile, profile_path=profile_path, seed=seed, duration_s=duration_s)
    asyncio.run(serve_replay(r, address, speed=speed, hold=hold, info=replay_info(profile, r.relay_sysid)))
    report: dict[str, Any] = r.report(report_path, plots=plots)
    return report


def tlog_in_page(profile: Any, path: str, address: str, *, speed: float, hold: bool = False,
                 speedup: float | None = None, duration_s: float | None = None,
                 report_path: str | None = None, plots: bool = True) -> dict[str, Any]:  # fmt: skip
    """``companion replay PROFILE --tlog FILE --web``: the log played in the page, then its report (as
    ``replay_tlog`` returns it)."""
    from companion.offline.tlog import TlogReplay

    r = TlogReplay(profile, path, speedup=speedup, duration_s=duration_s)
    r.precheck()  # an unusable log is one line, before a page is served
    info = {**replay_info(profile, r.relay_sysid), "tlog": str(path)}
    asyncio.run(serve_replay(r, address, speed=speed, hold=hold, info=info, what=f"{path} ({profile.name})"))
    report: dict[str, Any] = r.report(report_path, plots=plots)
    return report
