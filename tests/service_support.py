"""Helpers for the service tests: free ports, options from CLI-like flags, a fake vehicle over real UDP."""

from __future__ import annotations

import argparse
import asyncio
from collections.abc import Iterable
from dataclasses import dataclass, field

from conftest import free_udp_port, wait_for

from companion.commands.options import RunOptions, add_profile_flags, add_run_flags, options_from_args
from companion.mavlink.codec import MavCodec
from companion.mavlink.dialect import MAVLinkMessage
from companion.mavlink.dialect import mavlink as mav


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

__all__ = ["OWN_PORT", "FakeVehicle", "UdpPeer", "free_udp_port", "names", "open_peer", "options", "wait_for"]
