"""TCP endpoints on asyncio protocols: ``tcp`` (client, reconnects) and ``tcpin`` (server, many clients).

Chunks arrive as the kernel delivers them: a MAVLink frame may span chunks, so consumers keep one codec
per peer (:class:`~companion.mavlink.codec.PeerCodecs`).

Send policy (never blocks): whole frames are written to the transport; when its write buffer would exceed
``max_tx_buffer_bytes`` (default 64 KiB, about 1500 GLOBAL_POSITION_INT frames), the new frame is dropped
(drop newest, counted in ``tx_dropped``), so the stream never carries a partial frame.

The client's first connection must succeed in :meth:`TcpClientEndpoint.start` (a clear error at start-up);
after a loss it reconnects forever with jittered exponential backoff (0.1 s doubling to 5 s, on the loop's
monotonic clock), counting each failed attempt in ``errors`` and each success in ``reconnects``.
"""

from __future__ import annotations

import asyncio
import contextlib
import socket

from companion.errors import EndpointError
from companion.mavlink.base import (
    Address,
    Backoff,
    EndpointSpec,
    EndpointStats,
    Sink,
    SinkGuard,
    endpoint_error,
    format_address,
    log,
    normalize_address,
    os_reason,
    resolve,
)

DEFAULT_TX_BUFFER_BYTES = 64 * 1024


class _Conn(asyncio.Protocol):
    """One TCP connection; reports data and loss to its owner."""

    def __init__(self, owner: _TcpBase) -> None:
        self._owner = owner
        self.transport: asyncio.Transport | None = None
        self.peer: Address = ""

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        assert isinstance(transport, asyncio.Transport)
        self.transport = transport
        self.peer = normalize_address(transport.get_extra_info("peername"))
        self._owner._on_made(self)

    def data_received(self, data: bytes) -> None:
        self._owner._on_data(data, self.peer)

    def connection_lost(self, exc: Exception | None) -> None:
        self.transport = None
        self._owner._on_lost(self, exc)

    def write(self, data: bytes, limit: int, stats: EndpointStats) -> bool:
        tr = self.transport
        if tr is None or tr.is_closing() or tr.get_write_buffer_size() + len(data) > limit:
            stats.tx_dropped += 1
            return False
        tr.write(data)
        stats.tx_datagrams += 1
        stats.tx_bytes += len(data)
        return True


class _TcpBase:
    def __init__(self, spec: EndpointSpec, max_tx_buffer_bytes: int) -> None:
        self._spec = spec
        self._stats = EndpointStats()
        self._sink: Sink = SinkGuard(lambda d, p: None, self._stats, spec.url)
        self._max_tx = max_tx_buffer_bytes
        self._closing = False

    @property
    def spec(self) -> EndpointSpec:
        return self._spec

    @property
    def stats(self) -> EndpointStats:
        return self._stats

    def _on_made(self, conn: _Conn) -> None:
        pass

    def _on_data(self, data: bytes, peer: Address) -> None:
        st = self._stats
        st.rx_datagrams += 1
        st.rx_bytes += len(data)
        self._sink(data, peer)

    def _on_lost(self, conn: _Conn, exc: Exception | None) -> None:
        pass


class TcpClientEndpoint(_TcpBase):
    """``tcp:HOST:PORT``: connect to a server (SITL, mavlink-router, MAVProxy); reconnect when it drops."""

    def __init__(
        self,
        spec: EndpointSpec,
        *,
        max_tx_buffer_bytes: int = DEFAULT_TX_BUFFER_BYTES,
        connect_timeout_s: float = 5.0,
        backoff: Backoff | None = None,
    ) -> None:
        super().__init__(spec, max_tx_buffer_bytes)
        self._connect_timeout_s = connect_timeout_s
        self._backoff = backoff or Backoff()
        self._conn: _Conn | None = None
        self._remote: tuple[str, int] | None = None
        self._reconnect_task: asyncio.Task[None] | None = None
        self._ever_connected = False

    async def start(self, sink: Sink) -> None:
        self._sink = SinkGuard(sink, self._stats, self._spec.url)
        self._closing = False
        await self._connect()

    async def _connect(self) -> None:
        spec = self._spec
        host, port = await resolve(spec.url, spec.host, spec.port, socket.SOCK_STREAM)
        loop = asyncio.get_running_loop()
        try:
            async with asyncio.timeout(self._connect_timeout_s):
                await loop.create_connection(lambda: _Conn(self), host, port)
        except TimeoutError as exc:
            raise EndpointError(
                f"{spec.url}: cannot connect to {format_address((host, port))}: "
                f"no answer within {self._connect_timeout_s:g} s"
            ) from exc
        except OSError as exc:
            raise endpoint_error(spec.url, f"connect to {format_address((host, port))}", exc) from exc

    def _on_made(self, conn: _Conn) -> None:
        # Counted here, not after create_connection returns: `connected` turns true at this point, and a
        # reader of the stats must never see a live reconnected link with the old count.
        if self._ever_connected:
            self._stats.reconnects += 1
            log.info("%s: reconnected", self._spec.url)
        self._ever_connected = True
        self._conn = conn
        if isinstance(conn.peer, tuple):
            self._remote = conn.peer

    def _on_lost(self, conn: _Conn, exc: Exception | None) -> None:
        if conn is not self._conn:
            return
        self._conn = None
        if self._closing:
            return
        self._stats.error(f"connection lost: {os_reason(exc) if exc else 'closed by peer'}")
        log.warning("%s: %s; reconnecting", self._spec.url, self._stats.last_error)
        self._reconnect_task = asyncio.get_running_loop().create_task(self._reconnect())

    async def _reconnect(self) -> None:
        self._backoff.reset()
        while not self._closing:
            await asyncio.sleep(self._backoff.next_delay_s())
            try:
                await self._connect()
            except EndpointError as exc:
                self._stats.error(str(exc))
                continue
            return

    @property
    def connected(self) -> bool:
        return self._conn is not None

    def peers(self) -> list[Address]:
        return [self._remote] if self._remote is not None else []

    def send(self, data: bytes, peer: Address | None = None) -> bool:
        conn = self._conn
        if conn is None:
            self._stats.tx_dropped += 1
            return False
        return conn.write(data, self._max_tx, self._stats)

    async def close(self) -> None:
        self._closing = True
        task, self._reconnect_task = self._reconnect_task, None
        if task is not None:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task
        conn, self._conn = self._conn, None
        if conn is not None and conn.transport is not None:
            conn.transport.close()
        await asyncio.sleep(0)


class TcpServerEndpoint(_TcpBase):
    """``tcpin:HOST:PORT``: accept up to ``max_clients`` connections; each client is one peer."""

    def __init__(
        self, spec: EndpointSpec, *, max_tx_buffer_bytes: int = DEFAULT_TX_BUFFER_BYTES, max_clients: int = 32
    ) -> None:
        super().__init__(spec, max_tx_buffer_bytes)
        self._max_clients = max_clients
        self._clients: dict[Address, _Conn] = {}
        self._server: asyncio.Server | None = None
        self.local_address: tuple[str, int] | None = None

    async def start(self, sink: Sink) -> None:
        spec = self._spec
        self._sink = SinkGuard(sink, self._stats, spec.url)
        self._closing = False
        host, port = await resolve(spec.url, spec.host, spec.port, socket.SOCK_STREAM)
        loop = asyncio.get_running_loop()
        try:
            self._server = await loop.create_server(lambda: _Conn(self), host, port)
        except OSError as exc:
            raise endpoint_error(spec.url, f"listen on {format_address((host, port))}", exc) from exc
        name = self._server.sockets[0].getsockname()
        self.local_address = (str(name[0]), int(name[1]))

    def _on_made(self, conn: _Conn) -> None:
        if len(self._clients) >= self._max_clients and conn.transport is not None:
            self._stats.error(f"refused client {format_address(conn.peer)}: {self._max_clients} connected")
            conn.transport.close()
            return
        self._clients[conn.peer] = conn

    def _on_lost(self, conn: _Conn, exc: Exception | None) -> None:
        if self._clients.get(conn.peer) is conn:
            del self._clients[conn.peer]

    def peers(self) -> list[Address]:
        return list(self._clients)

    def send(self, data: bytes, peer: Address | None = None) -> bool:
        if peer is not None:
            conn = self._clients.get(peer)
            if conn is None:
                self._stats.tx_dropped += 1
                return False
            return conn.write(data, self._max_tx, self._stats)
        if not self._clients:
            self._stats.tx_dropped += 1
            return False
        sent = False
        for conn in list(self._clients.values()):
            sent = conn.write(data, self._max_tx, self._stats) or sent
        return sent

    async def close(self) -> None:
        self._closing = True
        server, self._server = self._server, None
        for conn in list(self._clients.values()):
            if conn.transport is not None:
                conn.transport.close()
        self._clients.clear()
        if server is not None:
            server.close()
            await server.wait_closed()
