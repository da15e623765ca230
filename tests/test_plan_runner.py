"""Plans off the event loop (issue 14): the flight host takes a slot's snapshot on the loop, the live
service's :class:`ThreadPlanRunner` computes it on a worker thread, the host applies it when it is back; a
slot due meanwhile is counted, not queued; a stop interrupts a plan in flight. The replays keep the
in-line runner and plan exactly what the engine plans.

The loopback test at the end runs the service with hand-driven vehicles over 127.0.0.1 and a planner that
sleeps in the worker: the relay's guidance stream keeps coming while each plan is in flight."""

from __future__ import annotations

import asyncio
import contextlib
import threading
import time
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
from companion.service.fleet import Fix
from companion.service.plan_runner import ThreadPlanRunner
from companion.service.service import Service

pytestmark = pytest.mark.timeout(120)
PLANNER_THREAD = "companion-plan"
class _Gated:
    """Wraps a planner: each plan waits for ``gate`` (on the worker), or is slow in 5 ms slices (``slow_s``;
    a plan made of Python calls, as the real ones are); records the thread and the wall-time windows."""

    def __init__(self, inner: Any, *, gate: threading.Event | None = None, slow_s: float = 0.0,
                 fail: bool = False) -> None:  # fmt: skip
        self.inner, self.name = inner, inner.name
        self.gate, self.slow_s, self.fail = gate, slow_s, fail
        self.threads: list[int] = []
        self.windows: list[tuple[float, float]] = []  # (start, end) time.monotonic() of finished plans
        self.started = 0

    def plan(self, view: TrackerView, relay: RelayState) -> Any:
        self.threads.append(threading.get_ident())
        self.started += 1
        t0 = time.monotonic()
        if self.gate is not None:
            assert self.gate.wait(30.0)
        while time.monotonic() - t0 < self.slow_s:
            time.sleep(0.005)
        if self.fail:
            raise ValueError("planner failed on purpose")
        d = self.inner.plan(view, relay)
        self.windows.append((t0, time.monotonic()))
        return d


@contextlib.asynccontextmanager
async def _running(runner: ThreadPlanRunner) -> Any:
    task = asyncio.create_task(runner.run())
    await asyncio.sleep(0)  # the task starts: the worker is owned
    assert runner.running
    try:
        yield task
    finally:
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task


def _busy(runner: ThreadPlanRunner) -> bool:
    return runner.busy


def _planner_threads() -> list[threading.Thread]:
    return [t for t in threading.enumerate() if t.name.startswith(PLANNER_THREAD) and t.is_alive()]


async def test_the_host_applies_a_plan_computed_on_the_worker_and_counts_a_busy_slot() -> None:
    m = plan_mission()
    gate = threading.Event()
    m.engine.planner = _Gated(m.engine.planner, gate=gate)  # type: ignore[assignment]
    now = [0.0]
    runner = ThreadPlanRunner(lambda: now[0])
    host, drv, published = plan_host(m, runner)
    host.plan(0.0)  # before the runner's task runs: the loop never plans
    assert not runner.ready and m.next_plan_s is None and m.counts["plans"] == 0
    async with _running(runner):
        host.plan(0.0)
        assert _busy(runner) and not drv.updates and m.counts["plans"] == 0  # in flight, nothing applied
        now[0] = 2.0
        for t in (2.0, 2.1, 2.5):  # slot 2 s comes while it is in flight: counted once, not queued
            host.plan(t)
        assert m.counts["plan_slots_busy"] == 1 and m.counts["plan_slots_missed"] == 1
        now[0] = 2.6
        gate.set()
        await until(lambda: drv.updates, 10.0, what="the plan applied")
        assert not _busy(runner) and m.counts["plans"] == 1 and host.recorder.plans == 1 and published == [1]
        path, t_given = drv.updates[0]
        assert t_given == 2.6  # the driver hears of the plan when it arrives, on the loop
        assert host.arrival_s.array[:, 0].tolist() == [2.6]
        assert m.path is path and m.last_plan is not None and m.last_plan.t_s == 0.0
        assert host.recorder.plans == 1 and m.last_plan.latency_s > 0.0
        host.plan(3.9)  # the next slot (4 s, early by the tolerance) plans again
        assert _busy(runner)
        await until(lambda: len(drv.updates) == 2, 10.0, what="the second plan applied")
    gated = m.engine.planner
    assert isinstance(gated, _Gated)
    assert threading.get_ident() not in gated.threads and len(set(gated.threads)) == 1  # one worker
    assert (
        m.counts["plans"] == 2 and m.counts["plan_slots_busy"] == 1 and runner.counts["plans_threaded"] == 2
    )
    assert not _planner_threads()


async def test_a_failing_plan_on_the_worker_is_counted_not_applied_and_the_next_slot_plans() -> None:
    m = plan_mission()
    gated = _Gated(m.engine.planner, fail=True)
    m.engine.planner = gated  # type: ignore[assignment]
    runner = ThreadPlanRunner(lambda: 0.0)
    host, drv, _ = plan_host(m, runner)
    async with _running(runner):
        host.plan(0.0)
        await until(lambda: not runner.busy, 10.0, what="the plan ended")
        assert host.counts["plan_errors"] == 1 and not drv.updates and m.counts["plans"] == 0
        gated.fail = False
        host.plan(2.0)
        await until(lambda: drv.updates, 10.0, what="the next plan applied")
    assert m.counts["plans"] == 1 and host.counts["plan_errors"] == 1


async def test_a_stop_interrupts_a_plan_in_flight_and_the_worker_ends_with_its_task() -> None:
    m = plan_mission()
    gated = _Gated(m.engine.planner, slow_s=60.0)  # would outlast the test's timeout
    m.engine.planner = gated  # type: ignore[assignment]
    runner = ThreadPlanRunner(lambda: 0.0)
    host, drv, _ = plan_host(m, runner)
    async with _running(runner):
        host.plan(0.0)
        await until(lambda: gated.started == 1, 10.0, what="the plan started on the worker")
    assert not _planner_threads() and not gated.windows  # interrupted, not waited for
    assert runner.counts["plan_interrupted"] == 1 and runner.counts["plan_thread_left_running"] == 0
    assert host.counts["plan_cancelled"] == 1 and not drv.updates and m.counts["plans"] == 0
    host.plan(2.0)  # a fix while the service closes: the interrupted planner is not used again
    assert not runner.ready and gated.started == 1 and not drv.updates and m.counts["plans"] == 0


def test_the_snapshot_shares_no_array_with_the_estimates_the_loop_keeps_updating() -> None:
    m = plan_mission()
    req = m.begin_plan(0.0)
    assert req is not None
    before = (req.view.pos_m.copy(), req.view.vel_mps.copy(), req.view.radius_m.copy())
    m.estimates(1.0)  # the loop's own views (the recorder, the status) anchor the engine
    anchor = m.engine._anchor
    assert anchor is not None
    for mine in (req.view.pos_m, req.view.vel_mps, req.view.radius_m):
        for theirs in (anchor.pos_m, anchor.vel_mps, anchor.radius_m):
            assert not np.shares_memory(mine, theirs)
    fleet_fix = Fix(40.0, 20.85e3, 30.0, 1000.0, 20.5, 0.5, 47.0, 8.0, 1000.0)  # on its track
    assert m.observe_tracker(2, fleet_fix).accepted  # a refresh while the plan would be in flight
    m.estimates(40.0)
    for a, b in zip(before, (req.view.pos_m, req.view.vel_mps, req.view.radius_m), strict=True):
        assert np.array_equal(a, b)


def test_in_line_the_host_plans_exactly_what_the_engine_plans() -> None:
    """The replays' runner: the same decision as ``engine.plan`` on the same estimates, applied at once."""
    a, b = plan_mission(), plan_mission()
    host, drv, published = plan_host(a)
    host.plan(0.0)
    assert len(drv.updates) == 1 and drv.updates[0][1] == 0.0 and published == [1]
    assert host.arrival_s.array[:, 0].tolist() == [0.0]  # in line: applied at its slot
    relay = b.relay_state(0.0)
    assert relay is not None
    ref = b.engine.plan(0.0, relay)
    assert a.last_plan is not None
    np.testing.assert_array_equal(a.last_plan.positions_m, ref.positions_m)
    assert (a.last_plan.speed_mps, a.last_plan.yaw_rad) == (ref.speed_mps, ref.yaw_rad)


# --- over loopback -----------------------------------------------------------------------------------------
async def test_over_loopback_guidance_keeps_streaming_while_a_slow_plan_is_in_flight() -> None:
    """Each plan sleeps 0.6 s of wall time in the worker (3 s of vehicle time at x5: longer than the 2 s
    step, so slots come while it is in flight). The relay's guidance (4 Hz of vehicle time, 20 per wall
    second) keeps arriving during every plan; planned on the loop, none would arrive until it ended."""
    port = free_udp_port()
    opts = RunOptions(profile=plan_profile("thread"), mavlink=[f"udpin:127.0.0.1:{port}"],
                      speedup=PLAN_SPEEDUP, console=False)  # fmt: skip
    svc = Service(opts)
    slow = _Gated(svc.engine.planner, slow_s=0.6)
    svc.engine.planner = slow  # type: ignore[assignment]
    loop = asyncio.get_running_loop()
    peers: dict[int, TimedPeer] = {}
    for sid in (1, 2, 3):
        _, peers[sid] = await loop.create_datagram_endpoint(lambda s=sid: TimedPeer(s),  # type: ignore[misc]
                                                            local_addr=("127.0.0.1", 0))  # fmt: skip
    run = asyncio.create_task(svc.run())
    stop = asyncio.Event()
    fly = asyncio.create_task(plan_vehicles(("127.0.0.1", port), stop, peers))
    try:
        # three slow plans after the relay was engaged and guided (engagement takes longer on a busy machine)
        await until(lambda: len(applied_windows(slow.windows, guidance_times(peers[1]))) >= 3, 90.0,
                    what="three slow plans finished while the relay was guided")  # fmt: skip
        slow.slow_s = 60.0  # the next plan would outlast the test: the stop must not wait for it
        await until(lambda: slow.started > len(slow.windows) >= 4, 10.0, what="a plan running on the worker")
        finished = len(slow.windows)
        svc.stop()
        report = await asyncio.wait_for(run, 30)
    finally:
        stop.set()
        await fly
        for p in peers.values():
            p.close()
        if not run.done():
            svc.stop()
    assert not _planner_threads() and len(slow.windows) == finished  # interrupted, not waited for
    sent = guidance_times(peers[1])
    windows = applied_windows(slow.windows, sent)
    assert len(windows) >= 3, (len(sent), slow.windows)
    during = [sum(1 for t in sent if a < t < b) for a, b in windows]
    assert min(during) >= 3, during  # ~12 per 0.6 s window at 20 Hz; on the loop: 0
    assert report["plan_arrival_s"]["max"] > 0.0  # applied when it came back, after its slot
    svc_counts = report["counters"]["service"]
    mission = report["counters"]["mission"]
    assert mission["plans"] >= 4 and mission["plan_slots_busy"] >= 1, mission
    assert mission["plan_slots_missed"] >= mission["plan_slots_busy"]
    assert svc_counts["plans_threaded"] >= 4 and svc_counts["plan_interrupted"] == 1, svc_counts
    assert svc_counts["plan_cancelled"] == 1 and "plan_errors" not in svc_counts, svc_counts
