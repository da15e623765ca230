"""Endpoint vocabulary shared by every transport: addresses, sinks, specs, stats, URL parsing, errors.

URLs follow pymavlink's connection strings (``udpin:HOST:PORT``, ``udp:`` = ``udpin:``, ``udpout:``,
``tcp:`` client, ``tcpin:`` server, ``serial:DEVICE[:BAUD]`` or ``DEVICE,BAUD``) plus ``memory:NAME`` for
in-process pairs. Parsing never touches the network; resolving and binding happen in ``start()``.
"""

from __future__ import annotations

import logging
import os
import random
import re
import socket
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal, Protocol

from companion.errors import EndpointError

log = logging.getLogger("companion.mavlink")

Address = tuple[str, int] | str
"""UDP/TCP peer ``(host, port)``; a serial device path; a memory peer name."""

Sink = Callable[[bytes, Address], None]
"""Called synchronously, on the event loop, for every datagram / stream chunk received."""

Kind = Literal["udpin", "udpout", "tcp", "tcpin", "serial", "memory"]

DEFAULT_BAUD = 57600
_SCHEMES: dict[str, Kind] = {
    "udpin": "udpin",
    "udp": "udpin",
    "udpout": "udpout",
    "tcp": "tcp",
    "tcpin": "tcpin",
    "serial": "serial",
    "memory": "memory",
}
_FORMS = (
    "udpin:HOST:PORT, udp:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT, tcpin:HOST:PORT, "
    "serial:DEVICE[:BAUD], DEVICE[,BAUD], memory:NAME"
)


@dataclass(frozen=True, slots=True)
class EndpointSpec:
    """A parsed endpoint URL. ``device`` holds the serial path, or the name of a memory endpoint."""

    url: str
    kind: Kind
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = DEFAULT_BAUD


@dataclass(slots=True)
class EndpointStats:
    """Counters of one endpoint (monotonic; never reset by the endpoint)."""

    rx_bytes: int = 0
    rx_datagrams: int = 0  # datagrams (UDP, memory) or stream chunks (TCP, serial)
    tx_bytes: int = 0
    tx_datagrams: int = 0
    tx_dropped: int = 0  # send() returned False: no peer, not connected, buffer above its bound
    errors: int = 0  # OS errors while running (failed reconnects, read errors, ...)
    unreachable: int = 0  # ICMP port unreachable / ECONNREFUSED: the peer is not up (yet)
    reconnects: int = 0  # successful re-connections / re-opens after a loss
    sink_errors: int = 0  # exceptions raised by the sink (logged once, then counted)
    wake_bounded: int = 0  # readiness events that stopped reading at their time bound (the rest: next pass)
    last_error: str = ""

    def error(self, message: str) -> None:
        self.errors += 1
        self.last_error = message


class Endpoint(Protocol):
    """One MAVLink transport. See ``notes/mavlink_api.md`` for the contract."""

    @property
    def spec(self) -> EndpointSpec: ...

    @property
    def stats(self) -> EndpointStats: ...

    async def start(self, sink: Sink) -> None:
        """Open the socket/device; raise :class:`EndpointError` naming the URL if it cannot."""
        ...

    def send(self, data: bytes, peer: Address | None = None) -> bool:
        """Queue ``data`` without blocking; False (and ``tx_dropped``) when it cannot send now."""
        ...

    def peers(self) -> list[Address]: ...

    async def close(self) -> None: ...


def os_reason(exc: BaseException) -> str:
    """The OS's words for ``exc`` ('Connection refused', 'Name or service not known', ...)."""
    if isinstance(exc, OSError):
        if isinstance(exc.errno, int) and exc.errno > 0:
            return os.strerror(exc.errno)  # asyncio/pyserial wrap it: 'Connect call failed (...)'
        if exc.strerror:
            return exc.strerror  # getaddrinfo errors have negative codes and their own words
    return str(exc) or type(exc).__name__


def endpoint_error(url: str, action: str, exc: BaseException) -> EndpointError:
    """``EndpointError('udpin:1.2.3.4:5: cannot bind 1.2.3.4:5: Cannot assign requested address')``."""
    return EndpointError(f"{url}: cannot {action}: {os_reason(exc)}")


def normalize_address(addr: object) -> Address:
    """Socket addresses -> ``(host, port)`` (IPv6 4-tuples lose flowinfo/scope id)."""
    if isinstance(addr, tuple) and len(addr) >= 2:
        return (str(addr[0]), int(addr[1]))
    return str(addr)


def format_address(addr: Address) -> str:
    if isinstance(addr, str):
        return addr
    host, port = addr
    return f"[{host}]:{port}" if ":" in host else f"{host}:{port}"


async def resolve(url: str, host: str, port: int, socktype: socket.SocketKind) -> tuple[str, int]:
    """Resolve ``host`` with the loop's resolver; :class:`EndpointError` naming the URL on failure."""
    import asyncio

    loop = asyncio.get_running_loop()
    try:
        infos = await loop.getaddrinfo(host, port, type=socktype)
    except OSError as exc:
        raise endpoint_error(url, f"resolve host '{host}'", exc) from exc
    if not infos:  # pragma: no cover - getaddrinfo raises instead on every libc we know
        raise EndpointError(f"{url}: cannot resolve host '{host}': no address")
    addr = infos[0][4]
    return str(addr[0]), int(addr[1])


def _parse_port(url: str, text: str, *, allow_zero: bool) -> int:
    if not text.isdigit():
        raise EndpointError(f"{url}: port '{text}' is not a number")
    port = int(text)
    low = 0 if allow_zero else 1
    if not low <= port <= 65535:
        raise EndpointError(f"{url}: port {port} out of range [{low}, 65535]")
    return port


def _parse_host_port(url: str, kind: Kind, rest: str) -> EndpointSpec:
    listening = kind in ("udpin", "tcpin")
    m = re.fullmatch(r"\[([^\]]*)\]:(.*)|([^:]*):([^:]*)", rest)
    if m is None:
        raise EndpointError(f"{url}: expected {kind}:HOST:PORT")
    host = m.group(1) if m.group(1) is not None else m.group(3)
    port_text = m.group(2) if m.group(1) is not None else m.group(4)
    if not host:
        if not listening:
            raise EndpointError(f"{url}: missing host (expected {kind}:HOST:PORT)")
        host = "0.0.0.0"
    port = _parse_port(url, port_text, allow_zero=listening)
    return EndpointSpec(url=url, kind=kind, host=host, port=port)


def _parse_serial(url: str, rest: str) -> EndpointSpec:
    m = re.fullmatch(r"(.+?)(?:[:,](\d*))?", rest)
    device, baud_text = (m.group(1), m.group(2)) if m else (rest, None)
    if not device:
        raise EndpointError(f"{url}: missing serial device (expected serial:DEVICE[:BAUD])")
    baud = DEFAULT_BAUD
    if baud_text is not None:
        if not baud_text or int(baud_text) <= 0:
            raise EndpointError(f"{url}: baud rate '{baud_text}' must be a positive integer")
        baud = int(baud_text)
    return EndpointSpec(url=url, kind="serial", device=device, baud=baud)


def parse_endpoint(url: str) -> EndpointSpec:
    """Parse a pymavlink-style endpoint URL; :class:`EndpointError` naming the URL and what is wrong."""
    if not isinstance(url, str) or not url.strip():
        raise EndpointError(f"endpoint URL {url!r} is empty (expected one of {_FORMS})")
    url = url.strip()
    if url.startswith("/") or re.fullmatch(r"COM\d+(,\d*)?", url, flags=re.IGNORECASE):
        return _parse_serial(url, url)  # bare device path, pymavlink style: /dev/ttyUSB0,57600
    scheme, sep, rest = url.partition(":")
    kind = _SCHEMES.get(scheme.lower())
    if not sep or kind is None:
        raise EndpointError(f"{url}: unknown endpoint type '{scheme}' (expected one of {_FORMS})")
    if kind == "serial":
        return _parse_serial(url, rest)
    if kind == "memory":
        if not rest:
            raise EndpointError(f"{url}: missing name (expected memory:NAME)")
        return EndpointSpec(url=url, kind="memory", device=rest)
    return _parse_host_port(url, kind, rest)


class Backoff:
    """Jittered exponential backoff: attempt n waits ``U(0.5, 1) * min(max_s, initial_s * 2**n)`` s."""

    def __init__(self, initial_s: float = 0.1, max_s: float = 5.0, *, seed: int | None = None) -> None:
        self.initial_s = initial_s
        self.max_s = max_s
        self.attempt = 0
        self._rng = random.Random(seed)

    def next_delay_s(self) -> float:
        base = min(self.max_s, self.initial_s * 2.0**self.attempt)
        self.attempt = min(self.attempt + 1, 30)
        return base * self._rng.uniform(0.5, 1.0)

    def reset(self) -> None:
        self.attempt = 0


class SinkGuard:
    """Calls the sink; an exception in it is logged once per endpoint and counted, never propagated.

    A raising sink must not kill a stream transport (asyncio closes a connection whose protocol raises).
    """

    __slots__ = ("_logged", "_stats", "_url", "sink")

    def __init__(self, sink: Sink, stats: EndpointStats, url: str) -> None:
        self.sink = sink
        self._stats = stats
        self._url = url
        self._logged = False

    def __call__(self, data: bytes, peer: Address) -> None:
        try:
            self.sink(data, peer)
        except Exception:
            self._stats.sink_errors += 1
            if not self._logged:
                self._logged = True
                log.exception("%s: the receive sink raised (counted in sink_errors from now on)", self._url)
