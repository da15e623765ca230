"""The optional parts of a run, kept out of service.py: in-process sim, tasking, MQTT, console, report.

* ``--sim``: the profile's vehicles (:func:`sim_vehicles.fleet.build_fleet`) fly in a
  :class:`sim_vehicles.runner.SimRunner` on the same event loop and speed-up, connected to the service's
  first ``udpin`` fleet endpoint over 127.0.0.1 (real sockets, so the service cannot tell them from
  hardware). Their true trajectories go to a truth CSV (every 2 s of vehicle time), which scores the run.
* MQTT: ``companion.service.mqtt.MqttPublisher(bus, url, profile=...)``; ``run()`` is a task of the
  group; at stop the service calls its ``stop()`` and gives it ``MQTT_STOP_WALL_S`` to publish "offline".
"""

from __future__ import annotations

import asyncio
import dataclasses
import logging
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING, Any

from companion.errors import EndpointError, ParameterError
from companion.service.console import run_console
from companion.service.report import (
    Truth,
    build_report,
    estimator_error,
    load_truth,
    save_plots,
    score_truth,
    write_report,
)

if TYPE_CHECKING:
    from companion.service.service import Service

log = logging.getLogger("companion.service")


def _sim_connect(svc: Service) -> str:
    """``udpout:`` to the service's first udpin fleet endpoint (its real bound address, so port 0 works)."""
    for ep in svc.links.of_kind("fleet"):
        if ep.spec.kind == "udpin":
            local = getattr(ep, "local_address", None)
            host, port = local if local is not None else (ep.spec.host, ep.spec.port)
            host = "127.0.0.1" if host in ("0.0.0.0", "") else host
            return f"udpout:{host}:{port}"
    raise ParameterError("--sim", "needs a udpin fleet endpoint for the sim vehicles to send to")


def _truth_path(svc: Service) -> Path:
    if svc.opt.report:
        rp = Path(svc.opt.report)
        return rp.with_name(rp.stem + "_truth.csv")
    return Path(tempfile.mkdtemp(prefix="companion-run-")) / "truth.csv"


async def before_run(svc: Service) -> None:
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
        )
    if svc.opt.mqtt:
        try:
            from companion.service.mqtt import MqttPublisher  # type: ignore[import-not-found,unused-ignore]
        except ImportError as exc:
            raise EndpointError(f"{svc.opt.mqtt}: the MQTT publisher is not available: {exc}") from exc
        svc.mqtt = MqttPublisher(svc.bus, svc.opt.mqtt, profile=p.name)
    if not svc.opt.sim:
        return
    from sim_vehicles.fleet import build_fleet
    from sim_vehicles.runner import SimRunner
    from sim_vehicles.truth import TruthWriter

    fleet = build_fleet(
        p,
        profile_path=svc.opt.profile_path,
        duration_s=svc.opt.duration_s,
        boot_spread_s=svc.opt.sim_boot_spread_s,
    )
    truth_path = _truth_path(svc)
    runner = SimRunner(
        fleet, _sim_connect(svc), speedup=svc.opt.speedup, signing_key=None, truth=TruthWriter(truth_path)
    )
    await runner.start()
    svc.sim = runner
    svc.truth_path = str(truth_path)
    svc.truth_offset_s = runner.clock.now_s() - svc.clock.now_s()
    log.info(
        "sim: %d vehicles -> %s at x%g, truth in %s",
        len(fleet.autopilots),
        runner.connect,
        svc.opt.speedup,
        truth_path,
    )


def spawn_optional(svc: Service, tg: asyncio.TaskGroup) -> None:
    if svc.sim is not None:
        tg.create_task(svc.sim.run(), name="sim")
    if svc.tasking is not None:
        tg.create_task(svc.tasking.run(), name="tasking")
    if svc.mqtt is not None:
        svc.mqtt_task = tg.create_task(svc.mqtt.run(), name="mqtt")
    import sys

    tg.create_task(
        run_console(
            svc.fleet, lambda: svc.status_payload("online"), enabled=svc.opt.console and sys.stderr.isatty()
        ),
        name="console",
    )


MQTT_STOP_WALL_S = 0.5


async def before_stop(svc: Service) -> None:
    """Inside the group, just before it is cancelled: let MQTT publish its "offline" status."""
    svc.bus.publish("service/status", svc.status_payload("stopping"), retain=True)
    if svc.mqtt is not None and svc.mqtt_task is not None:
        svc.mqtt.stop("service stopped")
        await asyncio.wait([svc.mqtt_task], timeout=MQTT_STOP_WALL_S)


async def after_run(svc: Service) -> None:
    if svc.sim is not None:
        await svc.sim.close()


def make_report(svc: Service) -> dict[str, Any]:
    """Score against the truth (when known), compute the estimator error, plot, write ``--report``."""
    p = svc.profile
    truth: Truth | None = None
    score: dict[str, Any] | None = None
    est: dict[str, Any] | None = None
    if svc.truth_path and Path(svc.truth_path).exists():
        truth = load_truth(svc.truth_path)
        score = score_truth(
            truth,
            p.radio.range_km * 1000.0,
            p.radio.mode,
            trackers=[v.sysid for v in p.by_role("tracker")],
            relay=svc.relay_sysid,
        )
        if svc.truth_offset_s is not None:
            est = estimator_error(svc.recorder, truth)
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
        "service": dict(svc.counts),
    }
    if svc.sim is not None:
        counters["sim"] = {
            "messages_out": svc.sim.stats.messages_out,
            "messages_in": svc.sim.stats.messages_in,
            "achieved_speedup": svc.sim.stats.achieved_speedup,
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
        "mode": p.radio.mode,
        "range_km": p.radio.range_km,
        "speedup": svc.clock.speedup,
        "relay_driver": svc.driver.name,
        "guidance": d.guidance,
        "seed": p.seed,
    }
    report = build_report(
        profile=p.name,
        settings=settings,
        duration_s=svc.clock.now_s() - svc.t0_s,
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
    if svc.opt.report:
        out = Path(svc.opt.report)
        if svc.opt.plots:
            try:
                report["files"]["plots"] = save_plots(
                    svc.recorder,
                    truth,
                    out.with_suffix(""),
                    title=f"{p.name}: {plan_cfg.algorithm}, {p.radio.mode}-hop, {p.radio.range_km:g} km",
                )
            except (OSError, ValueError) as exc:  # a plot must never lose the report
                log.warning("plots not written: %s", exc)
        write_report(report, out)
    return report


def _router_stats(svc: Service) -> dict[str, Any]:
    st = svc.router.stats
    return {
        "observed": st.observed,
        "routed": st.routed,
        "unroutable": st.unroutable,
        "conflicts": st.conflicts,
        "moves": st.moves,
        "ignored": st.ignored,
    }
