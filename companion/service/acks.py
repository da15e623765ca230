"""The MAVLink command protocol from the sender's side: send, wait for COMMAND_ACK / MISSION_ACK, retry.

:meth:`CommandTracker.command` sends a COMMAND_LONG / COMMAND_INT and waits for the COMMAND_ACK of that
command from the target system; no answer within ``timeout_s`` (vehicle time) means a retransmission
(COMMAND_LONG ``confirmation`` counts up, as the MAVLink command protocol says), up to ``retries`` times.
``MAV_RESULT_IN_PROGRESS`` extends the wait. :meth:`CommandTracker.mission_item` does the same for a
guided MISSION_ITEM_INT (answered by MISSION_ACK).

Waits are in vehicle time (``timeout_s / speedup`` of wall time) with a floor of ``min_wall_s`` of wall
time, because at a large speed-up one vehicle second can be shorter than an event-loop hiccup.

Commands streamed without waiting (guidance) are sent with :meth:`fire`; their ACKs are only counted.
Every ACK result is counted per (command, result) in :attr:`CommandTracker.results`.
"""

from __future__ import annotations

import asyncio
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass

from companion.mavlink.dialect import MAVLinkMessage
from companion.mavlink.dialect import mavlink as mav

MISSION_ITEM = -1  # pseudo command id for MISSION_ITEM_INT / MISSION_ACK
_SUPERSEDED = -2
Send = Callable[[MAVLinkMessage, int], bool]  # (message, target system) -> sent?


def result_name(result: int | None) -> str:
    if result is None:
        return "NO_ACK"
    entry = mav.enums["MAV_RESULT"].get(result)
    return entry.name.removeprefix("MAV_RESULT_") if entry is not None else str(result)


def mission_result_name(result: int | None) -> str:
    if result is None:
        return "NO_ACK"
    entry = mav.enums["MAV_MISSION_RESULT"].get(result)
    return entry.name.removeprefix("MAV_MISSION_") if entry is not None else str(result)


@dataclass(frozen=True, slots=True)
class AckResult:
    """``result``: MAV_RESULT (or MAV_MISSION_RESULT for mission items), None when never acknowledged."""

    result: int | None
    attempts: int

    @property
    def accepted(self) -> bool:
        return self.result == 0  # MAV_RESULT_ACCEPTED == MAV_MISSION_ACCEPTED == 0


class CommandTracker:
    """One outstanding command per (target system, command id); see the module docstring."""

    def __init__(self, send: Send, speedup: float = 1.0, *, min_wall_s: float = 0.25) -> None:
        self._send = send
        self.speedup = speedup
        self.min_wall_s = min_wall_s
        self._pending: dict[tuple[int, int], asyncio.Future[int]] = {}
        self.results: Counter[tuple[int, int]] = Counter()
        self.timeouts: Counter[int] = Counter()
        self.sent: Counter[int] = Counter()

    def _wall(self, timeout_s: float) -> float:
        return max(timeout_s / self.speedup, self.min_wall_s)

    def fire(self, msg: MAVLinkMessage, target_system: int) -> bool:
        """Send without waiting (the ACK, if any, is only counted)."""
        self.sent[int(getattr(msg, "command", MISSION_ITEM))] += 1
        return self._send(msg, target_system)

    async def command(
        self, msg: MAVLinkMessage, target_system: int, *, timeout_s: float = 1.0, retries: int = 3
    ) -> AckResult:
        """Send ``msg`` (COMMAND_LONG/INT) and wait for its COMMAND_ACK, retrying on silence."""
        return await self._exchange(msg, target_system, int(msg.command), timeout_s, retries)

    async def mission_item(
        self, msg: MAVLinkMessage, target_system: int, *, timeout_s: float = 1.0, retries: int = 3
    ) -> AckResult:
        """Send a guided MISSION_ITEM_INT (current = 2) and wait for MISSION_ACK."""
        return await self._exchange(msg, target_system, MISSION_ITEM, timeout_s, retries)

    async def _exchange(
        self, msg: MAVLinkMessage, target: int, command: int, timeout_s: float, retries: int
    ) -> AckResult:
        key = (target, command)
        old = self._pending.pop(key, None)
        if old is not None and not old.done():
            old.set_result(_SUPERSEDED)  # a newer request for the same command supersedes the old one
        attempts = 0
        for attempt in range(retries + 1):
            fut: asyncio.Future[int] = asyncio.get_running_loop().create_future()
            self._pending[key] = fut
            if hasattr(msg, "confirmation"):
                msg.confirmation = min(attempt, 255)
            attempts += 1
            self.sent[command] += 1
            self._send(msg, target)
            try:
                while True:
                    result = await asyncio.wait_for(fut, self._wall(timeout_s))
                    if result == _SUPERSEDED:
                        return AckResult(None, attempts)
                    if result != mav.MAV_RESULT_IN_PROGRESS or command == MISSION_ITEM:
                        return AckResult(result, attempts)
                    fut = asyncio.get_running_loop().create_future()  # keep waiting for the final ACK
                    self._pending[key] = fut
            except TimeoutError:
                self.timeouts[command] += 1
            finally:
                if self._pending.get(key) is fut:
                    del self._pending[key]
        return AckResult(None, attempts)

    def on_command_ack(self, src_system: int, command: int, result: int) -> bool:
        """A COMMAND_ACK arrived; True when it answered a waiting :meth:`command`."""
        self.results[(command, result)] += 1
        fut = self._pending.get((src_system, command))
        if fut is not None and not fut.done():
            fut.set_result(result)
            return True
        return False

    def on_mission_ack(self, src_system: int, result: int) -> bool:
        self.results[(MISSION_ITEM, result)] += 1
        fut = self._pending.get((src_system, MISSION_ITEM))
        if fut is not None and not fut.done():
            fut.set_result(result)
            return True
        return False

    def cancel_all(self) -> None:
        for fut in self._pending.values():
            if not fut.done():
                fut.set_result(_SUPERSEDED)
        self._pending.clear()
