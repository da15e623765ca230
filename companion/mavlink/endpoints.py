"""MAVLink transports behind one small contract (``notes/mavlink_api.md``).

>>> ep = await open_endpoint("udpin:127.0.0.1:14540", sink)   # sink(data, peer) on every datagram
>>> ep.send(frame, peer)                                        # never blocks; False = dropped, counted
>>> await ep.close()

Implementations: :mod:`.udp` (udpin, udpout), :mod:`.tcp` (tcp client with reconnect, tcpin server),
:mod:`.serial_port` (pyserial, fd on the event loop), :mod:`.memory` (in-process pairs), :mod:`.lossy` (fault
injection wrapper). Every failure to open is an :class:`~companion.errors.EndpointError` naming the URL.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from companion.errors import EndpointError
from companion.mavlink.base import (
    Address,
    Backoff,
    Endpoint,
    EndpointSpec,
    EndpointStats,
    Sink,
    format_address,
    parse_endpoint,
)
from companion.mavlink.lossy import FaultStats, LossyEndpoint
from companion.mavlink.memory import MemoryEndpoint
from companion.mavlink.tcp import TcpClientEndpoint, TcpServerEndpoint
from companion.mavlink.udp import UdpInEndpoint, UdpOutEndpoint

__all__ = [
    "Address",
    "Backoff",
    "Endpoint",
    "EndpointSpec",
    "EndpointStats",
    "FaultStats",
    "LossyEndpoint",
    "MemoryEndpoint",
    "Sink",
    "TcpClientEndpoint",
    "TcpServerEndpoint",
    "UdpInEndpoint",
    "UdpOutEndpoint",
    "create_endpoint",
    "format_address",
    "open_endpoint",
    "parse_endpoint",
]


def _serial(spec: EndpointSpec, **options: Any) -> Endpoint:
    from companion.mavlink.serial_port import SerialEndpoint  # imports pyserial only when needed

    return SerialEndpoint(spec, **options)


#: The transports by URL kind: a new transport is one entry (its URL grammar lives in base.parse_endpoint).
TRANSPORTS: dict[str, Callable[..., Endpoint]] = {
    "udpin": UdpInEndpoint,
    "udpout": UdpOutEndpoint,
    "tcp": TcpClientEndpoint,
    "tcpin": TcpServerEndpoint,
    "serial": _serial,
}


def create_endpoint(url_or_spec: str | EndpointSpec, **options: Any) -> Endpoint:
    """Construct (not start) the endpoint for a URL; ``options`` go to its constructor."""
    spec = parse_endpoint(url_or_spec) if isinstance(url_or_spec, str) else url_or_spec
    factory = TRANSPORTS.get(spec.kind)
    if factory is None:
        raise EndpointError(f"{spec.url}: memory endpoints are created in pairs with MemoryEndpoint.pair()")
    try:
        return factory(spec, **options)
    except TypeError as exc:  # an option this transport does not take
        raise EndpointError(f"{spec.url}: bad endpoint option: {exc}") from exc


async def open_endpoint(url_or_spec: str | EndpointSpec | Endpoint, sink: Sink, **options: Any) -> Endpoint:
    """Parse + construct + start. An already constructed endpoint (memory, lossy) is just started."""
    if isinstance(url_or_spec, (str, EndpointSpec)):
        ep = create_endpoint(url_or_spec, **options)
    else:
        ep = url_or_spec
    await ep.start(sink)
    return ep
