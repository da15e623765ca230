"""Fault injection around any endpoint: seeded drop / duplicate / corrupt / reorder, for fault tests.

``LossyEndpoint(inner, drop=0.1, corrupt=0.05, seed=3)`` behaves like ``inner`` on a bad radio. Faults
apply to received data (before the sink) when ``rx`` and to sent data (before ``inner.send``) when ``tx``;
each datagram / chunk draws, in order: drop, corrupt (one random bit flipped), duplicate (delivered
twice), reorder (held back until the next one has passed, or ``reorder_delay_s`` wall seconds), and with
``jitter_s`` > 0 a delay drawn uniformly in [0, ``jitter_s``] wall seconds (each copy its own: delays
reorder the stream too). A datagram the "network" drops still makes ``send`` return True: the sender
cannot know. Same seed, same traffic -> same faults (per direction, one ``random.Random`` each).
"""

from __future__ import annotations

import asyncio
import random
from collections.abc import Callable
from dataclasses import dataclass

from companion.errors import ParameterError
from companion.mavlink.base import Address, Endpoint, EndpointSpec, EndpointStats, Sink

Emit = Callable[[bytes], None]


@dataclass(slots=True)
class FaultStats:
    """What the wrapper did to the traffic (both directions)."""

    passed: int = 0
    dropped: int = 0
    corrupted: int = 0
    duplicated: int = 0
    reordered: int = 0
    delayed: int = 0


class _Faults:
    """The fault process of one direction."""

    def __init__(
        self, p: dict[str, float], seed: int, stats: FaultStats, reorder_delay_s: float, jitter_s: float = 0.0
    ) -> None:
        self._p = p
        self._rng = random.Random(seed)
        self._stats = stats
        self._delay_s = reorder_delay_s
        self._jitter_s = jitter_s
        self._held: tuple[bytes, Emit] | None = None
        self._timer: asyncio.TimerHandle | None = None

    def process(self, data: bytes, emit: Emit) -> None:
        rng, p, st = self._rng, self._p, self._stats
        if rng.random() < p["drop"]:
            st.dropped += 1
            return
        if data and rng.random() < p["corrupt"]:
            buf = bytearray(data)
            buf[rng.randrange(len(buf))] ^= 1 << rng.randrange(8)
            data = bytes(buf)
            st.corrupted += 1
        copies = 1
        if rng.random() < p["duplicate"]:
            copies = 2
            st.duplicated += 1
        if self._held is None and rng.random() < p["reorder"]:
            st.reordered += 1
            self._held = (data, emit)
            self._timer = asyncio.get_running_loop().call_later(self._delay_s, self.release)
            return
        for _ in range(copies):
            if self._jitter_s > 0:
                st.delayed += 1
                asyncio.get_running_loop().call_later(
                    rng.uniform(0.0, self._jitter_s), self._emit, data, emit
                )
            else:
                st.passed += 1
                emit(data)
        self.release()

    def _emit(self, data: bytes, emit: Emit) -> None:
        self._stats.passed += 1
        emit(data)

    def release(self) -> None:
        """Deliver the held-back datagram (after the one that overtook it)."""
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None
        held, self._held = self._held, None
        if held is not None:
            self._stats.passed += 1
            held[1](held[0])


class LossyEndpoint:
    """Wrap ``inner`` (any :class:`Endpoint`) with seeded faults; probabilities in [0, 1]."""

    def __init__(
        self,
        inner: Endpoint,
        *,
        drop: float = 0.0,
        duplicate: float = 0.0,
        corrupt: float = 0.0,
        reorder: float = 0.0,
        seed: int = 0,
        rx: bool = True,
        tx: bool = True,
        reorder_delay_s: float = 0.05,
        jitter_s: float = 0.0,
    ) -> None:
        p = {"drop": drop, "duplicate": duplicate, "corrupt": corrupt, "reorder": reorder}
        if not (0.0 <= jitter_s < 60.0):
            raise ParameterError("jitter_s", f"must be in [0, 60) wall seconds, got {jitter_s!r}")
        for name, value in p.items():
            if not 0.0 <= value <= 1.0:
                raise ParameterError(name, f"must be a probability in [0, 1], got {value!r}")
        self.inner = inner
        self.faults = FaultStats()
        self._rx = _Faults(p, seed, self.faults, reorder_delay_s, jitter_s) if rx else None
        self._tx = _Faults(p, seed + 1, self.faults, reorder_delay_s, jitter_s) if tx else None

    @property
    def spec(self) -> EndpointSpec:
        return self.inner.spec

    @property
    def stats(self) -> EndpointStats:
        return self.inner.stats

    @property
    def local_address(self) -> Address | None:
        """The inner endpoint's bound address (a udpin's real port), for whoever connects to it."""
        addr: Address | None = getattr(self.inner, "local_address", None)
        return addr

    async def start(self, sink: Sink) -> None:
        rx = self._rx
        if rx is None:
            await self.inner.start(sink)
            return

        def faulty_sink(data: bytes, peer: Address) -> None:
            rx.process(data, lambda d: sink(d, peer))

        await self.inner.start(faulty_sink)

    def send(self, data: bytes, peer: Address | None = None) -> bool:
        if self._tx is None:
            return self.inner.send(data, peer)
        inner = self.inner

        def emit(d: bytes) -> None:
            inner.send(d, peer)

        self._tx.process(data, emit)
        return True

    def peers(self) -> list[Address]:
        return self.inner.peers()

    async def close(self) -> None:
        for direction in (self._tx, self._rx):
            if direction is not None:
                direction.release()
        await self.inner.close()
