"""In-memory endpoint pairs for tests and replay (like httpx's MockTransport): no sockets, same contract.

``a, b = MemoryEndpoint.pair("vehicle", "service")``: what ``a`` sends, ``b``'s sink receives from peer
``"vehicle"`` and vice versa. Delivery is scheduled with ``loop.call_soon`` (never inside ``send``), so a
sink that answers at once cannot recurse, and order is preserved. At most ``max_in_flight`` datagrams may
be waiting for delivery; beyond that ``send`` drops the newest and returns False, like a full socket.

:class:`InProcessEndpoint` is what an endpoint without a socket shares (this pair, and the MAVSDK raw
bridge of :mod:`companion.service.drivers.mavsdk`): spec and stats, the guarded sink and the loop taken at
``start``, counted delivery to the sink and counted sends.
"""

from __future__ import annotations

import asyncio

from companion.mavlink.base import Address, EndpointSpec, EndpointStats, Sink, SinkGuard


class InProcessEndpoint:
    """The common part of an :class:`~companion.mavlink.base.Endpoint` with no socket (module docstring);
    a subclass supplies ``send``, ``peers`` and how data reaches :meth:`_to_sink`."""

    def __init__(self, spec: EndpointSpec) -> None:
        self._spec = spec
        self._stats = EndpointStats()
        self._sink: SinkGuard | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._closed = False

    @property
    def spec(self) -> EndpointSpec:
        return self._spec

    @property
    def stats(self) -> EndpointStats:
        return self._stats

    async def start(self, sink: Sink) -> None:
        self._sink = SinkGuard(sink, self._stats, self._spec.url)
        self._loop = asyncio.get_running_loop()

    def _to_sink(self, data: bytes, peer: Address) -> None:
        """Count and deliver one datagram received from ``peer`` (nothing once closed or before start)."""
        if self._closed or self._sink is None:
            return
        self._stats.rx_datagrams += 1
        self._stats.rx_bytes += len(data)
        self._sink(data, peer)

    def _sent(self, data: bytes) -> bool:
        self._stats.tx_datagrams += 1
        self._stats.tx_bytes += len(data)
        return True

    def _dropped(self) -> bool:
        self._stats.tx_dropped += 1
        return False

    async def close(self) -> None:
        self._closed = True


class MemoryEndpoint(InProcessEndpoint):
    """One end of an in-memory link; create both ends with :meth:`pair`."""

    def __init__(self, name: str, *, max_in_flight: int = 10_000) -> None:
        super().__init__(EndpointSpec(url=f"memory:{name}", kind="memory", device=name))
        self.name = name
        self._other: MemoryEndpoint | None = None
        self._in_flight = 0
        self._max_in_flight = max_in_flight

    @staticmethod
    def pair(
        name_a: str, name_b: str, *, max_in_flight: int = 10_000
    ) -> tuple[MemoryEndpoint, MemoryEndpoint]:
        a = MemoryEndpoint(name_a, max_in_flight=max_in_flight)
        b = MemoryEndpoint(name_b, max_in_flight=max_in_flight)
        a._other, b._other = b, a
        return a, b

    async def start(self, sink: Sink) -> None:
        await super().start(sink)
        self._closed = False  # an end may be started again after close

    def peers(self) -> list[Address]:
        return [self._other.name] if self._other is not None else []

    def send(self, data: bytes, peer: Address | None = None) -> bool:
        other = self._other
        if (
            self._closed
            or other is None
            or other._closed
            or other._loop is None
            or other._in_flight >= other._max_in_flight
        ):
            return self._dropped()
        other._in_flight += 1
        other._loop.call_soon(other._receive, bytes(data), self.name)
        return self._sent(data)

    def _receive(self, data: bytes, source: str) -> None:
        self._in_flight -= 1
        self._to_sink(data, source)
