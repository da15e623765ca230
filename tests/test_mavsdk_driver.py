"""The MAVSDK relay driver against a PX4-personality sim relay over 127.0.0.1 (real MAVSDK library).

The service side is assembled from the service's own parts (UDP endpoint, router, links, ingest, fleet,
command tracker): the sim relay sends to the service's ``udpin``, the driver bridges MAVSDK into the
service as an ``attach`` link, and everything MAVSDK sends reaches the relay through the service's router.
"""

from __future__ import annotations

import asyncio
import math
import socket
from collections.abc import AsyncIterator, Coroutine
from contextlib import asynccontextmanager
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pytest
from conftest import until

from companion.clock import ScaledClock
from companion.core.frames import GeoPoint, LocalFrame
from companion.mavlink.base import Endpoint
from companion.mavlink.codec import MavCodec
from companion.mavlink.endpoints import create_endpoint
from companion.mavlink.router import Router
from companion.profiles import parse_profile
from companion.service.acks import CommandTracker
from companion.service.drivers import make_driver
from companion.service.drivers.base import DriverContext, DriverSettings
from companion.service.drivers.guidance import PlannedPath
from companion.service.drivers.mavsdk import MavsdkDriver, MavsdkOptions
from companion.service.fleet import Fleet
from companion.service.ingest import Ingest, IngestHooks
from companion.service.links import Links
from sim_vehicles.fleet import build_fleet
from sim_vehicles.runner import SimRunner

RELAY = 4
SPEEDUP = 4.0
ORIGIN = (47.0, 8.0)


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class Harness:
    runner: SimRunner
    ctx: DriverContext
    ingest: Ingest
    links: Links
    events: list[str] = field(default_factory=list)

    @property
    def relay_ap(self) -> Any:
        return self.runner.fleet.by_sysid(RELAY)

    def relay_xy(self) -> tuple[float, float]:
        v = self.ctx.fleet.get(RELAY)
        assert v is not None and v.fix is not None
        return v.fix.x_m, v.fix.y_m


@asynccontextmanager
async def service(kind: str, driver: MavsdkDriver, *, armed: bool = True) -> AsyncIterator[Harness]:
    limits = ({"min_speed_mps": 20.0, "cruise_speed_mps": 25.0, "max_speed_mps": 35.0} if kind == "fixed_wing"
              else {"min_speed_mps": 0.0, "cruise_speed_mps": 10.0, "max_speed_mps": 15.0})
    profile = parse_profile({
        "name": "mavsdk-test", "origin": {"lat_deg": ORIGIN[0], "lon_deg": ORIGIN[1]},
        "vehicles": [{"sysid": RELAY, "role": "relay", "kind": kind, "autopilot": "px4",
                      "start": {"x_m": 0.0, "y_m": 0.0, "alt_m": 100.0}, **limits}],
    })  # fmt: skip
    port = _free_udp_port()
    runner = SimRunner(build_fleet(profile, armed=armed, boot_spread_s=0.0), f"udpout:127.0.0.1:{port}",
                       speedup=SPEEDUP)
    clock = ScaledClock(SPEEDUP)
    frame = LocalFrame(GeoPoint(*ORIGIN, 0.0))
    links = Links(Router(), MavCodec(RELAY, 191))
    fleet = Fleet({RELAY: "relay"})
    acks = CommandTracker(links.send, SPEEDUP)
    events: list[str] = []
    hooks = IngestHooks(
        on_event=lambda ev: None,
        on_fix=lambda v, fix, t_in: driver.on_relay_fix(fix.t_s, t_in) if v.sysid == RELAY else None,
        on_operator=lambda sysid, msg: driver.operator_command(msg),
        on_statustext=lambda sysid, text, sev: events.append(f"{sysid}: {text}"),
    )
    ingest = Ingest(clock=clock, frame=frame, fleet=fleet, links=links, acks=acks, hooks=hooks,
                    own=(RELAY, 191))
    fleet_ep = create_endpoint(f"udpin:127.0.0.1:{port}")
    await fleet_ep.start(ingest.sink_for(fleet_ep))
    links.add(fleet_ep, "fleet")
    tasks: list[asyncio.Task[None]] = []

    async def attach(url_or_endpoint: str | Endpoint) -> Endpoint:
        ep = create_endpoint(url_or_endpoint) if isinstance(url_or_endpoint, str) else url_or_endpoint
        await ep.start(ingest.sink_for(ep))
        links.add(ep, "attach")
        return ep

    def spawn(coro: Coroutine[Any, Any, None], name: str) -> None:
        tasks.append(asyncio.create_task(coro, name=name))

    ctx = DriverContext(
        clock=clock, frame=frame, relay_sysid=RELAY, fleet=fleet, send=links.send, acks=acks,
        event=lambda text, sev: events.append(text), spawn=spawn, attach=attach,
        boot_ms=lambda: int(clock.now_s() * 1000), settings=DriverSettings(kind="mavsdk", carrot_s=30.0),
    )  # fmt: skip
    sim_task = asyncio.create_task(runner.run())
    h = Harness(runner, ctx, ingest, links, events)
    try:
        yield h
    finally:
        await driver.stop()
        for t in [*tasks, sim_task]:
            t.cancel()
        await asyncio.gather(*tasks, sim_task, return_exceptions=True)
        await links.close()
        await runner.close()


def straight_path(t_s: float, xy: tuple[float, float], goal: tuple[float, float], speed_mps: float,
                  up_m: float, steps: int = 5, step_s: float = 2.0) -> PlannedPath:
    """A planned path from ``xy`` straight towards ``goal`` at ``speed_mps`` (what the engine would plan)."""
    d = np.subtract(goal, xy)
    u = d / max(float(np.hypot(*d)), 1e-9)
    times = t_s + step_s * np.arange(1, steps + 1)
    pts = np.asarray(xy) + np.outer(speed_mps * step_s * np.arange(1, steps + 1), u)
    return PlannedPath.from_plan(t_s, xy, times, pts, up_m)


async def fly_towards(h: Harness, driver: MavsdkDriver, goal: tuple[float, float], speed_mps: float,
                      duration_s: float) -> tuple[float, float]:
    """Re-plan every 2 s of vehicle time from the relay's fix; returns (start distance, end distance)."""
    await until(lambda: getattr(h.ctx.fleet.get(RELAY), "fix", None) is not None, 20)
    d0 = math.dist(h.relay_xy(), goal)
    t_end = h.ctx.clock.now_s() + duration_s
    while h.ctx.clock.now_s() < t_end:
        now = h.ctx.clock.now_s()
        driver.update_plan(straight_path(now, h.relay_xy(), goal, speed_mps, 100.0), now)
        await h.ctx.clock.sleep(2.0)
    return d0, math.dist(h.relay_xy(), goal)


@pytest.mark.parametrize(("kind", "bridge"), [("multirotor", "raw"), ("fixed_wing", "udp")])
async def test_relay_enters_offboard_and_flies_to_the_setpoints(kind: str, bridge: str) -> None:
    driver = MavsdkDriver(MavsdkOptions(bridge=bridge))  # type: ignore[arg-type]
    async with service(kind, driver) as h:
        await driver.start(h.ctx)
        goal = (1500.0, 1500.0)
        speed = 10.0 if kind == "multirotor" else 25.0
        d0, d1 = await fly_towards(h, driver, goal, speed, duration_s=60.0)
        ap = h.relay_ap
        assert ap.mode.name == "OFFBOARD", h.events
        st = driver.stats()
        assert st.state == "engaged" and st.engagements == 1 and st.mode_failures == 0
        assert st.acks["start:SUCCESS"] == 1
        assert st.setpoints_sent > 60 * 2  # >= stream_hz of vehicle time (4 Hz) plus fixes
        assert ap.stats.setpoints_accepted > 0 and ap.stats.setpoints_rejected == 0
        # 60 s at `speed` towards the goal: the relay closed most of that distance (turn-in and lag aside)
        assert d0 - d1 > 0.6 * speed * 60.0, (d0, d1)
        assert h.ingest.counts["from_attach"] > 0  # MAVSDK's traffic went through the service
        if kind == "fixed_wing":
            assert st.speed_commands >= 1
    assert ap.mode.name == "HOLD"  # stop(): Offboard.stop puts PX4 in HOLD
    assert driver.stats().state == "stopped"


async def test_disarmed_relay_is_armed_then_flown() -> None:
    driver = MavsdkDriver()
    async with service("multirotor", driver, armed=False) as h:
        assert not h.relay_ap.armed
        await driver.start(h.ctx)
        await fly_towards(h, driver, (0.0, 500.0), 8.0, duration_s=30.0)
        assert h.relay_ap.armed and h.relay_ap.mode.name == "OFFBOARD"
        assert driver.counts["arm_requests"] == 1 and driver.stats().acks["arm:SUCCESS"] == 1
        assert h.relay_ap.vehicle.airborne


async def test_no_plan_no_guidance() -> None:
    driver = MavsdkDriver()
    async with service("multirotor", driver) as h:
        await driver.start(h.ctx)
        await until(lambda: driver.stats().state == "need_plan", 20)
        await h.ctx.clock.sleep(4.0)
        assert driver.stats().setpoints_sent == 0 and h.relay_ap.mode.name == "HOLD"


async def test_operator_mode_change_pauses_guidance() -> None:
    from companion.mavlink.dialect import mavlink as mav

    driver = MavsdkDriver()
    async with service("multirotor", driver) as h:
        await driver.start(h.ctx)
        flying = asyncio.create_task(fly_towards(h, driver, (2000.0, 0.0), 10.0, duration_s=60.0))
        await until(lambda: driver.stats().state == "engaged", 20)
        p = h.relay_ap.p

        def set_mode(name: str) -> None:  # what a GCS sends (the ingest calls operator_command for it)
            p1, p2, p3 = p.set_mode_params(p.mode(h.relay_ap.kind, name))
            msg = mav.MAVLink_command_long_message(RELAY, 1, mav.MAV_CMD_DO_SET_MODE, 0, p1, p2, p3,
                                                   0, 0, 0, 0)  # fmt: skip
            h.links.send(msg, RELAY)
            driver.operator_command(msg)

        set_mode("HOLD")
        await until(lambda: h.relay_ap.mode.name == "HOLD", 10)
        await h.ctx.clock.sleep(1.0)
        sent = driver.stats().setpoints_sent
        await h.ctx.clock.sleep(8.0)  # longer than the grace: the operator changed the mode, so stay paused
        assert driver.stats().setpoints_sent == sent and driver.stats().state == "paused"
        assert h.relay_ap.mode.name == "HOLD" and driver.stats().mode_requests == 1
        set_mode("OFFBOARD")  # the operator hands back: the companion primes the stream PX4 needs, resumes
        await until(lambda: driver.stats().state == "engaged", 10)
        await h.ctx.clock.sleep(2.0)
        assert driver.stats().setpoints_sent > sent and h.relay_ap.mode.name == "OFFBOARD"
        assert any("operator" in e for e in h.events)
        flying.cancel()
        await asyncio.gather(flying, return_exceptions=True)


def test_make_driver_builds_the_mavsdk_driver() -> None:
    assert make_driver("mavsdk").name == "mavsdk"


def test_service_flies_a_px4_relay_through_mavsdk(tmp_path: Any) -> None:
    """``companion run --relay-driver mavsdk``, the CI profile's relay as a PX4 fixed-wing (real service)."""
    import json
    import subprocess
    import sys

    out = tmp_path / "r.json"
    proc = subprocess.run(
        [sys.executable, "-m", "companion", "run", "ci", "--sim", "--duration", "90", "--speedup", "10",
         "--relay-driver", "mavsdk", "--set", "vehicles.0.autopilot=px4", "--report", str(out),
         "--no-console"],
        capture_output=True, text=True, timeout=180, check=False,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-2000:]
    rep = json.loads(out.read_text())
    drv = rep["counters"]["driver"]
    assert rep["relay_driver"] == "mavsdk" and drv["acks"].get("start:SUCCESS") == 1
    assert drv["engagements"] == 1 and drv["mode_failures"] == 0
    # at stop a relay still in OFFBOARD is left the MAVSDK way; one a failsafe took (PX4 offboard loss on a
    # starved machine) is not the companion's any more: no mode request, MAVSDK's re-sends gated
    if drv["pauses"] == 0:  # asked once; on a starved machine PX4's answer may miss the stop's 1 s of wall
        stops = {k: v for k, v in drv["acks"].items() if k.startswith("stop:")}
        assert stops in ({"stop:SUCCESS": 1}, {"stop:NO_ANSWER": 1}), drv
    else:
        assert not any(k.startswith("stop:") for k in drv["acks"]), drv
    assert rep["setpoints_sent"] > 90 * 4 and rep["counters"]["ingest"]["from_attach"] > 0
    assert rep["ratio"] == 1.0  # 90 s from a tight start: connected throughout


@pytest.mark.parametrize(("armed", "calls"), [(False, ["arm", "start"]), (True, ["start"])])
async def test_an_engagement_before_the_armed_state_is_known_waits_for_it(
    armed: bool, calls: list[str]
) -> None:
    """On a busy machine the engagement can run before MAVSDK has decoded the relay's armed state: it waits
    for it (PX4 takes OFFBOARD disarmed, so guessing "armed" left the relay on the ground), then arms only a
    relay that is not known to be armed."""
    from types import SimpleNamespace

    from mavsdk.plugins.offboard import OffboardResult

    seen: list[str] = []
    driver = MavsdkDriver()
    driver._action = SimpleNamespace(  # type: ignore[assignment]
        arm_async=lambda done: (seen.append("arm"), done(SimpleNamespace(name="SUCCESS"), None)))
    driver._offboard = SimpleNamespace(  # type: ignore[assignment]
        start_async=lambda done: (seen.append("start"), done(OffboardResult.SUCCESS, None)))
    driver._send_setpoint = lambda _now: True  # type: ignore[method-assign]
    answers: list[Any] = []
    driver.apply = answers.append  # type: ignore[method-assign]
    ctx = SimpleNamespace(relay_sysid=4, event=lambda *_a: None, clock=SimpleNamespace(now_s=lambda: 0.0))
    task = asyncio.create_task(driver._start_offboard(ctx))  # type: ignore[arg-type]
    await asyncio.sleep(0.2)
    assert seen == [] and not task.done()  # no guess while the state is unknown
    driver._on_armed(armed)
    await asyncio.wait_for(task, 10)
    assert seen == calls and answers and answers[0].accepted
