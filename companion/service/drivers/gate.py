"""A gate on what a third-party MAVLink stack (MAVSDK) sends to the relay: closed, no guidance passes.

MAVSDK's offboard plugin re-sends the last setpoint by itself (20 Hz of wall time) until ``Offboard.stop``,
which is a mode change to HOLD - a mode request the companion must not make over an operator's mode. So the
MAVSDK driver's traffic passes through :class:`FrameGate`: while the engagement machine does not allow
guidance, frames carrying setpoints, commands, missions or mode changes are dropped (counted), and
everything else (HEARTBEAT, telemetry requests answered by the relay...) passes.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from companion.mavlink.base import Address, Sink
from companion.mavlink.dialect import mavlink as mav
from companion.mavlink.framing import V2_MAGIC, frame_size

#: message ids that steer a vehicle or change its mode: held back while the gate is closed
STEERING_IDS = frozenset({
    mav.MAVLINK_MSG_ID_SET_POSITION_TARGET_GLOBAL_INT, mav.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED,
    mav.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET, mav.MAVLINK_MSG_ID_COMMAND_LONG, mav.MAVLINK_MSG_ID_COMMAND_INT,
    mav.MAVLINK_MSG_ID_MISSION_ITEM_INT, mav.MAVLINK_MSG_ID_MISSION_ITEM, mav.MAVLINK_MSG_ID_SET_MODE,
    mav.MAVLINK_MSG_ID_MANUAL_CONTROL,
})  # fmt: skip


def split_frames(data: bytes) -> list[tuple[int, bytes]]:
    """(message id, frame) for each MAVLink frame in ``data``; a truncated or unknown tail is one frame
    with id -1 (passed on: the receiver's codec counts it as bad data)."""
    out: list[tuple[int, bytes]] = []
    i, n = 0, len(data)
    while i < n:
        size = frame_size(data, i)
        if size is None or i + size > n:  # no magic, or cut short
            out.append((-1, data[i:]))
            break
        v2 = data[i] == V2_MAGIC
        msgid = data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16 if v2 else data[i + 5]
        out.append((msgid, data[i : i + size]))
        i += size
    return out


class FrameGate:
    """``filter(data)`` -> what may pass now; ``open()`` says whether steering frames may pass."""

    def __init__(self, open_: Callable[[], bool]) -> None:
        self.open = open_
        self.dropped = 0

    def filter(self, data: bytes) -> bytes:
        if self.open():
            return data
        kept = []
        for msgid, frame in split_frames(data):
            if msgid in STEERING_IDS:
                self.dropped += 1
            else:
                kept.append(frame)
        return b"".join(kept)


class GatedEndpoint:
    """An :class:`~companion.mavlink.base.Endpoint` whose received data passes a :class:`FrameGate`
    (MAVSDK's UDP bridge: what MAVSDK sends arrives here and goes on to the relay)."""

    def __init__(self, inner: Any, gate: FrameGate) -> None:
        self.inner, self.gate = inner, gate

    @property
    def spec(self) -> Any:
        return self.inner.spec

    @property
    def stats(self) -> Any:
        return self.inner.stats

    async def start(self, sink: Sink) -> None:
        def gated(data: bytes, peer: Address) -> None:
            kept = self.gate.filter(data)
            if kept:
                sink(kept, peer)

        await self.inner.start(gated)

    def send(self, data: bytes, peer: Address | None = None) -> bool:
        return bool(self.inner.send(data, peer))

    def peers(self) -> list[Address]:
        return list(self.inner.peers())

    async def close(self) -> None:
        await self.inner.close()
