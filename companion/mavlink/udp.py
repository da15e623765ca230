"""UDP endpoints on the event loop's selector: ``udpin`` (listen, many peers) and ``udpout`` (one remote).

The socket is non-blocking and belongs to the running loop (``loop.add_reader`` / ``add_writer``); no
thread. The loop's own datagram transport reads *one* datagram per readiness event and loop pass, which at
tens of thousands of datagrams per second costs more than the MAVLink work itself; here a readiness event
drains the socket in a bounded loop instead.

Receive path (the ingest hot path): on readiness, up to ``max_batch`` (default 256) datagrams are read with
``recvfrom`` until the socket would block; each is counted, its peer remembered and handed to the sink
synchronously as ``bytes`` - no queue, no task, no copy. Two bounds keep one busy socket from starving the
loop's timers: ``max_batch`` datagrams and ``max_wake_s`` (default 5 ms) of wall time per readiness event
(checked every ``WAKE_CHECK_EVERY`` datagrams); what is left waits in the kernel for the next loop pass,
after the timers due (the selector is level-triggered).

Send policy (never blocks): a datagram goes straight to the socket; if the kernel buffer is full
(``BlockingIOError``) it waits in a FIFO flushed when the socket is writable. When that FIFO would exceed
``max_tx_buffer_bytes`` (default 256 KiB), new datagrams are dropped (drop newest), ``send`` returns False
and counts ``tx_dropped``.

``udpout`` uses a connected socket, so it only hears its remote, and an ICMP port-unreachable (the peer is
not up yet) comes back on Linux as ``ConnectionRefusedError`` from the next ``recv`` or ``send``: counted in
``unreachable``, never fatal.
"""

from __future__ import annotations

import asyncio
import socket
import time
from collections import deque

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
DEFAULT_MAX_BATCH = 256  # datagrams read per readiness event at most
DEFAULT_MAX_WAKE_S = 0.005  # wall time one readiness event may spend reading and handing to the sink
WAKE_CHECK_EVERY = 16  # datagrams between two clock reads of that bound
MAX_DATAGRAM_BYTES = 65535  # the largest UDP payload; MAVLink frames are <= 280 bytes


def _no_sink(_data: bytes, _peer: Address) -> None:
    pass


def _family(host: str) -> socket.AddressFamily:
    return socket.AF_INET6 if ":" in host else socket.AF_INET


class _UdpBase:
    """What udpin and udpout share: the socket on the loop, stats, sink guard, send FIFO, error accounting."""

    def __init__(
        self,
        spec: EndpointSpec,
        *,
        max_tx_buffer_bytes: int = DEFAULT_TX_BUFFER_BYTES,
        max_batch: int = DEFAULT_MAX_BATCH,
        max_wake_s: float = DEFAULT_MAX_WAKE_S,
    ) -> None:
        if max_batch < 1:
            raise EndpointError(f"{spec.url}: max_batch must be >= 1, got {max_batch}")
        self._spec = spec
        self._stats = EndpointStats()
        self._sink: Sink = _no_sink
        self._sock: socket.socket | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._max_tx = max_tx_buffer_bytes
        self._max_batch = max_batch
        self._max_wake_s = max_wake_s
        self._txq: deque[tuple[bytes, Address | None]] = deque()
        self._txq_bytes = 0
        self._sink_logged = False
        self.local_address: tuple[str, int] | None = None
        # one receive buffer per endpoint, each datagram copied out at its own size: ``recv(65535)`` would
        # malloc 64 KiB per datagram and shrink it in place, and the small survivors (frames kept by the
        # tlog and the fleet for a while) fragmented the heap - the hour-long soak's RSS creep
        self._rx_buf = bytearray(MAX_DATAGRAM_BYTES)
        self._rx_view = memoryview(self._rx_buf)

    @property
    def spec(self) -> EndpointSpec:
        return self._spec

    @property
    def stats(self) -> EndpointStats:
        return self._stats

    # --- socket life ------------------------------------------------------------------------------------
    def _attach(self, sock: socket.socket) -> None:
        """Put a bound/connected non-blocking socket on the running loop."""
        loop = asyncio.get_running_loop()
        self._loop = loop
        self._sock = sock
        loop.add_reader(sock.fileno(), self._on_readable)

    def _on_readable(self) -> None:  # pragma: no cover - replaced by the subclasses
        raise NotImplementedError

    async def close(self) -> None:
        sock, loop = self._sock, self._loop
        self._sock = None
        if sock is not None and loop is not None:
            fd = sock.fileno()
            loop.remove_reader(fd)
            loop.remove_writer(fd)
            sock.close()
        self._txq.clear()
        self._txq_bytes = 0
        await asyncio.sleep(0)  # let callbacks already scheduled run before the caller moves on

    # --- errors -----------------------------------------------------------------------------------------
    def _os_error(self, exc: OSError) -> None:
        if isinstance(exc, ConnectionRefusedError):
            self._stats.unreachable += 1  # ICMP port unreachable: nobody listens there (yet)
            self._stats.last_error = "peer unreachable (ICMP port unreachable)"
        else:
            self._stats.error(os_reason(exc))

    def _sink_failed(self) -> None:
        """Called from an ``except`` block around the sink: log the first failure, count all."""
        self._stats.sink_errors += 1
        if not self._sink_logged:
            self._sink_logged = True
            log.exception("%s: the receive sink raised (counted in sink_errors)", self._spec.url)

    # --- sending ----------------------------------------------------------------------------------------
    def _sendto(self, data: bytes, addr: Address | None) -> bool:
        """Send now, or queue behind what waits; drop newest above the bound. ``addr`` None: connected."""
        sock = self._sock
        st = self._stats
        if sock is None or self._txq_bytes + len(data) > self._max_tx:
            st.tx_dropped += 1
            return False
        if not self._txq and data:
            try:
                if addr is None:
                    sock.send(data)
                else:
                    sock.sendto(data, addr)
            except (BlockingIOError, InterruptedError):
                self._queue(data, addr)
            except OSError as exc:
                self._os_error(exc)
                st.tx_dropped += 1
                return False
        elif data:
            self._queue(data, addr)
        st.tx_datagrams += 1
        st.tx_bytes += len(data)
        return True

    def _queue(self, data: bytes, addr: Address | None) -> None:
        if not self._txq and self._sock is not None and self._loop is not None:
            self._loop.add_writer(self._sock.fileno(), self._on_writable)
        self._txq.append((bytes(data), addr))
        self._txq_bytes += len(data)

    def _on_writable(self) -> None:
        sock, q = self._sock, self._txq
        while q and sock is not None:
            data, addr = q[0]
            try:
                if addr is None:
                    sock.send(data)
                else:
                    sock.sendto(data, addr)
            except (BlockingIOError, InterruptedError):
                return  # still full: wait for the next writable event
            except OSError as exc:
                self._os_error(exc)  # this datagram is lost (it was counted as sent): count why, go on
            q.popleft()
            self._txq_bytes -= len(data)
        if sock is not None and self._loop is not None:
            self._loop.remove_writer(sock.fileno())


class UdpInEndpoint(_UdpBase):
    """``udpin:HOST:PORT``: bind and listen; remember every peer address heard from.

    ``send(data)`` without a peer goes to every peer heard within ``peer_timeout_s`` (wall seconds,
    monotonic; one clock reading per batch of datagrams read). At most ``max_peers`` addresses are
    remembered; a new one then evicts the longest silent.
    """

    def __init__(
        self,
        spec: EndpointSpec,
        *,
        peer_timeout_s: float = 10.0,
        max_peers: int = 256,
        max_tx_buffer_bytes: int = DEFAULT_TX_BUFFER_BYTES,
        rcvbuf_bytes: int = DEFAULT_RCVBUF_BYTES,
        max_batch: int = DEFAULT_MAX_BATCH,
        max_wake_s: float = DEFAULT_MAX_WAKE_S,
    ) -> None:
        super().__init__(
            spec, max_tx_buffer_bytes=max_tx_buffer_bytes, max_batch=max_batch, max_wake_s=max_wake_s
        )
        self._peer_timeout_s = peer_timeout_s
        self._max_peers = max_peers
        self._rcvbuf = rcvbuf_bytes
        self._heard: dict[Address, float] = {}  # peer -> monotonic time last heard [s]

    async def start(self, sink: Sink) -> None:
        spec = self._spec
        self._sink = sink
        host, port = await resolve(spec.url, spec.host, spec.port, socket.SOCK_DGRAM)
        sock = socket.socket(_family(host), socket.SOCK_DGRAM)
        try:
            sock.setblocking(False)
            sock.bind((host, port))
        except OSError as exc:
            sock.close()
            raise endpoint_error(spec.url, f"bind {format_address((host, port))}", exc) from exc
        if self._rcvbuf > 0:
            try:
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, self._rcvbuf)
            except OSError as exc:  # pragma: no cover - never seen on Linux (it caps silently)
                log.warning("%s: cannot enlarge receive buffer: %s", spec.url, os_reason(exc))
        local = sock.getsockname()
        self.local_address = (str(local[0]), int(local[1]))
        self._attach(sock)

    def _on_readable(self) -> None:
        sock = self._sock
        if sock is None:
            return
        recvfrom, sink, st, buf = sock.recvfrom_into, self._sink, self._stats, self._rx_view
        heard, now = self._heard, time.monotonic()
        deadline = time.perf_counter() + self._max_wake_s
        for i in range(self._max_batch):
            if i % WAKE_CHECK_EVERY == WAKE_CHECK_EVERY - 1 and time.perf_counter() > deadline:
                st.wake_bounded += 1
                return  # the rest on the next loop pass, after the timers due
            try:
                n, addr = recvfrom(buf)
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:
                self._os_error(exc)
                return
            data = buf[:n].tobytes()
            st.rx_datagrams += 1
            st.rx_bytes += len(data)
            peer: Address = addr if len(addr) == 2 else normalize_address(addr)
            if peer not in heard and len(heard) >= self._max_peers:
                del heard[min(heard, key=heard.__getitem__)]
            heard[peer] = now
            try:
                sink(data, peer)
            except Exception:
                self._sink_failed()
            if self._sock is not sock:
                return  # the sink closed this endpoint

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

    remote: tuple[str, int] | None = None  #: the resolved remote, set by :meth:`start`

    async def start(self, sink: Sink) -> None:
        spec = self._spec
        self._sink = sink
        remote = await resolve(spec.url, spec.host, spec.port, socket.SOCK_DGRAM)
        sock = socket.socket(_family(remote[0]), socket.SOCK_DGRAM)
        try:
            sock.setblocking(False)
            sock.connect(remote)  # UDP: no handshake, only fixes the peer address
        except OSError as exc:
            sock.close()
            raise endpoint_error(spec.url, f"connect to {format_address(remote)}", exc) from exc
        peer, local = sock.getpeername(), sock.getsockname()
        if not peer or not local:  # pragma: no cover - a connected UDP socket always has both
            sock.close()
            raise EndpointError(f"{spec.url}: socket has no peer address after connect")
        self.remote = (str(peer[0]), int(peer[1]))
        self.local_address = (str(local[0]), int(local[1]))
        self._attach(sock)

    def _on_readable(self) -> None:
        sock = self._sock
        remote = self.remote
        if sock is None or remote is None:
            return
        recv, sink, st, buf = sock.recv_into, self._sink, self._stats, self._rx_view
        deadline = time.perf_counter() + self._max_wake_s
        for i in range(self._max_batch):
            if i % WAKE_CHECK_EVERY == WAKE_CHECK_EVERY - 1 and time.perf_counter() > deadline:
                st.wake_bounded += 1
                return
            try:
                n = recv(buf)
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:  # ConnectionRefusedError: ICMP port unreachable from the remote
                self._os_error(exc)
                return
            data = buf[:n].tobytes()
            st.rx_datagrams += 1
            st.rx_bytes += len(data)
            try:
                sink(data, remote)
            except Exception:
                self._sink_failed()
            if self._sock is not sock:
                return  # the sink closed this endpoint

    def peers(self) -> list[Address]:
        return [self.remote] if self.remote is not None else []

    def send(self, data: bytes, peer: Address | None = None) -> bool:
        return self._sendto(data, None)
