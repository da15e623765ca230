"""The optional parts of a run, kept out of service.py: in-process sim, tasking, MQTT, console, report.

* ``--sim``: the profile's vehicles fly in a ``companion sim`` child process (:mod:`.simproc`), sending
  to the service's first ``udpin`` fleet endpoint over 127.0.0.1 (real sockets, so the service cannot
  tell them from hardware). Their true trajectories go to a truth CSV (every ``sim.truth_period_s``),
  which scores the run.
* MQTT: ``companion.service.mqtt.MqttPublisher(bus, url, profile=...)``; ``run()`` is a task of the
  group; at stop the service calls its ``stop()`` and gives it ``MQTT_STOP_WALL_S`` to publish "offline".
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import functools
import logging
import multiprocessing
import os
import signal
import tempfile
import time
from collections.abc import Callable
from concurrent.futures import Executor, ProcessPoolExecutor
from pathlib import Path
from typing import Any

from companion.errors import EndpointError, InputError, ParameterError
from companion.service.console import run_console
from companion.service.live_truth import LiveTruth
from companion.service.ports import RunHost
from companion.service.report import (
    Truth,
    build_report,
    estimator_error,
    load_truth,
    save_plots,
    score_truth,
    write_report,
)
from companion.service.series import p50_p99_max

log = logging.getLogger("companion.service")


def _sim_connect(svc: RunHost) -> str:
    """``udpout:`` to the service's first udpin fleet endpoint (its real bound address, so port 0 works)."""
    for ep in svc.links.of_kind("fleet"):
        if ep.spec.kind == "udpin":
            local = getattr(ep, "local_address", None)
            host, port = local if local is not None else (ep.spec.host, ep.spec.port)
            host = "127.0.0.1" if host in ("0.0.0.0", "") else host
            return f"udpout:{host}:{port}"
    raise ParameterError("--sim", "needs a udpin fleet endpoint for the sim vehicles to send to")


async def before_run(svc: RunHost) -> None:
    """Start the sim (``--sim``) and build the tasker (``ilp.enabled``); errors stop the start-up."""
    p = svc.profile
    if p.ilp.enabled:
        from companion.service.tasking import TaskingSettings, TrackerTasking, make_tasker, tracker_guidance

        svc.tasking = TrackerTasking(
            make_tasker(p),
            clock=svc.clock,
            frame=svc.frame,
            fleet=svc.fleet,
            targets=lambda: svc.mission.targets,
            acks=svc.acks,
            event=svc.announcer.event,
            bus=svc.bus,
            settings=TaskingSettings(
                p.ilp.update_period_s,
                p.planner.altitude_m,
                p.service.tasking_ack_timeout_s,
                p.service.tasking_retries,
            ),
            guidance=tracker_guidance(p.vehicles),
            executor=_one_process_pool(svc),  # the ILP
        )
    if svc.opt.mqtt:
        try:
            from companion.service.mqtt import MqttPublisher  # type: ignore[import-not-found,unused-ignore]
        except ImportError as exc:
            raise EndpointError(f"{svc.opt.mqtt}: the MQTT publisher is not available: {exc}") from exc
        svc.mqtt = MqttPublisher(svc.bus, svc.opt.mqtt, profile=p.name, service_time=svc.clock.now_s)
    if svc.opt.web:
        from companion.web.live import make_web

        svc.web = make_web(svc, svc.opt.web, fallback_port=svc.opt.web_fallback)
    if not svc.opt.sim:
        return
    from companion.service.simproc import SimProcess, effective_profile_yaml

    base = _run_dir(svc)
    truth_path = base / "truth.csv"
    yaml_path = effective_profile_yaml(p, svc.opt.profile_path, base / "sim_profile.yaml")
    sim = SimProcess(
        yaml_path,
        _sim_connect(svc),
        speedup=svc.opt.speedup,
        duration_s=svc.opt.duration_s,
        truth=truth_path,
        log_path=base / "sim.log",
        signing_key_file=svc.opt.signing_key_file,
    )
    hint = plan_worker_hint(p, svc.opt.speedup)
    if hint:
        log.warning("%s", hint)
    await sim.start()
    svc.sim = sim
    svc.truth_path = str(truth_path)
    await sim.wait_started(svc.sim_started)
    # the sim's vehicles send their first HEARTBEAT at sim time 0: sim time = service time - that moment
    svc.truth_offset_s = -svc.first_vehicle_s
    svc.live_truth = LiveTruth(  # scored as the sim writes it: a stop reads only its last second
        truth_path,
        scorer=lambda: _scorer(svc),
        key=lambda: (svc.mission.range_m, svc.mission.mode),
        recorder=svc.recorder,
        executor=_one_process_pool(svc, niceness=5),  # off the guidance loop (live_truth docstring)
    )
    log.info(
        "sim: pid %s -> %s at x%g, truth in %s",
        sim.proc.pid if sim.proc else "-",
        _sim_connect(svc),
        svc.opt.speedup,
        truth_path,
    )


def plan_worker_hint(profile: Any, speedup: float) -> str | None:
    """The start-up warning for sim PX4 relays that plans made in line would starve (README, "Planning in a
    process of its own": at x10-x20 a joint plan holds the loop longer than PX4's offboard timeout)."""
    relays = profile.by_role("relay")
    if profile.service.plan_worker != "loop" or len(relays) < 2 or speedup < 5:
        return None
    if not any(v.autopilot == "px4" for v in relays):
        return None
    return (f"{len(relays)} relays planned in line at x{speedup:g}: a joint plan holds the loop that streams "
            "the PX4 relay's setpoints, which falls back from OFFBOARD after 1 s of vehicle time "
            "(use --set service.plan_worker=process)")


def banner(svc: RunHost) -> str:
    """The start-up line: what runs and where to point vehicles and ground stations."""
    parts = []
    for lk in svc.links.links:
        local = getattr(lk.endpoint, "local_address", None)
        where = lk.endpoint.spec.url
        if local is not None and lk.endpoint.spec.kind in ("udpin", "tcpin"):
            where = f"{lk.endpoint.spec.kind}:{local[0]}:{local[1]}"
        parts.append(f"{lk.kind} {where}")
    if svc.web is not None:
        parts.append(f"page {svc.web.url}")
    sim = " with sim vehicles" if svc.sim is not None else ""
    return (
        f"companion: running {svc.profile.name}{sim} at x{svc.clock.speedup:g}: {', '.join(parts)} "
        "(Ctrl-C to stop)"
    )


def _one_process_pool(svc: RunHost, niceness: int = 0) -> ProcessPoolExecutor:
    """One worker process (spawned, not forked from the running loop; ``niceness`` added to its own),
    shut down after the run (the live truth's after its last chunks, :func:`make_report`)."""
    pool = ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn"),
                               initializer=os.nice, initargs=(niceness,))  # nice(0) changes nothing
    svc.executors.append(pool)
    return pool


#: how long a stop waits for a terminated pool worker to be gone (it is at once unless the machine stalls)
STOP_POOL_JOIN_S = 5.0


def stop_pool(pool: Executor) -> None:
    """Shut ``pool`` down without waiting and end its workers (a result still running is lost). Alone,
    ``shutdown(wait=False)`` leaves ending them to the manager thread, which ``run``'s exit without teardown
    (:func:`companion.cli.entry`) can beat: the worker then outlived the service for good, blocked on its
    call queue (it holds the write end too) with the service's stderr open, so a reader to EOF hung."""
    # a process pool's workers (other executors have none; shutdown() drops the mapping, so read it first)
    procs = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for proc in procs:
        proc.terminate()
    for proc in procs:
        proc.join(timeout=STOP_POOL_JOIN_S)


def _run_dir(svc: RunHost) -> Path:
    """Where a run's side files go: beside ``--report``, else a fresh temporary directory."""
    if svc.opt.report:
        rp = Path(svc.opt.report)
        d = rp.with_name(rp.stem + "_files")
    else:
        d = Path(tempfile.mkdtemp(prefix="companion-run-"))
    d.mkdir(parents=True, exist_ok=True)
    return d


def spawn_optional(svc: RunHost, tg: asyncio.TaskGroup) -> None:
    if svc.tasking is not None:
        tg.create_task(svc.tasking.run(), name="tasking")
    if svc.mqtt is not None:
        svc.mqtt_task = tg.create_task(svc.mqtt.run(), name="mqtt")
    if svc.web is not None:
        svc.web.spawn(tg)
    if svc.live_truth is not None:
        tg.create_task(svc.live_truth.run(), name="truth")
    import sys

    tg.create_task(
        run_console(
            svc.fleet, lambda: svc.status_payload("online"), enabled=svc.opt.console and sys.stderr.isatty()
        ),
        name="console",
    )


MQTT_STOP_WALL_S = 0.5


async def before_stop(svc: RunHost) -> None:
    """Inside the group, just before it is cancelled: let MQTT publish its "offline" status."""
    svc.bus.publish("service/status", svc.status_payload("stopping"), retain=True)
    for topic, payload in svc.vehicle_states.offline(svc.fleet):  # retained states no longer current
        svc.bus.publish(topic, payload, retain=True)
    sim = svc.sim
    if sim is not None and sim.proc is not None and sim.proc.returncode is None:
        with contextlib.suppress(ProcessLookupError):  # its shutdown overlaps ours (SimProcess.stop waits)
            sim.proc.send_signal(signal.SIGTERM)
    if svc.mqtt is not None and svc.mqtt_task is not None:
        svc.mqtt.stop("service stopped")
        await asyncio.wait([svc.mqtt_task], timeout=MQTT_STOP_WALL_S)
    if svc.web is not None:
        await svc.web.stop()


async def after_run(svc: RunHost) -> None:
    truth_pool = svc.live_truth.executor if svc.live_truth is not None else None
    for pool in svc.executors:
        if pool is not truth_pool:  # the report collects its last chunks, then shuts it down
            stop_pool(pool)
    if svc.sim is not None:
        await svc.sim.stop()


def mark_stop_phase(phases: dict[str, float], signalled_at: float | None, name: str) -> None:
    """After a signal (``signalled_at``: its time.monotonic()), the end of stop phase ``name``: wall seconds
    since the signal, for the report's ``stop_phases_s``; nothing without a signal."""
    if signalled_at is not None:
        phases[name] = round(time.monotonic() - signalled_at, 3)


def make_report(svc: RunHost, stop_phases: dict[str, float] | None = None) -> dict[str, Any]:
    """Score against the truth (when known), compute the estimator error, plot, write ``--report``.
    ``stop_phases``: after a signal, wall seconds from it to the end of each stop phase (it gets this
    function's own phases too, and goes into the report as ``stop_phases_s``)."""
    phases = stop_phases if stop_phases is not None else {}

    def phase(name: str) -> None:
        mark_stop_phase(phases, svc.signalled_at, name)

    p = svc.profile
    truth: Truth | None = None
    score: dict[str, Any] | None = None
    est: dict[str, Any] | None = None
    truth_bad = False  # read once: the plots then draw without it, with no second warning
    if svc.truth_path and Path(svc.truth_path).exists():
        live = None
        if svc.live_truth is not None:
            live = svc.live_truth.finish()
            if svc.live_truth.executor is not None:
                stop_pool(svc.live_truth.executor)
        if live is not None:  # scored during the run (--sim): no O(run) work at the stop
            score, est = live
        else:
            try:
                truth = load_truth(svc.truth_path)
            except InputError as exc:  # a bad truth file costs the score, never the report
                log.warning("not scored: %s", exc)
                truth_bad = True
            else:
                score = _scorer(svc)(truth)
                if svc.truth_offset_s is not None:
                    est = estimator_error(svc.recorder, truth)
    phase("scored")
    d = svc.driver.stats()
    tot = svc.ingest.codec_totals()
    counters = {
        "ingest": dict(svc.ingest.counts),
        "by_type": dict(svc.ingest.by_type),
        "codec": {
            "messages": tot.messages,
            "bad_data": tot.bad_data,
            "unknown_id": tot.unknown_id,
            "bad_signature": tot.bad_signature,
            "by_reason": dict(tot.by_reason),
        },
        "links": dict(svc.links.counts),
        "router": _router_stats(svc),
        "fleet": dict(svc.fleet.counts),
        "mission": dict(svc.mission.counts),
        "driver": d.as_dict(),
        "bus": dataclasses.asdict(svc.bus.stats),
        "acks": {f"{c}:{r}": n for (c, r), n in svc.acks.results.items()},
        "tasking": dict(svc.tasking.counts) if svc.tasking is not None else {},
        "events": svc.announcer.events,
        "service": dict(svc.counts + svc.schedule.counts + svc.host.counts + svc.host.runner.counts),
        **svc.component.counters(),
    }
    if svc.sim is not None:
        counters["sim"] = {
            "returncode": svc.sim.returncode,
            "summary": svc.sim.log_tail(1),
            "log": str(svc.sim.log_path),
        }
    files: dict[str, str] = {}
    if svc.truth_path:
        files["truth"] = svc.truth_path
    if svc.opt.tlog:
        files["tlog"] = svc.opt.tlog
    plan_cfg = p.planner
    settings = {
        "algorithm": plan_cfg.algorithm,
        "horizon_steps": plan_cfg.horizon_steps,
        "mode": svc.mission.mode,
        "range_km": svc.mission.range_m / 1000.0,
        "speedup": svc.clock.speedup,
        "relay_driver": svc.driver.name,
        "guidance": d.guidance,
        "seed": p.seed,
    }
    report = build_report(
        profile=p.name,
        settings=settings,
        duration_s=svc.t_end_s - svc.t0_s,
        wall_s=svc.wall_s,
        recorder=svc.recorder,
        setpoints_sent=d.setpoints_sent,
        messages_in=svc.ingest.counts["messages_in"],
        messages_out=svc.links.counts["messages_out"],
        score=score,
        estimator=est,
        counters=counters,
        files=files,
    )
    report["health"] = svc.health.as_dict()
    svc.fix_log.flush()  # the network on the fixes received: a real flight's score (a tlog replay's)
    report["on_fixes"] = svc.fix_score.as_dict(svc.fix_log)
    # how late plans reached the drivers (vehicle s after their slot: 0 in line, the worker's latency x the
    # speed-up with service.plan_worker: thread)
    report["plan_arrival_s"] = p50_p99_max(svc.host.arrival_s.array[:, 0])
    phase("report_built")
    if svc.opt.report:
        out = Path(svc.opt.report)
        if svc.opt.plots and svc.stopped_by_signal:  # a signal asks for a stop within a second
            log.warning("stopped by a signal: report written without its plots (seconds of drawing)")
        elif svc.opt.plots:
            write_report(report, out)  # first without the plots: a stop while they draw keeps the report
            try:
                if truth is None and not truth_bad and svc.truth_path and Path(svc.truth_path).exists():
                    truth = load_truth(svc.truth_path)  # the plots draw the whole run
                report["files"]["plots"] = save_plots(
                    svc.recorder,
                    truth,
                    out.with_suffix(""),
                    title=f"{p.name}: {plan_cfg.algorithm}, {p.radio.mode}-hop, {p.radio.range_km:g} km",
                    range_m=svc.mission.range_m,
                    mode=svc.mission.mode,
                    truth_offset_s=svc.truth_offset_s or 0.0,
                )
            except (OSError, ValueError, InputError) as exc:  # a plot must never lose the report
                log.warning("plots not written: %s", exc)
        if svc.signalled_at is not None:  # how long the stop took in here (bench soak: to the exit)
            report["signal_to_report_s"] = round(time.monotonic() - svc.signalled_at, 3)
            report["stop_phases_s"] = phases  # cumulative: where the stop spent that time
        write_report(report, out)
    return report


def _scorer(svc: RunHost) -> Callable[[Truth], dict[str, Any]]:
    """The report's score on a truth with the values in force now (RLY_RANGE_M / RLY_MODE may change
    them during the run; the report scores with those at the end): picklable, for the truth pool."""
    m = svc.mission  # several relays: the k-relay network and its ideal
    trackers = [v.sysid for v in svc.profile.by_role("tracker")]
    return functools.partial(score_truth, range_m=m.range_m, mode=m.mode, trackers=trackers,
                             relays=list(m.relay_sysids))


def _router_stats(svc: RunHost) -> dict[str, Any]:
    st = svc.router.stats
    return {
        "observed": st.observed,
        "routed": st.routed,
        "unroutable": st.unroutable,
        "conflicts": st.conflicts,
        "moves": st.moves,
        "ignored": st.ignored,
    }
