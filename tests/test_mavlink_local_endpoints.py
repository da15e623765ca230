"""In-memory endpoint pairs, the serial endpoint over a real pty pair, and the ingest benchmark's parts
(functional checks only)."""

from __future__ import annotations

import asyncio
import contextlib
import os
import socket

import pytest
from mavlink_support import collector, frames_of, wait_for

from companion.errors import EndpointError
from companion.mavlink.blast import blast, measure_ingest
from companion.mavlink.codec import MavCodec
from companion.mavlink.endpoints import Backoff, MemoryEndpoint, open_endpoint
from companion.mavlink.serial_port import SerialEndpoint

# --- memory -------------------------------------------------------------------------------------------


async def test_memory_pair_delivers_in_order_after_send_returns() -> None:
    a, b = MemoryEndpoint.pair("vehicle", "service")
    got_a, sink_a = collector()
    got_b, sink_b = collector()
    assert a.send(b"too early") is False  # b not started
    await a.start(sink_a)
    await b.start(sink_b)
    assert a.peers() == ["service"] and b.peers() == ["vehicle"]
    for i in range(5):
        assert a.send(bytes([i]))
    assert got_b == []  # delivery is scheduled, never inside send()
    await wait_for(lambda: len(got_b) == 5)
    assert got_b == [(bytes([i]), "vehicle") for i in range(5)]
    b.send(b"back")
    await wait_for(lambda: len(got_a) == 1)
    assert got_a == [(b"back", "service")]
    assert a.stats.tx_datagrams == 5 and b.stats.rx_datagrams == 5 and a.stats.tx_dropped == 1
    await b.close()
    assert a.send(b"to closed") is False


async def test_memory_in_flight_bound_drops_newest() -> None:
    a, b = MemoryEndpoint.pair("a", "b", max_in_flight=3)
    got, sink = collector()
    await a.start(lambda d, p: None)
    await b.start(sink)
    results = [a.send(bytes([i])) for i in range(5)]
    assert results == [True, True, True, False, False]
    await wait_for(lambda: len(got) == 3)
    assert [d for d, _ in got] == [b"\x00", b"\x01", b"\x02"]
    assert a.stats.tx_dropped == 2


# --- serial (a real pty pair) -------------------------------------------------------------------------


async def test_serial_over_pty_both_ways() -> None:
    master, slave = os.openpty()
    path = os.ttyname(slave)
    got, sink = collector()
    ep = await open_endpoint(f"serial:{path}:115200", sink)
    assert isinstance(ep, SerialEndpoint) and ep.peers() == [path]
    try:
        frames = frames_of(20)
        os.write(master, b"".join(frames))
        rx = MavCodec(255, 190)
        await wait_for(lambda: sum(len(d) for d, _ in got) == sum(map(len, frames)))
        msgs = [m for d, _ in got for m in rx.decode(d)]
        assert [m.time_boot_ms for m in msgs] == list(range(20))
        assert all(p == path for _, p in got)
        assert ep.send(frames[3])
        await asyncio.sleep(0.01)
        assert os.read(master, 4096) == frames[3]
    finally:
        await ep.close()
        os.close(master)
        os.close(slave)


async def test_serial_open_error_names_url_and_reason() -> None:
    with pytest.raises(EndpointError) as info:
        await open_endpoint("serial:/dev/ttyNOPE0:57600", lambda d, p: None)
    assert str(info.value) == (
        "serial:/dev/ttyNOPE0:57600: cannot open serial device /dev/ttyNOPE0: No such file or directory"
    )


async def test_serial_send_buffer_bound_and_device_loss() -> None:
    master, slave = os.openpty()
    path = os.ttyname(slave)
    ep = await open_endpoint(path, lambda d, p: None, max_tx_buffer_bytes=2048, backoff=Backoff(0.01, 0.02))
    assert isinstance(ep, SerialEndpoint)
    try:
        frame = frames_of(1)[0]
        sent = 0
        while ep.send(frame):  # nobody reads the master: the pty fills, then our bounded buffer
            sent += 1
            assert sent < 100_000
        assert ep.stats.tx_dropped == 1
        received = bytearray()
        os.set_blocking(master, False)
        while len(received) < sent * len(frame):
            await asyncio.sleep(0.001)
            with contextlib.suppress(BlockingIOError):
                received += os.read(master, 65536)
        rx = MavCodec(255, 190)
        assert len(rx.decode(bytes(received))) == sent and rx.stats.bad_data == 0
        os.close(master)  # the "USB adapter" goes away: EIO on read
        master = -1
        await wait_for(lambda: not ep.is_open)
        assert ep.stats.errors >= 1 and "serial device lost" in ep.stats.last_error
        assert ep.send(frame) is False
    finally:
        await ep.close()
        if master >= 0:
            os.close(master)
        os.close(slave)


# --- ingest benchmark parts (functional check only: no timing assertion) -----------------------------


async def test_measure_ingest_receives_and_decodes_blasted_positions() -> None:
    result = await measure_ingest(0.3, warmup_s=0.1)
    assert result.messages > 0 and result.bad_data == 0
    assert 0 < result.datagrams_received <= result.datagrams_sent
    assert result.msgs_per_cpu_s > 0


def test_blast_at_a_rate_sends_about_that_many() -> None:
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    try:
        sent = blast("127.0.0.1", rx.getsockname()[1], duration_s=0.2, rate_hz=500.0)
        assert 0 < sent <= 101  # never more than rate x duration (+1 for the first due datagram)
        rx.settimeout(1.0)
        assert len(MavCodec(255, 190).decode(rx.recv(512))) == 1
    finally:
        rx.close()
