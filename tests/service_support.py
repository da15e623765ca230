"""Helpers for the service tests: free ports, options from CLI-like flags, a fake vehicle over real UDP."""

from __future__ import annotations

import argparse
import asyncio
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

from conftest import free_udp_port, wait_for

from companion.commands.options import RunOptions, add_profile_flags, add_run_flags, options_from_args
from companion.core.frames import GeoPoint, LocalFrame
from companion.mavlink.codec import MavCodec
from companion.mavlink.dialect import MAVLinkMessage
from companion.mavlink.dialect import mavlink as mav
from companion.profiles import parse_profile
from companion.service.drivers.guidance import PlannedPath
from companion.service.fleet import Fix, Fleet
from companion.service.host import FlightHost
from companion.service.mission import Mission
from companion.service.report import Recorder
from companion.settings import make_engine, radio_range_m


def options(profile: str, *flags: str) -> RunOptions:
    """RunOptions exactly as ``companion run PROFILE FLAGS...`` would build them."""
    p = argparse.ArgumentParser()
    p.add_argument("profile")
    add_profile_flags(p)
    add_run_flags(p)
    return options_from_args(p.parse_args([profile, *flags]))


class UdpPeer(asyncio.DatagramProtocol):
    """A raw UDP socket on 127.0.0.1 that decodes what it receives (a GCS, or a fake vehicle)."""

    def __init__(self, system_id: int, component_id: int) -> None:
        self.codec = MavCodec(system_id, component_id)
        self.rx = MavCodec(255, 0)
        self.received: list[MAVLinkMessage] = []
        self.transport: asyncio.DatagramTransport | None = None
        self.last_from: tuple[str, int] | None = None

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = transport  # type: ignore[assignment]

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        self.last_from = addr
        self.received.extend(self.rx.decode(data))

    def send(self, msg: MAVLinkMessage, addr: tuple[str, int]) -> None:
        assert self.transport is not None
        self.transport.sendto(self.codec.encode(msg), addr)

    def send_raw(self, data: bytes, addr: tuple[str, int]) -> None:
        assert self.transport is not None
        self.transport.sendto(data, addr)

    def of_type(self, name: str, src: int | None = None) -> list[MAVLinkMessage]:
        return [
            m for m in self.received if m.get_type() == name and (src is None or m.get_srcSystem() == src)
        ]

    def close(self) -> None:
        if self.transport is not None:
            self.transport.close()


async def open_peer(system_id: int, component_id: int = 1, port: int = 0) -> UdpPeer:
    loop = asyncio.get_running_loop()
    _, proto = await loop.create_datagram_endpoint(
        lambda: UdpPeer(system_id, component_id), local_addr=("127.0.0.1", port)
    )
    return proto


@dataclass
class FakeVehicle:
    """Hand-driven vehicle messages (HEARTBEAT, GLOBAL_POSITION_INT, ...) from one UDP source address."""

    peer: UdpPeer
    target: tuple[str, int]
    autopilot: int = mav.MAV_AUTOPILOT_ARDUPILOTMEGA
    mav_type: int = mav.MAV_TYPE_FIXED_WING
    custom_mode: int = 12
    acks: dict[int, int] = field(default_factory=dict)  # command -> result this vehicle answers

    def heartbeat(self, custom_mode: int | None = None) -> None:
        mode = self.custom_mode if custom_mode is None else custom_mode
        self.peer.send(
            mav.MAVLink_heartbeat_message(
                self.mav_type, self.autopilot, 1 | 128, mode, mav.MAV_STATE_ACTIVE, 3
            ),
            self.target,
        )

    def position(
        self, boot_ms: int, lat_e7: int = 473977418, lon_e7: int = 85455939, vx: int = 0, vy: int = 3000
    ) -> None:
        self.peer.send(
            mav.MAVLink_global_position_int_message(
                boot_ms, lat_e7, lon_e7, 1_488_000, 1_000_000, vx, vy, 0, 9000
            ),
            self.target,
        )

    def answer(self) -> None:
        """ACK every COMMAND_LONG/INT received so far whose command is in ``acks`` (then forget them)."""
        for m in list(self.peer.received):
            if m.get_type() in ("COMMAND_LONG", "COMMAND_INT") and int(m.command) in self.acks:
                res = self.acks[int(m.command)]
                self.peer.send(
                    mav.MAVLink_command_ack_message(
                        m.command, res, 0, 0, m.get_srcSystem(), m.get_srcComponent()
                    ),
                    self.target,
                )
        self.peer.received.clear()


def names(msgs: Iterable[MAVLinkMessage]) -> set[str]:
    return {m.get_type() for m in msgs}


# `companion run PROFILE --sim` in a test: the fleet endpoint on a port of its own (the sim follows it),
# not the profile's 14540, which a companion the user runs on this machine may hold
OWN_PORT = ("--mavlink", "udpin:127.0.0.1:0")

#: the shared helpers (free ports, polling) live in conftest.py and are re-exported here

__all__ = [
    "OWN_PORT",
    "PLAN_SPEEDUP",
    "FakeVehicle",
    "TimedPeer",
    "UdpPeer",
    "applied_windows",
    "free_udp_port",
    "guidance_times",
    "names",
    "open_peer",
    "options",
    "plan_host",
    "plan_mission",
    "plan_profile",
    "plan_vehicles",
    "wait_for",
]


# --- a hand-driven fleet for the plan-runner loopback tests (test_plan_runner, test_plan_process) ---
PLAN_SPEEDUP = 5.0
GUIDANCE_TYPES = {"COMMAND_INT", "SET_POSITION_TARGET_GLOBAL_INT", "MISSION_ITEM_INT"}


class TimedPeer(UdpPeer):
    """A UDP peer that stamps every message it receives with its wall arrival time (time.monotonic())."""

    def __init__(self, system_id: int) -> None:
        super().__init__(system_id, 1)
        self.arrivals: list[tuple[float, Any]] = []

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        now = time.monotonic()
        self.last_from = addr
        for m in self.rx.decode(data):
            self.arrivals.append((now, m))


async def plan_vehicles(target: tuple[str, int], stop: asyncio.Event, peers: dict[int, TimedPeer]) -> None:
    """Relay 1 (ArduPlane in LOITER, GUIDED once asked, ACKs every command) and trackers 2, 3 (east and
    west of it): HEARTBEAT and GLOBAL_POSITION_INT every 50 ms of wall time, clocks at the speed-up."""
    t0, acked, mode = time.monotonic(), 0, 12
    lon = {1: 85455939, 2: 85455939 + 500_000, 3: 85455939 - 500_000}  # degE7: trackers ~3.8 km away
    while not stop.is_set():
        boot_ms = int((time.monotonic() - t0) * PLAN_SPEEDUP * 1000.0)
        relay = peers[1]
        for _, m in relay.arrivals[acked:]:
            if m.get_type() in ("COMMAND_LONG", "COMMAND_INT"):
                if m.command == mav.MAV_CMD_DO_SET_MODE:
                    mode = int(m.param2)
                ack = mav.MAVLink_command_ack_message(m.command, mav.MAV_RESULT_ACCEPTED, 0, 0,
                                                      m.get_srcSystem(), m.get_srcComponent())  # fmt: skip
                relay.send(ack, target)
        acked = len(relay.arrivals)
        for sid, peer in peers.items():
            hb = mav.MAVLink_heartbeat_message(
                mav.MAV_TYPE_FIXED_WING,
                mav.MAV_AUTOPILOT_ARDUPILOTMEGA,
                1 | 128,
                mode if sid == 1 else 15,
                mav.MAV_STATE_ACTIVE,
                3,
            )
            peer.send(hb, target)
            peer.send(mav.MAVLink_global_position_int_message(boot_ms, 473977418, lon[sid], 1_488_000,
                                                              1_000_000, 0, 0, 0, 9000), target)  # fmt: skip
        await asyncio.sleep(0.05)


def guidance_times(peer: TimedPeer) -> list[float]:
    """Arrival times of the companion's guidance at the relay's peer."""
    return [t for t, m in peer.arrivals if m.get_type() in GUIDANCE_TYPES and m.get_srcComponent() == 191]


def applied_windows(
    windows: Sequence[tuple[float, float]], sent: Sequence[float]
) -> list[tuple[float, float]]:
    """The plan windows after guidance had begun (the first plan comes before the relay is engaged)."""
    if not sent:
        return []
    return [(a, b) for a, b in windows if a > sent[0]]


# --- a one-relay mission and flight host for the plan-runner tests ---
PLAN_ORIGIN = {"lat_deg": 47.397742, "lon_deg": 8.545594, "alt_m": 488.0}


def plan_profile(plan_worker: str = "loop") -> Any:
    return parse_profile({
        "name": "plan_runner",
        "service": {"plan_worker": plan_worker},
        "origin": PLAN_ORIGIN,
        "vehicles": [{"sysid": 1, "role": "relay"}, {"sysid": 2, "role": "tracker"},
                     {"sysid": 3, "role": "tracker"}],
        "relay_driver": {"ack_timeout_s": 0.5, "mode_retries": 5, "retry_interval_s": 0.5},
    })  # fmt: skip


def plan_mission() -> Mission:
    """One relay at the origin, trackers 20 km east and west, one fix each at t = 0 (east 20 m/s)."""
    p = plan_profile()
    fleet = Fleet({1: "relay", 2: "tracker", 3: "tracker"})
    m = Mission(make_engine(p), LocalFrame(GeoPoint(47.0, 8.0, 0.0)), fleet, relay_sysid=1,
                range_m=radio_range_m(p), mode=p.radio.mode, altitude_m=1000.0)  # fmt: skip
    for sid, x in ((1, 0.0), (2, 20e3), (3, -20e3)):
        fleet.heartbeat(sid, mav.MAV_TYPE_FIXED_WING, mav.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 15, 4, 0.0)
        v = fleet.get(sid)
        assert v is not None
        v.fix = Fix(0.0, x, 0.0, 1000.0, 20.0, 0.0, 47.0, 8.0, 1000.0)
        if sid != 1:
            m.observe_tracker(sid, v.fix)
    return m


class PlanDriver:
    """A stand-in relay driver: the paths it was given and when."""

    def __init__(self) -> None:
        self.updates: list[tuple[PlannedPath, float]] = []

    def update_plan(self, path: PlannedPath, t_s: float) -> None:
        self.updates.append((path, t_s))

    def on_relay_fix(self, t_s: float, t_in_perf: float | None = None) -> None:
        pass


def plan_host(m: Mission, runner: Any = None) -> tuple[FlightHost, PlanDriver, list[int]]:
    drv, published = PlanDriver(), []
    host = FlightHost(m, Recorder(), drv, lambda _t, _s: None, record_period_s=2.0, stale_after_s=5.0,
                      on_plan=lambda: published.append(1), runner=runner)  # fmt: skip
    return host, drv, published
