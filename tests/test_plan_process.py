"""Plans in a process of their own (``service.plan_worker: process``, companion/service/plan_process.py):
the child plans what the engine plans in line, slot after slot, from a replica shipped once per planner
generation; the shed-load flag reaches it; a stop terminates a plan in flight; a child that dies is said.

The loopback test runs the service with hand-driven vehicles over 127.0.0.1 and a planner that takes
0.6 s of wall time in the child: the relay's guidance keeps coming while each plan is in flight."""

from __future__ import annotations

import asyncio
import contextlib
import copy
import dataclasses
import os
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest import until
from service_support import (
    PLAN_SPEEDUP,
    TimedPeer,
    applied_windows,
    free_udp_port,
    guidance_times,
    plan_host,
    plan_mission,
    plan_profile,
    plan_vehicles,
)

from companion.commands.options import RunOptions
from companion.core.planner import RelayState, TrackerView
from companion.service.plan_process import PlanJob, PlanWorkerDied, ProcessPlanRunner, compute_plan
from companion.service.plan_runner import PlanCancelled, PlanOutcome
from companion.service.service import Service

pytestmark = pytest.mark.timeout(120)


class _Probe:
    """A picklable planner wrapper for the child: ``slow_s`` of wall time per plan (in 5 ms sleeps), each
    finished plan's (start, end) ``time.monotonic()`` appended to ``log`` (the clock is the machine's, so
    the parent can compare it with its own); ``probability_is_shed`` plans a probability of 1 when the
    strategic programme is shed, 0 otherwise (what the child was told)."""

    def __init__(self, inner: Any, *, slow_s: float = 0.0, log: str | None = None,
                 probability_is_shed: bool = False) -> None:  # fmt: skip
        self.inner, self.name = inner, inner.name
        self.slow_s, self.log, self.probability_is_shed = slow_s, log, probability_is_shed
        self.strategic_paused = False

    def plan(self, view: TrackerView, relay: RelayState) -> Any:
        t0 = time.monotonic()
        while time.monotonic() - t0 < self.slow_s:
            time.sleep(0.005)
        self.inner.strategic_paused = self.strategic_paused
        d = self.inner.plan(view, relay)
        if self.probability_is_shed:
            d = dataclasses.replace(d, probability=1.0 if self.strategic_paused else 0.0)
        if self.log is not None:
            with open(self.log, "a") as f:
                f.write(f"{os.getpid()} {t0!r} {time.monotonic()!r}\n")
        return d


def _logged(path: str) -> list[str]:
    """The plans a :class:`_Probe` finished (its log's lines)."""
    return Path(path).read_text().splitlines() if os.path.exists(path) else []


@contextlib.asynccontextmanager
async def _running(runner: ProcessPlanRunner) -> Any:
    task = asyncio.create_task(runner.run())
    try:
        await until(lambda: runner.ready, 60.0, what="the planning process ready")
        yield task
    finally:
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task


async def _plan(runner: ProcessPlanRunner, job: PlanJob) -> PlanOutcome:
    got: list[PlanOutcome] = []
    runner.submit(job.request.t_s, job, got.append)
    await until(lambda: got, 60.0, what="the plan back from the process")
    return got[0]


async def test_the_process_plans_what_the_engine_plans_in_line_slot_after_slot() -> None:
    """Three slots, the lookahead's state carried in the child; then a parameter change (a new planner
    generation) ships a fresh replica, and the child plans on the new range as the engine does."""
    m = plan_mission()
    reference = copy.deepcopy(m.engine)  # planned in line, slot for slot
    runner = ProcessPlanRunner(lambda: 0.0)
    async with _running(runner):
        for k in range(3):
            req = m.begin_plan(2.0 * k)
            assert req is not None
            out = await _plan(runner, m.job(req))
            assert out.error is None
            want = compute_plan(reference, req)
            np.testing.assert_array_equal(out.plans[0].positions_m, want[0].positions_m)
            m.finish_plan(req, out.plans)
        assert runner.counts["replicas_shipped"] == 1 and runner.counts["plans_in_process"] == 3
        m.reconfigure(range_m=9_000.0)
        req = m.begin_plan(6.0)
        assert req is not None and m.generation == 1
        out = await _plan(runner, m.job(req))
        reference.reconfigure(range_m=9_000.0)
        np.testing.assert_array_equal(out.plans[0].positions_m, compute_plan(reference, req)[0].positions_m)
        assert runner.counts["replicas_shipped"] == 2


async def test_the_shed_flag_reaches_the_planner_in_the_process() -> None:
    m = plan_mission()
    m.engine.planner = _Probe(m.engine.planner, probability_is_shed=True)  # type: ignore[assignment]
    runner = ProcessPlanRunner(lambda: 0.0)
    seen = []
    async with _running(runner):
        for k, shed in enumerate((False, True, False)):
            assert m.engine.shed_load(shed)
            req = m.begin_plan(2.0 * k)
            assert req is not None
            out = await _plan(runner, m.job(req))
            seen.append(out.plans[0].probability)
            m.finish_plan(req, out.plans)
    assert seen == [0.0, 1.0, 0.0] and runner.counts["replicas_shipped"] == 1


async def test_a_stop_terminates_a_plan_in_flight(tmp_path: Path) -> None:
    m = plan_mission()
    log = str(tmp_path / "plans.txt")
    m.engine.planner = _Probe(m.engine.planner, slow_s=60.0, log=log)  # type: ignore[assignment]
    runner = ProcessPlanRunner(lambda: 0.0)
    host, drv, _ = plan_host(m, runner)
    async with _running(runner):
        host.plan(0.0)
        assert runner.busy
        proc = runner._proc
        assert proc is not None and proc.is_alive()
    assert not proc.is_alive() and not _logged(log)  # terminated, not waited for
    assert runner.counts["plan_interrupted"] == 1 and host.counts["plan_cancelled"] == 1
    assert not drv.updates and m.counts["plans"] == 0
    host.plan(2.0)  # after the stop: no plan
    assert not runner.ready and not drv.updates


async def test_a_planning_process_that_dies_is_said_once_and_no_plan_is_made_after_it() -> None:
    m = plan_mission()
    m.engine.planner = _Probe(m.engine.planner, slow_s=60.0)  # type: ignore[assignment]
    runner = ProcessPlanRunner(lambda: 0.0)
    host, drv, _ = plan_host(m, runner)
    got: list[PlanOutcome] = []
    async with _running(runner):
        req = m.begin_plan(0.0)
        assert req is not None
        runner.submit(0.0, m.job(req), got.append)
        proc = runner._proc
        assert proc is not None
        proc.kill()
        await until(lambda: got, 30.0, what="the in-flight plan failed")
        assert isinstance(got[0].error, PlanWorkerDied) and not runner.ready
        assert runner.counts["plan_worker_died"] == 1
        host.plan(2.0)
        assert not drv.updates and m.counts["plans"] == 0
    assert not isinstance(got[0].error, PlanCancelled)


async def test_over_loopback_guidance_keeps_streaming_while_a_slow_plan_is_in_the_process(
    tmp_path: Path,
) -> None:
    """Each plan takes 0.6 s of wall time in the planning process (3 s of vehicle time at x5: longer than
    the 2 s step). The relay's guidance (4 Hz of vehicle time, 20 per wall second) keeps arriving during
    every plan; a stop ends the process with a plan in flight."""
    port = free_udp_port()
    opts = RunOptions(profile=plan_profile("process"), mavlink=[f"udpin:127.0.0.1:{port}"],
                      speedup=PLAN_SPEEDUP, console=False)  # fmt: skip
    svc = Service(opts)
    log = tmp_path / "plans.txt"
    svc.engine.planner = _Probe(svc.engine.planner, slow_s=0.6, log=str(log))  # type: ignore[assignment]

    def windows() -> list[tuple[float, float]]:
        if not log.exists():
            return []
        rows = [line.split() for line in log.read_text().splitlines()]
        assert {r[0] for r in rows} != {str(os.getpid())}  # planned in another process
        return [(float(r[1]), float(r[2])) for r in rows]

    loop = asyncio.get_running_loop()
    peers: dict[int, TimedPeer] = {}
    for sid in (1, 2, 3):
        _, peers[sid] = await loop.create_datagram_endpoint(lambda s=sid: TimedPeer(s),  # type: ignore[misc]
                                                            local_addr=("127.0.0.1", 0))  # fmt: skip
    run = asyncio.create_task(svc.run())
    stop = asyncio.Event()
    fly = asyncio.create_task(plan_vehicles(("127.0.0.1", port), stop, peers))
    try:
        await until(lambda: len(applied_windows(windows(), guidance_times(peers[1]))) >= 3, 90.0,
                    what="three slow plans finished while the relay was guided")  # fmt: skip
        svc.stop()
        report = await asyncio.wait_for(run, 30)
    finally:
        stop.set()
        await fly
        for p in peers.values():
            p.close()
        if not run.done():
            svc.stop()
    sent = guidance_times(peers[1])
    during = [sum(1 for t in sent if a < t < b) for a, b in applied_windows(windows(), sent)]
    assert len(during) >= 3 and min(during) >= 3, during  # ~12 per 0.6 s window at 20 Hz; on the loop: 0
    svc_counts = report["counters"]["service"]
    assert svc_counts["plans_in_process"] >= 4 and svc_counts["replicas_shipped"] == 1, svc_counts
    assert "plan_errors" not in svc_counts and "plan_worker_died" not in svc_counts, svc_counts
    assert report["counters"]["mission"]["plan_slots_busy"] >= 1


async def test_a_process_started_but_never_run_is_stopped_by_close() -> None:
    """The service starts the process before its sim; a start-up that fails before the task group ran
    closes it (the service's ``finally``), and close after a run is a no-op."""
    runner = ProcessPlanRunner(lambda: 0.0)
    runner.start()
    proc = runner._proc
    assert proc is not None
    await until(lambda: runner.ready, 60.0, what="the planning process ready")
    await runner.close()
    assert not proc.is_alive() and not runner.ready
    await runner.close()
