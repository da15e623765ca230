"""Plans in a process of their own (``service.plan_worker: process``).

The thread runner (:class:`~companion.service.plan_runner.ThreadPlanRunner`) keeps the event loop turning
during a plan, but the planner thread holds the interpreter lock most of the time, so the loop runs slowly
beside it and PX4's offboard stream was lost at x10-x20 (README, "Several relays, live"). Here the planner
has an interpreter of its own:

* The child holds a replica of the mission's planning object (its :class:`RelayEngine`, or the
  :class:`MultiRelayEngine` of a k-relay mission), shipped pickled with the first job and again whenever the
  mission replaced its planner (a live parameter change bumps :attr:`PlanJob.generation`). Every job
  carries the slot's snapshot (:class:`~companion.service.plan_runner.PlanRequest`, a few kB) and the
  shed-load flag of the lookahead's strategic programme. The planner's state (value grid, joint
  programme) lives on in the child between slots as it does in line; the parent's copy is not advanced.
* The answer comes back over a pipe the event loop watches (``add_reader``): no thread and no lock shared
  with the planner. The child says when it has imported what it plans with; only then is the runner
  ``ready`` (the host makes no plan before), so a send never waits on a child still starting.
* At most one plan in flight (``busy``): a slot due meanwhile is counted by the host, as with the thread.
* A stop terminates a child that is still planning (SIGTERM, SIGKILL after ``stop_wall_s``): a stop never
  waits for a plan. A child that dies is said once (log error, ``plan_worker_died``); no plan is made
  after it (the drivers keep their last paths).
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import logging
import multiprocessing
import os
import pickle
import signal
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from multiprocessing.connection import Connection
from typing import TYPE_CHECKING, Any

from companion.core.engine import RelayEngine, RelayPlan
from companion.core.multirelay.engine import MultiRelayEngine
from companion.service.plan_runner import STOP_WALL_S, Done, Job, PlanCancelled, PlanOutcome, PlanRequest

if TYPE_CHECKING:
    from multiprocessing.process import BaseProcess

log = logging.getLogger("companion.service")
PLAN_NICE = 5  # the planning process's niceness above the service's (weight 1/3 of the loop's)
Planning = RelayEngine | MultiRelayEngine


def compute_plan(holder: Planning, req: PlanRequest) -> tuple[RelayPlan, ...]:
    """The planner's part of a slot: the snapshot and the planner's own state only; ``latency_s`` is the
    view's time + the planner's (prediction + planning)."""
    if isinstance(holder, MultiRelayEngine):
        plans = holder.plan_view(req.view, req.relays)
    else:
        plans = (holder.plan_view(req.view, req.relays[0]),)
    return tuple(dataclasses.replace(p, latency_s=p.latency_s + req.view_s) for p in plans)


@dataclass(frozen=True, slots=True)
class PlanJob:
    """One slot's planning work (a :data:`~companion.service.plan_runner.Job`): in line and on a thread it is
    called; a process runner ships ``holder`` once per ``generation`` and ``request`` every time."""

    holder: Planning
    generation: int
    request: PlanRequest

    def __call__(self) -> tuple[RelayPlan, ...]:
        return compute_plan(self.holder, self.request)


class PlanWorkerDied(RuntimeError):
    """The planning process ended while the service ran."""


def _shed_flag(holder: Planning) -> bool | None:
    return getattr(holder.planner, "strategic_paused", None)


def _child_main(conn: Connection) -> None:
    """The planning process: jobs in, plans (or the error) out, until None or the pipe closes."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C reaches the whole group: the parent stops us
    with contextlib.suppress(OSError):
        os.nice(PLAN_NICE)  # the loop that streams guidance comes first when both want the CPU
    replica: Any = None
    conn.send(("ready", None))
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            msg = None
        if msg is None:  # nothing to flush: skip the interpreter's teardown (seconds on a busy machine)
            os._exit(0)
        blob, paused, req = msg
        try:
            if blob is not None:
                replica = pickle.loads(blob)
            if paused is not None:
                replica.planner.strategic_paused = paused
            out: tuple[str, Any] = ("ok", compute_plan(replica, req))
        except Exception as exc:  # goes back to the host, which counts and logs it
            out = ("error", exc)
        try:
            conn.send(out)
        except (pickle.PicklingError, TypeError, AttributeError):
            conn.send(("error", RuntimeError(f"planning failed: {out[1]!r}")))


class ProcessPlanRunner:
    """One planning process for the live service (module docstring). ``now``: service time (s)."""

    def __init__(self, now: Callable[[], float], *, stop_wall_s: float = STOP_WALL_S) -> None:
        self._now = now
        self.stop_wall_s = stop_wall_s
        self._proc: BaseProcess | None = None
        self._conn: Connection | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._live = False  # the child said ready and has not died or been stopped
        self._sent: tuple[int, int] | None = None  # (id(holder), generation) of the replica it holds
        self._inflight: Done | None = None
        self._stopped = False
        self.counts: Counter[str] = Counter()

    @property
    def busy(self) -> bool:
        return self._inflight is not None

    @property
    def ready(self) -> bool:
        return self._live

    def submit(self, t_s: float, job: Job, done: Done) -> None:
        if not self._live or self._conn is None:
            self.counts["plans_refused"] += 1
            return
        if not isinstance(job, PlanJob):
            raise TypeError(f"a process runner plans PlanJob jobs, got {type(job).__name__}")
        assert self._inflight is None, "one plan in flight at most (the host checks busy first)"
        key = (id(job.holder), job.generation)
        blob = None
        if key != self._sent:
            blob = pickle.dumps(job.holder, protocol=pickle.HIGHEST_PROTOCOL)
            self.counts["replicas_shipped"] += 1
        try:
            self._conn.send((blob, _shed_flag(job.holder), job.request))
        except (OSError, ValueError) as exc:
            self._died(f"sending a plan failed: {exc}")
            done(PlanOutcome((), PlanWorkerDied("the planning process is gone"), self._now()))
            return
        self._sent = key
        self._inflight = done
        self.counts["plans_in_process"] += 1

    def _readable(self) -> None:
        """On the loop, when the pipe has data: the child's ready, or a plan's outcome."""
        conn = self._conn
        assert conn is not None
        try:
            kind, value = conn.recv()
        except (EOFError, OSError):
            self._died("the planning process ended")
            return
        if kind == "ready":
            self._live = not self._stopped
            return
        done, self._inflight = self._inflight, None
        if done is None:  # nothing asked: cannot happen with one job at a time
            return
        t_s = self._now()
        out = PlanOutcome(value, None, t_s) if kind == "ok" else PlanOutcome((), value, t_s)
        try:
            done(out)
        except Exception:  # a failing apply must not end up in the loop's exception handler unseen
            self.counts["plan_apply_errors"] += 1
            log.exception("applying a plan failed")

    def _died(self, why: str) -> None:
        was_live, self._live = self._live, False
        if self._loop is not None and self._conn is not None:
            self._loop.remove_reader(self._conn.fileno())
        if self._stopped:
            return
        self.counts["plan_worker_died"] += 1
        if was_live or self.counts["plan_worker_died"] == 1:
            log.error("%s: no more plans this run (the relays keep their last paths)", why)
        done, self._inflight = self._inflight, None
        if done is not None:
            done(PlanOutcome((), PlanWorkerDied(why), self._now()))

    def start(self) -> None:
        """Spawn the planning process (on the loop; :meth:`run` does it if not done): the service starts it
        before its sim and links, so the child's imports overlap theirs and the first plan is not late."""
        if self._proc is not None:
            return
        assert not self._stopped, "a runner runs once"
        self._loop = asyncio.get_running_loop()
        ctx = multiprocessing.get_context("spawn")  # the service has threads and sockets: never fork it
        parent, child = ctx.Pipe()
        proc = ctx.Process(target=_child_main, args=(child,), name="companion-plan", daemon=True)
        proc.start()
        child.close()
        self._proc, self._conn = proc, parent
        self._loop.add_reader(parent.fileno(), self._readable)

    async def run(self) -> None:
        """The process's owner, a task of the service's TaskGroup: runs until cancelled, then stops it."""
        self.start()
        try:
            await asyncio.Event().wait()  # forever: the group's cancellation ends it
        finally:
            await self._stop()

    async def close(self) -> None:
        """Stop the process if :meth:`run` did not (a start-up that failed before the task group ran)."""
        if not self._stopped:
            await self._stop()

    async def _stop(self) -> None:
        self._stopped, self._live = True, False
        proc, conn = self._proc, self._conn
        if conn is not None and self._loop is not None:
            self._loop.remove_reader(conn.fileno())
        done, self._inflight = self._inflight, None
        if proc is None or conn is None:
            return
        if done is not None:
            proc.terminate()  # a plan in flight: the stop does not wait for it
            self.counts["plan_interrupted"] += 1
            done(PlanOutcome((), PlanCancelled(), self._now()))
        else:
            with contextlib.suppress(OSError, ValueError):
                conn.send(None)
        loop = asyncio.get_running_loop()
        ended: asyncio.Future[None] = loop.create_future()

        def _ended() -> None:
            if not ended.done():
                ended.set_result(None)

        loop.add_reader(proc.sentinel, _ended)
        try:
            await asyncio.wait([ended], timeout=self.stop_wall_s)
        finally:
            loop.remove_reader(proc.sentinel)
        if proc.is_alive():  # a busy machine may not have run it yet: nothing of it is needed any more
            proc.kill()
            if done is not None:
                self.counts["plan_worker_killed"] += 1  # SIGTERM was not enough for the plan in flight
        proc.join(timeout=self.stop_wall_s)
        conn.close()
