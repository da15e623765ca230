"""Bus topics the page needs beyond the service's own (published by :class:`ExtrasPublisher`).

==========================  ==================================================================================
``network/links``           ``t_s``, ``links`` [[a, b, p]] (relay-tracker always; tracker-tracker in
                            multi-hop when p >= ``MIN_LINK_P``: the link probabilities of thesis 4.31-4.37
                            for the estimates and their uncertainty radii), ``radius_m`` {sysid: r},
                            ``relay_m`` [x, y] | None, ``guidance_m`` [x, y] | None (the point on the
                            planned path at ``t_s``; on a live run the relay driver's last commanded
                            target when it has one: what the relay is being steered to), ``plan_m``
                            [[x, y]] | None (the planned path in ENU m: the page does not subscribe to
                            ``relay/plan``, whose geodetic path costs the flight loop ~2 ms a plan);
                            several relays: ``relays`` [each relay's position, plan, next guidance point
                            and engagement] (:mod:`companion.web.relays`) and every relay's links
``service/health``          ``t_s``, ``loop_lag_ms`` (wall lateness of this publisher's wake-ups: the event
                            loop's load), ``plan_latency_ms`` {last, p50, p99} (of the last 200 plans),
                            ``fix_lag_s`` (median service time since the vehicles' last fixes),
                            ``ages_s`` {sysid: s since the last message}, ``rejected`` {counter: n},
                            ``driver`` {state, guidance, setpoints_sent}, ``bus`` {published, dropped},
                            ``warnings`` [text] (overload: plan slots missed, task errors, loop lag, drops)
``web/estimates``           ``t_s``, ``estimates`` [the ``vehicle/<sysid>/estimate`` payloads]: the same
                            estimates at this publisher's rate. The page subscribes to these instead of
                            ``vehicle/+/estimate``, which the service builds at every status tick only while
                            someone subscribes (1.7 ms a tick for 20 vehicles: 14 % of a core at x80)
``truth/score``             ``t_s`` (service time of the truth step), ``connected`` (true positions, true
                            relay), ``ideal`` (some relay position connects them), ``connected_s``,
                            ``ideal_s``, ``ratio`` = connected_s / ideal_s so far (bench rules; several
                            relays: the k-relay network and its ideal, as ``bench relay --relays K``)
==========================  ==================================================================================

The sources are duck-typed (a live :class:`~companion.service.service.Service` or an offline replay both
have ``mission``, ``fleet``, ``recorder``): this module reads them, it does not change them.
"""

from __future__ import annotations

import asyncio
import csv
import io
import math
import statistics
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from companion.core.ideal import ideal_series
from companion.core.link import relay_link_vector, tracker_link_matrix
from companion.core.multirelay.ideal import ideal_k_series
from companion.core.multirelay.network import connected_series_k
from companion.core.planner.scoring import connected_series
from companion.service.telemetry import estimate_payloads
from companion.web.relays import drivers_of, relays_payload

Payload = dict[str, Any]
MIN_LINK_P = 0.01
LOOP_LAG_WARN_MS = 250.0
#: ingest counters that count rejected input (see companion.service.ingest)
REJECTED_INGEST = (
    "nonfinite",
    "bad_position",
    "time_backwards",
    "time_jump",
    "sysid_conflict",
    "undiscovered",
    "heartbeat_not_vehicle",
    "rate_limited",
    "shed_datagrams",
)


def links_payload(mission: Any, t_s: float, drivers: Mapping[int, Any] | None = None) -> Payload:
    """``network/links`` from a :class:`~companion.service.mission.Mission` at service time ``t_s``
    (``drivers``: sysid -> relay driver, for each relay's engagement when there are several)."""
    out: Payload = {
        "t_s": t_s,
        "links": [],
        "radius_m": {},
        "relay_m": None,
        "guidance_m": None,
        "plan_m": None,
    }
    relay = mission.relay_state(t_s)
    if relay is not None:
        out["relay_m"] = [round(relay.x_m, 1), round(relay.y_m, 1)]
    path = mission.path
    if path is not None:
        x, y, _, _ = path.at(t_s)
        out["guidance_m"] = [round(float(x), 1), round(float(y), 1)]
        out["plan_m"] = np.asarray(path.points_m, dtype=float).round(1).tolist()
    if len(mission.relay_sysids) > 1:
        out["relays"] = relays_payload(mission, t_s, drivers or {})
    engine = mission.engine
    if len(engine.bank) == 0:
        return out
    view = engine.view(t_s, peek=True)
    ids = [int(i) for i in view.ids]
    pos = np.asarray(view.pos_m, dtype=float).reshape(-1, 2)
    radius = np.asarray(view.radius_m, dtype=float)
    out["radius_m"] = {str(i): round(float(r), 1) for i, r in zip(ids, radius, strict=True)}
    links: list[list[Any]] = []
    for sid in mission.relay_sysids:  # every relay's links (one relay: the one)
        st = relay if sid == mission.relay_sysid else mission.relay_state(t_s, sid)
        if st is not None:
            p = relay_link_vector([[st.x_m, st.y_m]], pos, radius, mission.range_m)[0]
            links.extend([int(sid), i, round(float(pi), 4)] for i, pi in zip(ids, p, strict=True))
    if mission.mode == "multi" and len(ids) > 1:
        m = tracker_link_matrix(pos, radius, mission.range_m)
        iu, ju = np.triu_indices(len(ids), k=1)
        links.extend(
            [ids[a], ids[b], round(float(m[a, b]), 4)]
            for a, b in zip(iu, ju, strict=True)
            if m[a, b] >= MIN_LINK_P
        )
    out["links"] = links
    return out


class HealthTracker:
    """Builds ``service/health`` payloads; remembers the last counters to warn on increases."""

    def __init__(self) -> None:
        self._seen: dict[str, int] = {}
        self.warnings: list[str] = []

    def _increase(self, key: str, value: int, text: str) -> None:
        before = self._seen.get(key)
        self._seen[key] = value
        if before is not None and value > before:
            self.warnings = [*self.warnings[-4:], f"{text} (+{value - before}, {value} in all)"]

    def payload(self, src: Any, t_s: float, loop_lag_ms: float | None) -> Payload:
        mission, fleet = src.mission, src.fleet
        lat = (src.recorder.latencies_s.array[-200:, 0] * 1e3).tolist()
        last = mission.last_plan
        ages: dict[str, float] = {}
        lags: list[float] = []
        for v in fleet:
            if math.isfinite(v.last_msg_s):
                ages[str(v.sysid)] = round(max(0.0, t_s - v.last_msg_s), 2)
            if v.fix is not None and not v.stale:
                lags.append(t_s - v.fix.t_s)
        rejected: dict[str, int] = {}
        ingest = getattr(src, "ingest", None)
        if ingest is not None:
            tot = ingest.codec_totals()
            rejected.update(
                bad_frames=tot.bad_data, unknown_id=tot.unknown_id, bad_signature=tot.bad_signature
            )
            rejected.update({k: int(ingest.counts[k]) for k in REJECTED_INGEST if ingest.counts.get(k)})
        router = getattr(src, "router", None)
        if router is not None:
            rejected.update(unroutable=router.stats.unroutable, sysid_conflicts=router.stats.conflicts)
        for k, n in mission.counts.items():
            if k.startswith("estimator_") and k not in (
                "estimator_accepted",
                "estimator_decimated",
                "estimator_initialised",
            ):
                rejected[k] = int(n)
        missed = int(mission.counts.get("plan_slots_missed", 0))
        self._increase("missed", missed, "plan slots missed")
        counts: Mapping[str, int] = getattr(src, "counts", {})
        self._increase("task_errors", int(counts.get("task_errors", 0)), "periodic task errors")
        bus = getattr(src, "bus", None)
        if bus is not None:
            self._increase("bus_dropped", bus.stats.dropped, "bus messages dropped (a slow subscriber)")
        if loop_lag_ms is not None and loop_lag_ms > LOOP_LAG_WARN_MS:
            self.warnings = [*self.warnings[-4:], f"event loop {loop_lag_ms:.0f} ms late"]
        d = src.driver.stats() if getattr(src, "driver", None) is not None else None
        return {
            "t_s": t_s,
            "loop_lag_ms": loop_lag_ms,
            "plan_latency_ms": {
                "last": last.latency_s * 1e3 if last is not None else None,
                "p50": float(np.median(lat)) if lat else None,
                "p99": float(np.percentile(lat, 99)) if lat else None,
            },
            "plans": int(mission.counts.get("plans", 0)),
            "plan_slots_missed": missed,
            "fix_lag_s": statistics.median(lags) if lags else None,
            "ages_s": ages,
            "rejected": rejected,
            "driver": None
            if d is None
            else {"state": d.state, "guidance": d.guidance, "setpoints_sent": d.setpoints_sent},
            "bus": None if bus is None else {"published": bus.stats.published, "dropped": bus.stats.dropped},
            "warnings": list(self.warnings),
        }


class TruthScorer:
    """Running connected / ideal seconds on the truth grid (``companion bench relay``'s rules: a step
    counts when the network is connected at its start). Feed steps in time order; a batch is scored in one
    vectorised pass (a 90x run brings ~20 steps per wall second)."""

    def __init__(self, range_m: float, mode: str, trackers: list[int], relay: int | None,
                 relays: Sequence[int] = ()) -> None:  # fmt: skip
        """``relays`` (two or more): score the k-relay network against the k-relay ideal instead."""
        self.range_m, self.mode, self.trackers, self.relay = range_m, mode, trackers, relay
        self.relays = list(relays) if len(relays) > 1 else ([] if relay is None else [relay])
        self.connected_s = 0.0
        self.ideal_s = 0.0
        self._prev: tuple[float, bool, bool] | None = None

    def step(self, t_s: float, pos_m: Mapping[int, tuple[float, float]]) -> Payload | None:
        """The truth at ``t_s``; returns the ``truth/score`` of the previous step once it is closed."""
        out = self.steps([(t_s, pos_m)])
        return out[-1] if out else None

    def steps(self, batch: Sequence[tuple[float, Mapping[int, tuple[float, float]]]]) -> list[Payload]:
        """Several steps at once; the ``truth/score`` of every step closed by them (time order)."""
        rels = self.relays
        if not self.trackers or not rels:
            return []
        need = [*self.trackers, *rels]
        rows = [(t, pos) for t, pos in batch if all(s in pos for s in need)]
        if not rows:
            return []
        t = np.array([r[0] for r in rows])
        pos = np.array([[r[1][s] for r in rows] for s in self.trackers], dtype=float)  # (N, T, 2)
        relay = np.array([[r[1][s] for r in rows] for s in rels], dtype=float)  # (k, T, 2)
        if len(rels) == 1:
            conn = connected_series(pos, relay[0], self.range_m, self.mode)  # type: ignore[arg-type]
            ideal = ideal_series(pos, self.range_m, self.mode)  # type: ignore[arg-type]
        else:  # the bound's upper side, as the report's ratio (exact for k = 2)
            conn = connected_series_k(pos, relay, self.range_m, self.mode)
            ik = ideal_k_series(pos, [self.range_m], self.mode, len(rels))  # type: ignore[arg-type]
            ideal = ik.ranges[0].upper
        out = []
        for k in range(t.size):
            prev, self._prev = self._prev, (float(t[k]), bool(conn[k]), bool(ideal[k]))
            if prev is None or t[k] <= prev[0]:
                continue
            dt = float(t[k]) - prev[0]
            self.connected_s += dt if prev[1] else 0.0
            self.ideal_s += dt if prev[2] else 0.0
            out.append({
                "t_s": prev[0],
                "connected": prev[1],
                "ideal": prev[2],
                "connected_s": self.connected_s,
                "ideal_s": self.ideal_s,
                "ratio": self.connected_s / self.ideal_s if self.ideal_s > 0 else None,
            })  # fmt: skip
        return out


class TruthTail:
    """New complete time steps of a growing sim truth CSV (``t_s,...,x_m,y_m,...,sysid,role``).

    ``poll()`` reads what was appended since the last call (at most ``max_bytes``) and returns the steps
    that are complete (a later ``t_s`` has started), as ``(t_s, {sysid: (x_m, y_m)})``."""

    def __init__(self, path: str | Path, max_bytes: int = 1 << 20) -> None:
        self.path = Path(path)
        self.max_bytes = max_bytes
        self._offset = 0
        self._buf = ""
        self._header: list[str] | None = None
        self._step: tuple[float, dict[int, tuple[float, float]]] | None = None
        self.bad_rows = 0

    def poll(self) -> list[tuple[float, dict[int, tuple[float, float]]]]:
        try:
            with self.path.open("rb") as fh:
                fh.seek(self._offset)
                data = fh.read(self.max_bytes)
        except OSError:
            return []
        self._offset += len(data)
        text = self._buf + data.decode("utf-8", "replace")
        lines = text.split("\n")
        self._buf = lines.pop()  # the unfinished last line (or "")
        out = []
        rows = csv.reader(io.StringIO("\n".join(lines)))
        for row in rows:
            if not row:
                continue
            if self._header is None:
                self._header = row
                continue
            rec = dict(zip(self._header, row, strict=False))
            try:
                t, sysid = float(rec["t_s"]), int(rec["sysid"])
                xy = (float(rec["x_m"]), float(rec["y_m"]))
            except (KeyError, ValueError):
                self.bad_rows += 1
                continue
            if self._step is None or t != self._step[0]:
                if self._step is not None:
                    out.append(self._step)
                self._step = (t, {})
            self._step[1][sysid] = xy
        return out


class ExtrasPublisher:
    """Publishes the topics above on ``bus`` every ``period_wall_s`` of wall time (the page's rate, not the
    flight loop's), each only while someone subscribes. ``truth()``: the sim truth CSV being written and
    the offset truth time - service time, once they are known (the live ``--sim`` run), else None."""

    def __init__(
        self,
        src: Any,
        bus: Any,
        now_s: Callable[[], float],
        *,
        period_wall_s: float = 0.5,
        truth: Callable[[], tuple[str, float] | None] | None = None,
        scorer: TruthScorer | None = None,
        watched: Callable[[], bool] | None = None,
    ) -> None:
        self.src, self.bus, self.now_s = src, bus, now_s
        self.watched = watched or (lambda: True)  # False: nobody looks, skip the page's topics
        self.period_wall_s = period_wall_s
        self.health = HealthTracker()
        self._truth_source, self.scorer = truth, scorer
        self._tail: TruthTail | None = None
        self._offset_s = 0.0
        self.ticks = 0

    def _truth_steps(self) -> list[tuple[float, dict[int, tuple[float, float]]]]:
        if self.scorer is None or self._truth_source is None:
            return []
        if self._tail is None:
            known = self._truth_source()
            if known is None:
                return []
            self._tail = TruthTail(known[0])
            self._offset_s = known[1]
        return self._tail.poll()

    def tick(self, loop_lag_ms: float | None) -> None:
        now = self.now_s()
        bus = self.bus
        if not self.watched():  # only the running truth score, which must see every step
            self._score(bus)
            self.ticks += 1
            return
        if bus.wants("network/links"):
            links = links_payload(self.src.mission, now, drivers_of(self.src))
            target = getattr(getattr(self.src, "driver", None), "last_target", None)
            if target is not None and hasattr(target, "x_m"):  # what the driver last commanded (fixed-wing:
                links["guidance_m"] = [round(target.x_m, 1), round(target.y_m, 1)]  # the carrot ahead)
            bus.publish("network/links", links)
        if bus.wants("web/estimates"):  # the page's own rate, not the status tick's (80 Hz at x80)
            rows = estimate_payloads(self.src.mission, self.src.fleet, self.src.frame, now)
            bus.publish("web/estimates", {"t_s": now, "estimates": [p for _, p in rows]})
        if bus.wants("service/health"):
            bus.publish("service/health", self.health.payload(self.src, now, loop_lag_ms))
        self._score(bus)
        self.ticks += 1

    def _score(self, bus: Any) -> None:
        batch = self._truth_steps()
        if batch and self.scorer is not None:
            for score in self.scorer.steps(batch):
                score["t_s"] -= self._offset_s  # truth clock -> service clock
                bus.publish("truth/score", score)

    async def run(self) -> None:
        loop = asyncio.get_running_loop()
        while True:
            due = loop.time() + self.period_wall_s
            await asyncio.sleep(self.period_wall_s)
            self.tick(max(0.0, (loop.time() - due) * 1e3))
