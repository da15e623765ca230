"""Where a plan is computed: in line (the replays, the bench, the live service by default), on one worker
thread (the live service with ``service.plan_worker: thread``) or in a planning process of its own
(``service.plan_worker: process``, :mod:`companion.service.plan_process`).

:meth:`FlightHost.plan <companion.service.host.FlightHost.plan>` takes the plan slot's snapshot on the
calling thread (:meth:`Mission.begin_plan <companion.service.mission.Mission.begin_plan>`: the slot
accounting, a copy of the tracker view, the relays' states), hands the planner's part to a runner, and
applies what comes back on the calling thread. The runner is the only difference between the drivers:

* :class:`SyncPlanRunner` computes and hands back at once, at the slot's own time: the profile and tlog
  replays stay synchronous and deterministic, and an exception goes up to the caller as before.
* :class:`ThreadPlanRunner` (``service.plan_worker: thread``) computes on one worker thread while the event
  loop keeps turning; but the planner thread holds the interpreter lock most of the time, so the loop runs
  slower meanwhile (3000 datagrams took 2.8-4.1 s to receive beside it, 0.8-1.1 s alone), and PX4's offboard
  stream at x10-x20 was not kept alive by it. The result comes back on the loop (an asyncio future's callback)
  stamped with the service time it arrived. At most one plan is in flight (``busy``): the host counts a slot
  that comes meanwhile (``plan_slots_busy``) instead of queueing it. The worker is owned by
  :meth:`ThreadPlanRunner.run`, a task of the service's TaskGroup: when the group is cancelled, a plan still
  in flight is interrupted (:class:`PlanCancelled` raised in the worker thread at its next bytecode) and the
  thread joined within ``stop_wall_s`` of wall time, so a stop never waits for a plan and the thread does not
  outlive the group. The loop itself never plans: before the task runs (the sim starting) and after it stopped
  (an interrupted plan may have left the planner half-way) the runner is not ``ready`` and the host makes no
  plan (before the first plan there is no slot to miss; after the stop the flight is over).
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import ctypes
import logging
import threading
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

from companion.core.engine import RelayPlan
from companion.core.planner import RelayState, TrackerView

log = logging.getLogger("companion.service")
Job = Callable[[], tuple[RelayPlan, ...]]
STOP_WALL_S = 0.25  # the longest a stop waits for an interrupted plan's thread (wall s)


class PlanCancelled(BaseException):
    """Raised in the worker to interrupt a plan at a stop (a BaseException: a planner's ``except
    Exception`` does not swallow it)."""


@dataclass(frozen=True, slots=True)
class PlanOutcome:
    """A finished plan: the plans (one per relay), or the error that ended it, and the service time (s) it
    is handed back at (the slot's time in line; its arrival on the loop from the worker)."""

    plans: tuple[RelayPlan, ...]
    error: BaseException | None
    t_s: float


Done = Callable[[PlanOutcome], None]


@dataclass(frozen=True, slots=True)
class PlanRequest:
    """One plan slot's snapshot (:meth:`~companion.service.mission.Mission.begin_plan`): plan time (s), the
    trackers as the planner sees them (arrays of its own), the relays' states in ``relay_sysids`` order, the
    view's wall time (s)."""

    t_s: float
    view: TrackerView
    relays: tuple[RelayState, ...]
    view_s: float


class PlanRunner(Protocol):
    """What the host needs of a runner (module docstring)."""

    @property
    def busy(self) -> bool: ...

    @property
    def ready(self) -> bool: ...

    @property
    def counts(self) -> Counter[str]: ...

    def submit(self, t_s: float, job: Job, done: Done) -> None: ...

    def start(self) -> None:
        """Before the sim and the links (a process runner spawns its child then)."""

    async def run(self) -> None:
        """The runner's owner, a task of the service's TaskGroup (returns at once for the in-line one)."""

    async def close(self) -> None:
        """After the group: stop what :meth:`run` did not (a start-up that failed before the group ran)."""


class SyncPlanRunner:
    """In line: ``done`` is called before :meth:`submit` returns; a failing job raises to the caller."""

    busy = False
    ready = True

    def __init__(self) -> None:
        self.counts: Counter[str] = Counter()  # nothing to count in line

    def submit(self, t_s: float, job: Job, done: Done) -> None:
        done(PlanOutcome(job(), None, t_s))

    def start(self) -> None:
        """Nothing to start in line."""

    async def run(self) -> None:
        """Nothing to own in line."""

    async def close(self) -> None:
        """Nothing to stop in line."""


def _checkpoint() -> None:
    """A Python call: a pending :class:`PlanCancelled` is raised here, inside the work item, at the latest."""


class ThreadPlanRunner:
    """One worker thread for the live service's plans (module docstring). ``now``: service time (s)."""

    def __init__(self, now: Callable[[], float], *, stop_wall_s: float = STOP_WALL_S) -> None:
        self._now = now
        self.stop_wall_s = stop_wall_s
        self._pool: concurrent.futures.ThreadPoolExecutor | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._inflight: asyncio.Future[tuple[RelayPlan, ...]] | None = None
        self._lock = threading.Lock()  # guards _worker and _closing between the loop and the worker
        self._worker: int | None = None  # the worker thread's ident while it runs a job
        self._closing = False
        self._stopped = False  # run() has ended: no more plans
        self.counts: Counter[str] = Counter()

    @property
    def busy(self) -> bool:
        return self._inflight is not None

    @property
    def ready(self) -> bool:
        """True while :meth:`run` owns a worker: plans are made only then, never on the loop."""
        return self._pool is not None

    running = ready

    def submit(self, t_s: float, job: Job, done: Done) -> None:
        if self._pool is None or self._loop is None:  # the host asks ready first; after a stop the
            self.counts["plans_refused"] += 1  # planner may be half-way through an interrupted plan
            return
        assert self._inflight is None, "one plan in flight at most (the host checks busy first)"
        fut = self._loop.run_in_executor(self._pool, self._work, job)
        self._inflight = fut
        self.counts["plans_threaded"] += 1
        fut.add_done_callback(lambda f: self._finished(f, done))

    def _work(self, job: Job) -> tuple[RelayPlan, ...]:
        """The worker thread: the job, with the thread's ident published so a stop can interrupt it."""
        try:
            with self._lock:
                if self._closing:
                    raise PlanCancelled
                self._worker = threading.get_ident()
            try:
                return job()
            finally:
                with self._lock:
                    self._worker = None
                _checkpoint()
        finally:
            _checkpoint()

    def _finished(self, fut: asyncio.Future[tuple[RelayPlan, ...]], done: Done) -> None:
        """On the loop: hand the outcome to the host (after a stop, as cancelled: nothing is applied)."""
        self._inflight = None
        t_s = self._now()
        if fut.cancelled():
            out = PlanOutcome((), PlanCancelled(), t_s)
        elif (exc := fut.exception()) is not None:
            out = PlanOutcome((), exc, t_s)
        elif self._closing:
            out = PlanOutcome((), PlanCancelled(), t_s)
        else:
            out = PlanOutcome(fut.result(), None, t_s)
        try:
            done(out)
        except Exception:  # a failing apply must not end up in the loop's exception handler unseen
            self.counts["plan_apply_errors"] += 1
            log.exception("applying a plan failed")

    async def run(self) -> None:
        """The worker's owner, a task of the service's TaskGroup: runs until cancelled, then stops it."""
        assert not self._stopped, "a runner runs once (a stop may leave its planner half-way)"
        self._loop = asyncio.get_running_loop()
        self._pool = concurrent.futures.ThreadPoolExecutor(max_workers=1, thread_name_prefix="companion-plan")
        try:
            await asyncio.Event().wait()  # forever: the group's cancellation ends it
        finally:
            await self._stop()

    def start(self) -> None:
        """The worker is made by :meth:`run`, on the loop."""

    async def close(self) -> None:
        """Stop the worker if :meth:`run` did not (its ``finally`` always does)."""
        if self._pool is not None and not self._stopped:
            await self._stop()

    async def _stop(self) -> None:
        pool, self._pool = self._pool, None
        self._stopped = True  # from now on plans are refused (counted)
        with self._lock:
            self._closing = True
            if self._worker is not None:
                _raise_in_thread(self._worker, PlanCancelled)
                self.counts["plan_interrupted"] += 1
        fut = self._inflight
        if fut is not None:
            await asyncio.wait([fut], timeout=self.stop_wall_s)
        stuck = fut is not None and not fut.done()  # inside one long C call: it ends on its own
        if stuck:
            self.counts["plan_thread_left_running"] += 1
            log.warning(
                "a plan did not stop within %g s of the stop; its thread ends on its own", self.stop_wall_s
            )
        if pool is not None:
            pool.shutdown(wait=not stuck, cancel_futures=True)


def _raise_in_thread(ident: int, exc: type[BaseException]) -> None:
    """Raise ``exc`` in thread ``ident`` at its next bytecode (CPython's PyThreadState_SetAsyncExc)."""
    n = ctypes.pythonapi.PyThreadState_SetAsyncExc(ctypes.c_ulong(ident), ctypes.py_object(exc))
    if n > 1:  # never expected: undo, as the C API asks
        ctypes.pythonapi.PyThreadState_SetAsyncExc(ctypes.c_ulong(ident), None)
