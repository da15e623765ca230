"""UDP endpoints on asyncio datagram transports: ``udpin`` (listen, many peers) and ``udpout`` (one remote).

Receive path (the ingest hot path): the transport calls :meth:`datagram_received`, which counts, remembers
the peer and calls the sink synchronously - no queue, no task, no copy.

Send policy (never blocks): a datagram goes straight to the socket; if the kernel buffer is full, asyncio
queues it in the transport. When that queue is above ``max_tx_buffer_bytes`` (default 256 KiB), new
datagrams are dropped (drop newest) and counted in ``tx_dropped``.

``udpout`` uses a connected socket, so it only hears its remote, and an ICMP port-unreachable (the peer is
not up yet) comes back as ECONNREFUSED: counted in ``unreachable``, never fatal.
"""

from __future__ import annotations

import asyncio
import socket
import time

from companion.errors import EndpointError
from companion.mavlink.base import (
    Address,
    EndpointSpec,
    EndpointStats,
    Sink,
    endpoint_error,
    format_address,
    log,
    normalize_address,
    os_reason,
    resolve,
)

DEFAULT_TX_BUFFER_BYTES = 256 * 1024
DEFAULT_RCVBUF_BYTES = 4 * 1024 * 1024  # asked for; Linux caps it at net.core.rmem_max


def _no_sink(_data: bytes, _peer: Address) -> None:
    pass


class _UdpBase(asyncio.DatagramProtocol):
    """What udpin and udpout share: the transport, stats, sink guard, error accounting."""

    def __init__(self, spec: EndpointSpec, *, max_tx_buffer_bytes: int = DEFAULT_TX_BUFFER_BYTES) -> None:
        self._spec = spec
        self._stats = EndpointStats()
        self._sink: Sink = _no_sink
        self._transport: asyncio.DatagramTransport | None = None
        self._max_tx = max_tx_buffer_bytes
        self._send_failed = False
        self._sink_logged = False
        self.local_address: tuple[str, int] | None = None

    @property
    def spec(self) -> EndpointSpec:
        return self._spec

    @property
    def stats(self) -> EndpointStats:
        return self._stats

    # --- asyncio.DatagramProtocol -------------------------------------------------------------------
    def error_received(self, exc: Exception) -> None:
        self._send_failed = True
        if isinstance(exc, ConnectionRefusedError):
            self._stats.unreachable += 1  # ICMP port unreachable: nobody listens there (yet)
            self._stats.last_error = "peer unreachable (ICMP port unreachable)"
        else:
            self._stats.error(os_reason(exc))

    def connection_lost(self, exc: Exception | None) -> None:
        self._transport = None

    def _sink_failed(self) -> None:
        """Called from an ``except`` block around the sink: log the first failure, count all."""
        self._stats.sink_errors += 1
        if not self._sink_logged:
            self._sink_logged = True
            log.exception("%s: the receive sink raised (counted in sink_errors)", self._spec.url)

    def _sendto(self, data: bytes, addr: Address | None) -> bool:
        tr = self._transport
        queued = 0 if tr is None else tr.get_write_buffer_size()  # type: ignore[attr-defined]
        if tr is None or tr.is_closing() or queued + len(data) > self._max_tx:
            self._stats.tx_dropped += 1
            return False
        self._send_failed = False
        tr.sendto(data, addr)  # addr None on the connected udpout socket
        if self._send_failed:  # error_received ran inside sendto (e.g. ECONNREFUSED)
            self._stats.tx_dropped += 1
            return False
        self._stats.tx_datagrams += 1
        self._stats.tx_bytes += len(data)
        return True

    async def close(self) -> None:
        tr = self._transport
        if tr is not None:
            tr.close()
            self._transport = None
        await asyncio.sleep(0)  # let the transport's connection_lost run before the caller moves on


class UdpInEndpoint(_UdpBase):
    """``udpin:HOST:PORT``: bind and listen; remember every peer address heard from.

    ``send(data)`` without a peer goes to every peer heard within ``peer_timeout_s`` (wall seconds,
    monotonic). At most ``max_peers`` addresses are remembered; a new one then evicts the longest silent.
    """

    def __init__(
        self,
        spec: EndpointSpec,
        *,
        peer_timeout_s: float = 10.0,
        max_peers: int = 256,
        max_tx_buffer_bytes: int = DEFAULT_TX_BUFFER_BYTES,
        rcvbuf_bytes: int = DEFAULT_RCVBUF_BYTES,
    ) -> None:
        super().__init__(spec, max_tx_buffer_bytes=max_tx_buffer_bytes)
        self._peer_timeout_s = peer_timeout_s
        self._max_peers = max_peers
        self._rcvbuf = rcvbuf_bytes
        self._heard: dict[Address, float] = {}  # peer -> monotonic time last heard [s]

    async def start(self, sink: Sink) -> None:
        spec = self._spec
        self._sink = sink
        host, port = await resolve(spec.url, spec.host, spec.port, socket.SOCK_DGRAM)
        loop = asyncio.get_running_loop()
        try:
            transport, _ = await loop.create_datagram_endpoint(lambda: self, local_addr=(host, port))
        except OSError as exc:
            raise endpoint_error(spec.url, f"bind {format_address((host, port))}", exc) from exc
        self._transport = transport
        sock = transport.get_extra_info("socket")
        if sock is not None and self._rcvbuf > 0:
            try:
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, self._rcvbuf)
            except OSError as exc:  # pragma: no cover - never seen on Linux (it caps silently)
                log.warning("%s: cannot enlarge receive buffer: %s", spec.url, os_reason(exc))
        local = transport.get_extra_info("sockname")
        self.local_address = (str(local[0]), int(local[1]))

    def datagram_received(self, data: bytes, addr: tuple[str | object, int]) -> None:
        st = self._stats
        st.rx_datagrams += 1
        st.rx_bytes += len(data)
        peer: Address = addr if len(addr) == 2 else normalize_address(addr)  # type: ignore[assignment]
        heard = self._heard
        if peer not in heard and len(heard) >= self._max_peers:
            del heard[min(heard, key=heard.__getitem__)]
        heard[peer] = time.monotonic()
        try:
            self._sink(data, peer)
        except Exception:
            self._sink_failed()

    def peers(self) -> list[Address]:
        """Peers heard within ``peer_timeout_s``, longest-known first."""
        horizon = time.monotonic() - self._peer_timeout_s
        return [p for p, t in self._heard.items() if t >= horizon]

    def send(self, data: bytes, peer: Address | None = None) -> bool:
        if peer is not None:
            if isinstance(peer, str):
                self._stats.tx_dropped += 1
                return False
            return self._sendto(data, peer)
        targets = self.peers()
        if not targets:
            self._stats.tx_dropped += 1
            return False
        sent = False
        for p in targets:
            sent = self._sendto(data, p) or sent
        return sent


class UdpOutEndpoint(_UdpBase):
    """``udpout:HOST:PORT``: a connected UDP socket to one remote; hears only that remote.

    ``peer`` in :meth:`send` is ignored: the remote is the only place data can go.
    """

    def __init__(self, spec: EndpointSpec, *, max_tx_buffer_bytes: int = DEFAULT_TX_BUFFER_BYTES) -> None:
        super().__init__(spec, max_tx_buffer_bytes=max_tx_buffer_bytes)
        self.remote: tuple[str, int] | None = None

    async def start(self, sink: Sink) -> None:
        spec = self._spec
        self._sink = sink
        remote = await resolve(spec.url, spec.host, spec.port, socket.SOCK_DGRAM)
        loop = asyncio.get_running_loop()
        try:
            transport, _ = await loop.create_datagram_endpoint(lambda: self, remote_addr=remote)
        except OSError as exc:
            raise endpoint_error(spec.url, f"connect to {format_address(remote)}", exc) from exc
        self._transport = transport
        peer = transport.get_extra_info("peername")
        local = transport.get_extra_info("sockname")
        if peer is None or local is None:  # pragma: no cover - asyncio always fills these for UDP
            raise EndpointError(f"{spec.url}: socket has no peer address after connect")
        self.remote = (str(peer[0]), int(peer[1]))
        self.local_address = (str(local[0]), int(local[1]))

    def datagram_received(self, data: bytes, addr: tuple[str | object, int]) -> None:
        st = self._stats
        st.rx_datagrams += 1
        st.rx_bytes += len(data)
        try:
            self._sink(data, self.remote or normalize_address(addr))
        except Exception:
            self._sink_failed()

    def peers(self) -> list[Address]:
        return [self.remote] if self.remote is not None else []

    def send(self, data: bytes, peer: Address | None = None) -> bool:
        return self._sendto(data, None)
