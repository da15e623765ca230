"""Endpoint URLs, UDP endpoints over real sockets on 127.0.0.1, and the fault-injection wrapper (TCP is in
test_mavlink_tcp.py)."""

from __future__ import annotations

import asyncio
import socket

import pytest
from mavlink_support import Received, collector, heartbeat, wait_for

from companion.errors import EndpointError, ParameterError
from companion.mavlink.codec import MavCodec
from companion.mavlink.dialect import mavlink
from companion.mavlink.endpoints import (
    Address,
    Endpoint,
    EndpointSpec,
    LossyEndpoint,
    MemoryEndpoint,
    UdpInEndpoint,
    UdpOutEndpoint,
    create_endpoint,
    open_endpoint,
    parse_endpoint,
)

# --- URL parsing ------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("url", "expected"),
    [
        ("udpin:127.0.0.1:14540", EndpointSpec("udpin:127.0.0.1:14540", "udpin", "127.0.0.1", 14540)),
        ("udp:0.0.0.0:14550", EndpointSpec("udp:0.0.0.0:14550", "udpin", "0.0.0.0", 14550)),
        ("udpin::14550", EndpointSpec("udpin::14550", "udpin", "0.0.0.0", 14550)),
        ("udpout:localhost:14550", EndpointSpec("udpout:localhost:14550", "udpout", "localhost", 14550)),
        ("tcp:10.0.0.2:5760", EndpointSpec("tcp:10.0.0.2:5760", "tcp", "10.0.0.2", 5760)),
        ("tcpin:127.0.0.1:0", EndpointSpec("tcpin:127.0.0.1:0", "tcpin", "127.0.0.1", 0)),
        ("udpout:[::1]:14550", EndpointSpec("udpout:[::1]:14550", "udpout", "::1", 14550)),
        (
            "serial:/dev/ttyUSB0:115200",
            EndpointSpec("serial:/dev/ttyUSB0:115200", "serial", device="/dev/ttyUSB0", baud=115200),
        ),
        ("serial:/dev/ttyACM0", EndpointSpec("serial:/dev/ttyACM0", "serial", device="/dev/ttyACM0")),
        ("/dev/ttyS1,921600", EndpointSpec("/dev/ttyS1,921600", "serial", device="/dev/ttyS1", baud=921600)),
        ("/dev/ttyS1", EndpointSpec("/dev/ttyS1", "serial", device="/dev/ttyS1", baud=57600)),
        ("memory:gcs", EndpointSpec("memory:gcs", "memory", device="gcs")),
    ],
)
def test_parse_endpoint_accepts_pymavlink_forms(url: str, expected: EndpointSpec) -> None:
    assert parse_endpoint(url) == expected


@pytest.mark.parametrize(
    ("url", "reason"),
    [
        ("", "empty"),
        ("udpin:127.0.0.1", "expected udpin:HOST:PORT"),
        ("udpout::14550", "missing host"),
        ("udpin:127.0.0.1:port", "'port' is not a number"),
        ("udpout:127.0.0.1:70000", "out of range"),
        ("udpout:127.0.0.1:0", "out of range"),
        ("tcp:host:1:2", "expected tcp:HOST:PORT"),
        ("http://example.com", "unknown endpoint type 'http'"),
        ("14550", "unknown endpoint type"),
        ("serial:", "missing serial device"),
        ("serial:/dev/ttyUSB0:0", "baud rate"),
        ("memory:", "missing name"),
    ],
)
def test_parse_endpoint_rejects_bad_urls_naming_them(url: str, reason: str) -> None:
    with pytest.raises(EndpointError) as info:
        parse_endpoint(url)
    assert reason in str(info.value)
    if url:
        assert url in str(info.value)


def test_create_endpoint_rejects_unknown_option_and_memory_url() -> None:
    with pytest.raises(EndpointError, match=r"udpin:127\.0\.0\.1:1: bad endpoint option"):
        create_endpoint("udpin:127.0.0.1:1", no_such_option=3)
    with pytest.raises(EndpointError, match=r"MemoryEndpoint\.pair"):
        create_endpoint("memory:x")


# --- UDP ----------------------------------------------------------------------------------------------


async def test_udpin_udpout_both_ways() -> None:
    got_in, sink_in = collector()
    got_out, sink_out = collector()
    server = await open_endpoint("udpin:127.0.0.1:0", sink_in)
    assert isinstance(server, UdpInEndpoint) and server.local_address is not None
    port = server.local_address[1]
    client = await open_endpoint(f"udpout:127.0.0.1:{port}", sink_out)
    assert isinstance(client, UdpOutEndpoint) and client.local_address is not None
    try:
        frame = heartbeat()
        assert server.send(frame) is False  # nobody heard from yet
        assert server.stats.tx_dropped == 1
        assert client.send(frame)
        await wait_for(lambda: len(got_in) == 1)
        assert got_in[0] == (frame, client.local_address)
        assert server.peers() == [client.local_address]
        assert server.send(b"reply")  # peer=None -> every peer heard from
        assert server.send(b"direct", client.local_address)
        await wait_for(lambda: len(got_out) == 2)
        assert got_out == [(b"reply", ("127.0.0.1", port)), (b"direct", ("127.0.0.1", port))]
        assert client.peers() == [("127.0.0.1", port)]
        assert server.stats.rx_datagrams == 1 and server.stats.rx_bytes == len(frame)
        assert client.stats.tx_datagrams == 1 and server.stats.tx_datagrams == 2
    finally:
        await client.close()
        await server.close()
    assert not client.send(b"after close")
    assert client.stats.tx_dropped == 1


async def test_udp_receive_buffer_reuse_keeps_each_datagram_whole_and_its_own() -> None:
    """Both endpoints receive into one buffer: each datagram comes out at its own size (a short one
    after a long one has none of the long one's tail), as an independent bytes object the sink may keep,
    up to the largest UDP payload."""
    got_in, sink_in = collector()
    got_out, sink_out = collector()
    server = await open_endpoint("udpin:127.0.0.1:0", sink_in)
    assert server.local_address is not None
    client = await open_endpoint(f"udpout:127.0.0.1:{server.local_address[1]}", sink_out)
    sizes = [280, 3, 65_000, 1, 17, 400]
    payloads = [bytes((i * 37 + k) % 256 for k in range(n)) for i, n in enumerate(sizes)]
    try:
        for p in payloads:
            assert client.send(p)
        await wait_for(lambda: len(got_in) == len(payloads))
        for p in payloads:
            assert server.send(p)
        await wait_for(lambda: len(got_out) == len(payloads))
    finally:
        await client.close()
        await server.close()
    assert [d for d, _ in got_in] == payloads
    assert [d for d, _ in got_out] == payloads
    assert all(type(d) is bytes for d, _ in got_in + got_out)
    assert server.stats.rx_bytes == sum(sizes)


async def test_udpin_sends_to_the_peer_asked_for_only() -> None:
    got_in, sink_in = collector()
    server = await open_endpoint("udpin:127.0.0.1:0", sink_in)
    assert isinstance(server, UdpInEndpoint) and server.local_address is not None
    port = server.local_address[1]
    got_a, sink_a = collector()
    got_b, sink_b = collector()
    a = await open_endpoint(f"udpout:127.0.0.1:{port}", sink_a)
    b = await open_endpoint(f"udpout:127.0.0.1:{port}", sink_b)
    try:
        a.send(b"from a")
        b.send(b"from b")
        await wait_for(lambda: len(got_in) == 2)
        peer_of = {data: peer for data, peer in got_in}
        assert peer_of[b"from a"] != peer_of[b"from b"]
        assert server.send(b"for a", peer_of[b"from a"])
        assert server.send(b"for b", peer_of[b"from b"])
        assert server.send(b"for all")
        await wait_for(lambda: len(got_a) == 2 and len(got_b) == 2)
        assert [d for d, _ in got_a] == [b"for a", b"for all"]
        assert [d for d, _ in got_b] == [b"for b", b"for all"]
    finally:
        for ep in (a, b, server):
            await ep.close()


async def test_udpout_to_closed_port_counts_unreachable_and_keeps_going() -> None:
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()  # nobody listens on `port` now: the kernel answers ICMP port unreachable
    client = await open_endpoint(f"udpout:127.0.0.1:{port}", lambda d, p: None)
    try:
        for _ in range(5):
            client.send(heartbeat())
            await asyncio.sleep(0.01)
        assert client.stats.unreachable >= 1
        assert "unreachable" in client.stats.last_error
        # the peer comes up on that port: traffic flows on the same endpoint
        got, sink = collector()
        late = await open_endpoint(f"udpin:127.0.0.1:{port}", sink)
        try:
            await wait_for(lambda: client.send(b"hello") and bool(got))
        finally:
            await late.close()
    finally:
        await client.close()


async def test_udp_open_errors_name_url_and_os_reason() -> None:
    server = await open_endpoint("udpin:127.0.0.1:0", lambda d, p: None)
    assert isinstance(server, UdpInEndpoint) and server.local_address is not None
    busy = f"udpin:127.0.0.1:{server.local_address[1]}"
    try:
        with pytest.raises(EndpointError) as info:
            await open_endpoint(busy, lambda d, p: None)
        assert (
            str(info.value)
            == f"{busy}: cannot bind 127.0.0.1:{server.local_address[1]}: Address already in use"
        )
    finally:
        await server.close()
    with pytest.raises(
        EndpointError, match=r"udpin:192\.0\.2\.1:14550: cannot bind .*: Cannot assign requested"
    ):
        await open_endpoint("udpin:192.0.2.1:14550", lambda d, p: None)
    with pytest.raises(EndpointError, match=r"udpout:no-such-host\.invalid:14550: cannot resolve host"):
        await open_endpoint("udpout:no-such-host.invalid:14550", lambda d, p: None)


async def test_udp_send_drops_newest_above_buffer_bound() -> None:
    # A bound of 0 bytes makes every send exceed it: the drop policy itself, without flooding the kernel.
    client = await open_endpoint("udpout:127.0.0.1:9", lambda d, p: None, max_tx_buffer_bytes=0)
    try:
        assert client.send(b"x") is False
        assert client.stats.tx_dropped == 1 and client.stats.tx_datagrams == 0
    finally:
        await client.close()


async def test_raising_sink_is_counted_and_endpoint_keeps_receiving() -> None:
    calls: list[bytes] = []

    def bad_sink(data: bytes, peer: Address) -> None:
        calls.append(data)
        raise RuntimeError("consumer bug")

    server = await open_endpoint("udpin:127.0.0.1:0", bad_sink)
    assert isinstance(server, UdpInEndpoint) and server.local_address is not None
    client = await open_endpoint(f"udpout:127.0.0.1:{server.local_address[1]}", lambda d, p: None)
    try:
        client.send(b"1")
        client.send(b"2")
        await wait_for(lambda: len(calls) == 2)
        assert server.stats.sink_errors == 2
    finally:
        await client.close()
        await server.close()


# --- lossy --------------------------------------------------------------------------------------------


async def lossy_pair(**faults: float) -> tuple[Endpoint, Received]:
    a, b = MemoryEndpoint.pair("a", "b")
    got, sink = collector()
    lossy = LossyEndpoint(a, rx=False, seed=7, **faults)  # type: ignore[arg-type]
    await lossy.start(lambda d, p: None)
    await b.start(sink)
    return lossy, got


async def test_lossy_drop_corrupt_duplicate_reorder() -> None:
    frames = [bytes([i]) * 8 for i in range(1, 41)]

    ep, got = await lossy_pair(drop=1.0)
    assert all(ep.send(f) for f in frames)  # the sender cannot tell
    await asyncio.sleep(0.02)
    assert got == [] and isinstance(ep, LossyEndpoint) and ep.faults.dropped == 40

    ep, got = await lossy_pair(corrupt=1.0)
    for f in frames:
        ep.send(f)
    await wait_for(lambda: len(got) == 40)
    for f, (g, _) in zip(frames, got, strict=True):
        diff = int.from_bytes(f, "big") ^ int.from_bytes(g, "big")
        assert bin(diff).count("1") == 1  # exactly one bit flipped

    ep, got = await lossy_pair(duplicate=1.0)
    for f in frames[:3]:
        ep.send(f)
    await wait_for(lambda: len(got) == 6)
    assert [g for g, _ in got] == [frames[0], frames[0], frames[1], frames[1], frames[2], frames[2]]

    ep, got = await lossy_pair(reorder=1.0)
    for f in frames[:4]:
        ep.send(f)
    await wait_for(lambda: len(got) == 4)
    assert [g for g, _ in got] == [frames[1], frames[0], frames[3], frames[2]]


async def test_lossy_is_deterministic_for_a_seed_and_codec_counts_damage() -> None:
    codec = MavCodec(9, 1)
    frames = [codec.encode(mavlink.MAVLink_system_time_message(i, i)) for i in range(300)]

    async def run(seed: int) -> list[bytes]:
        a, b = MemoryEndpoint.pair("a", "b")
        got, sink = collector()
        lossy = LossyEndpoint(b, drop=0.1, corrupt=0.1, duplicate=0.1, reorder=0.1, seed=seed, tx=False)
        await a.start(lambda d, p: None)
        await lossy.start(sink)
        for f in frames:
            a.send(f)
        await asyncio.sleep(0.1)  # held-back datagrams are released after reorder_delay_s
        await lossy.close()
        return [d for d, _ in got]

    first, second = await run(1), await run(1)
    assert first == second
    assert first != await run(2)
    rx = MavCodec(255, 190)
    msgs = [m for d in first for m in rx.decode(d)]
    assert 0 < len(msgs) < len(first)
    assert rx.stats.bad_data > 0  # corrupted frames fail the CRC and are counted


def test_lossy_rejects_bad_probability() -> None:
    a, _ = MemoryEndpoint.pair("a", "b")
    with pytest.raises(ParameterError, match="drop"):
        LossyEndpoint(a, drop=1.5)
