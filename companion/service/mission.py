"""The service's flight logic, free of I/O: fixes in -> estimates, plans on a fixed period, network state.

* Tracker fixes go to the :class:`~companion.core.engine.RelayEngine` (which decimates them to one per
  ``estimator.update_period_s``, as the offline bench does); relay fixes give the relay's state; target
  fixes are kept for tasking.
* Planning runs on a fixed grid of service time, the multiples of ``planner.step_s`` (2 s in the thesis;
  fixed by the clock, not by when the first plan happened, so a replay on the same clock plans at the
  same fixes): a plan is due at ``next_plan_s``; it is made at the first relay fix at or after
  ``next_plan_s - tolerance`` (so the relay state is fresh, and guidance leaves within one event-loop pass
  of that fix) or by the service's planning timer if no fix comes. Missed slots are skipped, not made up.
  A slot is split in three (:mod:`companion.service.plan_runner` decides where the middle runs):
  ``begin_plan`` (the snapshot: slot accounting, relay states, a copy of the tracker view), ``compute``
  (the planner alone; the live service runs it on a worker thread) and ``finish_plan`` (keep the plan,
  make the paths). A slot due while a plan is in flight is skipped (``plan_slots_busy``, and like every
  slot without a plan in ``plan_slots_missed``).
* The relay state is its last fix extrapolated to the plan time: position + velocity * age, yaw = the
  course over ground (the thesis kinematics' yaw) or the reported heading below 1 m/s.
* Several relays (k = 2..3, a :class:`~companion.core.multirelay.engine.MultiRelayEngine`): one joint
  plan per slot for every relay, in the profile's relay order (``relay_sysids``), made at the first fix
  of *any* relay once due; a plan needs a fix of every relay (a stale relay counts at its last fix,
  counted in ``plan_relay_stale``). A relay its operator has taken is still planned for where it is, so
  the others plan around it; only its driver stops sending. ``paths`` / ``plans`` hold each relay's
  (``path`` / ``last_plan``: the first relay's, as with one relay).
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections import Counter
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from companion.core.engine import RelayEngine, RelayPlan
from companion.core.estimator import UpdateResult
from companion.core.frames import LocalFrame, heading_to_yaw_enu
from companion.core.multirelay.engine import MultiRelayEngine
from companion.core.multirelay.network import connected_series_k
from companion.core.multirelay.planner import MULTI_PLANNERS, make_multi_planner
from companion.core.planner import PLANNERS, RelayState, TrackerView
from companion.core.planner.scoring import connected_series
from companion.errors import ParameterError
from companion.service.drivers.guidance import PlannedPath
from companion.service.fleet import Fix, Fleet
from companion.service.plan_process import PlanJob
from companion.service.plan_runner import PlanRequest

#: one relay's engagement for its plan payload (companion.service.drivers.multi.relay_engagement)
Engagement = Callable[[int], Mapping[str, Any] | None]
PLAN_TOLERANCE = 0.1  # a plan may start this fraction of a step early (to use the fix just in)


def _own_copy(view: TrackerView) -> TrackerView:
    """The view with arrays of its own: a plan on another thread shares nothing with the engine's anchor
    (which later views of the loop extrapolate from)."""
    return TrackerView(view.t_s, view.ids, view.pos_m.copy(), view.vel_mps.copy(), view.radius_m.copy(),
                       view.version)  # fmt: skip


@dataclass(frozen=True, slots=True)
class NetworkState:
    """The network as estimated at ``t_s``: hard-range connectivity of estimates + relay fix."""

    t_s: float
    connected: bool | None
    probability: float
    nodes: tuple[int, ...]
    edges: tuple[tuple[int, int], ...]


class Mission:
    """See the module docstring. ``relay_sysid`` None: no relay (estimates only, no plans);
    ``relay_sysids``: several relays (with a :class:`MultiRelayEngine` for as many)."""

    def __init__(
        self,
        engine: RelayEngine | MultiRelayEngine,
        frame: LocalFrame,
        fleet: Fleet,
        *,
        relay_sysid: int | None = None,
        relay_sysids: Sequence[int] | None = None,
        range_m: float,
        mode: str,
        altitude_m: float,
    ) -> None:
        ids = tuple(relay_sysids) if relay_sysids is not None else (
            () if relay_sysid is None else (relay_sysid,))  # fmt: skip
        self.multi = engine if isinstance(engine, MultiRelayEngine) else None
        k = self.multi.relays if self.multi is not None else 1
        if (self.multi is not None and len(ids) != k) or len(ids) > k:
            raise ParameterError("relays", f"the engine plans {k} relay(s), the mission has {len(ids)}")
        self.engine: RelayEngine = engine.estimates if isinstance(engine, MultiRelayEngine) else engine
        self.frame = frame
        self.fleet = fleet
        self.relay_sysids: tuple[int, ...] = ids
        self.relay_sysid = ids[0] if ids else None
        self.plans: dict[int, RelayPlan] = {}
        self.paths: dict[int, PlannedPath] = {}
        self.range_m = range_m
        self.mode = mode
        self.altitude_m = altitude_m
        self.step_s = self.engine.step_s
        self.next_plan_s: float | None = None
        self.last_plan: RelayPlan | None = None
        self.path: PlannedPath | None = None
        self.targets: dict[int, Fix] = {}
        self.counts: Counter[str] = Counter()
        self._pending: dict[str, Any] = {}  # live parameter changes, applied at the next plan
        self.generation = 0  # of the planner: +1 at every applied parameter change

    def reconfigure(self, **changes: Any) -> None:
        """A live change of ``range_m`` / ``mode`` / ``algorithm`` / ``horizon_steps`` (the companion's
        parameters), applied at the next planning slot: planner, link model and reported network use it."""
        self._pending.update(changes)

    def _apply_pending(self) -> None:
        changes, self._pending = self._pending, {}
        if self.multi is not None:
            self._reconfigure_multi(changes)
        else:
            if changes.get("algorithm") is not None and changes["algorithm"] not in PLANNERS:
                self.counts["reconfigure_algorithm_ignored"] += 1  # a k-relay planner: not for one relay
                del changes["algorithm"]
            self.engine.reconfigure(**changes)
        self.range_m = float(changes.get("range_m", self.range_m))
        self.mode = str(changes.get("mode", self.mode))
        self.counts["reconfigured"] += 1
        self.generation += 1  # a new planner: a process runner ships it afresh

    def _reconfigure_multi(self, changes: dict[str, Any]) -> None:
        """The k-relay planner afresh on the new range / mode / horizon (a single-relay algorithm name,
        RLY_ALGO's table, is not one it can fly: ignored, counted)."""
        m = self.multi
        assert m is not None
        cfg: dict[str, Any] = {}
        if "range_m" in changes:
            cfg["range_m"] = float(changes["range_m"])
        if "mode" in changes:
            cfg["mode"] = str(changes["mode"])
        if "horizon_steps" in changes:
            cfg["horizon_steps"] = int(changes["horizon_steps"])
        planner_cfg = dataclasses.replace(m.config.planner, **cfg)
        algorithm = changes.get("algorithm") or m.planner.name
        if algorithm not in MULTI_PLANNERS:
            self.counts["reconfigure_algorithm_ignored"] += 1
            algorithm = m.planner.name
        m.config = dataclasses.replace(m.config, planner=planner_cfg)
        m.multi = dataclasses.replace(m.multi, planner=planner_cfg)  # every other k-relay setting kept
        m.planner = make_multi_planner(algorithm, m.multi)
        self.engine.config = dataclasses.replace(self.engine.config, planner=planner_cfg)

    # --- inputs -----------------------------------------------------------------------------------------
    def observe_tracker(self, sysid: int, fix: Fix) -> UpdateResult:
        res = self.engine.observe(sysid, fix.t_s, (fix.x_m, fix.y_m), (fix.vx_mps, fix.vy_mps), fix.clock_s)
        self.counts[f"estimator_{res.reason}"] += 1
        return res

    def observe_target(self, sysid: int, fix: Fix) -> None:
        self.targets[sysid] = fix

    def reset_vehicle(self, sysid: int) -> None:
        """A reboot: forget the estimate (the next fix initialises a fresh filter)."""
        if sysid in self.engine.bank:
            self.engine.bank.reset(sysid)
            self.engine.version += 1  # invalidate the engine's cached prediction anchor
        self.targets.pop(sysid, None)

    # --- relay ------------------------------------------------------------------------------------------
    def relay_fix(self, sysid: int | None = None) -> Fix | None:
        sid = self.relay_sysid if sysid is None else sysid
        if sid is None:
            return None
        v = self.fleet.get(sid)
        return None if v is None else v.fix

    def relay_state(
        self, t_s: float, sysid: int | None = None, *, stale_ok: bool = False
    ) -> RelayState | None:
        """Relay ``sysid`` (default: the first) at ``t_s`` from its last fix (None without a fix or when the
        relay is stale; ``stale_ok``: a stale relay at its last fix, not extrapolated)."""
        sid = self.relay_sysid if sysid is None else sysid
        if sid is None:
            return None
        v = self.fleet.get(sid)
        if v is None or v.fix is None or (v.stale and not stale_ok):
            return None
        f = v.fix
        dt = max(0.0, t_s - f.t_s) if not v.stale else 0.0
        speed = f.speed_mps
        if speed >= 1.0:
            yaw = math.atan2(f.vy_mps, f.vx_mps)
        elif math.isfinite(f.heading_rad):
            yaw = heading_to_yaw_enu(f.heading_rad)
        else:
            yaw = 0.0
        return RelayState(f.x_m + f.vx_mps * dt, f.y_m + f.vy_mps * dt, yaw, max(speed, 1e-3))

    # --- planning ---------------------------------------------------------------------------------------
    def plan_due(self, t_s: float) -> bool:
        return self.next_plan_s is None or t_s >= self.next_plan_s - PLAN_TOLERANCE * self.step_s

    def _relay_states(self, t_s: float) -> list[RelayState] | None:
        """Every relay's state for a plan (module docstring), or None when one has no fix."""
        if self.multi is None:
            one = self.relay_state(t_s)
            return None if one is None else [one]
        states = []
        for sid in self.relay_sysids:
            st = self.relay_state(t_s, sid, stale_ok=True)
            if st is None:
                return None
            v = self.fleet.get(sid)
            if v is not None and v.stale:
                self.counts["plan_relay_stale"] += 1
            states.append(st)
        return states

    def begin_plan(self, t_s: float, *, force: bool = False) -> PlanRequest | None:
        """A due slot's snapshot, taken on the caller's thread (module docstring): the pending parameter
        changes applied, the slot accounted, every relay's state and a copy of the tracker view; None (not
        due / cannot plan, counted). :meth:`compute` plans from it alone, :meth:`finish_plan` keeps it.
        ``force``: due whatever the grid says (a tlog replay plans where the live run did)."""
        if not (force or self.plan_due(t_s)):
            return None
        if self._pending:
            self._apply_pending()
        relays = self._relay_states(t_s)
        if relays is None:
            self.counts["plan_skipped_no_relay"] += 1
            return None
        if len(self.engine.bank) == 0:
            self.counts["plan_skipped_no_trackers"] += 1
            return None
        if self.next_plan_s is None:
            self.next_plan_s = math.floor(t_s / self.step_s + PLAN_TOLERANCE) * self.step_s
        missed = math.floor((t_s - self.next_plan_s) / self.step_s + PLAN_TOLERANCE)
        if missed > 0:
            self.counts["plan_slots_missed"] += missed
        self.next_plan_s += (max(missed, 0) + 1) * self.step_s
        t0 = time.perf_counter()
        view = _own_copy(self.multi.view(t_s) if self.multi is not None else self.engine.view(t_s))
        return PlanRequest(float(t_s), view, tuple(relays), time.perf_counter() - t0)

    def compute(self, req: PlanRequest) -> tuple[RelayPlan, ...]:
        """The planner's part of a slot (what a worker may run): the snapshot and the planner's own state
        only (:func:`~companion.service.plan_process.compute_plan`)."""
        return self.job(req)()

    def job(self, req: PlanRequest) -> PlanJob:
        """The slot's planning work for a runner: the planning object, its generation (bumped whenever a
        parameter change replaced its planner), the snapshot."""
        return PlanJob(self.multi if self.multi is not None else self.engine, self.generation, req)

    def finish_plan(self, req: PlanRequest, plans: Sequence[RelayPlan]) -> dict[int, PlannedPath]:
        """Keep a computed plan (on the caller's thread): every relay's new path (sysid -> path)."""
        self.counts["plans"] += 1
        self.plans, self.paths = {}, {}
        for sid, relay, plan in zip(self.relay_sysids, req.relays, plans, strict=True):
            self.plans[sid] = plan
            self.paths[sid] = PlannedPath.from_plan(
                req.t_s, (relay.x_m, relay.y_m), plan.times_s, plan.positions_m, self.altitude_m
            )
        self.last_plan, self.path = plans[0], self.paths[self.relay_sysids[0]]
        return dict(self.paths)

    def skip_busy(self, t_s: float) -> int:
        """A slot due while the previous plan is still being computed: skipped, not queued; counted in
        ``plan_slots_busy`` and, as every slot without a plan, in ``plan_slots_missed``. The slots passed."""
        if self.next_plan_s is None or not self.plan_due(t_s):
            return 0
        n = max(math.floor((t_s - self.next_plan_s) / self.step_s + PLAN_TOLERANCE), 0) + 1
        self.next_plan_s += n * self.step_s
        self.counts["plan_slots_busy"] += n
        self.counts["plan_slots_missed"] += n
        return n

    def plan_if_due(self, t_s: float) -> dict[int, PlannedPath] | None:
        """Plan when due, in line (:meth:`begin_plan`, :meth:`compute`, :meth:`finish_plan`); the new path
        of every relay (sysid -> path), or None (not due / cannot plan, counted)."""
        req = self.begin_plan(t_s)
        return None if req is None else self.finish_plan(req, self.compute(req))

    # --- state ------------------------------------------------------------------------------------------
    def estimates(self, t_s: float) -> dict[int, tuple[float, float, float, float]]:
        """Tracker estimates at ``t_s``: sysid -> (x_m, y_m, vx_mps, vy_mps)."""
        if len(self.engine.bank) == 0:
            return {}
        view = self.engine.view(t_s, peek=True)
        return {
            int(vid): (float(p[0]), float(p[1]), float(v[0]), float(v[1]))  # type: ignore[call-overload]
            for vid, p, v in zip(view.ids, view.pos_m, view.vel_mps, strict=True)
        }

    def network(self, t_s: float) -> NetworkState:
        """Hard-range connectivity of the estimated trackers and the relays' current states (the k-relay
        network with several relays: relay-relay links count in both modes)."""
        prob = self.last_plan.probability if self.last_plan is not None else math.nan
        est = self.estimates(t_s)
        relays = [(sid, st) for sid in self.relay_sysids if (st := self.relay_state(t_s, sid)) is not None]
        if not est or not relays:
            return NetworkState(t_s, None, prob, tuple(est), ())
        ids = tuple(est)
        pos = np.array([[est[i][0], est[i][1]] for i in ids])
        q = np.array([[st.x_m, st.y_m] for _, st in relays])
        if self.multi is None:
            conn = bool(connected_series(pos[:, None, :], q, self.range_m, self.mode)[0])  # type: ignore[arg-type]
        else:
            conn = bool(connected_series_k(pos[:, None, :], q[:, None, :], self.range_m, self.mode)[0])
        nodes = (*ids, *(int(sid) for sid, _ in relays))
        pts = np.vstack([pos, q])
        d2 = ((pts[:, None, :] - pts[None, :, :]) ** 2).sum(axis=2)
        r2 = self.range_m**2
        n = len(nodes)
        edges = []
        for a in range(n):
            for b in range(a + 1, n):
                relay_edge = b >= len(ids)
                if d2[a, b] <= r2 and (self.mode == "multi" or relay_edge):
                    edges.append((nodes[a], nodes[b]))
        return NetworkState(t_s, conn, prob, nodes, tuple(edges))

    def plan_payload(self, engagement: Engagement | None = None) -> dict[str, Any] | None:
        """The ``relay/plan`` bus payload of the last plan (the first relay's; with several relays also
        ``relay`` and ``relays`` {sysid: that relay's ``relay/<sysid>/plan``: the same fields and
        ``sysid``, ``engagement`` (``engagement(sysid)``: its driver's state and counters, None without
        one) and the next guidance point ``guidance_m`` [x, y] / ``guidance_deg`` [lat, lon]: what its
        driver last commanded while it streams, null while it sends nothing (paused, waiting); with no
        driver to ask, the planned point at the plan's time})."""
        plan, path = self.last_plan, self.path
        if plan is None or path is None:
            return None
        out = self._payload(plan, path)
        if self.multi is not None and self.relay_sysid is not None:
            out["relay"] = self.relay_sysid
            out["relays"] = {str(sid): self._relay_payload(sid, engagement) for sid in self.paths}
        return out

    def _relay_payload(self, sid: int, engagement: Engagement | None) -> dict[str, Any]:
        plan, path = self.plans[sid], self.paths[sid]
        out = {"sysid": sid, **self._payload(plan, path)}
        info = engagement(sid) if engagement is not None else None
        eng = None if info is None else dict(info)
        if eng is None:  # no driver to ask: the planned point at the plan's time
            x, y, _, _ = path.at(plan.t_s)
            point: tuple[float, float] | None = (float(x), float(y))
        else:
            target = eng.pop("target_m", None)
            point = None if target is None else (float(target[0]), float(target[1]))
        out["engagement"] = eng
        out["guidance_m"] = None if point is None else [round(point[0], 2), round(point[1], 2)]
        out["guidance_deg"] = None
        if point is not None:
            lat, lon, _ = self.frame.to_geodetic(point[0], point[1], 0.0)
            out["guidance_deg"] = [float(lat), float(lon)]
        return out

    def _payload(self, plan: RelayPlan, path: PlannedPath) -> dict[str, Any]:
        lat, lon, _ = self.frame.to_geodetic(path.points_m[:, 0], path.points_m[:, 1], 0.0)
        return {
            "t_s": plan.t_s,
            "algorithm": plan.algorithm,
            "speed_mps": plan.speed_mps,
            "yaw_rad": plan.yaw_rad,
            "probability": plan.probability,
            "latency_ms": plan.latency_s * 1e3,
            "path": [
                [float(a), float(b)] for a, b in zip(np.atleast_1d(lat), np.atleast_1d(lon), strict=True)
            ],
            "path_m": path.points_m.round(2).tolist(),
        }
