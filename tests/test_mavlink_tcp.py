"""TCP endpoints over real sockets on 127.0.0.1: server and client both ways, refusal at start, reconnect
with backoff, the write-buffer bound and a prompt close."""

from __future__ import annotations

import asyncio
import socket

import pytest
from mavlink_support import collector, frames_of, wait_for

from companion.errors import EndpointError
from companion.mavlink.codec import MavCodec, PeerCodecs
from companion.mavlink.endpoints import (
    Address,
    Backoff,
    TcpClientEndpoint,
    TcpServerEndpoint,
    open_endpoint,
)


async def test_tcpin_and_tcp_client_carry_frames_both_ways() -> None:
    server_codecs, client_codecs = PeerCodecs(), PeerCodecs()
    at_server: list[tuple[int, Address]] = []
    at_client: list[int] = []

    def server_sink(data: bytes, peer: Address) -> None:
        at_server.extend((m.time_boot_ms, peer) for m in server_codecs.decode(data, peer))

    def client_sink(data: bytes, peer: Address) -> None:
        at_client.extend(m.time_boot_ms for m in client_codecs.decode(data, peer))

    server = await open_endpoint("tcpin:127.0.0.1:0", server_sink)
    assert isinstance(server, TcpServerEndpoint) and server.local_address is not None
    port = server.local_address[1]
    client = await open_endpoint(f"tcp:127.0.0.1:{port}", client_sink)
    other = await open_endpoint(f"tcp:127.0.0.1:{port}", lambda d, p: None)
    try:
        frames = frames_of(200)
        for f in frames:
            assert client.send(f)
        await wait_for(lambda: len(at_server) == 200)
        assert [t for t, _ in at_server] == list(range(200))
        client_addr = at_server[0][1]
        await wait_for(lambda: len(server.peers()) == 2)
        assert client_addr in server.peers()
        assert client.peers() == [("127.0.0.1", port)]
        for f in frames[:50]:
            assert server.send(f, client_addr)  # only this client
        await wait_for(lambda: len(at_client) == 50)
        assert at_client == list(range(50))
        assert other.stats.rx_bytes == 0
        assert server.send(b"x", ("127.0.0.1", 1)) is False  # not a connected client
        assert server_codecs.totals().bad_data == 0
    finally:
        for ep in (client, other, server):
            await ep.close()


async def test_tcp_client_refused_at_start_names_url() -> None:
    probe = socket.socket()
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()
    url = f"tcp:127.0.0.1:{port}"
    with pytest.raises(EndpointError) as info:
        await open_endpoint(url, lambda d, p: None)
    assert str(info.value) == f"{url}: cannot connect to 127.0.0.1:{port}: Connection refused"


async def test_tcp_client_reconnects_with_backoff_after_server_restart() -> None:
    got, sink = collector()
    server = await open_endpoint("tcpin:127.0.0.1:0", sink)
    assert isinstance(server, TcpServerEndpoint) and server.local_address is not None
    port = server.local_address[1]
    client = await open_endpoint(
        f"tcp:127.0.0.1:{port}", lambda d, p: None, backoff=Backoff(initial_s=0.01, max_s=0.05, seed=1)
    )
    assert isinstance(client, TcpClientEndpoint)
    try:
        assert client.send(b"one")
        await wait_for(lambda: len(got) == 1)
        await server.close()
        await wait_for(lambda: not client.connected)
        assert client.send(b"lost") is False  # disconnected: dropped and counted, never raises
        await asyncio.sleep(0.1)  # a few refused attempts while the server is down
        assert client.stats.errors >= 2
        server = await open_endpoint(f"tcpin:127.0.0.1:{port}", sink)
        await wait_for(lambda: client.connected, timeout_s=3.0)
        assert client.stats.reconnects == 1
        assert client.send(b"two")
        await wait_for(lambda: [d for d, _ in got] == [b"one", b"two"])
    finally:
        await client.close()
        await server.close()


async def test_tcp_write_buffer_bound_drops_whole_frames() -> None:
    listener = socket.socket()
    listener.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    listener.bind(("127.0.0.1", 0))
    listener.listen(1)
    listener.setblocking(False)
    port = listener.getsockname()[1]
    client = await open_endpoint(f"tcp:127.0.0.1:{port}", lambda d, p: None, max_tx_buffer_bytes=4096)
    loop = asyncio.get_running_loop()
    peer, _ = await loop.sock_accept(listener)  # accepted, but nobody reads: the buffers fill up
    try:
        frames = frames_of(1)
        sent = 0
        while client.send(frames[0]):
            sent += 1
            assert sent < 200_000, "the write buffer bound never triggered"
        assert client.stats.tx_dropped == 1
        received = bytearray()
        peer.setblocking(False)
        while len(received) < sent * len(frames[0]):
            received += await loop.sock_recv(peer, 65536)
        rx = MavCodec(255, 190)
        assert len(rx.decode(bytes(received))) == sent and rx.stats.bad_data == 0  # whole frames only
    finally:
        peer.close()
        listener.close()
        await client.close()


async def test_close_is_prompt_while_reconnecting_and_idempotent() -> None:
    server = await open_endpoint("tcpin:127.0.0.1:0", lambda d, p: None)
    assert isinstance(server, TcpServerEndpoint) and server.local_address is not None
    client = await open_endpoint(
        f"tcp:127.0.0.1:{server.local_address[1]}", lambda d, p: None, backoff=Backoff(30.0, 30.0)
    )
    assert isinstance(client, TcpClientEndpoint)
    await server.close()
    await wait_for(lambda: not client.connected)  # now sleeping ~15-30 s before the next attempt
    async with asyncio.timeout(2.0):  # a hang guard (Ctrl-C must stop within a second), not a benchmark
        await client.close()
        await client.close()
        await server.close()
    assert client.stats.reconnects == 0
