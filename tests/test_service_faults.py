"""Bad input and faults, over real UDP on 127.0.0.1 with hand-driven vehicles: each is counted, logged,
and the service keeps running (a valid message afterwards is still processed)."""

from __future__ import annotations

import asyncio
import logging
import math
import signal
import subprocess
import sys
from collections.abc import AsyncIterator
from dataclasses import dataclass
from typing import Any

import numpy as np
import pytest
from conftest import assert_usage_error
from service_support import FakeVehicle, UdpPeer, free_udp_port, open_peer, wait_for

from companion.commands.options import RunOptions
from companion.mavlink.dialect import mavlink as mav
from companion.profiles import parse_profile
from companion.service.service import Service
from companion.service.tasking import TaskingSettings, TrackerTasking

pytestmark = pytest.mark.timeout(60)
ORIGIN = {"lat_deg": 47.397742, "lon_deg": 8.545594, "alt_m": 488.0}


def _profile(**extra: Any) -> Any:
    return parse_profile(
        {
            "name": "faults",
            "origin": ORIGIN,
            "vehicles": [
                {"sysid": 1, "role": "relay"},
                {"sysid": 2, "role": "tracker"},
                {"sysid": 3, "role": "tracker"},
            ],
            "relay_driver": {"ack_timeout_s": 0.5, "mode_retries": 1, "retry_interval_s": 1.0},
            **extra,
        }
    )


@dataclass
class Rig:
    svc: Service
    port: int
    run: asyncio.Task[dict[str, Any]]
    peers: list[UdpPeer]

    @property
    def target(self) -> tuple[str, int]:
        return ("127.0.0.1", self.port)

    async def vehicle(self, sysid: int, **kw: Any) -> FakeVehicle:
        peer = await open_peer(sysid, 1)
        self.peers.append(peer)
        return FakeVehicle(peer, self.target, **kw)

    async def stop(self) -> dict[str, Any]:
        self.svc.stop()
        return await asyncio.wait_for(self.run, 20)


@pytest.fixture
async def rig() -> AsyncIterator[Rig]:
    port = free_udp_port()
    opts = RunOptions(profile=_profile(), mavlink=[f"udpin:127.0.0.1:{port}"], speedup=1.0, console=False)
    svc = Service(opts)
    r = Rig(svc, port, asyncio.create_task(svc.run()), [])
    await wait_for(lambda: svc.started, 5)
    yield r
    if not r.run.done():
        await r.stop()
    for p in r.peers:
        p.close()


def _good_frame(peer: UdpPeer, boot_ms: int) -> bytes:
    return peer.codec.encode(
        mav.MAVLink_global_position_int_message(
            boot_ms, 473977418, 85455939, 1_488_000, 1_000_000, 0, 3000, 0, 9000
        )
    )


async def test_garbage_bad_crc_and_unknown_ids_are_counted_logged_and_harmless(
    rig: Rig, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.WARNING, "companion.service")
    v = await rig.vehicle(2)
    v.heartbeat()
    good = _good_frame(v.peer, 1000)
    bad_crc = bytearray(good)
    bad_crc[-1] ^= 0xFF
    unknown = bytearray(_good_frame(v.peer, 1100))
    unknown[7:10] = (54321).to_bytes(3, "little")  # a message id no dialect knows (CRC cannot match)
    for data in (b"\x00\xff garbage \xfd\x01", bytes(bad_crc), bytes(unknown), b"\xfd" * 300):
        v.peer.send_raw(data, rig.target)
    v.position(1200)
    ing = rig.svc.ingest
    assert await wait_for(lambda: ing.counts["positions"] >= 1 and ing.codec_totals().bad_data >= 2)
    tot = ing.codec_totals()
    assert tot.bad_data + tot.unknown_id >= 3
    await wait_for(lambda: any("bad frames" in r.message for r in caplog.records), 3)
    assert any("bad frames" in r.message for r in caplog.records)
    report = await rig.stop()
    assert report["counters"]["codec"]["bad_data"] >= 2 and report["counters"]["ingest"]["positions"] >= 1


async def test_a_second_vehicle_claiming_a_known_system_id_cannot_move_its_estimate(rig: Rig) -> None:
    real = await rig.vehicle(2)
    impostor = await rig.vehicle(2)
    real.heartbeat()
    real.position(10_000)
    assert await wait_for(lambda: 2 in rig.svc.engine.bank)
    for k in range(5):
        impostor.heartbeat()
        impostor.position(10_200 + 200 * k, lat_e7=480000000, lon_e7=90000000)  # 70 km away
        await asyncio.sleep(0.02)
    assert await wait_for(lambda: rig.svc.ingest.counts["sysid_conflict"] >= 5)
    x, y = rig.svc.engine.bank.filter(2).x[:2]
    assert math.hypot(x, y) < 100.0  # still where the first holder of system id 2 is
    assert rig.svc.router.stats.conflicts >= 5
    real.position(12_000)
    assert await wait_for(lambda: rig.svc.ingest.counts["positions"] >= 2)


async def test_out_of_range_positions_nan_speeds_and_backwards_time_are_rejected(rig: Rig) -> None:
    v = await rig.vehicle(2)
    v.heartbeat()
    v.position(5_000)
    ing = rig.svc.ingest
    assert await wait_for(lambda: ing.counts["positions"] == 1)
    v.position(5_200, lat_e7=2**31 - 1, lon_e7=2**31 - 1)  # INT32_MAX: unknown
    v.position(5_400, lat_e7=950_000_000)  # 95 degrees
    v.position(5_600, lon_e7=-1_900_000_000)  # -190 degrees
    v.peer.send(mav.MAVLink_vfr_hud_message(float("nan"), float("nan"), 90, 50, 1000.0, 0.0), rig.target)
    v.position(5_000 - 500)  # time going backwards (half a second: not a reboot)
    assert await wait_for(
        lambda: (
            ing.counts["bad_position"] == 3
            and ing.counts["nonfinite"] == 1
            and ing.counts["time_backwards"] == 1
        )
    )
    v.position(6_000)
    assert await wait_for(lambda: ing.counts["positions"] == 2)
    fix = rig.svc.fleet.get(2).fix  # type: ignore[union-attr]
    assert (
        fix is not None
        and abs(fix.x_m) < 1.0
        and math.isfinite(rig.svc.fleet.get(2).groundspeed_mps) is False
    )  # type: ignore[union-attr]


async def test_vehicles_booted_at_different_times_share_one_timebase_and_a_reboot_reinitialises(
    rig: Rig,
) -> None:
    a, b = await rig.vehicle(2), await rig.vehicle(3)
    a.heartbeat()
    b.heartbeat()
    for k in range(5):
        a.position(3_600_000 + 200 * k)  # booted an hour ago
        b.position(20_000 + 200 * k)  # booted 20 s ago
        await asyncio.sleep(0.2)
    ing, fleet = rig.svc.ingest, rig.svc.fleet
    assert await wait_for(lambda: ing.counts["positions"] == 10)
    ta, tb = fleet.get(2).fix.t_s, fleet.get(3).fix.t_s  # type: ignore[union-attr]
    assert abs(ta - tb) < 0.1 and abs(ta - rig.svc.clock.now_s()) < 0.5
    for k in range(12):  # vehicle 2 rebooted: a new clock, its HEARTBEAT, positions for over a second
        a.position(1_000 + 200 * k)
        if k == 1:
            a.heartbeat()
        await asyncio.sleep(0.15)
    assert await wait_for(lambda: ing.counts["reboot"] == 1)
    assert fleet.get(2).boots == 1  # type: ignore[union-attr]
    assert rig.svc.mission.counts["estimator_initialised"] >= 3  # a fresh filter after the reboot


async def test_a_relay_that_never_acks_the_mode_change_is_retried_and_reported(rig: Rig) -> None:
    relay = await rig.vehicle(1)
    texts: list[str] = []
    sub = rig.svc.bus.subscribe("service/event")
    relay.heartbeat()
    drv = rig.svc.driver.stats()
    assert await wait_for(lambda: drv.mode_failures >= 1 and drv.mode_requests >= 2, 15)
    while (m := sub.get_nowait()) is not None:
        texts.append(m[1]["text"])
    assert any("GUIDED NO_ACK" in t for t in texts), texts
    assert drv.acks["NO_ACK"] >= 1 and drv.state in ("no-ack", "requesting")
    sent = [
        m
        for m in relay.peer.received
        if m.get_type() == "COMMAND_LONG" and m.command == mav.MAV_CMD_DO_SET_MODE
    ]
    assert len(sent) >= 2 and [m.confirmation for m in sent[:2]] == [0, 1]  # retransmissions count up
    relay.acks[mav.MAV_CMD_DO_SET_MODE] = mav.MAV_RESULT_ACCEPTED  # now it answers: the driver engages
    for _ in range(100):
        relay.answer()
        relay.heartbeat(15)
        await asyncio.sleep(0.05)
        if drv.state == "engaged":
            break
    assert drv.state == "engaged" and drv.engagements == 1


class _FixedTasker:
    def assign(self, t_s: float, targets: np.ndarray, trackers: np.ndarray) -> Any:
        return type("A", (), {"waypoints_m": trackers + 1000.0, "status": "optimal", "covered_targets": 1})()


async def test_a_tracker_that_denies_its_waypoint_is_counted_and_retried_next_period() -> None:
    port = free_udp_port()
    svc = Service(RunOptions(profile=_profile(), mavlink=[f"udpin:127.0.0.1:{port}"], console=False))
    svc.tasking = TrackerTasking(
        _FixedTasker(),
        clock=svc.clock,
        frame=svc.frame,
        fleet=svc.fleet,
        targets=lambda: svc.mission.targets,
        acks=svc.acks,
        event=svc.announcer.event,
        bus=svc.bus,
        settings=TaskingSettings(period_s=0.5, altitude_m=800.0, ack_timeout_s=0.3, retries=0),
    )
    run = asyncio.create_task(svc.run())
    tracker = await open_peer(2, 1)
    v = FakeVehicle(tracker, ("127.0.0.1", port), acks={mav.MAV_CMD_DO_REPOSITION: mav.MAV_RESULT_DENIED})
    try:
        await wait_for(lambda: svc.started, 5)
        v.heartbeat()
        v.position(1000)
        await wait_for(lambda: svc.fleet.get(2) is not None and svc.fleet.get(2).fix is not None)  # type: ignore[union-attr]
        svc.mission.targets[9] = svc.fleet.get(2).fix  # type: ignore[assignment,union-attr]
        for _ in range(100):
            v.heartbeat()
            v.answer()
            await asyncio.sleep(0.05)
            if svc.tasking.counts["waypoint_denied"] >= 2:
                break
        assert svc.tasking.counts["waypoint_denied"] >= 2  # denied, and sent again the next period
        assert svc.tasking.counts["solves"] >= 2 and run.done() is False
    finally:
        svc.stop()
        report = await asyncio.wait_for(run, 20)
        tracker.close()
    assert report["counters"]["tasking"]["waypoint_denied"] >= 2


def test_an_endpoint_that_cannot_be_opened_is_one_line_and_exit_2() -> None:
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "companion",
            "run",
            "ci",
            "--mavlink",
            "udpin:192.0.2.1:14540",
            "--no-console",
        ],
        check=False,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert_usage_error(r.returncode, r.stderr, "udpin:192.0.2.1:14540", "cannot bind")
    bad = subprocess.run(
        [sys.executable, "-m", "companion", "run", "ci", "--mavlink", "carrier-pigeon:1"],
        check=False,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert_usage_error(bad.returncode, bad.stderr, "unknown endpoint type")


async def test_a_broker_that_is_down_does_not_stop_the_service() -> None:
    port, dead = free_udp_port(), free_udp_port()
    opts = RunOptions(
        profile=_profile(),
        mavlink=[f"udpin:127.0.0.1:{port}"],
        mqtt=f"mqtt://127.0.0.1:{dead}",
        console=False,
    )
    svc = Service(opts)
    run = asyncio.create_task(svc.run())
    peer = await open_peer(2, 1)
    v = FakeVehicle(peer, ("127.0.0.1", port))
    try:
        await wait_for(lambda: svc.started, 5)
        for k in range(10):
            v.heartbeat()
            v.position(1000 + 200 * k)
            await asyncio.sleep(0.1)
        assert await wait_for(lambda: svc.ingest.counts["positions"] == 10)
        assert not run.done()
    finally:
        svc.stop()
        await asyncio.wait_for(run, 20)
        peer.close()
    assert svc.mqtt is not None and svc.mqtt.stats.connected is False


def test_sigterm_and_ctrl_c_stop_the_service_cleanly() -> None:
    for sig in (signal.SIGTERM, signal.SIGINT):
        p = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "companion",
                "run",
                "ci",
                "--mavlink",
                "udpin:127.0.0.1:0",
                "--no-console",
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        try:
            assert p.stderr is not None
            line = p.stderr.readline()  # the start-up banner: the service is up, its handlers installed
            assert line.startswith("companion: running ci at x1: fleet udpin:127.0.0.1:"), line
            p.send_signal(sig)
            out, err = p.communicate(timeout=20)
        finally:
            if p.poll() is None:
                p.kill()
        assert p.returncode == 0, err
        assert "companion run report" in out and "Traceback" not in err
